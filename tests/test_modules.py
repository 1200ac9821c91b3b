"""The package's layering: stages import only earlier stages, importing the detector loads no simulator, and
no module reaches into another's private names."""

import ast
import json
import subprocess
import sys

from s4g_drake import PACKAGE_ROOT, REPO_ROOT

SIMULATION = ("s4g_drake.world.scenes", "s4g_drake.world.station", "s4g_drake.world.workcell", "s4g_drake.world.scene_cloud",
              "s4g_drake.world.camera", "s4g_drake.dataset.generate", "s4g_drake.network.training_data", "pydrake.geometry",
              "pydrake.systems")
# The pipeline, in order: a module may import its own stage and earlier ones. Stage 0 is the shared
# plumbing (atomic writes, executors), the last the entry points.
STAGES = (("s4g_drake", "s4g_drake.outputs", "s4g_drake.executors"), ("s4g_drake.world",), ("s4g_drake.contact",),
          ("s4g_drake.dataset",), ("s4g_drake.network",), ("s4g_drake.grasping",), ("s4g_drake.motion",),
          ("s4g_drake.systems",), ("s4g_drake.clearing",), ("s4g_drake.reports",),
          ("s4g_drake.cli", "s4g_drake.cli_docs", "s4g_drake.bench"))


def _stage(module: str) -> int:
    """The stage of `module`: the longest prefix in STAGES that names it or a package above it."""
    matches = [(len(prefix), i) for i, prefixes in enumerate(STAGES) for prefix in prefixes
               if module == prefix or module.startswith(prefix + ".")]
    assert matches, f"{module} belongs to no stage"
    return max(matches)[1]


def _imports(path) -> set[str]:
    """The s4g_drake modules a file imports, at any depth (function-level imports included)."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("s4g_drake"):
            found.add(node.module)
        elif isinstance(node, ast.Import):
            found |= {a.name for a in node.names if a.name.startswith("s4g_drake")}
    return found


def test_no_stage_imports_a_later_one():
    """world → contact → dataset → network → grasping → motion → systems → clearing → reports → cli."""
    offences = []
    for path in sorted(PACKAGE_ROOT.rglob("*.py")):
        module = ".".join(path.relative_to(REPO_ROOT).with_suffix("").parts).removesuffix(".__init__")
        offences += [f"{module} (stage {_stage(module)}) imports {m} (stage {_stage(m)})"
                     for m in sorted(_imports(path)) if _stage(m) > _stage(module)]
    assert offences == []


def test_the_stage_check_sees_a_backward_import():
    assert _stage("s4g_drake.world.replay") < _stage("s4g_drake.motion.push")
    assert _stage("s4g_drake.clearing.records") == _stage("s4g_drake.clearing")
    assert _stage("s4g_drake.executors") == 0 and _stage("s4g_drake.cli") == len(STAGES) - 1


def test_importing_the_detector_loads_no_scene_synthesis_station_or_renderer():
    """S4GDetector runs on a user's cloud: it needs the network and Algorithm 1, not the simulated workcell."""
    code = "import json, sys, s4g_drake.grasping.detector; print(json.dumps(sorted(sys.modules)))"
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
