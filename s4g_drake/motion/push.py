"""Pushes that change a stuck scene: which object, which way, and where the hand goes, in plain numpy.

When a detection finds no executable grasp, the clearing may push one object aside and look again
(BinPickingPlanner's push phase). The planner does not know which points belong to which object (a
learned method sees only the cloud), so it pushes the observed cloud's segments (s4g_drake.world.segmentation:
points above the floor and inside the walls, joined where they lie within 1 cm of each other). Objects
that touch fall into one segment; a push moves them together, which changes the scene all the same.

The segment to push is the one with the fewest of the method's candidate grasps on it
(`candidate_counts`: the proposer's candidates above its quality threshold, before the executable
filter, each counted for the segment its closing region holds): it is the object the method cannot
find a grasp on. It is pushed horizontally away from what crowds it, the nearest bin wall or the
nearest other segment (`directions`; the next nearest obstacles give the fallbacks). Once
FRUITLESS_SIDE_PUSHES side pushes have moved it, a segment the method still finds no candidate on is
not pushed again (`plan_pushes`). The closed hand, pointing down with its thin side
(`GRIPPER.thickness`) leading, comes down beside the segment on the side it is pushed from, its
fingertips at HEIGHT_FRACTION of the segment's height (at least FLOOR_CLEARANCE above the floor), moves
PUSH_TRAVEL along the direction, then rises LIFT. The push is low on the object's side, not at its
middle: a flat pusher tips a block of depth w once its contact is above w / 2μ, and the 12 × 3.8 × 6.7 cm
box of the push test, pushed away from its wall across its 3.8 cm, tipped over with the fingertips at
half and at a third of its height and slid upright at a fifth.

A push is offered only where the cloud lets it (`hand_is_clear`): the hand's way down and its start
clear every object point by HAND_CLEARANCE, its sweep clears the points of the other segments, the
fingers' footprint stays inside the walls and the pushed segment stays inside them after the push. An
open table (wall_height 0) has no walls: the hand may come down beyond the area's edge, so an object at
the far edge, out of the arm's easy reach, is pushed back in.

An object flush against a wall or a neighbour leaves the hand no room on that side, and pushing it along
the wall leaves it as stuck (a box against a wall kept no grasp through five pushes along it). Where
the side push is not clear, the same direction is tried as a drag (`drag_for`, contact TOP): the closed
fingertips come down on the middle of the segment's top, aimed DRAG_PRESS below the top the cloud shows
under them, and slide the object along; objects too thin to press on that deep are not dragged. The
fingertips' pads (μ 1.0 on the objects' 0.6: 0.75 combined) beat the floor's hold (0.55) once the press
is about three times the object's weight. The arm's
stiffness under the press bends the stroke: in simulation a 12 × 6 × 3 cm box of 0.1 kg, 2 mm from a
wall, moved 2-4 cm off it and 6-8 cm along it, and the next detection found a grasp. The checks are the
push's, except that the hand may meet the dragged segment's points up to TOP_BAND above the pressed
surface. The IK, the timing and the workcell's collision checks are the grasps'
(`ReachabilityChecker.plan_push`). A drag whose fingertips slid over the top leaves the object in place,
so the next cloud plans the same drag; it is not made twice (`PushHistory.repeats`), and the segment's
other directions, or another segment, come next.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from s4g_drake.world.cloud_ops import voxel_indices
from s4g_drake.world.config import BinConfig
from s4g_drake.world.grasp import GraspArray
from s4g_drake.world.gripper import GRIPPER
from s4g_drake.world.segmentation import FLOOR_CLEARANCE, WALL_MARGIN, interior, object_points, segment

COUNT_VOXEL = 0.01  # m: the grid the cloud is thinned to for counting the candidates' points (the closing region is 2.4 cm thick)
PUSH_TRAVEL = 0.06  # m: how far the hand moves along the push
HAND_CLEARANCE = 0.003  # m: the hand starts this far from the pushed side and keeps this far from other points
LIFT = 0.12  # m: the hand comes down to the start and leaves the end along vertical lines this long
HEIGHT_FRACTION = 0.2  # of the segment's height above the floor: where the fingertips push (the module docstring)
PUSH_OPENING = 0.01  # m: the pads' gap the push's checks give the closed hand (touching pads would be a collision to IK)
FINGERS_HALF_WIDTH = PUSH_OPENING / 2 + GRIPPER.finger_width  # m: the closed fingers' half-extent across the push
DIRECTIONS = 3  # directions tried per segment, away from its nearest obstacles
SIDE_STEPS = (0.0, 0.01, -0.01, 0.02, -0.02)  # m: the hand's offsets across the push from the segment's middle, in the order tried
SAME_DIRECTION_COS = np.cos(np.radians(30.0))
REPUSH_RADIUS = 0.03  # m: a segment with a point this near where an earlier push ended holds the object it moved
REVERSE_COS = np.cos(np.radians(60.0))  # a segment pushed before is not pushed back within this of the way it came
FRUITLESS_SIDE_PUSHES = 2  # side pushes that moved a segment (side_pushes) after which, with no candidate, it is not pushed again
REDRAG_RADIUS = 0.015  # m: a drag that starts this near (in xy) an earlier drag's start, the same way, is not made again
DRAG_PRESS = 0.015  # m: a drag aims its fingertips this far below the segment's top under them (1 cm left a box in place)
TOP_BAND = 0.01  # m: a segment's points this near its highest are its top, whose middle a drag presses on
SIDE, TOP = "side", "top"  # where a push's fingertips meet the object: low on its side, or pressing on its top (a drag)
UP = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True, eq=False)
class Push:
    """One push: the closed hand's fingertips (the centre of their ends) come down to `start`, move to
    `end` along `direction` (a horizontal unit vector) and rise `lift`. `target` is the pushed segment's
    centroid, `candidates` the method's grasps near it, `away_from` what it is pushed from ("wall" or
    "segment") and `contact` where the fingertips meet it (SIDE, or TOP for a drag)."""

    start: np.ndarray
    end: np.ndarray
    direction: np.ndarray
    target: np.ndarray
    candidates: int
    away_from: str
    lift: float = LIFT
    contact: str = SIDE

    def hand_poses(self) -> tuple[np.ndarray, np.ndarray]:
        """The grasp frame's pose (4, 4) at the start, and its twin turned 180° about the approach."""
        pose = GRIPPER.pointing_down(self.start, self.direction)
        return pose, pose @ np.diag([1.0, -1.0, -1.0, 1.0])


@dataclass(frozen=True, eq=False)
class PushHistory:
    """A round's pushes so far, as the next plan reads them: each one's fingertips' start and end (K, 2, 3),
    and whether it was a drag (K,; contact TOP)."""

    points: np.ndarray = field(default_factory=lambda: np.zeros((0, 2, 3)))
    drags: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))

    def __post_init__(self) -> None:
        points, drags = np.asarray(self.points, float).reshape(-1, 2, 3), np.asarray(self.drags, bool).reshape(-1)
        if len(drags) != len(points):
            raise ValueError(f"PushHistory: {len(points)} pushes' points but {len(drags)} drag flags; give one per push")
        object.__setattr__(self, "points", points)
        object.__setattr__(self, "drags", drags)

    @property
    def directions(self) -> np.ndarray:
        """Each push's unit direction (K, 3), from its start to its end."""
        moves = self.points[:, 1] - self.points[:, 0]
        return moves / np.maximum(np.linalg.norm(moves, axis=1, keepdims=True), 1e-9)

    def repeats(self, push: Push) -> bool:
        """Whether `push` is a drag that an earlier drag already made: its start within REDRAG_RADIUS (xy) of
        that one's, its direction within 30°. The cloud plans the same drag again only where the first left
        its object in place (the fingertips slid over its top), so a second would do the same."""
        if push.contact != TOP or not self.drags.any():
            return False
        near = np.linalg.norm(self.points[self.drags, 0, :2] - push.start[:2], axis=1) <= REDRAG_RADIUS
        return bool(np.any(near & (self.directions[self.drags] @ push.direction >= SAME_DIRECTION_COS)))


def candidate_counts(points: np.ndarray, labels: np.ndarray, grasps: GraspArray) -> np.ndarray:
    """Per segment, how many of `grasps` would close on it: each grasp counted once, for the segment with
    the most of `points` inside its closing region at its pre-grasp opening (none when the region holds
    no point). The region, not its centre: a grasp low on a flat item holds it at the fingertips, 4-5 cm
    from the region's centre."""
    segments = labels.max(initial=-1) + 1
    if not segments or len(grasps) == 0:
        return np.zeros(segments, int)
    coarse = np.flatnonzero(labels >= 0)
    coarse = coarse[voxel_indices(points[coarse], COUNT_VOXEL)]
    grasp, point = GRIPPER.closing_region_pairs(points[coarse], grasps.poses, GRIPPER.pregrasp_opening(grasps.widths))
    held = np.zeros((len(grasps), segments), int)
    np.add.at(held, (grasp, labels[coarse][point]), 1)
    return np.bincount(held[held.max(axis=1) > 0].argmax(axis=1), minlength=segments)


def directions(points: np.ndarray, labels: np.ndarray, label: int, b: BinConfig) -> list[tuple[np.ndarray, str]]:
    """Up to DIRECTIONS horizontal push directions for segment `label`, each away from one of its nearest
    obstacles (a bin wall's inner face, or another segment's centroid side), nearest first, none within
    30° of an earlier one."""
    own = points[labels == label, :2]
    lo, hi = interior(b, 0.0)
    obstacles = [(own[:, 0].min() - lo[0], np.array([1.0, 0.0]), "wall"), (hi[0] - own[:, 0].max(), np.array([-1.0, 0.0]), "wall"),
                 (own[:, 1].min() - lo[1], np.array([0.0, 1.0]), "wall"), (hi[1] - own[:, 1].max(), np.array([0.0, -1.0]), "wall")]
    centre = own.mean(axis=0)
    tree = cKDTree(own)
    for other in range(labels.max() + 1):
        if other != label:
            theirs = points[labels == other, :2]
            away = centre - theirs.mean(axis=0)
            obstacles.append((float(tree.query(theirs)[0].min()), away / max(np.linalg.norm(away), 1e-9), "segment"))
    chosen: list[tuple[np.ndarray, str]] = []
    for _, away, kind in sorted(obstacles, key=lambda o: o[0]):
        if all(away @ d[:2] < SAME_DIRECTION_COS for d, _ in chosen):
            chosen.append((np.array([*away, 0.0]), kind))
        if len(chosen) == DIRECTIONS:
            break
    return chosen


def push_for(points: np.ndarray, labels: np.ndarray, label: int, direction: np.ndarray, away_from: str, candidates: int,
             b: BinConfig) -> Push:
    """The push of segment `label` along `direction`: the hand starts HAND_CLEARANCE behind its rearmost
    point, fingertips at HEIGHT_FRACTION of its height, in line with the middle of its width, or moved
    across by the first of SIDE_STEPS that keeps the fingers inside the walls (a box along a wall)."""
    own = points[labels == label]
    lateral = np.cross(UP, direction)
    along, across = own @ direction, own @ lateral
    tip = b.floor_z + max(FLOOR_CLEARANCE, HEIGHT_FRACTION * (own[:, 2].max() - b.floor_z))
    back = along.min() - HAND_CLEARANCE - GRIPPER.half_thickness
    pushes = []
    for step in SIDE_STEPS:
        start = back * direction + (0.5 * (across.min() + across.max()) + step) * lateral + tip * UP
        pushes.append(Push(start, start + PUSH_TRAVEL * direction, direction, own.mean(axis=0), int(candidates), away_from))
    return next((p for p in pushes if _fingers_inside(p, b)), pushes[0])


def drag_for(points: np.ndarray, labels: np.ndarray, label: int, direction: np.ndarray, away_from: str, candidates: int,
             b: BinConfig) -> Push | None:
    """The drag of segment `label` along `direction`: the fingertips centred over the middle of its top (its
    points within TOP_BAND of its highest), DRAG_PRESS below the surface under their footprint (the median
    height of the points there within TOP_BAND of the highest). None when that is less than FLOOR_CLEARANCE
    above the floor: on a plate or a thin flat item the fingertips would meet its rim or edge, not press
    on it (the oracle's drags of a plate moved it 2-22 mm, four times in a round)."""
    own = points[labels == label]
    centre = own[own[:, 2] >= own[:, 2].max() - TOP_BAND, :2].mean(axis=0)
    relative = own[:, :2] - centre
    along, across = relative @ direction[:2], relative @ np.cross(UP, direction)[:2]
    under = own[(np.abs(along) <= GRIPPER.half_thickness) & (np.abs(across) <= FINGERS_HALF_WIDTH), 2]
    under = under if len(under) else own[:, 2]
    surface = np.median(under[under >= under.max() - TOP_BAND])
    if surface - DRAG_PRESS < b.floor_z + FLOOR_CLEARANCE:
        return None
    start = np.array([*centre, surface - DRAG_PRESS])
    return Push(start, start + PUSH_TRAVEL * direction, direction, own.mean(axis=0), int(candidates), away_from, contact=TOP)


def _earlier_pushes(points: np.ndarray, labels: np.ndarray, n: int, history: PushHistory) -> list[np.ndarray]:
    """Per segment (n), the unit directions (M, 3) of the pushes of `history` that ended within REPUSH_RADIUS
    (in xy) of one of its points."""
    earlier = [np.zeros((0, 3)) for _ in range(n)]
    if not len(history.points) or n == 0:
        return earlier
    near = cKDTree(points[:, :2]).query_ball_point(history.points[:, 1, :2], REPUSH_RADIUS)
    for move, hits in zip(history.directions, near):
        for label in np.unique(labels[np.asarray(hits, dtype=int)]):
            earlier[label] = np.vstack([earlier[label], move])
    return earlier


def side_pushes(points: np.ndarray, labels: np.ndarray, history: PushHistory) -> np.ndarray:
    """Per segment, how many of `history`'s side pushes moved it, followed back from the newest push: a
    push counts when it ended within REPUSH_RADIUS (xy) of where the segment lay then, and before a side
    push the segment lay its stroke back (a drag may have slid over the top, so it is not undone)."""
    counts = np.zeros(labels.max(initial=-1) + 1, int)
    for label in range(len(counts)):
        xy = points[labels == label, :2]
        for (start, end), drag in zip(history.points[::-1], history.drags[::-1]):
            if np.linalg.norm(xy - end[:2], axis=1).min() <= REPUSH_RADIUS and not drag:
                counts[label] += 1
                xy = xy - (end[:2] - start[:2])
    return counts


def hand_is_clear(push: Push, points: np.ndarray, pushed: np.ndarray, b: BinConfig) -> bool:
    """Whether the cloud lets the push happen (the module docstring): `points` are the object points,
    `pushed` the mask of the pushed segment's. A drag's hand may meet that segment's points up to TOP_BAND above the
    surface it presses (the top's noise and curve), not higher."""
    relative = points - push.start
    along, across, height = relative @ push.direction, relative @ np.cross(UP, push.direction), relative[:, 2]
    down = _in_hand(along, across, height, 0.0, push.lift)
    if push.contact == TOP:
        down &= ~pushed | (height > DRAG_PRESS + TOP_BAND)
    swept = _in_hand(along, across, height, PUSH_TRAVEL, 0.0) & ~pushed
    return not (down.any() or swept.any()) and _inside_walls(push, points[pushed], b)


def _in_hand(along: np.ndarray, across: np.ndarray, height: np.ndarray, travel: float, rise: float) -> np.ndarray:
    """Mask of the points inside the closed hand (fingers and palm, grown by HAND_CLEARANCE) as it sweeps
    `travel` along the push from its start, or `rise` up from it; coordinates from the start's fingertips."""
    c, t = HAND_CLEARANCE, GRIPPER.half_thickness
    length, palm = GRIPPER.finger_length, GRIPPER.palm_depth
    ahead = (along >= -t - c) & (along <= travel + t + c)
    in_fingers = (np.abs(across) <= FINGERS_HALF_WIDTH + c) & (height >= -c) & (height <= length + rise)
    in_palm = (np.abs(across) <= GRIPPER.half_outer_width + c) & (height >= length - c) & (height <= length + palm + rise + c)
    return ahead & (in_fingers | in_palm)


def _inside_walls(push: Push, pushed: np.ndarray, b: BinConfig) -> bool:
    """Whether the fingers and the pushed points moved by the push stay inside the walls, WALL_MARGIN in."""
    return _fingers_inside(push, b) and _inside(pushed[:, :2] + PUSH_TRAVEL * push.direction[:2], b)


def _fingers_inside(push: Push, b: BinConfig) -> bool:
    """Whether the fingers' footprint at the push's start and end lies inside the walls, WALL_MARGIN in;
    always on an open table (no walls: the hand may come down beyond the area's edge)."""
    if b.wall_height <= 0:
        return True
    lateral = np.cross(UP, push.direction)[:2]
    half = np.array([GRIPPER.half_thickness, FINGERS_HALF_WIDTH])
    corners = [tip[:2] + sa * half[0] * push.direction[:2] + sb * half[1] * lateral
               for tip in (push.start, push.end) for sa in (-1, 1) for sb in (-1, 1)]
    return _inside(np.array(corners), b)


def _inside(xy: np.ndarray, b: BinConfig) -> bool:
    lo, hi = interior(b, WALL_MARGIN)
    return bool(np.all((xy >= lo) & (xy <= hi)))


def plan_pushes(cloud: np.ndarray, grasps: GraspArray, b: BinConfig, history: PushHistory | None = None) -> list[Push]:
    """The pushes the cloud allows, in the order to try them: segments with the fewest of `grasps` (the
    method's candidates) near them first (the larger first among equals), each segment's directions
    nearest obstacle first. Segments with a point within REPUSH_RADIUS of where an earlier push of
    `history` ended (the fingertips stop beside the object they moved) come after all others: a push
    that left its object without a grasp is not worth repeating while another object may gain from
    one. Nor is such a segment pushed back the way it came (within 60° of an earlier push's reverse):
    that returns it to where it had no grasp. A segment that FRUITLESS_SIDE_PUSHES side pushes moved
    (`side_pushes`) and that still has no candidate is not pushed again: moved away from what crowded it,
    the method still finds nothing to grasp on it, so its lack is its shape in its pose (an upside-down
    bowl), not its place. Not after one: a segment may hold two objects that the second push parts (a
    plate and the blob beside it). A drag does not count, since its fingertips may have slid over the top
    and left the object where it was. A direction whose side push is not clear is tried as a drag in its
    place, unless an earlier drag was the same (`PushHistory.repeats`)."""
    history = PushHistory() if history is None else history
    points = object_points(np.asarray(cloud, float).reshape(-1, 3), b)
    labels = segment(points)
    points, labels = points[labels >= 0], labels[labels >= 0]  # the points of no segment are noise
    counts = candidate_counts(points, labels, grasps)
    earlier = _earlier_pushes(points, labels, len(counts), history)
    sides = side_pushes(points, labels, history)
    again = np.array([len(e) > 0 for e in earlier], bool)
    pushes = []
    for label in np.lexsort((counts, again)):
        if sides[label] >= FRUITLESS_SIDE_PUSHES and counts[label] == 0:
            continue
        mask = labels == label
        for direction, away_from in directions(points, labels, label, b):
            if np.any(earlier[label] @ direction < -REVERSE_COS):
                continue
            push = push_for(points, labels, label, direction, away_from, counts[label], b)
            if not hand_is_clear(push, points, mask, b):
                push = drag_for(points, labels, label, direction, away_from, counts[label], b)
            if push is not None and not history.repeats(push) and hand_is_clear(push, points, mask, b):
                pushes.append(push)
    return pushes
