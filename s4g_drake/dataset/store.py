"""The dataset folder: parameters, atomic scene folders, and the manifest.

Layout::

    DIR/params.json        the generation parameters (a rerun must match them)
    DIR/manifest.jsonl     one line per finished scene, appended after its folder is in place
    DIR/scenes/scene_000042/...  one folder per scene, renamed into place whole

A scene is written into a hidden temporary folder and renamed into place, so a
killed run never leaves a half-written scene. The folders are the truth: on
resume, finished folders missing from the manifest are added to it, and
leftover temporary folders are removed.
"""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Callable
from pathlib import Path

from s4g_drake.outputs import write_json_atomic

PARAMS_NAME = "params.json"
MANIFEST_NAME = "manifest.jsonl"
SCENES_DIR = "scenes"
DONE_MARKER = "done.json"


class DatasetError(ValueError):
    """A dataset folder that cannot be used as asked (different parameters, corrupt files)."""


def scene_name(index: int) -> str:
    return f"scene_{index:06d}"


class DatasetStore:
    """Reads and writes one dataset folder."""

    def __init__(self, root: Path):
        self.root = Path(root)
        self.scenes = self.root / SCENES_DIR

    def check(self) -> None:
        """Refuse, before any work, a folder that is a file or holds something other than a dataset."""
        if self.root.exists() and not self.root.is_dir():
            raise DatasetError(f"--out {self.root} exists and is not a folder")
        if not (self.root / PARAMS_NAME).exists() and self.root.exists() and any(self.root.iterdir()):
            raise DatasetError(f"--out {self.root} is not empty and holds no dataset; use an empty or new folder")

    def open(self, params: dict) -> None:
        """Create the folder for `params`, or check that an existing one was made with the same."""
        self.check()
        path = self.root / PARAMS_NAME
        if path.exists():
            stored = json.loads(path.read_text())
            diffs = [f"{k}: {stored.get(k)!r} there, {params.get(k)!r} now" for k in sorted(set(stored) | set(params)) if stored.get(k) != params.get(k)]
            if diffs:
                raise DatasetError(f"{self.root} holds a dataset generated with other parameters ({'; '.join(diffs)}); use another --out")
        self.scenes.mkdir(parents=True, exist_ok=True)
        if not path.exists():
            write_json_atomic(path, params)

    def params(self) -> dict:
        path = self.root / PARAMS_NAME
        if not path.is_file():
            raise DatasetError(f"{self.root} is not a dataset folder: {PARAMS_NAME} is missing")
        return json.loads(path.read_text())

    def finished(self) -> dict[int, dict]:
        """Index → manifest entry of every finished scene, repairing the manifest from the folders."""
        for tmp in self.scenes.glob(".tmp-*"):
            shutil.rmtree(tmp, ignore_errors=True)
        entries = self._manifest()
        for folder in sorted(self.scenes.glob("scene_*")):
            marker = folder / DONE_MARKER
            index = int(folder.name.split("_")[1])
            if index not in entries and marker.is_file():
                entries[index] = json.loads(marker.read_text())
                self._append(entries[index])
        return entries

    def write_scene(self, index: int, write: Callable[[Path], dict]) -> dict:
        """Run `write(tmp_folder) -> summary` then move the folder into place and record it."""
        final = self.scenes / scene_name(index)
        tmp = self.scenes / f".tmp-{scene_name(index)}-{os.getpid()}"
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir(parents=True)
        entry = {"index": index, "folder": f"{SCENES_DIR}/{final.name}", **write(tmp)}
        write_json_atomic(tmp / DONE_MARKER, entry)
        if final.exists():
            shutil.rmtree(final)
        os.rename(tmp, final)
        self._append(entry)
        return entry

    def _manifest(self) -> dict[int, dict]:
        path = self.root / MANIFEST_NAME
        entries: dict[int, dict] = {}
        if path.exists():
            for line in path.read_text().splitlines():
                try:
                    entry = json.loads(line)
                except json.JSONDecodeError:
                    continue
                if (self.root / entry["folder"] / DONE_MARKER).is_file():
                    entries[int(entry["index"])] = entry
        return entries

    def _append(self, entry: dict) -> None:
        with open(self.root / MANIFEST_NAME, "a") as f:
            f.write(json.dumps(entry) + "\n")
            f.flush()
            os.fsync(f.fileno())
