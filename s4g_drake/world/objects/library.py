"""Build the procedural object library and load the shipped default one.

Regenerate the shipped library with::

    python -m s4g_drake.world.objects.library --out models/objects --per-family 4 --seed 0

Every family gets ``--per-family`` objects but the rim-only ones (bowls and plates,
shapes.RIM_FAMILIES), which get half as many: a parallel gripper grasps them only at the rim, so they
stay a minority of a draw. Each object's ``object.json`` records whether its family is held out of
training (shapes.HELD_OUT_FAMILIES; :func:`split_held_out`).

`--scale` builds the same shapes uniformly scaled (masses follow the volume, within MASS_RANGE), to
size a library for another gripper: what the contact model can grasp depends on the object's width
across its stable pose against the gripper's opening (docs/labels.md, "Label coverage").
"""

import argparse
import logging
import time
from pathlib import Path

import numpy as np

from s4g_drake import MODELS_DIR
from s4g_drake.world.objects.decomposition import DEFAULT_MAX_PIECES, decompose, save_convex_parts
from s4g_drake.world.objects.fit import footprint_area
from s4g_drake.world.objects.model import (
    ObjectError, ObjectModel, inertial_properties, load_library, read_json, save_library, write_json,
    write_obj,
)
from s4g_drake.world.objects.shapes import FAMILIES, FAMILY_DENSITY, HELD_OUT_FAMILIES, RIM_FAMILIES, make_shape

logger = logging.getLogger(__name__)

DEFAULT_LIBRARY_DIR = MODELS_DIR / "objects"
MASS_RANGE = (0.05, 1.0)  # kg; family-density masses outside it are clamped, inertia scaled to match
# A bowl's wide cavity needs more convex pieces to stay open: merged into 16, they fill 7 % of it.
FAMILY_MAX_PIECES: dict[str, int] = {"bowl": 24}
FAMILY_COLOR: dict[str, tuple[float, float, float, float]] = {
    "box": (0.80, 0.60, 0.35, 1.0),
    "cylinder": (0.75, 0.15, 0.15, 1.0),
    "bottle": (0.20, 0.55, 0.30, 1.0),
    "mug": (0.90, 0.90, 0.85, 1.0),
    "bowl": (0.25, 0.40, 0.75, 1.0),
    "plate": (0.95, 0.95, 0.95, 1.0),
    "fruit": (0.95, 0.65, 0.10, 1.0),
    "irregular": (0.55, 0.35, 0.60, 1.0),
    "tool": (0.35, 0.35, 0.40, 1.0),
    "toy": (0.95, 0.35, 0.55, 1.0),
    "pitcher": (0.30, 0.70, 0.80, 1.0),
    "flat": (0.25, 0.30, 0.55, 1.0),
    "blob": (0.55, 0.75, 0.30, 1.0),
    "scan": (0.70, 0.55, 0.45, 1.0),
}


def family_count(family: str, per_family: int) -> int:
    """Objects of ``family`` in a library of ``per_family``: half as many (at least one) for RIM_FAMILIES."""
    return max(1, per_family // 2) if family in RIM_FAMILIES else per_family


def build_procedural_library(out_dir: Path | str, per_family: int, seed: int, scale: float = 1.0) -> list[ObjectModel]:
    """Build ``per_family`` objects of every family (see :func:`family_count`) into ``out_dir``
    (library folder format).

    Each object draws from its own generator seeded by ``(seed, family, index)``,
    so the result is deterministic and an interrupted build resumes: objects
    whose ``object.json`` exists are kept. ``index.json`` is written last.
    Every shape is scaled uniformly by ``scale``.
    """
    if not (isinstance(per_family, int) and per_family >= 1):
        raise ObjectError(f"per_family must be a positive integer, got {per_family!r}")
    if not (isinstance(scale, (int, float)) and np.isfinite(scale) and 0.1 <= scale <= 10.0):
        raise ObjectError(f"scale must be a number in [0.1, 10], got {scale!r}")
    out = Path(out_dir).expanduser().resolve()
    models = [_build_object(out, family, f, i, seed, float(scale))
              for f, family in enumerate(FAMILIES) for i in range(family_count(family, per_family))]
    save_library(out, models)
    return models


def _build_object(out: Path, family: str, family_index: int, index: int, seed: int, scale: float) -> ObjectModel:
    """Generate, decompose and save one library object, or load it if already built."""
    name = f"{family}_{index:03d}"
    folder = out / name
    meta = folder / "object.json"
    if meta.is_file():
        data = read_json(meta)
        if data.get("seed") != seed or data.get("scale", 1.0) != scale:
            raise ObjectError(f"{meta} was built with seed {data.get('seed')!r} and scale {data.get('scale', 1.0)!r}, "
                              f"not {seed} and {scale}; use an empty output folder for new ones")
        return ObjectModel.from_json(data, folder, meta)
    start = time.perf_counter()
    shape = make_shape(family, np.random.default_rng([seed, family_index, index])).scaled(scale)
    mass = float(np.clip(FAMILY_DENSITY[family] * shape.solid.volume, *MASS_RANGE))
    total, com, inertia = inertial_properties(shape.solid, FAMILY_DENSITY[family], mass)
    write_obj(shape.surface, folder / "visual.obj", normals=True)
    if shape.parts:
        pieces = save_convex_parts(list(shape.parts), folder, key="convex")
    else:
        pieces = decompose(shape.solid, folder, key="convex",
                           max_pieces=FAMILY_MAX_PIECES.get(family, DEFAULT_MAX_PIECES)).pieces
    model = ObjectModel(name=name, family=family, visual_mesh=folder / "visual.obj", collision_meshes=tuple(pieces),
                        mass=total, com=com, inertia=inertia, watertight=shape.surface.is_watertight,
                        color=FAMILY_COLOR[family], held_out=family in HELD_OUT_FAMILIES)
    extra = {"scale": scale} if scale != 1.0 else {}  # `dims` are the unscaled shape's
    write_json(meta, {**model.to_json(folder), "seed": seed, **extra, "dims": shape.dims})
    logger.info("%s: %d convex pieces, %.3f kg, %.1f s", name, len(model.collision_meshes), total,
                time.perf_counter() - start)
    return model


def default_library() -> list[ObjectModel]:
    """The shipped procedural library in ``models/objects``."""
    return load_library(DEFAULT_LIBRARY_DIR)


def split_held_out(models: list[ObjectModel]) -> tuple[list[ObjectModel], list[ObjectModel]]:
    """The objects to train on and those held out (``ObjectModel.held_out``), each in the given order."""
    return [m for m in models if not m.held_out], [m for m in models if m.held_out]


FAMILY_SPLITS = ("all", "trained", "held-out")


def family_split(models: list[ObjectModel], which: str) -> list[ObjectModel]:
    """All of `models`, those to train on, or those held out (`split_held_out`), by FAMILY_SPLITS name."""
    if which not in FAMILY_SPLITS:
        raise ObjectError(f"unknown family split {which!r}; expected one of {', '.join(FAMILY_SPLITS)}")
    trained, held_out = split_held_out(models)
    return {"all": list(models), "trained": trained, "held-out": held_out}[which]


def object_footprint(model: ObjectModel) -> float:
    """Floor area (m^2) an object covers in its most likely stable pose (fit.footprint_area)."""
    return footprint_area(model.load_mesh(), model.com)


def _folder_size(folder: Path) -> int:
    """Total size in bytes of the files under ``folder``."""
    return sum(p.stat().st_size for p in folder.rglob("*") if p.is_file())


def main(argv: list[str] | None = None) -> None:
    """Command line: build a procedural library and print its size."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=DEFAULT_LIBRARY_DIR, help="library folder")
    parser.add_argument("--per-family", type=int, default=4, help="objects per shape family")
    parser.add_argument("--seed", type=int, default=0, help="random seed")
    parser.add_argument("--scale", type=float, default=1.0, help="uniform scale of every shape (default 1)")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    try:
        models = build_procedural_library(args.out, args.per_family, args.seed, args.scale)
    except ObjectError as error:
        parser.error(str(error))
    print(f"{len(models)} objects in {args.out}, {_folder_size(args.out) / 1e6:.2f} MB")


if __name__ == "__main__":
    main()
