"""How objects fit the parallel gripper and the bin, measured on their meshes.

An object resting on the floor lies in one of its stable poses (trimesh's
``compute_stable_poses``: the convex hull's faces the centre of mass can
rest on, with the probability of landing on each). A top-down grasp closes
horizontally, its fingers a band ``FINGER_BAND`` wide across the closing
direction; so in each pose the object offers a grasp as narrow as the
narrowest finger-wide band of it whose two extremes face the fingers,
measured along the band's closing direction over the object's full height
(conservative: fingers 90 mm long reach less of a taller object). The
footprint is the floor area the object covers in its most likely pose.
"""

import numpy as np
import trimesh
from scipy.cluster.hierarchy import fcluster, linkage
from scipy.spatial import ConvexHull

GRASP_WIDTH = 0.065  # m: widest grasp of an 85 mm stroke whose fingers open 10 mm beyond each side
FINGER_BAND = 0.024  # m: the fingers' thickness across the closing direction
FRICTION_CONE = np.radians(25.0)  # widest angle between a contact's normal and the closing direction
MERGE_ANGLE = np.radians(15.0)  # resting faces this close in direction are one pose
COMMON_POSE = 0.05  # least probability of a stable pose that a library object must be graspable in
_DIRECTIONS = 60  # closing directions over half a turn
_BIN = 0.001  # m: resolution of the bands' positions
_SAMPLES = 12000  # surface points per measurement
_TOLERANCE = 0.002  # m: how far a band's extreme may lie beyond its nearest point facing the fingers


def stable_poses(mesh: trimesh.Trimesh, center_mass: np.ndarray | None = None,
                 min_probability: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Distinct resting poses (4x4, floor at z = 0) and their probabilities, most likely first.

    trimesh splits one resting pose of a faceted round object (a can on its
    side) among many hull faces; faces whose upward directions (object frame)
    chain within MERGE_ANGLE of each other are one pose here, posed on its
    most likely face and as likely as all of them. ``center_mass`` defaults to
    the mesh's own (give it for an open mesh).
    """
    transforms, probabilities = trimesh.poses.compute_stable_poses(mesh, center_mass=center_mass)
    group = np.zeros(len(transforms), int)
    if len(transforms) > 1:
        tree = linkage(transforms[:, 2, :3], method="single", metric="cosine")
        group = fcluster(tree, 1.0 - np.cos(MERGE_ANGLE), criterion="distance")
    groups = np.unique(group)
    totals = np.array([probabilities[group == g].sum() for g in groups])
    best = np.array([np.flatnonzero(group == g)[0] for g in groups])  # poses come most likely first
    order = np.argsort(-totals)
    keep = order[totals[order] >= min_probability]
    return transforms[best[keep]], totals[keep]


def footprint_area(mesh: trimesh.Trimesh, center_mass: np.ndarray | None = None) -> float:
    """Floor area (m^2) of the object's projected convex hull in its most likely stable pose."""
    transforms, _ = stable_poses(mesh, center_mass)
    xy = trimesh.transform_points(mesh.convex_hull.vertices, transforms[0])[:, :2]
    return float(ConvexHull(xy).volume)


def grasp_width(mesh: trimesh.Trimesh, transform: np.ndarray, band: float = FINGER_BAND,
                seed: int = 0) -> float:
    """Narrowest width (m) a top-down grasp of fingers ``band`` thick closes on, the object posed by ``transform``.

    For each horizontal closing direction, the object is cut into bands
    ``band`` wide across it, each lying wholly over the object (unless the
    object is narrower than a band). A band's width is the object's extent
    along the direction within it, over its full height; it counts only when
    the surface at both extremes faces the fingers within FRICTION_CONE, as
    two opposite faces do and a corner does not. Infinite where no band counts.
    """
    points, faces = trimesh.sample.sample_surface(mesh, _SAMPLES, seed=seed)
    rotation = transform[:2, :3]
    xy = points @ rotation.T + transform[:2, 3]
    normals = mesh.face_normals[faces] @ rotation.T
    angle = np.linspace(0.0, np.pi, _DIRECTIONS, endpoint=False)
    closing = np.stack([np.cos(angle), np.sin(angle)])
    along = xy @ closing  # (N, K): position along each closing direction
    across = xy @ np.stack([-np.sin(angle), np.cos(angle)])
    facing = normals @ closing  # cosine between the outward normal and each closing direction
    cell = np.floor((across - across.min(axis=0)) / _BIN).astype(int)
    window = min(int(round(band / _BIN)), int(cell.max()) + 1)
    cos_cone = np.cos(FRICTION_CONE)
    high = _band_max(cell, along, window)
    low = -_band_max(cell, -along, window)
    high_ok = _band_max(cell, np.where(facing >= cos_cone, along, -np.inf), window)
    low_ok = -_band_max(cell, np.where(facing <= -cos_cone, -along, -np.inf), window)
    last = np.maximum(cell.max(axis=0) - window + 1, 0)  # the last band wholly over the object
    valid = ((np.arange(high.shape[1]) <= last[:, None]) & (high >= low)
             & (high_ok >= high - _TOLERANCE) & (low_ok <= low + _TOLERANCE))
    return float(np.where(valid, high - low, np.inf).min())


def _band_max(cell: np.ndarray, values: np.ndarray, window: int) -> np.ndarray:
    """(K, bands): the largest of ``values`` (N, K) in each run of ``window`` cells, per direction."""
    directions = values.shape[1]
    out = np.full((directions, int(cell.max()) + 1), -np.inf)
    np.maximum.at(out, (np.broadcast_to(np.arange(directions), cell.shape), cell), values)
    return np.lib.stride_tricks.sliding_window_view(out, window, axis=1).max(axis=-1)


def pose_grasp_widths(mesh: trimesh.Trimesh, center_mass: np.ndarray | None = None,
                      min_probability: float = COMMON_POSE) -> tuple[np.ndarray, np.ndarray]:
    """Probabilities and grasp widths (m) of the stable poses at least ``min_probability`` likely
    (the most likely pose always)."""
    transforms, probabilities = stable_poses(mesh, center_mass)
    keep = max(int(np.sum(probabilities >= min_probability)), 1)
    return probabilities[:keep], np.array([grasp_width(mesh, t) for t in transforms[:keep]])
