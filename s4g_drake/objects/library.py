"""Build the procedural object library and load the shipped default one.

Regenerate the shipped library with::

    python -m s4g_drake.objects.library --out models/objects --per-family 4 --seed 0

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
from s4g_drake.objects.decomposition import decompose
from s4g_drake.objects.model import (
    ObjectError, ObjectModel, inertial_properties, load_library, read_json, save_library, write_json,
    write_obj,
)
from s4g_drake.objects.shapes import FAMILIES, FAMILY_DENSITY, make_shape

logger = logging.getLogger(__name__)

DEFAULT_LIBRARY_DIR = MODELS_DIR / "objects"
MASS_RANGE = (0.05, 1.0)  # kg; family-density masses outside it are clamped, inertia scaled to match
FAMILY_COLOR: dict[str, tuple[float, float, float, float]] = {
    "box": (0.80, 0.60, 0.35, 1.0),
    "cylinder": (0.75, 0.15, 0.15, 1.0),
    "bottle": (0.20, 0.55, 0.30, 1.0),
    "mug": (0.90, 0.90, 0.85, 1.0),
    "bowl": (0.25, 0.40, 0.75, 1.0),
    "plate": (0.95, 0.95, 0.95, 1.0),
    "fruit": (0.95, 0.65, 0.10, 1.0),
    "irregular": (0.55, 0.35, 0.60, 1.0),
}


def build_procedural_library(out_dir: Path | str, per_family: int, seed: int, scale: float = 1.0) -> list[ObjectModel]:
    """Build ``per_family`` objects of every family into ``out_dir`` (library folder format).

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
              for f, family in enumerate(FAMILIES) for i in range(per_family)]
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
    mesh, dims = make_shape(family, np.random.default_rng([seed, family_index, index]))
    mesh.apply_scale(scale)
    mass = float(np.clip(FAMILY_DENSITY[family] * mesh.volume, *MASS_RANGE))
    total, com, inertia = inertial_properties(mesh, FAMILY_DENSITY[family], mass)
    write_obj(mesh, folder / "visual.obj", normals=True)
    model = ObjectModel(name=name, family=family, visual_mesh=folder / "visual.obj",
                        collision_meshes=tuple(decompose(mesh, folder, key="convex")), mass=total,
                        com=com, inertia=inertia, watertight=True, color=FAMILY_COLOR[family])
    extra = {"scale": scale} if scale != 1.0 else {}  # `dims` are the unscaled shape's
    write_json(meta, {**model.to_json(folder), "seed": seed, **extra, "dims": dims})
    logger.info("%s: %d convex pieces, %.3f kg, %.1f s", name, len(model.collision_meshes), total,
                time.perf_counter() - start)
    return model


def default_library() -> list[ObjectModel]:
    """The shipped procedural library in ``models/objects``."""
    return load_library(DEFAULT_LIBRARY_DIR)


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
