"""The results store cannot lie: an entry is an independent, verified copy of
a job's files, keyed by every input that computed it (plug-ins included);
a figure is only served for the very logs it was drawn from; and nothing is
trusted from a directory another user may write."""

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from cpsmc.common.codehash import class_code as plugin_code
from cpsmc.io.store import DamagedEntry, NotRepeatable, ResultStore, Unfileable, figure_key, job_code
from tests.conftest import PLUGIN
from tests.test_cli import RUN, run_cli

CFG = {"controller": {"name": "asta"}, "seed": 0}


def _job(tmp_path, name="job", log=b"MCAP" * 1000):
    job = tmp_path / name
    job.mkdir()
    (job / "metrics.json").write_text(json.dumps({"status": "ok", "ise": 1e-3}))
    (job / "run.mcap").write_bytes(log)
    return job


def _filed(tmp_path):
    store = ResultStore(tmp_path / "store")
    entry = store.file("ab" * 32, _job(tmp_path), CFG)
    return store, entry


def test_an_entry_is_a_copy_with_each_file_s_size_and_sha256(tmp_path):
    store, entry = _filed(tmp_path)
    record = json.loads((entry / "identity.json").read_text())
    assert set(record["files"]) == {"metrics.json", "run.mcap"}
    assert record["files"]["run.mcap"]["size"] == 4000 and len(record["files"]["run.mcap"]["sha256"]) == 64
    job_log = tmp_path / "job" / "run.mcap"
    assert os.stat(job_log).st_ino != os.stat(entry / "run.mcap").st_ino  # not a hard link
    with open(job_log, "r+b") as f:  # a user empties their own log ...
        f.truncate(0)
    assert (entry / "run.mcap").stat().st_size == 4000  # ... and the store keeps its copy
    assert store.lookup("ab" * 32) == entry
    restored = tmp_path / "again"
    store.restore(entry, restored)
    (restored / "metrics.json").write_text("{}")  # editing a reused job's outputs leaves the entry alone
    assert json.loads((entry / "metrics.json").read_text())["ise"] == 1e-3
    assert oct((tmp_path / "store").stat().st_mode & 0o777) == "0o700"


def _truncate(entry):
    with open(entry / "run.mcap", "r+b") as f:
        f.truncate(10)


def _symlink(entry):
    (entry / "run.mcap").unlink()
    (entry / "run.mcap").symlink_to("/etc/hostname")


@pytest.mark.parametrize("damage,what", [
    (lambda e: (e / "metrics.json").write_text(json.dumps({"status": "ok", "ise": 9e-3})), "changed after filing"),
    (lambda e: (e / "metrics.json").write_text(json.dumps({"status": "ok", "ise": 123})), "bytes"),
    (_truncate, "bytes"),
    (_symlink, "symbolic link"),
    (lambda e: (e / "run.mcap").unlink(), "missing"),
    (lambda e: (e / "identity.json").write_text("{"), "unreadable"),
])
def test_a_damaged_entry_is_not_reused_said_once_and_replaced_by_the_fresh_result(tmp_path, damage, what):
    store, entry = _filed(tmp_path)
    damage(entry)
    said = []
    assert store.lookup("ab" * 32, warn=said.append) is None
    assert len(said) == 1 and str(entry) in said[0] and what in said[0], said
    with pytest.raises(DamagedEntry):
        store.verify("ab" * 32)
    fresh = _job(tmp_path, "fresh")
    assert store.file("ab" * 32, fresh, CFG) == entry  # the fresh result replaces the entry
    assert store.verify("ab" * 32)["ise"] == 1e-3 and not (entry / "run.mcap").is_symlink()


def test_a_figure_is_keyed_by_the_logs_it_reads(tmp_path):
    a, b = _job(tmp_path, "a"), _job(tmp_path, "b", log=b"other bytes")
    members = [{"identity": "x", "job_dir": str(a), "ise": 1.0}]
    spec = {"panels": []}
    key_a = figure_key(spec, members, [a / "run.mcap"])
    assert key_a is not None and key_a == figure_key(spec, members, [a / "run.mcap"])
    assert figure_key(spec, members, [b / "run.mcap"]) != key_a  # same metrics, other log: another figure
    (a / "run.mcap").unlink()
    assert figure_key(spec, members, [a / "run.mcap"]) is None  # a missing log: nothing to key, nothing kept


def test_a_kept_figure_is_verified_when_fetched_and_a_changed_one_is_drawn_afresh(tmp_path):
    """A stored figure is served only as the bytes filed (size and SHA-256
    recorded beside it); an edited, truncated or unrecorded one is removed
    and not served, and the next filing replaces it."""
    store = ResultStore(tmp_path / "store")
    drawn = tmp_path / "fig.png"
    drawn.write_bytes(b"\x89PNG the figure")
    key = "cd" * 32
    store.file_figure(key, drawn)
    out = tmp_path / "out.png"
    assert store.fetch_figure(key, out) and out.read_bytes() == drawn.read_bytes()
    kept = store.figure(key)
    for damage in (lambda: kept.write_bytes(b"\x89PNG an edited figure"),  # other bytes
                   lambda: kept.write_bytes(kept.read_bytes()[:5]),          # truncated
                   lambda: kept.with_suffix(".json").unlink()):              # no record (an older store)
        store.file_figure(key, drawn)
        damage()
        out.unlink(missing_ok=True)
        assert not store.fetch_figure(key, out)
        assert not out.exists() and not kept.exists()  # not served, and gone from the store
    store.file_figure(key, drawn)  # the report files what it drew
    assert store.fetch_figure(key, out) and out.read_bytes() == drawn.read_bytes()
    # A destination that cannot be written is its own problem: the kept figure stays.
    assert not store.fetch_figure(key, tmp_path / "no" / "such" / "dir.png") and kept.exists()


def test_a_store_writable_by_others_is_refused_when_named_and_not_used_otherwise(tmp_path):
    from cpsmc.app.cli import check_store
    from cpsmc.common.errors import ConfigError
    from omegaconf import OmegaConf

    shared = tmp_path / "shared"
    shared.mkdir()
    os.chmod(shared, 0o777)
    assert "writable by group or others" in ResultStore(shared).problem()
    with pytest.raises(ConfigError, match=r"^sweep\.store: .*writable by group or others"):
        check_store(OmegaConf.create({"sweep": {"store": str(shared)}}))
    afile = tmp_path / "afile"
    afile.write_text("")
    with pytest.raises(ConfigError, match=r"^sweep\.store: .*afile/store cannot be made"):
        check_store(OmegaConf.create({"sweep": {"store": str(afile / "store")}}))  # under a file
    check_store(OmegaConf.create({"sweep": {"store": str(tmp_path / "new" / "store")}}))  # made when filed
    assert not (tmp_path / "new").exists()
    with pytest.MonkeyPatch.context() as mp:  # (as a user who may not write tmp_path sees it)
        mp.setattr(os, "access", lambda path, mode: False)
        with pytest.raises(ConfigError, match=r"cannot be made \(.* is not a directory this user may write\)"):
            check_store(OmegaConf.create({"sweep": {"store": str(tmp_path / "new" / "store")}}))
    store = ResultStore(shared)
    with pytest.raises(OSError):
        store.file("cd" * 32, _job(tmp_path), CFG)
    proc = subprocess.run([*RUN, "-m", "controller=sta", "duration=0.1", f"sweep.store={shared}",
                           f"hydra.sweep.dir={tmp_path / 'sweep'}"], cwd=tmp_path, capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 2 and proc.stderr.strip().startswith("error: sweep.store:"), proc.stderr
    assert not (tmp_path / "sweep").exists()  # a refusal writes nothing
    assert list(shared.iterdir()) == []


def test_a_kernel_cache_writable_by_others_is_not_used(tmp_path):
    cache = tmp_path / "cache"
    cache.mkdir()
    os.chmod(cache, 0o777)
    proc = subprocess.run([sys.executable, "-c", "import cpsmc; print(cpsmc.run('sta', duration=0.05).metrics['status'])"],
                          env={**os.environ, "CPSMC_CACHE_DIR": str(cache)}, capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0 and proc.stdout.strip().endswith("ok"), proc.stderr
    assert "not cached on disk" in proc.stderr and "writable by group or others" in proc.stderr
    assert not (cache / "kernels").exists()  # nothing written there, nothing imported from there


def test_numba_s_cache_writable_by_others_is_not_used(tmp_path):
    """numba loads compiled code from its cache: one named by NUMBA_CACHE_DIR or a
    .numba_config.yaml here that others may write is left for a private one
    (one warning), before any kernel is defined; with numba already running
    from it, cpsmc refuses to load."""
    shared = tmp_path / "shared"
    shared.mkdir()
    os.chmod(shared, 0o1777)
    run = ("import cpsmc, numpy as np, numba; from cpsmc.numerics import kernels\n"  # one cached kernel, compiled
           "kernels._rhs(0.1, 0.0, 0.0, 0.0, np.array([0.1, 1.0, 0.5, 9.81, 0.0, 0.0]))\n"
           "print('ok', numba.config.CACHE_DIR)")
    env = {**os.environ, "CPSMC_CACHE_DIR": str(tmp_path / "mine")}
    named = subprocess.run([sys.executable, "-c", run], env={**env, "NUMBA_CACHE_DIR": str(shared)},
                           capture_output=True, text=True, timeout=300)
    (tmp_path / "here").mkdir()
    (tmp_path / "here" / ".numba_config.yaml").write_text(f"cache_dir: {shared}\n")
    config = subprocess.run([sys.executable, "-c", run], env=env, cwd=tmp_path / "here", capture_output=True,
                            text=True, timeout=300)
    for proc, source in ((named, "NUMBA_CACHE_DIR"), (config, ".numba_config.yaml")):
        assert proc.returncode == 0 and proc.stdout.split() == ["ok", str(tmp_path / "mine" / "numba")], proc.stderr
        assert f"{source}: numba's cache {shared} is writable by group or others" in proc.stderr
    assert list(shared.iterdir()) == []  # nothing written there, nothing loaded from there
    late = subprocess.run([sys.executable, "-c", "import numba; import cpsmc"], capture_output=True, text=True,
                          env={**env, "NUMBA_CACHE_DIR": str(shared)}, timeout=60)
    assert late.returncode != 0 and "numba already runs with it" in late.stderr


def test_numba_s_default_cache_is_checked_beside_the_source_and_user_wide(tmp_path, monkeypatch):
    """No cache directory named: numba caches beside each kernel module's source,
    or in its user-wide cache where it cannot write there; both must be private."""
    from cpsmc.common import numbacache

    package = tmp_path / "pkg"
    for name in numbacache.CACHED_KERNEL_FOLDERS:
        (package / name / "__pycache__").mkdir(parents=True, mode=0o755)
    user_wide = tmp_path / "xdg" / "numba"
    user_wide.mkdir(parents=True, mode=0o700)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert numbacache.default_cache_problem(package) is None
    beside = package / numbacache.CACHED_KERNEL_FOLDERS[-1] / "__pycache__"
    os.chmod(beside, 0o777)
    assert f"{beside} is writable by group or others" in numbacache.default_cache_problem(package)
    os.chmod(beside, 0o755)
    os.chmod(user_wide, 0o777)
    assert f"{user_wide} is writable by group or others" in numbacache.default_cache_problem(package)
    # numba runs already (this process): its cache cannot move, so cpsmc would not load.
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    monkeypatch.chdir(tmp_path)  # (no .numba_config.yaml here)
    monkeypatch.setattr(numbacache, "default_cache_problem", lambda package: f"{user_wide} is shared")
    with pytest.raises(RuntimeError, match="numba's default cache: numba's cache .* is shared, and numba already runs"):
        numbacache.guard()


def test_every_folder_with_kernels_numba_caches_beside_their_source_is_checked():
    from cpsmc.common import numbacache

    package = Path(numbacache.__file__).resolve().parent.parent
    cached = re.compile(r"jit\([^)]*cache=True")  # @njit(cache=True), numba.njit(..., cache=True)
    folders = {str(p.parent.relative_to(package)) for p in package.rglob("*.py") if cached.search(p.read_text())}
    assert folders and folders <= set(numbacache.CACHED_KERNEL_FOLDERS), folders


def test_plugin_code_covers_its_files_and_a_class_without_a_source_file_is_unfileable(tmp_path, monkeypatch):
    pkg = tmp_path / "planted_plugin"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "laws.py").write_text("class Law:\n    K = 1.0\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    from planted_plugin.laws import Law

    before = plugin_code(Law)
    (pkg / "laws.py").write_text("class Law:\n    K = 2.0\n")  # edited after the class was hashed
    assert plugin_code(Law)["sha256"] != before["sha256"]
    (pkg / "scale.csv").write_text("1.0\n")  # a data file the law may read
    before = plugin_code(Law)
    (pkg / "scale.csv").write_text("3.0\n")
    assert plugin_code(Law)["sha256"] != before["sha256"]
    # A module on its own, with a helper module beside it that it imports.
    (tmp_path / "helper_beside.py").write_text("def gain():\n    return 1.0\n")
    (tmp_path / "lone_law.py").write_text("import helper_beside\n\nclass Lone:\n    pass\n")
    from lone_law import Lone

    before = plugin_code(Lone)
    (tmp_path / "helper_beside.py").write_text("def gain():\n    return 3.0\n")
    assert plugin_code(Lone)["sha256"] != before["sha256"]
    # An editable install (PEP 610): every file of its project folder, beside the package too.
    proj, site = tmp_path / "proj", tmp_path / "site"
    (proj / "editable_law").mkdir(parents=True)
    (proj / "editable_law" / "__init__.py").write_text("class Edited:\n    pass\n")
    (proj / "params.toml").write_text("k = 1\n")
    info = site / "editable_law-1.0.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: editable-law\nVersion: 1.0\n")
    (info / "top_level.txt").write_text("editable_law\n")
    (info / "RECORD").write_text("editable_law-1.0.dist-info/METADATA,,\n")
    (info / "direct_url.json").write_text(json.dumps({"url": proj.as_uri(), "dir_info": {"editable": True}}))
    monkeypatch.syspath_prepend(str(site))
    monkeypatch.syspath_prepend(str(proj))
    from editable_law import Edited

    before = plugin_code(Edited)
    assert before["distribution"] == "editable-law"
    (proj / "params.toml").write_text("k = 3\n")
    assert plugin_code(Edited)["sha256"] != before["sha256"]
    main = type("Law", (), {"__module__": "__main__"})
    with pytest.raises(Unfileable, match="__main__"):
        plugin_code(main)
    # The installed example plug-in: its distribution and every file it installed.
    code = job_code({"controller": {"name": "powerrate"}})
    assert code["plugins"][0]["distribution"] == "cpsmc-powerrate" and len(code["plugins"][0]["sha256"]) == 64
    assert "plugins" not in job_code({"controller": {"name": "asta"}})  # cpsmc's own: in its sources
    assert set(code["libraries"]) >= {"numpy", "numba", "scipy", "pymunk", "python-can", "cantools",
                                      "hydra-core", "omegaconf"}


def test_the_distributions_of_a_name_are_those_importlib_maps_it_to(tmp_path, monkeypatch):
    """importlib_private.distributions_of(top) is packages_distributions().get(top, []):
    for names declared in a top_level.txt (one declared twice: the distribution
    twice), names only inferred from a RECORD (numpy's) or from an egg-info's
    SOURCES.txt, a namespace several distributions provide (hydra_plugins, in
    their order), the example plug-in, a name some RECORDs hold only inside
    their paths (linalg), and a name nothing has; and without importlib's
    private functions, packages_distributions answers."""
    import importlib.metadata as metadata
    import types

    from cpsmc.common import importlib_private
    from cpsmc.common.importlib_private import distributions_of

    twice = tmp_path / "twice-1.0.dist-info"
    twice.mkdir()
    (twice / "METADATA").write_text("Metadata-Version: 2.1\nName: twice\nVersion: 1.0\n")
    (twice / "top_level.txt").write_text("twicemod\ntwicemod\n")
    (twice / "RECORD").write_text("twicemod/__init__.py,,\n")
    egg = tmp_path / "egg_only.egg-info"
    egg.mkdir()
    (egg / "PKG-INFO").write_text("Metadata-Version: 1.1\nName: egg-only\nVersion: 1.0\n")
    (egg / "SOURCES.txt").write_text("eggmod/__init__.py\neggmod/core.py\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    mapping = metadata.packages_distributions()
    assert mapping["twicemod"] == ["twice", "twice"] and mapping["eggmod"] == ["egg-only"]
    assert not metadata.distribution("numpy").read_text("top_level.txt")  # numpy's names are inferred
    assert len(mapping["hydra_plugins"]) >= 3 and mapping.get("cpsmc_powerrate")
    names = ("twicemod", "eggmod", "cpsmc", "cpsmc_powerrate", "numpy", "scipy", "hydra", "hydra_plugins",
             "_pytest", "linalg", "no_such_top_level_name")
    for name in names:
        assert distributions_of(name) == mapping.get(name, []), name
    # A Python whose importlib.metadata has only its public functions:
    public = types.SimpleNamespace(packages_distributions=metadata.packages_distributions,
                                   distributions=metadata.distributions)
    monkeypatch.setattr(importlib_private, "metadata", public)
    for name in ("twicemod", "numpy", "no_such_top_level_name"):
        assert distributions_of(name) == mapping.get(name, []), name


def test_the_same_distribution_installed_twice_is_the_same_code_and_an_edit_is_not(tmp_path, monkeypatch):
    """What an installer writes about the install (where from, which tool, RECORD)
    is not code: the same plug-in installed from another folder keeps its hash,
    so its results and compiled kernels are found again; its files are code."""
    site = tmp_path / "site"
    (site / "installed_law").mkdir(parents=True)
    (site / "installed_law" / "__init__.py").write_text("class Installed:\n    K = 1.0\n")
    (site / "installed_law" / "RECORD").write_text("k = 1\n")  # a data file of the package, by that name
    info = site / "installed_law-1.0.dist-info"
    info.mkdir()
    written = {"METADATA": "Metadata-Version: 2.1\nName: installed-law\nVersion: 1.0\n",
               "entry_points.txt": "[cpsmc.controllers]\ninstalled = installed_law:Installed\n",
               "top_level.txt": "installed_law\n", "INSTALLER": "pip\n", "REQUESTED": "",
               "direct_url.json": json.dumps({"url": (tmp_path / "src-a").as_uri(), "dir_info": {}})}
    for name, text in written.items():
        (info / name).write_text(text)
    listed = ["installed_law/__init__.py", "installed_law/RECORD",
              *(f"installed_law-1.0.dist-info/{n}" for n in [*written, "RECORD", "uv_cache.json"])]
    (info / "RECORD").write_text("".join(f"{p},,\n" for p in listed))
    monkeypatch.syspath_prepend(str(site))
    from installed_law import Installed

    first = plugin_code(Installed)
    assert first["distribution"] == "installed-law"
    # Installed again, from another folder, by another tool.
    (info / "direct_url.json").write_text(json.dumps({"url": (tmp_path / "src-b").as_uri(), "dir_info": {}}))
    (info / "INSTALLER").write_text("uv\n")
    (info / "REQUESTED").unlink()
    (info / "uv_cache.json").write_text('{"timestamp": 1797873568}')
    (info / "RECORD").write_text((info / "RECORD").read_text() + "installed_law/__pycache__/x.pyc,,\n")
    assert plugin_code(Installed)["sha256"] == first["sha256"]
    for path, text in ((info / "entry_points.txt", "[cpsmc.controllers]\nother = installed_law:Installed\n"),
                       (site / "installed_law" / "RECORD", "k = 2\n"),
                       (site / "installed_law" / "__init__.py", "class Installed:\n    K = 2.0\n")):
        before = plugin_code(Installed)["sha256"]
        path.write_text(text)
        assert plugin_code(Installed)["sha256"] != before, path.name


def test_a_controller_without_a_source_file_runs_is_never_filed_nor_reused_and_says_so(tmp_path):
    """A law typed into a notebook or ``python -c``: nothing to hash, so nothing to trust."""
    import dataclasses

    import cpsmc

    @dataclasses.dataclass
    class Gains:
        k: float = 40.0
        d: float = 8.0

    law = type("NotebookPD", (cpsmc.Controller,), {
        "__module__": "__main__", "Gains": Gains,
        "law": staticmethod(lambda gains, state, x, Ts: gains.k * x[0] + gains.d * x[1])})
    cpsmc.register_controller(law, "notebook_pd")
    # Two jobs of one config, in turn: had the first been filed, the second would reuse it.
    proc = run_cli("-m", "controller=notebook_pd", "duration=0.2", "plant.dt=1e-3", "sweep.reuse=true",
                   "seed=1,1", f"hydra.sweep.dir={tmp_path / 'sweep'}", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr.count("this job is not filed nor reused: __main__.NotebookPD has no source file") == 2
    jobs = [json.loads(p.read_text()) for p in (tmp_path / "sweep").glob("*/metrics.json")]
    assert len(jobs) == 2 and all(j["status"] in ("ok", "fell") and not j.get("reused_from") for j in jobs)
    assert not list((tmp_path / ".cpsmc").rglob("identity.json"))  # never filed


def test_a_plugin_law_s_kernel_cache_key_sees_an_edit_of_a_helper_in_another_module(tmp_path, monkeypatch):
    """numba's own cache would serve a law's old helper; the key holds the plug-in's whole code."""
    from cpsmc.numerics.lawkernels import _law_source

    pkg = tmp_path / "planted_law"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "helpers.py").write_text("def gain(x):\n    return 2.0 * x\n")
    (pkg / "law.py").write_text("from planted_law.helpers import gain\n\n\nclass Law:\n"
                                "    @staticmethod\n    def law(x):\n        return gain(x)\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    from planted_law.law import Law

    before = _law_source(Law)
    (pkg / "helpers.py").write_text("def gain(x):\n    return 3.0 * x\n")  # the helper, edited
    assert _law_source(Law) != before


def test_a_job_s_code_is_every_law_and_study_it_runs(tmp_path, monkeypatch):
    """A Monte Carlo's other controllers and a plug-in study's code are in the identity."""
    code = job_code({"controller": {"name": "asta"}, "montecarlo": {"controllers": ["fosmc", "powerrate"]}})
    assert [p["distribution"] for p in code["plugins"]] == ["cpsmc-powerrate"]
    pkg = tmp_path / "planted_study"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("def sizes(sweep_dir, jobs):\n    return {}\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    from importlib.metadata import EntryPoint

    import cpsmc.io.store as store

    study = EntryPoint(name="sizes", value="planted_study:sizes", group="cpsmc.studies")
    monkeypatch.setattr(store, "_study_entry_points", lambda: {"sizes": study})
    code = job_code({"controller": {"name": "asta"}, "experiment_name": "sizes"})
    assert code["plugins"][0]["class"] == "planted_study.sizes"
    assert "plugins" not in job_code({"controller": {"name": "asta"}, "experiment_name": "another"})
    broken = EntryPoint(name="sizes", value="planted_study:gone", group="cpsmc.studies")
    monkeypatch.setattr(store, "_study_entry_points", lambda: {"sizes": broken})
    with pytest.raises(Unfileable, match="study sizes: its entry point planted_study:gone does not load"):
        job_code({"controller": {"name": "asta"}, "experiment_name": "sizes"})


def test_a_wall_clock_run_is_never_filed_nor_reused(tmp_path):
    """Its result is not set by its config and code: on the wall clock, or against a cart."""
    assert job_code({"controller": {"name": "asta"}, "hal": {"name": "sim", "clock": "sim"}})
    for hal in ({"name": "sim", "clock": "wall"}, {"name": "can", "clock": "sim"}):
        with pytest.raises(NotRepeatable, match="not set by config and code"):
            job_code({"controller": {"name": "asta"}, "hal": hal})
    runs = [run_cli("duration=0.2", "hal.clock=wall", "sweep.reuse=true", f"hydra.run.dir={tmp_path / name}",
                    cwd=tmp_path) for name in ("first", "again")]
    assert all(proc.returncode == 0 for proc in runs), runs[-1].stderr
    assert "(reused)" not in runs[1].stdout and "hal.clock=wall runs in real time" in runs[1].stderr
    assert not json.loads((tmp_path / "again" / "metrics.json").read_text()).get("reused_from")
    assert not (tmp_path / ".cpsmc" / "store").exists() or not list((tmp_path / ".cpsmc" / "store").rglob("identity.json"))


def test_a_plugin_edited_after_filing_is_not_reused(tmp_path):
    """The hostile user's case: install the plug-in, run, edit its law, re-run with reuse."""
    src, site = tmp_path / "src", tmp_path / "site"
    shutil.copytree(PLUGIN, src, ignore=shutil.ignore_patterns("build", "*.egg-info"))

    def install():
        shutil.rmtree(site, ignore_errors=True)
        subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--no-build-isolation",
                        "--target", str(site), str(src)], check=True, timeout=300, capture_output=True)

    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(site), os.environ.get("PYTHONPATH", "")])}

    def sweep(name):
        proc = subprocess.run([*RUN, "-m", "controller=powerrate", "duration=1", "sweep.reuse=true",
                               f"hydra.sweep.dir={tmp_path / name}"], cwd=tmp_path, env=env,
                              capture_output=True, text=True, timeout=300)
        assert proc.returncode == 0, proc.stderr
        return json.loads(next((tmp_path / name).glob("*/metrics.json")).read_text())

    install()
    first = sweep("first")
    assert sweep("again").get("reused_from")  # unchanged: reused
    laws = src / "cpsmc_powerrate" / "laws.py"
    text = laws.read_text()
    assert "- gains.q * sigma" in text
    laws.write_text(text.replace("- gains.q * sigma", "- 1.5 * gains.q * sigma"))  # the law, edited after filing
    install()
    edited = sweep("edited")
    assert not edited.get("reused_from") and edited["identity"] != first["identity"]
    assert edited["ise"] != first["ise"]  # what the old identity would have served was stale


def _third_party_assignments(path: Path) -> list[str]:
    """``name.attr = ...`` / ``setattr(name, ...)`` in ``path`` where ``name``
    was imported from another package (a patch of third-party code). The
    standard library's process state (``sys.argv``, which ``@hydra.main``
    reads) is not a package's code."""
    import ast

    tree = ast.parse(path.read_text())
    foreign = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            foreign |= {(a.asname or a.name).split(".")[0] for a in node.names if not a.name.startswith("cpsmc")}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and not (node.module or "").startswith("cpsmc"):
            foreign |= {a.asname or a.name for a in node.names}
    foreign -= set(sys.stdlib_module_names)
    found = []

    def base(expr):
        while isinstance(expr, ast.Attribute):
            expr = expr.value
        return expr.id if isinstance(expr, ast.Name) else None

    for node in ast.walk(tree):
        targets = node.targets if isinstance(node, ast.Assign) else \
            [node.target] if isinstance(node, (ast.AugAssign, ast.AnnAssign)) else []
        for target in targets:
            if isinstance(target, ast.Attribute) and base(target) in foreign:
                found.append(f"{path.name}:{node.lineno}: {ast.unparse(target)}")
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "setattr" \
                and node.args and base(node.args[0]) in foreign:
            found.append(f"{path.name}:{node.lineno}: setattr({ast.unparse(node.args[0])}, ...)")
    return found


def test_no_module_patches_another_package():
    package = Path(__file__).resolve().parent.parent
    found = [hit for root in (package / "cpsmc", package / "plugins") for path in sorted(root.rglob("*.py"))
             for hit in _third_party_assignments(path)]
    assert not found, found


def test_the_scan_finds_a_patch(tmp_path):
    (tmp_path / "m.py").write_text("import numpy as np\nfrom hydra import main\nnp.pi = 3\nmain.x = 1\n"
                                   "setattr(np.linalg, 'norm', None)\nfrom cpsmc import kernels\nkernels.N = 1\n")
    assert [h.split(": ")[1] for h in _third_party_assignments(tmp_path / "m.py")] == \
        ["np.pi", "main.x", "setattr(np.linalg, ...)"]


def test_a_yaml_edit_that_keeps_size_and_mtime_is_seen(tmp_path):
    from cpsmc.app.cli import Composer

    conf = tmp_path / "conf"
    conf.mkdir()
    mine = conf / "mine.yaml"
    mine.write_text("defaults: [config, _self_]\nduration: 0.5\n")
    stamp = mine.stat()
    values = []
    for text in ("defaults: [config, _self_]\nduration: 0.5\n", "defaults: [config, _self_]\nduration: 0.7\n"):
        mine.write_text(text)
        os.utime(mine, ns=(stamp.st_atime_ns, stamp.st_mtime_ns))  # cp -p, tar, rsync -t
        composer = Composer({"config_dir": str(conf), "config_name": "mine"})
        try:
            values.append(composer.compose([]).duration)
        finally:
            composer.close()
    assert values == [0.5, 0.7]


def test_an_entry_changed_after_the_lookup_is_not_restored(tmp_path):
    """What is restored is verified as copied: an entry edited between the
    lookup and the copy is refused (the runner then computes the job)."""
    store, entry = _filed(tmp_path)
    assert store.lookup("ab" * 32) == entry
    (entry / "metrics.json").write_text(json.dumps({"status": "ok", "ise": 9e-3}))  # after the lookup
    with pytest.raises(DamagedEntry, match="changed after filing"):
        store.restore(entry, tmp_path / "restored")


@pytest.mark.parametrize("record", [
    {"files": {"metrics.json": "not a dict"}},
    {"files": {"../../etc/passwd": {"size": 1, "sha256": "x"}, "metrics.json": {"size": 1, "sha256": "x"}}},
    ["a list"],
])
def test_a_malformed_identity_json_is_a_damaged_entry_not_a_crash(tmp_path, record):
    store, entry = _filed(tmp_path)
    if isinstance(record, dict):
        record = {"identity": "ab" * 32, **record}
    (entry / "identity.json").write_text(json.dumps(record))
    said = []
    assert store.lookup("ab" * 32, warn=said.append) is None and len(said) == 1
    assert store.file("ab" * 32, _job(tmp_path, "fresh"), CFG) == entry  # replaced
    assert store.verify("ab" * 32)["ise"] == 1e-3


def test_a_symlinked_entry_is_refused(tmp_path):
    store, entry = _filed(tmp_path)
    elsewhere = tmp_path / "elsewhere"
    entry.rename(elsewhere)
    entry.symlink_to(elsewhere)  # the same files, reached through a link
    with pytest.raises(DamagedEntry, match="symlink"):
        store.verify("ab" * 32)


def test_concurrent_filers_of_one_identity_leave_one_good_entry(tmp_path):
    """Jobs with one identity (a repeated value, or a parallel launcher) file at
    once: every filer returns, and the entry is whole and verified."""
    import threading

    store = ResultStore(tmp_path / "store")
    jobs = [_job(tmp_path, f"job{i}") for i in range(6)]
    errors = []

    def file(job):
        try:
            store.file("ef" * 32, job, CFG)
            store.verify("ef" * 32)
        except Exception as exc:  # noqa: BLE001 - the test reports any
            errors.append(exc)

    threads = [threading.Thread(target=file, args=(job,)) for job in jobs]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors, errors
    assert store.verify("ef" * 32)["ise"] == 1e-3
    assert [p.name for p in (tmp_path / "store" / "ef").iterdir()] == ["ef" * 32]  # no temporary left
