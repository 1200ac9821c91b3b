"""Shared fixtures: small hand-made objects with known geometry."""

from __future__ import annotations

import base64
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import msgpack
import numpy as np
import pytest
import trimesh

from s4g_drake import REPO_ROOT
from s4g_drake.dataset.store import DatasetStore
from s4g_drake.outputs import write_json_atomic
from s4g_drake.world.config import WorkcellConfig
from s4g_drake.world.objects.model import ObjectModel
from s4g_drake.world.sdf_writer import box_inertia


def make_box_object(folder: Path, size: tuple[float, float, float], name: str = "test_box", mass: float = 0.2) -> ObjectModel:
    """A box ObjectModel centred on its COM, its own mesh as the single convex piece."""
    mesh = trimesh.creation.box(size)
    path = folder / f"{name}.obj"
    mesh.export(path, include_normals=True)
    return ObjectModel(name, "box", path, (path,), mass, np.zeros(3), box_inertia(mass, np.asarray(size)), True)


TINY_NETWORK = """num_points: 512
sa_centroids: [128, 32, 8]
sa_radii: [0.02, 0.08, 0.32]
sa_neighbours: [8, 8, 8]
sa_mlps: [[16, 16, 32], [32, 32, 64], [64, 64, 128]]
fp_mlps: [[64, 64], [32, 32], [32, 32, 32]]
head_mlp: [32, 16]
"""


@pytest.fixture
def tiny_config(tmp_path: Path) -> str:
    """Path of a network config small enough to train in seconds."""
    path = tmp_path / "tiny.yaml"
    path.write_text(TINY_NETWORK)
    return str(path)


@pytest.fixture
def box_object(tmp_path: Path) -> ObjectModel:
    return make_box_object(tmp_path, (0.08, 0.06, 0.05))


@pytest.fixture
def config() -> WorkcellConfig:
    return WorkcellConfig()


SCENES = 3  # scenes in the small dataset that the generate and train tests share


def _command(out) -> list[str]:
    return [sys.executable, "-m", "s4g_drake.cli", "generate", "--out", str(out), "--scenes", str(SCENES),
            "--workers", "1", "--views", "2", "--seed", "5"]


def _finished(out) -> int:
    path = out / "manifest.jsonl"
    return len(path.read_text().splitlines()) if path.exists() else 0


@pytest.fixture(scope="session")
def small_dataset(tmp_path_factory):
    """A dataset whose generation was killed after its first scene, then resumed."""
    out = tmp_path_factory.mktemp("generate") / "data"
    run = subprocess.Popen(_command(out), cwd=REPO_ROOT, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 240
    while _finished(out) < 1 and time.time() < deadline and run.poll() is None:
        time.sleep(0.2)
    os.killpg(run.pid, signal.SIGKILL)
    run.wait()
    assert 1 <= _finished(out) < SCENES, "the kill should land mid-run"
    again = subprocess.run(_command(out), cwd=REPO_ROOT, capture_output=True, text=True, timeout=600)
    assert again.returncode == 0, again.stderr[-2000:]
    return out


def write_synthetic_dataset(root: Path, scenes: int, points: int = 600) -> Path:
    """A dataset folder `s4g-drake train` reads, without generating it: each scene one view of a box on a floor,
    the box's points labelled viable (class 1 or 2, a top-down grasp above them) and the floor's not."""
    store = DatasetStore(root)
    store.open({"seed": 5, "views": 1, "noise_sigma": 0.0, "objects": "default", "thresholds": [4.0]})
    for index in range(scenes):
        rng = np.random.default_rng(index)
        floor = np.column_stack([rng.uniform(0.3, 0.7, points), rng.uniform(-0.15, 0.15, points), np.zeros(points)])
        box = rng.uniform([0.45, -0.03, 0.0], [0.55, 0.03, 0.06], (points // 3, 3))
        cloud = np.concatenate([floor, box])
        score_class = np.concatenate([np.zeros(points, int), rng.integers(1, 3, len(box))])
        rotation = np.tile(np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]]), (len(cloud), 1, 1))
        translation = cloud + [0.0, 0.0, 0.05]

        def write(folder: Path, cloud=cloud, score_class=score_class, rotation=rotation, translation=translation) -> dict:
            np.savez(folder / "view_0.npz", points=cloud, ids=np.where(score_class > 0, 0, -1).astype(np.int16),
                     score_class=score_class, rotation=rotation, translation=translation)
            return {"points": len(cloud)}

        store.write_scene(index, write)
    write_json_atomic(root / "card.json", {"scenes": scenes})
    return root


def replay_commands(meshcat) -> list[dict]:
    """The Meshcat commands meshcat's static HTML replays, decoded."""
    blobs = re.findall(r'fetch\("data:application/octet-binary;base64,([A-Za-z0-9+/=]+)"', meshcat.StaticHtml())
    return [msgpack.unpackb(base64.b64decode(blob), strict_map_key=False) for blob in blobs]


def animated_keys(meshcat, tracks: str = ".visible") -> dict:
    """The published replay's animated keys of one track (`visible` by default), {path: [(frame, value), ...]},
    read back from its HTML."""
    for command in replay_commands(meshcat):
        if command["type"] == "set_animation":
            return {a["path"]: [(k["time"], k["value"]) for t in a["clip"]["tracks"] if t["name"] == tracks for k in t["keys"]]
                    for a in command["animations"]}
    raise AssertionError("the replay holds no animation")
