"""The push geometry (s4g_drake.motion.push) on hand-made clouds, without a simulator."""

import numpy as np
import pytest

from s4g_drake.motion import push as P
from s4g_drake.world.config import WorkcellConfig
from s4g_drake.world.grasp import GraspArray
from s4g_drake.world.gripper import GRIPPER
from s4g_drake.world.segmentation import WALL_MARGIN, object_points, segment
from tests.boxes import BIN, CENTRE_X, FLOOR, WALL_Y, box_at as _box_at, box_surface as _box_surface, floor as _floor, top_down as _top_down

NO_GRASPS = GraspArray(np.zeros((0, 4, 4)), np.zeros(0), np.zeros(0))


def test_candidates_are_counted_for_the_segment_their_closing_region_holds():
    points = np.vstack([_box_at(WALL_Y + 0.05), _box_at(WALL_Y + 0.17)])
    labels = segment(points)
    second = points[labels == 1].mean(axis=0)
    grasps = GraspArray(np.stack([_top_down(second), _top_down(second + [0.01, 0, 0]), _top_down([CENTRE_X + 0.17, 0.0, 0.3])]),
                        np.ones(3), np.full(3, 0.04))
    np.testing.assert_array_equal(P.candidate_counts(points, labels, grasps), [0, 2])


def test_a_grasp_that_holds_a_flat_item_at_its_fingertips_counts_for_it():
    """The 1.5 cm item lies flat; the grasp's fingertips reach 5 mm above the floor, across the item's 4 cm,
    so its closing region's centre is 4 cm above the item's top, yet the grasp closes on the item."""
    flat = _box_at(WALL_Y + 0.1, depth=0.04, height=0.015)
    labels = segment(flat)
    tips = np.array([CENTRE_X, flat[:, 1].mean(), FLOOR + 0.005])
    low = _top_down(tips + [0.0, 0.0, GRIPPER.finger_length / 2])
    grasps = GraspArray(low[None], np.ones(1), np.full(1, 0.04))
    assert np.linalg.norm(GRIPPER.closing_centres(low[None])[0] - flat[flat[:, 2] == flat[:, 2].max()].mean(axis=0)) > 0.03
    np.testing.assert_array_equal(P.candidate_counts(flat, labels, grasps), [1])
    above = GraspArray(_top_down(tips + [0.0, 0.0, 0.2])[None], np.ones(1), np.full(1, 0.04))
    np.testing.assert_array_equal(P.candidate_counts(flat, labels, above), [0])


def test_a_box_near_a_wall_is_pushed_away_from_it_first_then_along_it():
    points = _box_at(WALL_Y + 0.036)
    labels = segment(points)
    chosen = P.directions(points, labels, 0, BIN)
    np.testing.assert_allclose(chosen[0][0], [0.0, 1.0, 0.0])
    assert chosen[0][1] == "wall" and len(chosen) == P.DIRECTIONS
    assert all(abs(d[1]) < 1e-9 for d, _ in chosen[1:]), "the fallbacks run along the wall"


def test_a_box_beside_another_is_pushed_away_from_it():
    near = _box_at(BIN.center_xy[1] - 0.04)
    other = _box_at(BIN.center_xy[1] - 0.04 + 0.038 + 0.02, x=CENTRE_X + 0.02)
    points = np.vstack([near, other])
    labels = segment(points)
    label = labels[0]
    direction, kind = P.directions(points, labels, label, BIN)[0]
    assert kind == "segment" and direction[1] < -0.9


def test_the_push_starts_behind_the_box_low_on_its_side_and_moves_through_it():
    face, box = WALL_Y + 0.036, _box_at(WALL_Y + 0.036)
    push = P.plan_pushes(np.vstack([_floor(), box]), NO_GRASPS, BIN)[0]
    np.testing.assert_allclose(push.direction, [0.0, 1.0, 0.0])
    assert push.away_from == "wall" and push.candidates == 0
    assert push.start[1] == pytest.approx(face - P.HAND_CLEARANCE - GRIPPER.half_thickness, abs=1e-9)
    assert push.start[0] == pytest.approx(CENTRE_X, abs=1e-9)
    assert push.start[2] == pytest.approx(FLOOR + P.HEIGHT_FRACTION * (box[:, 2].max() - FLOOR), abs=1e-9)
    np.testing.assert_allclose(push.end - push.start, [0.0, P.PUSH_TRAVEL, 0.0])
    np.testing.assert_allclose(push.target, object_points(box, BIN).mean(axis=0))


def test_a_box_flush_against_a_wall_is_dragged_off_it_then_pushed_along_it_the_hand_moved_off_the_wall():
    face, depth, height = WALL_Y + 0.005, 0.04, 0.065  # a whole number of grid steps, so the cloud has its top
    box = _box_at(face, depth=depth, height=height)
    drag, *along = P.plan_pushes(box, NO_GRASPS, BIN)
    assert drag.contact == P.TOP and drag.away_from == "wall"
    np.testing.assert_allclose(drag.direction, [0.0, 1.0, 0.0])
    np.testing.assert_allclose(drag.start, [CENTRE_X, face + depth / 2, FLOOR + height - P.DRAG_PRESS], atol=1e-9)
    assert len(along) == 2 and all(p.contact == P.SIDE and abs(p.direction[1]) < 1e-9 for p in along)
    fingers = P.PUSH_OPENING / 2 + GRIPPER.finger_width
    assert all(p.start[1] - fingers >= WALL_Y + WALL_MARGIN for p in along)
    assert all(p.start[1] - fingers < box[:, 1].max() for p in along), "the fingers still meet the box"


def test_a_drag_that_left_its_box_in_place_is_not_made_again_but_its_other_directions_are():
    """The box flush against the wall is dragged off it; if the next cloud is the same (the fingertips slid
    over its top), that drag is not offered again, the side pushes along the wall are. A side push made
    before, or a drag elsewhere or another way, does not count as a repeat."""
    face = WALL_Y + 0.005
    box = _box_at(face, depth=0.04, height=0.065)
    drag, *along = P.plan_pushes(box, NO_GRASPS, BIN)
    made = [[drag.start, drag.end]]
    again = P.plan_pushes(box, NO_GRASPS, BIN, P.PushHistory(made, [True]))
    assert [p.contact for p in again] == [P.SIDE] * len(along) and len(again) == 2
    assert P.plan_pushes(box, NO_GRASPS, BIN, P.PushHistory(made, [False]))[0].contact == P.TOP, "a side push is no drag"
    moved = drag.start + [P.REDRAG_RADIUS + 0.005, 0.0, 0.0]
    assert P.PushHistory([[moved, moved + drag.end - drag.start]], [True]).repeats(drag) is False, "it started elsewhere"
    turned = drag.start + [P.PUSH_TRAVEL, 0.0, 0.0]
    assert P.PushHistory([[drag.start, turned]], [True]).repeats(drag) is False, "it went another way"
    with pytest.raises(ValueError, match="1 pushes' points but 2 drag flags"):
        P.PushHistory(made, [True, False])


def test_a_drag_presses_on_the_top_under_its_fingertips_not_on_a_lone_high_point():
    face = WALL_Y + 0.005
    box = _box_at(face, depth=0.04, height=0.065)
    noisy = np.vstack([box, [CENTRE_X, face + 0.02, FLOOR + 0.072]])  # one point 7 mm over the top, within TOP_BAND
    drag = P.drag_for(noisy, np.zeros(len(noisy), int), 0, np.array([0.0, 1.0, 0.0]), "wall", 0, BIN)
    assert drag.start[2] == pytest.approx(FLOOR + 0.065 - P.DRAG_PRESS, abs=1e-9)
    assert P.hand_is_clear(drag, noisy, np.ones(len(noisy), bool), BIN)


def test_an_object_too_thin_to_press_on_is_not_dragged():
    face = WALL_Y + 0.005
    thin = _box_at(face, depth=0.04, height=0.02)
    assert P.drag_for(thin, np.zeros(len(thin), int), 0, np.array([0.0, 1.0, 0.0]), "wall", 0, BIN) is None
    assert all(p.contact == P.SIDE for p in P.plan_pushes(thin, NO_GRASPS, BIN))
    thick = _box_at(face, depth=0.04, height=0.025 + P.DRAG_PRESS)
    assert P.drag_for(thick, np.zeros(len(thick), int), 0, np.array([0.0, 1.0, 0.0]), "wall", 0, BIN) is not None


def test_a_drag_whose_hand_would_come_down_on_a_higher_part_of_its_object_or_another_is_not_offered():
    face = WALL_Y + 0.005
    box = _box_at(face, depth=0.04, height=0.065)
    drag = P.drag_for(box, np.zeros(len(box), int), 0, np.array([0.0, 1.0, 0.0]), "wall", 0, BIN)
    handle = _box_surface(np.array([CENTRE_X + 0.015, face, FLOOR + 0.065]), np.array([CENTRE_X + 0.025, face + 0.04, FLOOR + 0.11]))
    assert not P.hand_is_clear(drag, np.vstack([box, handle]), np.ones(len(box) + len(handle), bool), BIN), \
        "a part of its own 4.5 cm above the pressed top stands where a finger comes down"
    overhang = handle + [0.0, 0.0, 0.01]
    both = np.vstack([box, overhang])
    assert not P.hand_is_clear(drag, both, np.arange(len(both)) < len(box), BIN), "another object's points in the hand's way"


def test_the_segment_with_the_fewest_candidates_is_pushed_first():
    first, second = _box_at(WALL_Y + 0.036), _box_at(WALL_Y + 0.206)
    points = np.vstack([first, second])
    grasps = GraspArray(np.stack([_top_down(first.mean(axis=0))] * 2), np.ones(2), np.full(2, 0.04))
    pushes = P.plan_pushes(points, grasps, BIN)
    assert pushes[0].candidates == 0 and pushes[0].target[1] > first.mean(axis=0)[1]
    assert pushes[-1].candidates == 2


def test_a_push_whose_hand_would_come_down_on_another_object_is_not_offered():
    face = WALL_Y + 0.036
    box = _box_at(face)
    push = P.plan_pushes(box, NO_GRASPS, BIN)[0]
    post = _box_surface(np.array([CENTRE_X - 0.01, face - 0.03, FLOOR]), np.array([CENTRE_X + 0.01, face - 0.02, FLOOR + 0.08]))
    points = np.vstack([box, post])
    labels = segment(points)
    pushed = labels == labels[0]
    assert P.hand_is_clear(push, box, np.ones(len(box), bool), BIN)
    assert not P.hand_is_clear(push, points, pushed, BIN)


def test_a_push_that_would_drive_its_object_into_the_far_wall_is_not_offered():
    far = BIN.center_xy[1] + BIN.inner_size[1] / 2
    box = _box_at(far - 0.038 - 0.02)  # 2 cm from the +y wall, the -y side open
    points = np.vstack([box, _box_at(far - 0.038 - 0.02 - 0.038 - 0.045)])
    labels = segment(points)
    label = labels[0]
    away = P.push_for(points, labels, label, np.array([0.0, 1.0, 0.0]), "segment", 0, BIN)
    assert not P.hand_is_clear(away, points[labels >= 0], labels == label, BIN)


def test_the_hand_points_down_its_thin_side_along_the_push():
    tip, direction = np.array([0.5, 0.0, 0.03]), np.array([0.6, 0.8, 0.0])
    pose = GRIPPER.pointing_down(tip, direction)
    R = pose[:3, :3]
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    np.testing.assert_allclose(R[:, 0], [0, 0, -1.0])
    np.testing.assert_allclose(R[:, 2], direction)
    np.testing.assert_allclose(pose[:3, 3] + GRIPPER.finger_length * R[:, 0], tip)
    push = P.Push(tip, tip + 0.06 * direction, direction, tip, 0, "wall")
    first, twin = push.hand_poses()
    np.testing.assert_allclose(twin[:3, 3], first[:3, 3])
    np.testing.assert_allclose(twin[:3, 2], -direction)


def test_an_empty_cloud_offers_no_push():
    assert P.plan_pushes(np.zeros((0, 3)), NO_GRASPS, BIN) == []
    assert P.plan_pushes(_floor(), NO_GRASPS, BIN) == []


def test_a_segment_pushed_before_is_tried_after_the_others():
    """The first box has candidates and the second none, so the second goes first; once a push ended beside
    it, the first does."""
    first, second = _box_at(WALL_Y + 0.06), _box_at(WALL_Y + 0.206)
    points = np.vstack([first, second])
    grasps = GraspArray(np.stack([_top_down(first.mean(axis=0))] * 2), np.ones(2), np.full(2, 0.04))
    assert P.plan_pushes(points, grasps, BIN)[0].candidates == 0
    ended = np.array([CENTRE_X, second[:, 1].min() - 0.02, FLOOR + 0.01])  # the fingertips stop 2 cm short of its face
    again = P.plan_pushes(points, grasps, BIN, P.PushHistory([[ended - [0, P.PUSH_TRAVEL, 0], ended]], [False]))
    assert again[0].candidates == 2 and again[-1].candidates == 0


def test_a_segment_side_pushes_moved_is_not_pushed_again_while_it_has_no_candidate():
    """The second box has no candidate and was pushed +y twice, by side pushes in turn: the newest ended
    beside it, the older one a stroke back, where it lay then. After both, only the first box is offered;
    after the newest alone, or with the newest a drag (which may have left it in place), it is still
    offered pushes; with a candidate of its own, too."""
    first, second = _box_at(WALL_Y + 0.06), _box_at(WALL_Y + 0.206)
    points, labels = np.vstack([first, second]), segment(np.vstack([first, second]))
    on_first = GraspArray(_top_down(first.mean(axis=0))[None], np.ones(1), np.full(1, 0.04))
    newest = np.array([CENTRE_X + 0.03, second[:, 1].min() - 0.01, FLOOR + 0.01])
    older = newest - [0.0, P.PUSH_TRAVEL, 0.0]
    made = [[older - [0, P.PUSH_TRAVEL, 0], older], [newest - [0, P.PUSH_TRAVEL, 0], newest]]
    assert P.FRUITLESS_SIDE_PUSHES <= len(made) and np.linalg.norm(second[:, :2] - older[:2], axis=1).min() > P.REPUSH_RADIUS
    np.testing.assert_array_equal(P.side_pushes(points, labels, P.PushHistory(made, [False, False])), [0, 2])
    enough = P.plan_pushes(points, on_first, BIN, P.PushHistory(made, [False, False]))
    assert enough and all(p.candidates == 1 for p in enough), "only the first box is offered"
    for history in (P.PushHistory(made[1:], [False]), P.PushHistory(made, [False, True])):
        assert any(p.candidates == 0 for p in P.plan_pushes(points, on_first, BIN, history))
    on_both = GraspArray.concatenate([on_first, GraspArray(_top_down(second.mean(axis=0))[None], np.ones(1), np.full(1, 0.04))])
    pushes = P.plan_pushes(points, on_both, BIN, P.PushHistory(made, [False, False]))
    assert any(p.target[1] > first[:, 1].max() for p in pushes)


def test_a_segment_pushed_before_is_not_pushed_back_the_way_it_came():
    """A box pushed +x last time (the fingertips ended beside its -x end) is offered no push within 60° of
    -x, which would return it to where it had no grasp; unpushed, it is offered one."""
    box = _box_at(WALL_Y + 0.12, x=CENTRE_X + 0.05)
    ended = np.array([box[:, 0].min() - 0.01, box[:, 1].mean(), FLOOR + 0.01])
    fresh = P.plan_pushes(box, NO_GRASPS, BIN)
    assert any(p.direction[0] < -P.REVERSE_COS for p in fresh)
    after = P.plan_pushes(box, NO_GRASPS, BIN, P.PushHistory([[ended - [P.PUSH_TRAVEL, 0, 0], ended]], [False]))
    assert after and all(p.direction[0] >= -P.REVERSE_COS for p in after)


def test_on_the_open_table_an_object_at_the_far_edge_is_pushed_back_in_by_a_hand_beyond_the_edge():
    from s4g_drake import SIMS_DIR
    from s4g_drake.world.config import load_workcell_config

    table = load_workcell_config(SIMS_DIR / "workcell_table.yaml").bin
    far_edge = table.center_xy[0] + table.inner_size[0] / 2
    box = _box_surface(np.array([far_edge - 0.045, -0.06, table.floor_z]), np.array([far_edge - 0.007, 0.06, table.floor_z + 0.066]))
    inward = [p for p in P.plan_pushes(box, NO_GRASPS, table) if p.direction[0] < -0.99]
    assert inward and inward[0].away_from == "wall"
    assert inward[0].start[0] > far_edge, "the hand comes down beyond the table area's edge"
    walled = WorkcellConfig().bin
    walled.center_xy, walled.inner_size = list(table.center_xy), list(table.inner_size)
    walled_inward = [p for p in P.plan_pushes(box, NO_GRASPS, walled) if p.direction[0] < -0.99]
    assert [p.contact for p in walled_inward] == [P.TOP], "a wall leaves the hand no room beside it: the box is dragged"
