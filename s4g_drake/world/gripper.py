"""The parallel-jaw gripper: one definition of its geometry, read by everything.

The grasp frame (the paper's and the S4G release's convention):

* origin at the finger base, on the approach axis;
* +x is the approach direction (from the palm towards the fingertips);
* +y is the closing direction (the left finger sits at +y, the right at -y);
* +z is the hand-thickness direction, z = x × y.

The closing region is the box 0 ≤ x ≤ finger_length, |y| ≤ opening/2,
|z| ≤ half_thickness. The palm occupies -palm_depth ≤ x ≤ 0 across the full
outer width. The gripper model file (models/gripper/parallel_gripper.sdf) is
generated from :data:`GRIPPER`, and the contact model and collision checks
read the same object, so the model and the labels can never disagree.

The hand opens per grasp: before it approaches, the fingers open to the grasp's
width plus `pregrasp_margin` on each side (:meth:`GripperGeometry.pregrasp_opening`),
so a narrow grasp does not sweep the full stroke through its neighbours. The
contact model judges the fingers at that opening, and the planner commands it.

Named hands (:data:`GRIPPERS`): ``household``, the default, has an 85 mm stroke like
common commercial parallel grippers, which fits cans, bottles, mugs, boxes on edge
and fruit; ``s4g`` is the S4G paper's 68 mm hand, always fully open.
"""

from __future__ import annotations

import argparse
import itertools
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from s4g_drake import MODELS_DIR
from s4g_drake.world.sdf_writer import RIGID_CONTACT, box_inertia, box_xml, compliant_contact, inertial_xml

GRIPPER_SDF_PATH = MODELS_DIR / "gripper" / "parallel_gripper.sdf"


@dataclass(frozen=True)
class GripperGeometry:
    """Dimensions (metres, kilograms, newtons) of the two-finger gripper.

    Defaults are the household hand: finger width, thickness and lengths of the S4G
    release's data-generation values, with a half outer width of 0.0655 m, so the
    stroke (the widest pad-to-pad opening) is 0.085 m. `pregrasp_margin` is the
    clearance each pad keeps from the grasp's contacts when the hand opens for it;
    None opens the hand fully for every grasp (the S4G paper's protocol).

    `finger_reflected_inertia` (kg, the geared actuator's inertia seen at each finger joint) matters to
    the simulation: SAP caps a contact's stiffness by the lighter body's effective mass over the time
    step squared, and with only the 50 g finger the pads sank 5 mm into a gripped box at 6 ms; 2 kg keeps
    the measured opening within 0.5 mm of the object's width when the fingers close at `finger_speed`, as
    the planner commands them (a step command from the full stroke, faster than the actuator allows,
    drives the pads 4 mm into a 40 mm box).

    The pads are compliant hydroelastic (`pad_modulus`, Pa), like a real gripper's rubber pads: a pad
    pressed on an edge or a thin rim gets a contact patch, hence torsional friction. Rigid pads met
    the rigid object pieces in one point each, so a pinched rim pivoted and slid out of the hand.
    """

    half_outer_width: float = 0.0655
    finger_width: float = 0.023
    half_thickness: float = 0.012
    finger_length: float = 0.09
    palm_depth: float = 0.08
    pad_thickness: float = 0.003
    palm_mass: float = 0.5
    finger_mass: float = 0.05
    grip_force: float = 40.0
    finger_speed: float = 0.1
    pad_friction: float = 1.0
    pad_modulus: float = 1.0e7
    body_friction: float = 0.5
    finger_kp: float = 20000.0
    finger_kd: float = 100.0
    finger_reflected_inertia: float = 2.0
    pregrasp_margin: float | None = 0.01

    def __post_init__(self) -> None:
        if not (self.half_outer_width > 0 and self.finger_width > 0):
            raise ValueError(f"GripperGeometry: half_outer_width and finger_width must be > 0, got "
                             f"{self.half_outer_width} and {self.finger_width}")
        if self.finger_width >= self.half_outer_width:
            raise ValueError(f"GripperGeometry: the opening 2 × (half_outer_width − finger_width) = {self.max_opening:.4f} m "
                             f"must be > 0 and narrower than the outer width {2 * self.half_outer_width:.4f} m")
        if self.pregrasp_margin is not None and not 0 <= self.pregrasp_margin < self.max_opening / 2:
            raise ValueError(f"GripperGeometry: pregrasp_margin must be None or in [0, {self.max_opening / 2:.4f}) m, "
                             f"got {self.pregrasp_margin}")
        if not 0 < self.pad_thickness < self.finger_width:
            raise ValueError("GripperGeometry: need 0 < pad_thickness < finger_width")
        lengths = (self.half_thickness, self.finger_length, self.palm_depth)
        if min(lengths) <= 0:
            raise ValueError("GripperGeometry: thickness, finger length and palm depth must be > 0")

    @property
    def max_opening(self) -> float:
        """Widest distance between the finger pads (0.085 m by default)."""
        return 2.0 * (self.half_outer_width - self.finger_width)

    def pregrasp_opening(self, widths: np.ndarray | float) -> np.ndarray:
        """The pad-to-pad opening (m) the hand opens to for grasps of `widths`: each width plus the margin
        on both sides, within [0, max_opening]; the max opening for every grasp when the margin is None."""
        widths = np.asarray(widths, dtype=float)
        if self.pregrasp_margin is None:
            return np.full(widths.shape, self.max_opening)
        return np.clip(widths + 2.0 * self.pregrasp_margin, 0.0, self.max_opening)

    def check_widths(self, widths: np.ndarray, source: str = "grasps") -> None:
        """Raise ValueError unless every width lies in the hand's range [0, max_opening]."""
        widths = np.asarray(widths, dtype=float)
        bad = ~((widths >= 0) & (widths <= self.max_opening + 1e-9))
        if bad.any():
            raise ValueError(f"{source}: width {widths[bad][0]:.4f} m is outside the hand's range "
                             f"[0, {self.max_opening:.4f}] m")

    def geometry_key(self) -> tuple[float, ...]:
        """The dimensions that decide which grasps exist (caches key on these, not on forces or gains)."""
        return (self.half_outer_width, self.finger_width, self.half_thickness, self.finger_length, self.palm_depth,
                self.pad_thickness, self.pregrasp_margin)

    @property
    def thickness(self) -> float:
        return 2.0 * self.half_thickness

    def finger_boxes(self, opening: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Centres (2, 3) and half-extents (2, 3) of the left and right fingers.

        `opening` is the pad-to-pad distance, the max opening by default.
        """
        opening = self.max_opening if opening is None else opening
        if not 0 <= opening <= self.max_opening + 1e-12:
            raise ValueError(f"opening {opening} m outside [0, {self.max_opening}] m")
        y = opening / 2.0 + self.finger_width / 2.0
        centres = np.array([[self.finger_length / 2, y, 0.0], [self.finger_length / 2, -y, 0.0]])
        half = np.array([self.finger_length / 2, self.finger_width / 2, self.half_thickness])
        return centres, np.tile(half, (2, 1))

    def palm_box(self) -> tuple[np.ndarray, np.ndarray]:
        """Centre (3,) and half-extents (3,) of the palm, behind the finger base."""
        centre = np.array([-self.palm_depth / 2, 0.0, 0.0])
        half = np.array([self.palm_depth / 2, self.half_outer_width, self.half_thickness])
        return centre, half

    def closing_region(self, opening: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Centre (3,) and half-extents (3,) of the region swept by the closing fingers."""
        opening = self.max_opening if opening is None else opening
        centre = np.array([self.finger_length / 2, 0.0, 0.0])
        half = np.array([self.finger_length / 2, opening / 2, self.half_thickness])
        return centre, half

    def closing_centres(self, poses: np.ndarray) -> np.ndarray:
        """The closing region's centre (N, 3) in the world of each grasp frame in `poses` (N, 4, 4): where the
        hand holds what it grasps."""
        poses = np.asarray(poses, float).reshape(-1, 4, 4)
        return poses[:, :3, 3] + poses[:, :3, :3] @ self.closing_region()[0]

    def in_closing_region(self, points: np.ndarray, poses: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """(K, M): whether each of `points` (M, 3, world) lies within `margin` of each grasp's (`poses`, (K, 4, 4))
        closing region, the hand fully open."""
        poses = np.asarray(poses, float).reshape(-1, 4, 4)
        inside = np.zeros((len(poses), len(points)), bool)
        inside[self.closing_region_pairs(points, poses, margin=margin)] = True
        return inside

    def closing_region_pairs(self, points: np.ndarray, poses: np.ndarray, openings: np.ndarray | None = None,
                             margin: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """The (grasp, point) index pairs of `points` (M, 3, world) within `margin` of each grasp's (`poses`,
        (K, 4, 4)) closing region, the hand open to `openings` (K,; fully open when None). Only the points
        within the region's bounding sphere are tested, so the cost follows the pairs, not K × M."""
        points, poses = np.asarray(points, float).reshape(-1, 3), np.asarray(poses, float).reshape(-1, 4, 4)
        centre, half = self.closing_region()
        halves = np.repeat(half[None] + margin, len(poses), axis=0)
        if openings is not None:
            halves[:, 1] = np.asarray(openings, float) / 2 + margin
        if not len(points) or not len(poses):
            return np.zeros(0, int), np.zeros(0, int)
        near = cKDTree(points).query_ball_point(self.closing_centres(poses), np.linalg.norm(halves, axis=1) + 1e-9)
        grasp = np.repeat(np.arange(len(poses)), np.fromiter(map(len, near), int, len(near)))
        point = np.fromiter(itertools.chain.from_iterable(near), int, len(grasp))
        local = np.einsum("kji,kj->ki", poses[grasp, :3, :3], points[point] - poses[grasp, :3, 3])
        inside = np.all(np.abs(local - centre) <= halves[grasp], axis=1)
        return grasp[inside], point[inside]

    def pointing_down(self, tip: np.ndarray, direction: np.ndarray) -> np.ndarray:
        """The grasp frame (4, 4) of this hand pointing straight down, fingertips centred at `tip`, its
        thickness axis (z) along the horizontal `direction`, so the fingers' thin side leads (a push)."""
        up = np.array([0.0, 0.0, 1.0])
        z = np.asarray(direction, float)
        pose = np.eye(4)
        pose[:3, :3] = np.column_stack([-up, np.cross(z, -up), z])
        pose[:3, 3] = np.asarray(tip, float) + self.finger_length * up
        return pose

    def sdf(self) -> str:
        """The gripper's SDF model, generated from these dimensions."""
        return _GripperSdf(self).model()

    def write(self, path: Path = GRIPPER_SDF_PATH) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(self.sdf())


GRIPPERS: dict[str, GripperGeometry] = {
    "household": GripperGeometry(),
    "s4g": GripperGeometry(half_outer_width=0.057, pregrasp_margin=None),
}
GRIPPER = GRIPPERS["household"]


def named_gripper(name: str) -> GripperGeometry:
    """One of :data:`GRIPPERS` by name; a ValueError lists the names otherwise."""
    if name not in GRIPPERS:
        raise ValueError(f"unknown gripper {name!r}; expected one of {', '.join(GRIPPERS)}")
    return GRIPPERS[name]


class _GripperSdf:
    """Writes the SDF: a palm body and two prismatic, PD-driven, force-limited fingers.

    Each finger joint's position q is the distance from the centre line to its
    pad face, so q = opening / 2 and q ∈ [0, max_opening / 2]. The actuators'
    effort limit is the grip force: commanding q = 0 squeezes an object with at
    most that force, which is what "force-limited position control" means here.

    The right finger mimics the left (a coupler constraint, `drake:mimic`), as the linkage or belt of
    a real parallel-jaw gripper does: the fingers stay symmetric about the grasp frame, so closing
    centres the object between them. Uncoupled, the two force-saturated fingers were in neutral
    equilibrium: the gripped pair drifted until one finger sat at its open stop, and on release the
    object dragged on the other pad (docs/benchmarks.md, "Bin clearing": coupled fingers).
    """

    def __init__(self, g: GripperGeometry):
        self.g = g

    def model(self) -> str:
        g = self.g
        return f"""<?xml version="1.0"?>
<!-- Generated by `python -m s4g_drake.world.gripper` from s4g_drake/world/gripper.py. Do not edit. -->
<sdf version="1.9" xmlns:drake="http://drake.mit.edu">
  <model name="parallel_gripper">
    <link name="palm">
{inertial_xml(g.palm_mass, np.array([-g.palm_depth / 2, 0, 0]), box_inertia(g.palm_mass, 2 * self.palm_half()))}
{self.box_geometry("palm", *g.palm_box(), g.body_friction, "0.25 0.25 0.28 1")}
    </link>
{self.finger("left", 1.0)}
{self.finger("right", -1.0)}
    <frame name="grasp_frame" attached_to="palm"><pose>0 0 0 0 0 0</pose></frame>
    <frame name="mount" attached_to="palm"><pose>{-g.palm_depth} 0 0 0 1.5707963267948966 0</pose></frame>
  </model>
</sdf>
"""

    def palm_half(self) -> np.ndarray:
        return self.g.palm_box()[1]

    def finger(self, side: str, sign: float) -> str:
        """One finger link (structure box, the friction pad on its inner face and a pad on its tip) and its
        prismatic joint (the right one mimics the left). The tip pad, pad_thickness deep, gives a push that
        presses on an object's top (s4g_drake.motion.push's drag) the pads' grip: with the structure's
        friction at the tip the drag's pull only equalled the floor's hold."""
        g = self.g
        pad_y = sign * g.pad_thickness / 2
        body_w = g.finger_width - g.pad_thickness
        body_y = sign * (g.pad_thickness + body_w / 2)
        body_length = g.finger_length - g.pad_thickness
        half_pad = np.array([g.finger_length / 2, g.pad_thickness / 2, g.half_thickness])
        half_body = np.array([body_length / 2, body_w / 2, g.half_thickness])
        half_tip = np.array([g.pad_thickness / 2, body_w / 2, g.half_thickness])
        com = np.array([g.finger_length / 2, sign * g.finger_width / 2, 0])
        size = np.array([g.finger_length, g.finger_width, g.thickness])
        x = g.finger_length / 2
        pad = compliant_contact(g.pad_modulus, 0.0)
        return f"""    <link name="{side}_finger">
{inertial_xml(g.finger_mass, com, box_inertia(g.finger_mass, size))}
{box_xml(f"{side}_pad", np.array([x, pad_y, 0]), 2 * half_pad, "0.1 0.1 0.1 1", g.pad_friction, pad)}
{box_xml(f"{side}_fingertip", np.array([body_length + g.pad_thickness / 2, body_y, 0]), 2 * half_tip, "0.1 0.1 0.1 1", g.pad_friction, pad)}
{self.box_geometry(f"{side}_finger", np.array([body_length / 2, body_y, 0]), half_body, g.body_friction, "0.6 0.6 0.65 1")}
    </link>
    <joint name="{side}_finger_joint" type="prismatic">
      <parent>palm</parent>
      <child>{side}_finger</child>
      <axis>
        <xyz>0 {sign:.0f} 0</xyz>
        <limit>
          <lower>0</lower>
          <upper>{g.max_opening / 2}</upper>
          <effort>{g.grip_force}</effort>
          <velocity>{g.finger_speed}</velocity>
        </limit>
        <dynamics><damping>1.0</damping></dynamics>
      </axis>
      {self.mimic(side)}<drake:controller_gains p="{g.finger_kp}" d="{g.finger_kd}"/>
      <drake:rotor_inertia>{g.finger_reflected_inertia}</drake:rotor_inertia>
      <drake:gear_ratio>1</drake:gear_ratio>
    </joint>"""

    @staticmethod
    def mimic(side: str) -> str:
        """The right finger joint's coupler to the left one (q_right = q_left); nothing for the left."""
        return '<drake:mimic joint="left_finger_joint" multiplier="1" offset="0"/>\n      ' if side == "right" else ""

    @staticmethod
    def box_geometry(name: str, centre: np.ndarray, half: np.ndarray, mu: float, rgba: str) -> str:
        return box_xml(name, centre, 2 * half, rgba, mu, RIGID_CONTACT)


def main(argv: list[str] | None = None) -> None:
    """Regenerate the committed gripper model from :data:`GRIPPER`."""
    parser = argparse.ArgumentParser(description=main.__doc__)
    parser.add_argument("--out", type=Path, default=GRIPPER_SDF_PATH)
    GRIPPER.write(parser.parse_args(argv).out)


if __name__ == "__main__":
    main()
