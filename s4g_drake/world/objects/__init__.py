"""Graspable objects: procedural shapes, user mesh folders, convex decomposition, SDF models, fit to the hand and bin.

Names are imported lazily on first use, so ``import s4g_drake.world.objects`` stays
cheap and ``python -m s4g_drake.world.objects.library`` runs without a double import.
"""

from importlib import import_module
from typing import Any

_EXPORTS = {
    "FAMILIES": "shapes",
    "FAMILY_DENSITY": "shapes",
    "HELD_OUT_FAMILIES": "shapes",
    "Shape": "shapes",
    "make_shape": "shapes",
    "footprint_area": "fit",
    "grasp_width": "fit",
    "stable_poses": "fit",
    "decompose": "decomposition",
    "merge_pieces": "decomposition",
    "ObjectError": "model",
    "ObjectModel": "model",
    "inertial_properties": "model",
    "load_library": "model",
    "save_library": "model",
    "ObjectPiecesWarning": "loader",
    "ObjectRepairWarning": "loader",
    "load_object_folder": "loader",
    "repair_mesh": "loader",
    "build_procedural_library": "library",
    "default_library": "library",
    "object_footprint": "library",
    "split_held_out": "library",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    """Import a public name from its submodule on first access."""
    if name not in _EXPORTS:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(import_module(f"{__name__}.{_EXPORTS[name]}"), name)


def __dir__() -> list[str]:
    """Public names, for tab completion."""
    return __all__
