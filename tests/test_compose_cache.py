"""Compositions kept across commands (cpsmc.compose_cache): a kept one is
exactly what Hydra composes, and anything it read that changed composes it
afresh."""

import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from cpsmc import compose_cache

ROOT = Path(__file__).resolve().parent.parent
RUN = [sys.executable, str(ROOT / "experiments" / "run.py")]


def test_a_sweep_from_kept_compositions_writes_every_file_hydra_writes(tmp_path):
    """Three runs of one sweep: nothing kept (CPSMC_COMPOSE_CACHE=0), then
    kept (misses, filed), then from the kept entries: every .hydra file,
    multirun.yaml and table.csv the same; the third run composed nothing."""
    cache = tmp_path / "cache"
    args = ["-m", "controller=fosmc,asta", "scenario=nominal,disturbance", "duration=0.3"]
    written, entries = {}, {}
    for name, setting in (("plain", "0"), ("filed", str(cache)), ("kept", str(cache))):
        sweep = tmp_path / "sweep"  # one path: the files name it
        proc = subprocess.run([*RUN, *args, f"hydra.sweep.dir={sweep}"], cwd=tmp_path, capture_output=True,
                              text=True, timeout=300, env={**os.environ, "CPSMC_COMPOSE_CACHE": setting})
        assert proc.returncode == 0, proc.stderr
        written[name] = {str(p.relative_to(sweep)): p.read_text() for p in sorted(sweep.rglob("*"))
                         if p.suffix in (".yaml", ".csv")}
        shutil.rmtree(sweep)
        entries[name] = {p.name: p.stat().st_mtime_ns for p in cache.glob("*.pkl")} if cache.exists() else {}
        time.sleep(0.05)  # a hit touches its entry: a later mtime
    assert len(written["plain"]) == 1 + 4 * 3 + 1
    assert written["filed"] == written["plain"] and written["kept"] == written["plain"]
    # The base, the master and 4 jobs; the third run filed nothing new and used every entry.
    assert len(entries["filed"]) == 6 and entries["kept"].keys() == entries["filed"].keys()
    assert all(entries["kept"][k] > entries["filed"][k] for k in entries["filed"])


@pytest.fixture
def composer(tmp_path, monkeypatch):
    """A Composer with an extra config dir (``tmp_path/extra``) and an own
    cache; ``composer.calls`` counts Hydra's own compositions."""
    from hydra._internal.config_loader_impl import ConfigLoaderImpl

    from cpsmc.cli import Composer

    monkeypatch.setenv("CPSMC_COMPOSE_CACHE", str(tmp_path / "cache"))
    (tmp_path / "extra" / "scenario").mkdir(parents=True)
    (tmp_path / "extra" / "scenario" / "mine.yaml").write_text("defaults:\n  - nominal_schema\n  - _self_\n")
    made = Composer({"config_dir": str(tmp_path / "extra")})
    calls = []
    impl = ConfigLoaderImpl._load_configuration_impl

    def counted(self, *args, **kwargs):
        calls.append(args)
        return impl(self, *args, **kwargs)

    monkeypatch.setattr(ConfigLoaderImpl, "_load_configuration_impl", counted)
    made.calls = calls
    yield made
    made.close()


def test_the_output_directory_is_put_back_and_nothing_else_changes(composer, tmp_path):
    from omegaconf import OmegaConf

    a = composer.compose(["scenario=mine", "hydra.sweep.dir=/tmp/a"], multirun=True)
    b = composer.compose(["scenario=mine", "hydra.sweep.dir='/tmp/b c'"], multirun=True)
    assert len(composer.calls) == 1  # the second from the kept one
    assert b.hydra.sweep.dir == "/tmp/b c" and list(b.hydra.overrides.hydra) == ["hydra.sweep.dir='/tmp/b c'"]
    a.hydra.sweep.dir, a.hydra.overrides.hydra[0] = b.hydra.sweep.dir, b.hydra.overrides.hydra[0]
    assert OmegaConf.to_yaml(a) == OmegaConf.to_yaml(b)
    assert OmegaConf.get_type(b, "controller") is OmegaConf.get_type(a, "controller")  # the schema class itself


def test_an_edited_yaml_a_new_schema_and_an_env_copy_value_each_compose_afresh(composer, tmp_path, monkeypatch):
    from hydra.core.config_store import ConfigStore

    mine = tmp_path / "extra" / "scenario" / "mine.yaml"
    overrides = ["scenario=mine", "hydra.job.env_copy=[CPSMC_TEST_COPY]"]
    monkeypatch.setenv("CPSMC_TEST_COPY", "one")
    assert composer.compose(overrides).scenario.name == "nominal"
    composer.compose(overrides)
    assert len(composer.calls) == 1
    mine.write_text(mine.read_text() + "name: mine\n")  # a changed file (size and mtime)
    assert composer.compose(overrides).scenario.name == "mine"
    assert len(composer.calls) == 2
    ConfigStore.instance().store(group="cpsmc_test_only", name="extra", node={"a": 1})
    try:
        composer.compose(overrides)
        assert len(composer.calls) == 3
    finally:
        del ConfigStore.instance().repo["cpsmc_test_only"]
    composer.compose(overrides)  # the store as it was: the entry of the edited file again
    assert len(composer.calls) == 4  # (the new-schema composition replaced it)
    monkeypatch.setenv("CPSMC_TEST_COPY", "two")
    assert composer.compose(overrides).hydra.job.env_set.CPSMC_TEST_COPY == "two"
    assert len(composer.calls) == 5


def test_off_and_uncacheable_compose_as_usual(composer, monkeypatch, tmp_path):
    monkeypatch.setenv("CPSMC_COMPOSE_CACHE", "0")
    composer.compose(["scenario=mine"])
    composer.compose(["scenario=mine"])
    assert len(composer.calls) == 2
    monkeypatch.setattr(compose_cache, "_config_store_fingerprint", lambda: None)  # a schema that does not pickle
    monkeypatch.setenv("CPSMC_COMPOSE_CACHE", str(tmp_path / "cache"))
    composer.compose(["scenario=mine"])
    composer.compose(["scenario=mine"])
    assert len(composer.calls) == 4


def test_a_composition_error_is_hydras_own_message(composer):
    with pytest.raises(Exception, match="no_such_scenario"):
        composer.compose(["scenario=no_such_scenario", "hydra.sweep.dir=/tmp/x"], multirun=True)


def test_the_least_recently_used_entries_go_beyond_the_limit(tmp_path, monkeypatch):
    monkeypatch.setattr(compose_cache, "MAX_ENTRIES", 3)
    monkeypatch.setattr(compose_cache, "_pruned", False)
    for i in range(5):
        entry = tmp_path / f"{i}.pkl"
        entry.write_bytes(b"")
        os.utime(entry, ns=(i * 10**9, i * 10**9))
    compose_cache._prune(tmp_path)
    assert sorted(p.name for p in tmp_path.glob("*.pkl")) == ["2.pkl", "3.pkl", "4.pkl"]


def test_each_command_gets_its_own_timestamped_directory(composer):
    """Hydra's composition resolves ${now:} (the default output directories);
    a kept composition must not keep that time, or a second command would
    write into the first one's directory."""
    from omegaconf import OmegaConf

    first = OmegaConf.select(composer.compose(["scenario=mine"], multirun=True), "hydra.sweep.dir")
    time.sleep(1.1)  # the directory's name has whole seconds
    second = OmegaConf.select(composer.compose(["scenario=mine"], multirun=True), "hydra.sweep.dir")
    assert len(composer.calls) == 1 and first != second
