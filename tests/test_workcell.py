"""Workcell models and scenario config: generated from one source, offline-parsable, in reach."""

import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from s4g_drake import MODELS_DIR, REPO_ROOT
from s4g_drake.world.config import ConfigError, WorkcellConfig, load_workcell_config
from s4g_drake.world.scene_cloud import sample_workcell_cloud
from s4g_drake.world.scene_record import OTHER_ID, TABLE_ID
from s4g_drake.world.workcell import WORKCELL_MODELS_DIR, bin_slabs, workcell_sdfs


def test_default_yaml_matches_the_dataclass_defaults():
    assert load_workcell_config() == WorkcellConfig()


def test_committed_workcell_models_match_the_config():
    for name, sdf in workcell_sdfs(WorkcellConfig()).items():
        assert (WORKCELL_MODELS_DIR / f"{name}.sdf").read_text() == sdf, name


@pytest.mark.parametrize(
    "text, message",
    [
        ("bin: {wall_height: -0.1}\n", "bin.wall_height and floor_thickness must be >= 0"),
            ("bin: {inner_size: [0.1, 0.1], capacity: 15}\n", "cannot fit"),
        ("camera: {noise_sigma: -1}\n", "noise_sigma must be >= 0"),
        ("bin: {wal_height: 0.1}\n", "wal_height"),
        ("camera: {depth_range: [2.0, 1.0]}\n", "depth_range"),
    ],
)
def test_bad_config_gets_one_clear_error(tmp_path, text, message):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=message):
        load_workcell_config(path)


def test_missing_config_file_is_reported(tmp_path):
    with pytest.raises(ConfigError, match="does not exist"):
        load_workcell_config(tmp_path / "nope.yaml")


SCENARIOS = sorted((REPO_ROOT / "sims").glob("workcell*.yaml"))


def _footprint(b) -> np.ndarray:
    """[[x_min, y_min], [x_max, y_max]] of a bin's outer walls."""
    half = np.array(b.inner_size) / 2 + b.wall_thickness
    return np.array([np.array(b.center_xy) - half, np.array(b.center_xy) + half])


@pytest.mark.parametrize("path", SCENARIOS, ids=lambda p: p.name)
def test_every_scenario_has_its_bins_apart_and_within_the_arms_reach(path):
    from s4g_drake.world.arm import ARM

    config = load_workcell_config(path)
    reach = ARM.reach - ARM.d1
    base = np.array(config.arm_base_xyz[:2])
    for b in (config.bin, config.dropoff_bin):
        corners = np.array(b.center_xy) + np.array([[sx, sy] for sx in (-1, 1) for sy in (-1, 1)]) * np.array(b.inner_size) / 2
        assert np.linalg.norm(corners - base, axis=1).max() < 0.85 * reach
    source, dropoff = _footprint(config.bin), _footprint(config.dropoff_bin)
    assert (source[0] >= dropoff[1]).any() or (dropoff[0] >= source[1]).any(), "the bins' walls overlap"


def test_the_table_protocol_changes_only_the_clutter_bin_into_an_open_area_nearer_the_arm_and_the_tote_s_place():
    reference, table = load_workcell_config(), load_workcell_config(REPO_ROOT / "sims" / "workcell_table.yaml")
    assert bin_slabs(table.bin) == [] and table.bin.floor_z == 0.0
    assert table.bin.contents_top_z >= 0.15
    assert table.bin.center_xy[0] < reference.bin.center_xy[0]
    assert table.dropoff_bin.inner_size == reference.dropoff_bin.inner_size
    table.bin, table.dropoff_bin.center_xy = reference.bin, reference.dropoff_bin.center_xy
    assert table == reference


def test_a_hand_pointing_down_reaches_the_table_areas_far_edge_where_it_misses_the_bins():
    from s4g_drake.motion.push import PUSH_OPENING, PUSH_TRAVEL, Push
    from s4g_drake.motion.reachability import ReachabilityChecker
    from s4g_drake.world.arm import ARM

    def pushes_back_from_far_edge(config) -> list[bool]:
        checker, b = ReachabilityChecker(config, finger_opening=PUSH_OPENING), config.bin
        inward = np.array([-1.0, 0.0, 0.0])
        starts = [np.array([b.center_xy[0] + b.inner_size[0] / 2, y, b.floor_z + 0.013]) for y in (-0.1, 0.0, 0.1)]
        return [checker.plan_push(Push(s, s + PUSH_TRAVEL * inward, inward, s, 0, "wall"), np.asarray(ARM.home)) is not None
                for s in starts]

    table = load_workcell_config(REPO_ROOT / "sims" / "workcell_table.yaml")
    assert all(pushes_back_from_far_edge(table))
    table.bin.center_xy = load_workcell_config().bin.center_xy
    assert not any(pushes_back_from_far_edge(table)), "at the walled bin's place the far edge is beyond the hand's reach"


def test_the_table_protocols_complete_cloud_holds_the_table_under_the_objects_area():
    config = load_workcell_config(REPO_ROOT / "sims" / "workcell_table.yaml")
    cloud = sample_workcell_cloud(config)
    assert set(np.unique(cloud.ids)) == {TABLE_ID, OTHER_ID}  # the table, and the drop-off bin beside it
    dropoff = np.asarray(config.dropoff_bin.center_xy)
    assert np.all(np.abs(cloud.points[cloud.ids == OTHER_ID, :2] - dropoff) <= 0.5 * np.asarray(config.dropoff_bin.inner_size) + 0.011)
    inside = np.all(np.abs(cloud.points[:, :2] - config.bin.center_xy) < 0.1, axis=1)
    assert inside.sum() > 100


def test_default_bin_floor_and_walls():
    config = load_workcell_config()
    assert config.bin.inner_size == [0.40, 0.60] and config.bin.wall_height == pytest.approx(0.06)
    assert [s.name for s in bin_slabs(config.bin)] == ["floor", "wall_px", "wall_nx", "wall_py", "wall_ny"]


def test_no_model_needs_drake_models():
    for path in MODELS_DIR.rglob("*"):
        if path.suffix in {".sdf", ".urdf", ".xml", ".yaml", ".json"}:
            assert "package://drake_models" not in path.read_text(), path


PARSE_ALL = textwrap.dedent(
    """
    import socket
    def refuse(*args, **kwargs):
        raise OSError("network access denied in this test")
    socket.socket.connect = refuse
    socket.create_connection = refuse
    from pydrake.multibody.parsing import Parser
    from pydrake.multibody.plant import MultibodyPlant
    from s4g_drake.world.arm import ARM_SDF_PATH
    from s4g_drake.world.gripper import GRIPPER_SDF_PATH
    from s4g_drake.world.objects import default_library
    from s4g_drake.world.workcell import WORKCELL_MODELS_DIR
    plant = MultibodyPlant(0.001)
    parser = Parser(plant)
    parser.SetAutoRenaming(True)
    for path in [ARM_SDF_PATH, GRIPPER_SDF_PATH, *sorted(WORKCELL_MODELS_DIR.glob("*.sdf"))]:
        parser.AddModels(str(path))
    for k, obj in enumerate(default_library()):
        parser.AddModelsFromString(obj.sdf(f"object_{k}"), "sdf")
    plant.Finalize()
    print("parsed", plant.num_model_instances())
    """
)


def test_every_model_parses_with_network_access_denied():
    command = [sys.executable, "-c", PARSE_ALL]
    if Path("/usr/bin/unshare").exists() and subprocess.run(["unshare", "-rn", "true"], capture_output=True).returncode == 0:
        command = ["unshare", "-rn", *command]
    env = {"PATH": "/usr/bin:/bin", "HOME": str(REPO_ROOT), "http_proxy": "http://127.0.0.1:9", "https_proxy": "http://127.0.0.1:9"}
    result = subprocess.run(command, capture_output=True, text=True, cwd=REPO_ROOT, env=env, timeout=300)
    assert result.returncode == 0, result.stderr[-2000:]
    assert "parsed" in result.stdout
