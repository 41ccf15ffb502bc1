"""cpsmc as a user gets it from ``pip install .``: a wheel in a fresh venv,
used from a directory that is not the checkout.

Marked ``wheel`` (about a minute: numba compiles the installed package's
kernels afresh): skip it locally with ``pytest -m "not wheel"``; CI runs it.
The venv takes cpsmc's dependencies from the test environment through a
``.pth`` line (no network, no second copy of numba); cpsmc itself comes only
from the wheel.
"""

import json
import os
import site
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

from tests.wallclock import once_more_after_a_stall

ROOT = Path(__file__).resolve().parent.parent

pytestmark = pytest.mark.wheel


@pytest.fixture(scope="module")
def venv(tmp_path_factory):
    work = tmp_path_factory.mktemp("wheel")
    dist = work / "dist"
    # Built from a copy of the working tree (tracked and new files): the checkout's build/ stays untouched.
    src = work / "src"
    files = subprocess.run(["git", "-C", str(ROOT), "ls-files", "--cached", "--others", "--exclude-standard"], capture_output=True, text=True,
                           check=True).stdout.split()
    for rel in files:
        target = src / rel
        target.parent.mkdir(parents=True, exist_ok=True)
        if (ROOT / rel).is_file():
            target.write_bytes((ROOT / rel).read_bytes())
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", "--no-build-isolation",
                    "-w", str(dist), str(src)], check=True, timeout=600, capture_output=True)
    wheel = next(dist.glob("cpsmc-*.whl"))
    env_dir = work / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(env_dir)], check=True, timeout=120)
    py = env_dir / "bin" / "python"
    purelib = subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                             capture_output=True, text=True, check=True).stdout.strip()
    deps = [p for p in site.getsitepackages() + [sysconfig.get_paths()["purelib"]] if Path(p).is_dir()]
    (Path(purelib) / "cpsmc_test_deps.pth").write_text("\n".join(dict.fromkeys(deps)) + "\n")
    subprocess.run([sys.executable, "-m", "pip", "--python", str(py), "install", "--quiet", "--no-deps",
                    str(wheel)], check=True, timeout=300, capture_output=True)
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env["PATH"] = f"{env_dir / 'bin'}{os.pathsep}{env['PATH']}"
    home = work / "user"  # an unrelated working directory
    home.mkdir()
    return {"py": str(py), "bin": env_dir / "bin", "env": env, "cwd": home, "purelib": purelib}


def _run(venv, *args, timeout=600):
    out = subprocess.run(list(args), cwd=venv["cwd"], env=venv["env"], capture_output=True, text=True,
                         timeout=timeout)
    assert out.returncode == 0, (args, out.stdout[-2000:], out.stderr[-2000:])
    return out


def test_the_api_runs_from_the_wheel(venv):
    out = _run(venv, venv["py"], "-c",
               "import cpsmc, json; r = cpsmc.run('asta', scenario='disturbance', duration=0.5); "
               "print(json.dumps([cpsmc.__file__, r.metrics['status'], len(r.trajectory['t']), "
               "cpsmc.CONTROLLERS.names()]))")
    where, status, rows, names = json.loads(out.stdout.strip().splitlines()[-1])
    assert where.startswith(venv["purelib"])  # the wheel's cpsmc, not the checkout's
    assert status == "ok" and rows > 1
    assert {"fosmc", "sta", "asta", "lqr", "fosmc_bl", "twisting"} <= set(names)


def test_the_cpsmc_command_runs_single_runs_sweeps_and_hil(venv):
    cpsmc = str(venv["bin"] / "cpsmc")
    _run(venv, cpsmc, "controller=sta", "duration=0.5", "hydra.run.dir=one")
    metrics = json.loads((venv["cwd"] / "one" / "metrics.json").read_text())
    assert metrics["status"] == "ok" and (venv["cwd"] / "one" / "run.mcap").stat().st_size > 0
    _run(venv, cpsmc, "-m", "controller=fosmc,twisting", "duration=0.5", "hydra.sweep.dir=sweep")
    table = (venv["cwd"] / "sweep" / "table.md").read_text()
    assert "| fosmc |" in table and "| twisting |" in table
    hydra_yaml = next((venv["cwd"] / "sweep").glob("0_*/.hydra/hydra.yaml")).read_text()
    assert "hydra_plugins.cpsmc_sweeper.cpsmc_sweeper.CpsmcSweeper" in hydra_yaml  # the wheel's plug-in, found by Hydra
    (venv["cwd"] / "sweep" / "table.md").unlink()
    _run(venv, venv["py"], "-m", "cpsmc.report", "sweep")
    assert (venv["cwd"] / "sweep" / "table.md").exists()
    def can_run(attempt):
        _run(venv, cpsmc, "hal=can", "duration=0.3", f"hydra.run.dir=can{attempt}")
        return json.loads((venv["cwd"] / f"can{attempt}" / "metrics.json").read_text())

    # (on the wall clock: a run the machine stalled may stop on stale data, and runs once more)
    metrics = once_more_after_a_stall(can_run, good=lambda m: m["status"] == "ok", loop=lambda m: m.get("loop"))
    assert metrics["status"] == "ok" and metrics["loop"]["cycles"] + metrics["loop"]["skipped_periods"] == 30
    bad = subprocess.run([cpsmc, "plant.m=-1"], cwd=venv["cwd"], env=venv["env"], capture_output=True,
                         text=True, timeout=300)
    assert bad.returncode == 2 and bad.stderr.strip() == "error: plant.m: must be a finite number > 0, got -1.0"
