"""A remembered composition is what composing again gives (cpsmc.config.composition_memo):
its key covers every file and ConfigStore node Hydra reads, whatever their size and mtime."""

import dataclasses
import os
import re
import shutil

import pytest
from hydra import compose as hydra_compose
from hydra import initialize_config_dir
from hydra.core.config_store import ConfigStore
from omegaconf import OmegaConf

from cpsmc.config.compose import CONF_DIR, compose, register
from cpsmc.config.composition_memo import CompositionMemo


@pytest.fixture
def conf(tmp_path):
    """A private copy of the project's configs, for a memo of its own."""
    register()
    copy = tmp_path / "conf"
    shutil.copytree(CONF_DIR, copy)
    return copy


def composed(memo, conf, overrides):
    """(the memo's composition, whether it came from memory)."""
    hits = memo.hits
    with initialize_config_dir(config_dir=str(conf), version_base="1.3"):
        cfg = memo.compose("config", overrides, lambda: hydra_compose(
            config_name="config", overrides=overrides, return_hydra_config=True))
    return cfg, memo.hits > hits


def fresh(conf, overrides):
    with initialize_config_dir(config_dir=str(conf), version_base="1.3"):
        return hydra_compose(config_name="config", overrides=overrides)


@pytest.mark.parametrize("overrides", [[], ["controller=asta", "scenario=uncertainty"], ["hal=can"],
                                       ["experiment=montecarlo", "montecarlo.n=7"]])
def test_a_remembered_composition_is_hydras_and_a_copy(conf, overrides):
    memo = CompositionMemo()
    first, hit1 = composed(memo, conf, overrides)
    first.seed = 99  # the composition it remembered is not this one
    second, hit2 = composed(memo, conf, overrides)
    assert (hit1, hit2) == (False, True) and second.seed != 99
    first.seed = fresh(conf, overrides).seed
    expected = fresh(conf, overrides)
    for cfg in (first, second):
        assert OmegaConf.to_yaml(cfg) == OmegaConf.to_yaml(expected)
        assert OmegaConf.is_struct(cfg) == OmegaConf.is_struct(expected) and "hydra" not in cfg
    second.duration = 123.0  # a caller's change stays its own
    third, hit3 = composed(memo, conf, overrides)
    assert hit3 and third.duration == expected.duration and third is not second


def test_an_edit_that_keeps_size_and_mtime_is_composed_again(conf):
    memo = CompositionMemo()
    overrides = ["plant=pymunk", "controller=asta"]  # conf/gains/asta_pymunk.yaml
    path = conf / "gains" / "asta_pymunk.yaml"
    before, _ = composed(memo, conf, overrides)
    text = path.read_text()
    # the first gain written with a last digit below 9: that digit + 1 keeps the file's size
    match = re.search(r"^(\w+): (\d+\.\d*[0-8])$", text, re.M)
    key, value = match.group(1), match.group(2)
    edited = text[:match.start(2)] + value[:-1] + str(int(value[-1]) + 1) + text[match.end(2):]
    stat = path.stat()
    path.write_text(edited)
    os.utime(path, ns=(stat.st_atime_ns, stat.st_mtime_ns))  # as cp -p, tar or rsync -t leave it
    assert path.stat().st_size == stat.st_size and path.stat().st_mtime_ns == stat.st_mtime_ns
    after, hit = composed(memo, conf, overrides)
    assert not hit and after.controller[key] == pytest.approx(before.controller[key] + 10.0 ** -len(value.split(".")[1]))


def test_a_file_changed_while_hydra_composes_is_not_remembered(conf):
    memo = CompositionMemo()
    overrides = ["plant=pymunk", "controller=asta"]
    path = conf / "gains" / "asta_pymunk.yaml"
    original = path.read_text()

    def edited_meanwhile():  # the edit lands after the memo's key was taken, before Hydra reads the file
        path.write_text(re.sub(r"^Ts: .*$", "Ts: 0.02", original, flags=re.M))
        return hydra_compose(config_name="config", overrides=overrides, return_hydra_config=True)

    with initialize_config_dir(config_dir=str(conf), version_base="1.3"):
        assert memo.compose("config", overrides, edited_meanwhile).controller.Ts == 0.02
    path.write_text(original)  # back as the key saw it: the edited composition must not come back
    cfg, hit = composed(memo, conf, overrides)
    assert not hit and cfg.controller.Ts == fresh(conf, overrides).controller.Ts != 0.02


def test_a_config_added_or_removed_is_seen(conf):
    """conf/gains/<controller>_<plant>.yaml is an optional default: asta on ode has none."""
    memo = CompositionMemo()
    gains = conf / "gains" / "asta_ode.yaml"
    assert not gains.exists()
    before, _ = composed(memo, conf, ["controller=asta"])
    gains.write_text(f"Ts: {before.controller.Ts * 2}\n")
    added, hit = composed(memo, conf, ["controller=asta"])
    assert not hit and added.controller.Ts == before.controller.Ts * 2
    gains.unlink()
    removed, hit = composed(memo, conf, ["controller=asta"])
    assert hit and removed.controller.Ts == before.controller.Ts  # the first composition again


def test_a_node_stored_anew_is_another_key_even_of_the_same_name(conf):
    memo = CompositionMemo()
    store = ConfigStore.instance()
    composed(memo, conf, [])
    assert composed(memo, conf, [])[1]
    try:
        for _ in range(2):  # a notebook cell run twice: a class of the same name and fields
            @dataclasses.dataclass
            class Probe:
                a: int = 1

            store.store(group="cpsmc_test_probe", name="probe", node=Probe)
            assert not composed(memo, conf, [])[1]
            assert composed(memo, conf, [])[1]
    finally:
        del store.repo["cpsmc_test_probe"]


def test_a_node_or_a_schema_s_default_changed_in_place_is_composed_again(conf, monkeypatch):
    from cpsmc.config.compose import MonteCarloConfig

    memo = CompositionMemo()
    store = ConfigStore.instance()
    store.store(group="cpsmc_test_probe", name="probe", node={"a": 1})
    try:
        composed(memo, conf, [])
        store.repo["cpsmc_test_probe"]["probe.yaml"].node.a = 2
        assert not composed(memo, conf, [])[1]
    finally:
        del store.repo["cpsmc_test_probe"]
    overrides = ["experiment=montecarlo"]
    shards = composed(memo, conf, overrides)[0].montecarlo.shards
    field = MonteCarloConfig.__dataclass_fields__["shards"]
    monkeypatch.setattr(field, "default", shards + 6)  # read when OmegaConf merges the Optional node
    cfg, hit = composed(memo, conf, overrides)
    assert not hit and cfg.montecarlo.shards == fresh(conf, overrides).montecarlo.shards == shards + 6


@pytest.mark.parametrize("overrides", [
    ["+x=shuffle([1,2,3])"],                                         # drawn at random
    ["hydra.searchpath=[file://{extra}]"],                           # a source the key did not read
    ["hydra.searchpath=[file://{extra}]", "hydra.searchpath=[]"],    # Hydra searches the first one
    ["gains@controller=${{oc.env:CPSMC_TEST_GAINS}}"],               # resolved while composing
])
def test_what_the_key_cannot_cover_is_never_remembered(conf, overrides, monkeypatch):
    monkeypatch.setenv("CPSMC_TEST_GAINS", "asta_pymunk")
    memo = CompositionMemo()
    overrides = [o.format(extra=conf.parent) for o in overrides]
    composed(memo, conf, overrides)
    cfg, hit = composed(memo, conf, overrides)
    assert not hit and "hydra" not in cfg


@pytest.mark.parametrize("where", ["file", "store"])
def test_a_resolver_in_a_config_s_defaults_list_is_never_remembered(conf, monkeypatch, where):
    defaults = [{"override /scenario": "${oc.env:CPSMC_TEST_SCENARIO}"}]
    store = ConfigStore.instance()
    if where == "file":
        (conf / "experiment" / "by_env.yaml").write_text(
            "# @package _global_\ndefaults:\n  - override /scenario: ${oc.env:CPSMC_TEST_SCENARIO}\n")
    else:
        store.store(group="experiment", name="by_env", package="_global_", node={"defaults": defaults})
    memo = CompositionMemo()
    try:
        for scenario in ("uncertainty", "disturbance"):
            monkeypatch.setenv("CPSMC_TEST_SCENARIO", scenario)
            cfg, hit = composed(memo, conf, ["experiment=by_env"])
            assert not hit and cfg.scenario.name == scenario
    finally:
        if where == "store":
            del store.repo["experiment"]["by_env.yaml"]


def test_the_api_compose_remembers_within_a_process():
    from cpsmc.config import compose as module

    compose(["duration=1.25"])
    hits = module.MEMO.hits
    assert compose(["duration=1.25"]).duration == 1.25 and module.MEMO.hits == hits + 1


def test_a_file_name_that_is_no_utf8_is_keyed_and_a_key_that_cannot_be_made_is_no_error(conf, monkeypatch):
    """A search-path directory may hold any file name the file system does
    (an editor's backup, a download): it is part of the key as its bytes, and
    its edits are seen. Whatever else keeps the key from being made, Hydra
    composes as without a memo: never an error of the memo's own."""
    from cpsmc.config import composition_memo

    odd = conf / os.fsdecode(b"notes-\xff.txt")
    odd.write_bytes(b"one")
    memo = CompositionMemo()
    assert [composed(memo, conf, ["seed=3"])[1] for _ in range(2)] == [False, True]
    odd.write_bytes(b"two")
    assert composed(memo, conf, ["seed=3"])[1] is False

    def undigestible(path):
        raise RuntimeError(f"{path}: cannot be digested")

    monkeypatch.setattr(composition_memo, "_source_digest", undigestible)
    for _ in range(2):
        cfg, hit = composed(memo, conf, ["seed=4"])
        assert not hit and OmegaConf.to_yaml(cfg) == OmegaConf.to_yaml(fresh(conf, ["seed=4"]))
