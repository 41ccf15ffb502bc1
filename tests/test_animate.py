"""python -m cpsmc.animate: a playable GIF from a run's log, for any plant."""

import subprocess
import sys

import pytest
from PIL import Image

from tests.test_cli import ROOT, run_cli


@pytest.mark.parametrize("plant", ["ode", "pymunk"])
def test_animation_of_a_run_is_a_playable_gif(tmp_path, plant):
    run = tmp_path / "run"
    proc = run_cli(f"plant={plant}", "controller=lqr", "duration=1.2", f"hydra.run.dir={run}",
                   cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    out = tmp_path / "anim.gif"
    proc = subprocess.run([sys.executable, "-m", "cpsmc.animate", str(run), "-o", str(out),
                           "--fps", "10"], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "13 frames" in proc.stdout  # 0 to 1.2 s at 10 frames per simulated second
    with Image.open(out) as gif:
        assert gif.n_frames == 13 and gif.size[0] >= 320 and gif.size[1] >= 160
        gif.seek(12)
        assert gif.getbbox() is not None
    assert out.stat().st_size > 5_000
    assert not list(tmp_path.glob("*.partial*"))


def test_animation_bad_input_is_one_line(tmp_path):
    for args, key in ((["nowhere"], "no run.mcap"), ([str(tmp_path)], "no run.mcap")):
        proc = subprocess.run([sys.executable, "-m", "cpsmc.animate", *args], cwd=tmp_path,
                              capture_output=True, text=True, timeout=60)
        assert proc.returncode == 2 and key in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
