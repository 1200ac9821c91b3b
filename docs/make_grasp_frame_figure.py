"""Draw docs/grasp_frame.png — the grasp frame and the gripper's boxes — from GRIPPER.

Run: .venv/bin/python docs/make_grasp_frame_figure.py
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.patches import Rectangle
from mpl_toolkits.mplot3d.art3d import Poly3DCollection

from s4g_drake.world.gripper import GRIPPER, GripperGeometry

OUT = Path(__file__).with_name("grasp_frame.png")
MM = 1000.0


COLOURS = {"x": "tab:red", "y": "tab:blue", "z": "tab:purple"}


def _rectangle(ax, centre: np.ndarray, half: np.ndarray, **style) -> None:
    """One grasp-frame box seen from +z (its x–y footprint), in millimetres."""
    corner = (centre[0] - half[0]) * MM, (centre[1] - half[1]) * MM
    ax.add_patch(Rectangle(corner, 2 * half[0] * MM, 2 * half[1] * MM, **style))


def _top_view(ax, gripper: GripperGeometry) -> None:
    """The palm, the fingers at full opening, the closing region and the x, y axes, seen from +z."""
    fingers, finger_half = gripper.finger_boxes()
    for k, (centre, half) in enumerate(zip(fingers, finger_half)):
        _rectangle(ax, centre, half, facecolor="0.6", edgecolor="k", label=None if k else "fingers, full opening")
    _rectangle(ax, *gripper.palm_box(), facecolor="0.3", edgecolor="k", label="palm")
    _rectangle(ax, *gripper.closing_region(), facecolor="tab:green", alpha=0.25, edgecolor="tab:green",
               linestyle="--", label="closing region")
    length = 0.4 * gripper.finger_length * MM
    for name, tip in (("x", (length, 0.0)), ("y", (0.0, length))):
        ax.annotate("", xy=tip, xytext=(0, 0), arrowprops={"arrowstyle": "-|>", "color": COLOURS[name], "lw": 2})
        ax.text(1.15 * tip[0] + 3, 1.15 * tip[1], name, color=COLOURS[name], fontsize=13, ha="center", va="center")
    ax.plot(0, 0, "ko", markersize=6)
    ax.annotate("origin (finger base)", xy=(0, 0), xytext=(-gripper.palm_depth * MM, -1.3 * gripper.half_outer_width * MM),
                arrowprops={"arrowstyle": "->"}, fontsize=9)
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_title("top view: approach x, closing y (z out of the page)")
    ax.set_aspect("equal")
    ax.autoscale_view()
    ax.margins(0.15)
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.12), ncol=3, fontsize=9)


def _box3d(ax, centre: np.ndarray, half: np.ndarray, **style) -> None:
    """One box as six translucent faces, in millimetres."""
    signs = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1], indexing="ij")).reshape(3, -1).T
    corners = (centre + signs * half) * MM
    faces = [[corners[k] for k in face] for face in
             ([0, 1, 3, 2], [4, 5, 7, 6], [0, 1, 5, 4], [2, 3, 7, 6], [0, 2, 6, 4], [1, 3, 7, 5])]
    ax.add_collection3d(Poly3DCollection(faces, **style))


def _perspective(ax, gripper: GripperGeometry) -> None:
    """The gripper's boxes and the frame axes in 3D."""
    fingers, finger_half = gripper.finger_boxes()
    for centre, half in zip(fingers, finger_half):
        _box3d(ax, centre, half, facecolor="0.6", edgecolor="k", alpha=0.5)
    _box3d(ax, *gripper.palm_box(), facecolor="0.3", edgecolor="k", alpha=0.4)
    _box3d(ax, *gripper.closing_region(), facecolor="tab:green", edgecolor="tab:green", alpha=0.15)
    length = 0.5 * gripper.finger_length * MM
    for axis, name in enumerate("xyz"):
        tip = np.eye(3)[axis] * length
        ax.quiver(0, 0, 0, *tip, color=COLOURS[name], linewidth=2.5, arrow_length_ratio=0.15)
        ax.text(*(1.15 * tip), name, color=COLOURS[name], fontsize=13)
    ax.scatter([0], [0], [0], color="k", s=30)
    ax.text(0, 0, -0.35 * length, "origin", fontsize=9)
    reach = (gripper.palm_depth + gripper.finger_length) / 2 * MM
    ax.set_xlim(-gripper.palm_depth * MM, gripper.finger_length * MM)
    ax.set_ylim(-reach, reach)
    ax.set_zlim(-reach, reach)
    ax.set_box_aspect((1, 1, 1))
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_zlabel("z (mm)")
    ax.view_init(elev=25, azim=-60)
    ax.set_title("grasp frame: x approach, y closing, z thickness")


def draw(gripper: GripperGeometry = GRIPPER, out: Path = OUT) -> None:
    """A 3D view of the gripper in its grasp frame and the top view (x–y), all from `gripper`."""
    fig = plt.figure(figsize=(13, 6))
    _perspective(fig.add_subplot(1, 2, 1, projection="3d"), gripper)
    _top_view(fig.add_subplot(1, 2, 2), gripper)
    fig.suptitle(f"Grasp frame: max opening {gripper.max_opening * MM:.0f} mm, finger length "
                 f"{gripper.finger_length * MM:.0f} mm, finger width {gripper.finger_width * MM:.0f} mm, "
                 f"thickness {gripper.thickness * MM:.0f} mm, palm depth {gripper.palm_depth * MM:.0f} mm")
    fig.tight_layout()
    fig.savefig(out, dpi=120)


if __name__ == "__main__":
    draw()
