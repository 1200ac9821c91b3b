"""Thinning a sampled pose to the keyframes an animation needs: the rest is what linear interpolation
between keys (positions) and slerp (rotations), as three.js plays them, gives back within tolerance."""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

POSITION_TOLERANCE = 2e-3  # m: about a pixel of a browser window showing the workcell
ANGLE_TOLERANCE = 1e-2  # rad: 3 mm at the far end of a 0.3 m link
WINDOW = 64  # the most samples a key may be left out for: bounds the cost of a check


@dataclass(frozen=True)
class PoseSample:
    """A pose at an animation frame: position (3,) and unit quaternion (w, x, y, z)."""

    frame: int
    position: np.ndarray
    quaternion: np.ndarray


def slerp(q0: np.ndarray, q1: np.ndarray, s: np.ndarray) -> np.ndarray:
    """(n, 4) unit quaternions a fraction `s` (n,) of the shortest rotation from `q0` to `q1`."""
    dot = float(np.dot(q0, q1))
    if dot < 0.0:
        q1, dot = -q1, -dot
    theta = np.arccos(min(dot, 1.0))
    s = np.asarray(s, float)[:, None]
    if theta < 1e-9:
        q = q0 + s * (q1 - q0)
    else:
        q = (np.sin((1.0 - s) * theta) * q0 + np.sin(s * theta) * q1) / np.sin(theta)
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def rotation_angles(q: np.ndarray, r: np.ndarray) -> np.ndarray:
    """The angles (rad) of the rotations between rows of (n, 4) unit quaternions `q` and `r`."""
    return 2.0 * np.arccos(np.clip(np.abs(np.sum(q * r, axis=1)), 0.0, 1.0))


def interpolation_fits(start: PoseSample, end: PoseSample, between: list[PoseSample]) -> bool:
    """Whether keys at `start` and `end` alone reproduce every sample `between` them within tolerance."""
    frames = np.array([b.frame for b in between], float)
    s = (frames - start.frame) / (end.frame - start.frame)
    positions = start.position + s[:, None] * (end.position - start.position)
    if np.any(np.linalg.norm(positions - np.array([b.position for b in between]), axis=1) > POSITION_TOLERANCE):
        return False
    rotations = slerp(start.quaternion, end.quaternion, s)
    return bool(np.all(rotation_angles(rotations, np.array([b.quaternion for b in between])) <= ANGLE_TOLERANCE))


def interpolated(a: PoseSample, b: PoseSample, frame: int) -> PoseSample:
    """The pose played at `frame` between keys `a` and `b`."""
    s = (frame - a.frame) / (b.frame - a.frame)
    return PoseSample(frame, a.position + s * (b.position - a.position), slerp(a.quaternion, b.quaternion, np.array([s]))[0])


def close(a: PoseSample, b: PoseSample) -> bool:
    """Whether two poses are the same within tolerance."""
    return (float(np.linalg.norm(a.position - b.position)) <= POSITION_TOLERANCE
            and float(rotation_angles(a.quaternion[None], b.quaternion[None])[0]) <= ANGLE_TOLERANCE)


@dataclass
class PoseTrack:
    """One body's pose, sampled in frame order (`add`), kept as keyframes (`keys`).

    The first sample is a key; a body at rest adds none until it moves again (then the last sample at
    rest becomes one, so the body holds still and then moves); a moving body's sample becomes a key
    when the segment from the last key to the newest sample no longer fits the samples in between.
    """

    _keys: list[PoseSample] = field(default_factory=list)
    _pending: list[PoseSample] = field(default_factory=list)  # samples since the last key, while moving
    _held: PoseSample | None = None  # the latest sample at the last key's pose, while at rest

    def add(self, sample: PoseSample) -> None:
        """Take the next sample; one at or before the latest frame replaces every sample from its frame on
        (a simulation rerun from there)."""
        if self._keys and sample.frame <= self._latest().frame:
            self.truncate(sample.frame - 1)
        if not self._keys:
            self._keys.append(sample)
            return
        if self._pending and (len(self._pending) >= WINDOW or not interpolation_fits(self._keys[-1], sample, self._pending)):
            self._key(self._pending[-1])
        if not self._pending and close(sample, self._keys[-1]):
            self._held = sample
            return
        if self._held is not None:
            self._key(self._held)
        self._pending.append(sample)

    def keys(self) -> list[PoseSample]:
        """The keyframes so far, the latest sample of a motion in progress included (a body at rest
        holds its last key's pose without one)."""
        return self._keys + self._pending[-1:]

    def truncate(self, frame: int) -> None:
        """Forget every key and sample after `frame`, keeping the pose played there (a simulation rerun
        from the next frame replaces them)."""
        if not self._keys or frame >= self._latest().frame:
            return
        if frame < self._keys[-1].frame:
            later = next(k for k in self._keys if k.frame > frame)
            self._keys = [k for k in self._keys if k.frame <= frame]
            if self._keys and self._keys[-1].frame < frame:
                self._keys.append(interpolated(self._keys[-1], later, frame))
            self._pending, self._held = [], None
        elif self._held is not None:
            self._held = replace(self._keys[-1], frame=frame) if frame > self._keys[-1].frame else None
        else:
            self._pending = [p for p in self._pending if p.frame <= frame]

    def _latest(self) -> PoseSample:
        return self._pending[-1] if self._pending else self._held if self._held is not None else self._keys[-1]

    def _key(self, sample: PoseSample) -> None:
        self._keys.append(sample)
        self._pending, self._held = [], None
