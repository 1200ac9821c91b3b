"""A trial's replay page, opened offline in headless Chromium, draws the workcell."""

import shutil
import subprocess

import numpy as np
import pytest
from matplotlib.image import imread

from s4g_drake.clearing.trials import TrialOptions, run_trials
from s4g_drake.world.config import load_workcell_config
from s4g_drake.world.objects import default_library
from s4g_drake.world.replay import save_html, start_meshcat

pytestmark = pytest.mark.slow


def screenshot(page, png, size: tuple[int, int] = (800, 600), seconds: float = 5.0) -> np.ndarray:
    """The page as headless Chromium draws it (WebGL in software) `seconds` after it loads, as (h, w, 3) RGB in [0, 1]."""
    chromium = shutil.which("chromium")
    assert chromium, "chromium is not installed (scripts/setup.sh installs it)"
    run = subprocess.run([chromium, "--headless", "--no-sandbox", "--enable-unsafe-swiftshader", "--use-angle=swiftshader",
                          f"--user-data-dir={png.parent / 'chromium'}", f"--window-size={size[0]},{size[1]}",
                          f"--virtual-time-budget={int(seconds * 1000)}", f"--screenshot={png}", page.as_uri()],
                         capture_output=True, text=True, timeout=300)
    assert run.returncode == 0 and png.is_file(), run.stderr[-2000:]
    return imread(png)[..., :3]


def test_the_replay_page_draws_the_workcell(tmp_path):
    """A round's first attempt, replayed: the table (brown) and the two bins (blue) cover at least 5 % and
    3 % of the picture (9 % and 6 % in docs/images/replay.png); a page that failed to draw has neither (without WebGL it is white)."""
    library = [o for o in default_library() if o.name == "cylinder_001"]
    meshcat = start_meshcat()
    run_trials(TrialOptions(rounds=1, objects=1, max_attempts=1, seed=1, method="antipodal"), library, load_workcell_config(),
               tmp_path / "trial.json", meshcat, progress=False)
    page = save_html(meshcat, tmp_path / "replay.html")
    image = screenshot(page, tmp_path / "replay.png")
    red, green, blue = image[..., 0], image[..., 1], image[..., 2]
    table = (red - blue > 0.2) & (red > green) & (green > blue)
    bins = (blue - red > 0.2) & (blue > green)
    assert table.mean() > 0.05 and bins.mean() > 0.03, f"table {table.mean():.3f}, bins {bins.mean():.3f} of the pixels"
