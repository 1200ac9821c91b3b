"""Pose thinning: the keys an animation keeps, and what playing them back gives."""

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw

from s4g_drake.world.keyframes import ANGLE_TOLERANCE, POSITION_TOLERANCE, WINDOW, PoseSample, PoseTrack, rotation_angles, slerp


def sample(frame: int, position, yaw: float = 0.0) -> PoseSample:
    quaternion = RigidTransform(RollPitchYaw(0.0, 0.0, yaw), position).rotation().ToQuaternion().wxyz()
    return PoseSample(frame, np.asarray(position, float), quaternion)


def played(keys: list[PoseSample], frame: int) -> tuple[np.ndarray, np.ndarray]:
    """The pose three.js plays at `frame`: positions interpolated linearly, rotations by slerp, held past the ends."""
    frames = [k.frame for k in keys]
    i = int(np.clip(np.searchsorted(frames, frame, side="right") - 1, 0, len(keys) - 1))
    if i == len(keys) - 1 or frame <= frames[0]:
        return keys[i].position, keys[i].quaternion
    a, b = keys[i], keys[i + 1]
    s = (frame - a.frame) / (b.frame - a.frame)
    return a.position + s * (b.position - a.position), slerp(a.quaternion, b.quaternion, np.array([s]))[0]


def track_of(samples: list[PoseSample]) -> PoseTrack:
    track = PoseTrack()
    for s in samples:
        track.add(s)
    return track


def test_a_body_at_rest_keeps_one_key_and_one_more_where_it_starts_to_move():
    rest = [sample(f, [0.1, 0.2, 0.3]) for f in range(300)]
    assert [k.frame for k in track_of(rest).keys()] == [0]
    moving = rest + [sample(300 + f, [0.1 + 0.01 * (f + 1), 0.2, 0.3]) for f in range(20)]
    keys = track_of(moving).keys()
    assert [k.frame for k in keys] == [0, 299, 319], "held still until its last frame at rest, then a straight line"


def test_a_curved_motion_plays_back_within_the_tolerances_with_few_keys():
    """A hand swinging a quarter circle of 0.4 m radius while it turns, then resting, over 300 frames."""
    angles = np.concatenate([np.linspace(0.0, np.pi / 2, 200), np.full(100, np.pi / 2)])
    samples = [sample(f, [0.4 * np.cos(a), 0.4 * np.sin(a), 0.1], yaw=a) for f, a in enumerate(angles)]
    keys = track_of(samples).keys()
    assert len(keys) < len(samples) / 5
    for s in samples:
        position, quaternion = played(keys, s.frame)
        assert np.linalg.norm(position - s.position) <= POSITION_TOLERANCE
        assert rotation_angles(quaternion[None], s.quaternion[None])[0] <= ANGLE_TOLERANCE + 1e-9


def test_a_key_is_never_left_out_for_more_than_the_window():
    samples = [sample(f, [0.001 * f, 0.0, 0.0]) for f in range(3 * WINDOW)]
    frames = [k.frame for k in track_of(samples).keys()]
    assert frames[-1] == 3 * WINDOW - 1 and np.max(np.diff(frames)) <= WINDOW


def test_the_quaternion_sign_does_not_count_as_a_turn():
    flipped = [sample(0, [0.0, 0.0, 0.0], yaw=0.3)]
    flipped.append(PoseSample(1, flipped[0].position, -flipped[0].quaternion))
    assert [k.frame for k in track_of(flipped).keys()] == [0]


@pytest.mark.parametrize("rerun_from", [150, 260])
def test_a_rerun_replaces_the_samples_from_its_first_frame_on(rerun_from):
    """A simulation rerun from `rerun_from` (at rest, or moving) takes the place of what the first run recorded there."""
    first = [sample(f, [0.0, 0.0, 0.0]) for f in range(200)] + [sample(200 + f, [0.005 * f, 0.0, 0.0]) for f in range(100)]
    rerun = [sample(f, [0.0, 0.3, 0.0]) for f in range(rerun_from, 320)]
    keys = track_of(first + rerun).keys()
    for s in first[:rerun_from] + rerun:
        assert np.linalg.norm(played(keys, s.frame)[0] - s.position) <= POSITION_TOLERANCE


def test_truncating_forgets_what_came_after():
    samples = [sample(f, [0.005 * f, 0.0, 0.0]) for f in range(100)]
    track = track_of(samples)
    track.truncate(40)
    keys = track.keys()
    assert keys[-1].frame == 40 and all(k.frame <= 40 for k in keys)
