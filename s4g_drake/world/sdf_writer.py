"""Small SDF-text builders shared by the generated model files."""

from __future__ import annotations

import numpy as np


def pose_xml(xyz: np.ndarray, rpy: np.ndarray | None = None) -> str:
    """An SDF `<pose>` element from a translation and roll-pitch-yaw (radians)."""
    rpy = np.zeros(3) if rpy is None else rpy
    values = " ".join(f"{v:.9g}" for v in (*xyz, *rpy))
    return f"<pose>{values}</pose>"


def box_inertia(mass: float, size: np.ndarray) -> np.ndarray:
    """Rotational inertia (3, 3) of a solid box of full `size` about its centre."""
    x2, y2, z2 = np.square(size)
    return mass / 12.0 * np.diag([y2 + z2, x2 + z2, x2 + y2])


def inertial_xml(mass: float, com: np.ndarray, inertia: np.ndarray) -> str:
    """An SDF `<inertial>` with the COM pose and the full inertia tensor about the COM."""
    i = inertia
    return (
        f"      <inertial>{pose_xml(com)}<mass>{mass:.9g}</mass><inertia>"
        f"<ixx>{i[0, 0]:.9g}</ixx><ixy>{i[0, 1]:.9g}</ixy><ixz>{i[0, 2]:.9g}</ixz>"
        f"<iyy>{i[1, 1]:.9g}</iyy><iyz>{i[1, 2]:.9g}</iyz><izz>{i[2, 2]:.9g}</izz>"
        "</inertia></inertial>"
    )


RIGID_CONTACT = "<drake:rigid_hydroelastic/>"


def compliant_contact(modulus: float, margin: float) -> str:
    """Proximity-property tags of a compliant-hydroelastic geometry."""
    return (
        f"<drake:compliant_hydroelastic/><drake:hydroelastic_modulus>{modulus:g}</drake:hydroelastic_modulus>"
        f"<drake:hydroelastic_margin>{margin:g}</drake:hydroelastic_margin>"
    )


def box_xml(name: str, centre: np.ndarray, size: np.ndarray, rgba: str, friction: float, contact: str, rpy: np.ndarray | None = None,
            accepting_renderer: str | None = None) -> str:
    """A box as both a visual and a collision geometry with friction and hydroelastic `contact` tags.
    `accepting_renderer` limits the visual's perception role to the renderer of that name."""
    box = f"<geometry><box><size>{' '.join(f'{v:.6g}' for v in size)}</size></box></geometry>"
    pose = pose_xml(centre, rpy)
    renderer = f"\n        <drake:accepting_renderer>{accepting_renderer}</drake:accepting_renderer>" if accepting_renderer else ""
    return f"""      <visual name="{name}_visual">{pose}
        {box}
        <material><diffuse>{rgba}</diffuse></material>{renderer}
      </visual>
      <collision name="{name}_collision">{pose}
        {box}
        <drake:proximity_properties>
          {contact}
          <drake:mu_dynamic>{friction}</drake:mu_dynamic>
          <drake:mu_static>{friction}</drake:mu_static>
        </drake:proximity_properties>
      </collision>"""
