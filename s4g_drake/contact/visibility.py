"""What one view leaves unknown: the space behind the observed surface, seen from the camera.

A single depth view shows the front of every object; the camera ray through a pixel is free up to the
surface it hit and unknown beyond it. Algorithm 1's collision test on the observed cloud treats that
unknown space as free, so a finger reaching behind an object (into its unseen back, or a neighbour's)
passes. `OcclusionTest` rejects a grasp when more than HIDDEN_LIMIT of its hand volume (fingers and
palm, the fingers at each grasp's pre-grasp opening) lies behind the observed surface.

The surface is a virtual range image: the cloud projected through a pinhole at the viewpoint, looking
at the cloud's centroid, with ANGULAR_BIN pixels; each pixel keeps its nearest range. A hand sample
counts as hidden when its pixel holds an observation more than MARGIN nearer than the sample. Pixels
without any observation (holes, outside the view) count as free.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from s4g_drake.world.gripper import GRIPPER, GripperGeometry

ANGULAR_BIN = 0.008  # rad: ~6 mm at the bin's ~0.8 m range, about the detector's 5 mm voxels
MARGIN = 0.01  # m behind the observed surface before a point counts as hidden (noise, voxels)
HIDDEN_LIMIT = 0.02  # the largest hidden fraction of the hand volume a grasp may have
SAMPLE_SPACING = 0.0075  # m between the hand-volume samples: about one pixel of the range image at the bin's range


def hand_samples(gripper: GripperGeometry = GRIPPER, spacing: float = SAMPLE_SPACING) -> tuple[np.ndarray, np.ndarray]:
    """Grasp-frame points (M, 3) on a grid filling the fingers (at full opening) and the palm, and each
    point's side (M,): +1 on the left finger, -1 on the right, 0 on the palm."""
    centres, halves = gripper.finger_boxes()
    palm_centre, palm_half = gripper.palm_box()
    boxes = zip([*centres, palm_centre], [*halves, palm_half])
    grids = [np.stack(np.meshgrid(*[np.linspace(c - h, c + h, max(2, int(np.ceil(2 * h / spacing)) + 1))
                                     for c, h in zip(centre, half)], indexing="ij"), -1).reshape(-1, 3)
             for centre, half in boxes]
    sides = np.concatenate([np.full(len(g), side) for g, side in zip(grids, (1.0, -1.0, 0.0))])
    return np.concatenate(grids), sides


@dataclass(frozen=True, eq=False)
class RangeImage:
    """The nearest observed range per pixel of a virtual pinhole camera at `viewpoint`."""

    viewpoint: np.ndarray
    basis: np.ndarray  # rows: image u, image v, optical axis
    pixels: np.ndarray  # sorted keys of the observed pixels
    nearest: np.ndarray  # nearest range in each

    @classmethod
    def of(cls, cloud: np.ndarray, viewpoint: np.ndarray) -> RangeImage:
        viewpoint = np.asarray(viewpoint, float)
        axis = np.mean(cloud, axis=0) - viewpoint
        axis /= np.linalg.norm(axis)
        u = np.cross(axis, [0.0, 0.0, 1.0] if abs(axis[2]) < 0.9 else [1.0, 0.0, 0.0])
        u /= np.linalg.norm(u)
        basis = np.stack([u, np.cross(axis, u), axis])
        keys, ranges = cls._project(cloud, viewpoint, basis)
        order = np.argsort(keys, kind="stable")
        pixels, start = np.unique(keys[order], return_index=True)
        return cls(viewpoint, basis, pixels, np.minimum.reduceat(ranges[order], start))

    @staticmethod
    def _project(points: np.ndarray, viewpoint: np.ndarray, basis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixel keys and ranges of points; points behind the camera get key -1."""
        d = (np.asarray(points, float) - viewpoint) @ basis.T
        depth = np.maximum(d[:, 2], 1e-9)
        col = np.floor(d[:, 0] / depth / ANGULAR_BIN).astype(np.int64)
        row = np.floor(d[:, 1] / depth / ANGULAR_BIN).astype(np.int64)
        keys = np.where(d[:, 2] > 0, (row + 2**20) * 2**21 + (col + 2**20), -1)
        return keys, np.linalg.norm(d, axis=1)

    def hidden(self, points: np.ndarray) -> np.ndarray:
        """Mask of the points lying more than MARGIN behind the observed surface along their camera ray."""
        keys, ranges = self._project(points, self.viewpoint, self.basis)
        slot = np.minimum(np.searchsorted(self.pixels, keys), len(self.pixels) - 1)
        seen = (self.pixels[slot] == keys) & (keys >= 0)
        return seen & (ranges > self.nearest[slot] + MARGIN)


@dataclass(frozen=True, eq=False)
class OcclusionTest:
    """Which grasps keep their hand out of the space the view left unknown (module docstring)."""

    image: RangeImage
    samples: np.ndarray
    sides: np.ndarray
    gripper: GripperGeometry = GRIPPER

    @classmethod
    def of(cls, cloud: np.ndarray, viewpoint: np.ndarray, gripper: GripperGeometry = GRIPPER) -> OcclusionTest:
        return cls(RangeImage.of(cloud, viewpoint), *hand_samples(gripper), gripper)

    def hidden_fraction(self, poses: np.ndarray, widths: np.ndarray | None = None) -> np.ndarray:
        """Per (N, 4, 4) grasp pose, the fraction of its hand volume behind the observed surface; with
        `widths`, the fingers stand at their pre-grasp opening instead of the full one."""
        if len(poses) == 0:
            return np.zeros(0)
        local = np.broadcast_to(self.samples, (len(poses), *self.samples.shape))
        if widths is not None:
            inward = (self.gripper.max_opening - self.gripper.pregrasp_opening(widths)) / 2
            local = local.copy()
            local[:, :, 1] -= inward[:, None] * self.sides[None]
        world = local @ poses[:, :3, :3].transpose(0, 2, 1) + poses[:, None, :3, 3]  # a matmul: 20x einsum's speed
        return self.image.hidden(world.reshape(-1, 3)).reshape(len(poses), -1).mean(axis=1)

    def passes(self, poses: np.ndarray, widths: np.ndarray | None = None) -> np.ndarray:
        return self.hidden_fraction(poses, widths) <= HIDDEN_LIMIT
