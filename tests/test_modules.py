"""The package's layering: what importing the detector loads, and no module reaching into another's private names."""

import ast
import json
import subprocess
import sys

from s4g_drake import PACKAGE_ROOT, REPO_ROOT

SIMULATION = ("s4g_drake.scenes", "s4g_drake.station", "s4g_drake.workcell", "s4g_drake.scene_cloud",
              "s4g_drake.dataset.generate", "s4g_drake.dataset.training", "pydrake.geometry", "pydrake.systems")


def test_importing_the_detector_loads_no_scene_synthesis_station_or_renderer():
    """S4GDetector runs on a user's cloud: it needs the network and Algorithm 1, not the simulated workcell."""
    code = "import json, sys, s4g_drake.detector; print(json.dumps(sorted(sys.modules)))"
    loaded = json.loads(subprocess.run([sys.executable, "-c", code], cwd=REPO_ROOT, capture_output=True, text=True, check=True).stdout)
    assert [m for m in loaded if m.startswith(SIMULATION)] == []


def test_no_module_imports_another_modules_private_names():
    offences = []
    for path in sorted(PACKAGE_ROOT.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("s4g_drake"):
                offences += [f"{path.relative_to(REPO_ROOT)}: {node.module}.{a.name}" for a in node.names
                             if a.name.startswith("_") and not a.name.startswith("__")]
    assert offences == []
