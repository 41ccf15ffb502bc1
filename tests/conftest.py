import os

# One core per test worker: the suite runs on every core through pytest-xdist,
# and a batched kernel spreading over all of them (numba prange) beside a
# wall-clock HIL test in the other worker starves its loop. Set before numba
# is imported; the tests' subprocesses inherit it.
os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
PLUGIN = ROOT / "examples" / "cpsmc-powerrate"


def install_plugin() -> Path:
    """Install the example plug-in (a real package with a ``cpsmc.controllers``
    entry point) into a private directory and put it on sys.path, before any
    test looks at the controller registry. Also exported in PYTHONPATH for
    the tests' subprocesses."""
    work = Path(tempfile.mkdtemp(prefix="cpsmc-plugin-"))
    source, target = work / "src", work / "site"
    # A private copy: parallel test workers must not build in the same tree.
    shutil.copytree(PLUGIN, source, ignore=shutil.ignore_patterns("build", "*.egg-info"))
    subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--no-build-isolation",
                    "--target", str(target), str(source)], check=True, timeout=300,
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    sys.path.insert(0, str(target))
    os.environ["PYTHONPATH"] = os.pathsep.join(filter(None, [str(target), os.environ.get("PYTHONPATH")]))
    return target


#: "pid:directory": where the first process of a test run (pid) installed
#: the plug-in; xdist's workers, its children, reuse that install. Any other
#: process (a value left in a shell, an outer pytest) installs its own.
PLUGIN_SITE = "CPSMC_TEST_PLUGIN_SITE"


def pytest_configure(config):
    pid, _, site = os.environ.get(PLUGIN_SITE, "").partition(":")
    if pid == str(os.getppid()) and site and Path(site).is_dir():
        sys.path.insert(0, site)
        if site not in os.environ.get("PYTHONPATH", "").split(os.pathsep):  # for this worker's subprocesses
            os.environ["PYTHONPATH"] = os.pathsep.join(filter(None, [site, os.environ.get("PYTHONPATH")]))
    else:
        os.environ[PLUGIN_SITE] = f"{os.getpid()}:{install_plugin()}"


def pytest_unconfigure(config):
    """The process that installed the plug-in removes it (its workers have ended)."""
    pid, _, site = os.environ.get(PLUGIN_SITE, "").partition(":")
    if pid == str(os.getpid()) and site:
        shutil.rmtree(Path(site).parent, ignore_errors=True)


def _shared_root(tmp_path_factory) -> Path:
    """A directory every process of this test run shares (xdist's workers
    have one base directory each, under a common one), and no other run."""
    base = tmp_path_factory.getbasetemp()
    return base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base


def shared_run(tmp_path_factory, *args) -> Path:
    """The output directory of ``python experiments/run.py ARGS``, run once
    per test run whichever test (in whichever worker) asks first; the others
    wait for it (a file lock) and read the same files. For tests that only
    read a run's outputs: a test that changes them copies them first."""
    import fcntl
    import hashlib

    key = hashlib.sha256("\0".join(args).encode()).hexdigest()[:16]
    root = _shared_root(tmp_path_factory) / "shared-runs"
    root.mkdir(exist_ok=True)
    out, done = root / key, root / f"{key}.done"
    with open(root / f"{key}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not done.exists():
            if out.exists():  # a run that failed in another test: run it again, here
                shutil.rmtree(out)
            out.mkdir()
            multirun = "-m" in args or "--multirun" in args
            proc = cli_in_process(*args, f"hydra.{'sweep' if multirun else 'run'}.dir={out / 'out'}", cwd=out)
            assert proc.returncode == 0, proc.stderr
            done.write_text(" ".join(args))
    return out / "out"


from cpsmc.config.build import build  # noqa: E402  (after the plug-in is on the path)
from cpsmc.config.compose import compose  # noqa: E402


def run_config(*overrides):
    """Build and run the experiment for these overrides; returns (experiment, result)."""
    exp = build(compose(list(overrides)))
    return exp, exp.run()


def _captured(cwd, argv: list[str], command):
    """Run ``command()`` in ``cwd`` with ``sys.argv`` = ``argv``, capturing
    its output and exit code as subprocess.run does (``returncode``,
    ``stdout``, ``stderr``); the run-directory locks it took are released
    afterwards, as its process's exit would."""
    import contextlib
    import io
    import types

    from cpsmc.io.rundir import release_claims

    out, err = io.StringIO(), io.StringIO()
    previous_argv, previous_cwd = sys.argv, os.getcwd()
    os.chdir(cwd)
    sys.argv = argv
    code = 0
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            command()
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else 1
    finally:
        sys.argv = previous_argv
        os.chdir(previous_cwd)
        release_claims()
    return types.SimpleNamespace(returncode=code, stdout=out.getvalue(), stderr=err.getvalue())


def cli_refusal(*args, cwd):
    """The command line's answer to input it must refuse, in this process:
    cpsmc.app.cli.main exactly as the ``cpsmc`` command and experiments/run.py call
    it, with a Hydra entry that fails the test if it is ever reached (a
    refusal happens before Hydra creates anything)."""
    from cpsmc.app.cli import main

    def hydra_entry():
        raise AssertionError(f"the CLI accepted {args} and would have started Hydra")

    return _captured(cwd, sys.argv[:1], lambda: main(hydra_entry, list(args)))


def cli_in_process(*args, cwd):
    """``python experiments/run.py ARGS`` in this process: its very
    ``@hydra.main`` entry, Hydra included (for refusals that happen inside
    Hydra, as a sweep's bad job does in cpsmc's sweeper)."""
    import runpy

    script = str(ROOT / "experiments" / "run.py")
    return _captured(cwd, [script, *args], lambda: runpy.run_path(script, run_name="__main__"))


def module_in_process(module: str, *args, cwd):
    """``python -m MODULE ARGS`` in this process: what the module's
    ``__main__`` block does, ``sys.exit(main())``, with its output and exit
    code captured."""
    import importlib

    def command():
        sys.exit(importlib.import_module(module).main(list(args)))

    return _captured(cwd, [module, *args], command)


def columns(exp, result):
    """The run's log as named columns (cpsmc.app.api.Trajectory)."""
    from cpsmc.app.api import Trajectory, column_names

    return Trajectory(result.log, column_names(exp))


@pytest.fixture
def rng():
    return np.random.default_rng(12345)
