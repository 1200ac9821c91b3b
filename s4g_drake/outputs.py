"""Output paths: checked before a command works, written atomically after.

`check_output` runs on every output path of a command before its work starts, so a long job never
ends by failing to save: a file path must not be a folder, a folder path must not be a file, and the
nearest existing folder above it must take a new file (tried for real: permission bits do not bind
root, and a read-only mount passes `os.access`). Missing folders are made when the output is written,
not before, so a command refused later leaves nothing behind. `write_atomic` writes through a
temporary file renamed into place, so a killed job never leaves a half-written output.
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Callable
from pathlib import Path


class OutputError(ValueError):
    """An output path that cannot be written."""


def check_output(path: Path, option: str, *, folder: bool = False) -> None:
    """Refuse `path` (the value of `option`) unless the command can write it: a file, or with `folder` a folder."""
    path = Path(path)
    if folder and path.exists() and not path.is_dir():
        raise OutputError(f"{option} {path} exists and is not a folder")
    if not folder and path.is_dir():
        raise OutputError(f"{option} {path} is a folder; give a file path")
    existing = _nearest_existing(path if folder else path.parent)
    if not existing.is_dir():
        raise OutputError(f"{option} {path}: {existing} is a file, not a folder")
    try:
        with tempfile.TemporaryFile(dir=existing):
            pass
    except OSError as error:
        raise OutputError(f"{option} {path}: cannot write in {existing} ({error.strerror})") from None


def _nearest_existing(path: Path) -> Path:
    """`path`, or the nearest folder above it that exists."""
    path = path.absolute()
    return next(p for p in (path, *path.parents) if p.exists())


def write_atomic(path: Path, write: Callable[[Path], object]) -> None:
    """`write(tmp)` to a temporary file beside `path`, then rename it into place (folders made as needed)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def write_json_atomic(path: Path, data, indent: int = 2) -> None:
    """`data` as JSON at `path`, atomically."""
    write_atomic(path, lambda tmp: tmp.write_text(json.dumps(data, indent=indent)))
