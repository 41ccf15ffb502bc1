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
    second, hit2 = composed(memo, conf, overrides)
    assert (hit1, hit2) == (False, True)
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


def test_a_config_added_or_removed_is_seen(conf):
    memo = CompositionMemo()
    new = conf / "scenario" / "calm.yaml"
    with pytest.raises(Exception, match="calm"):
        composed(memo, conf, ["scenario=calm"])
    shutil.copy(conf / "scenario" / "nominal.yaml", new)
    composed(memo, conf, ["scenario=calm"])
    _, hit = composed(memo, conf, ["scenario=calm"])
    assert hit
    new.unlink()
    with pytest.raises(Exception, match="calm"):
        composed(memo, conf, ["scenario=calm"])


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


@pytest.mark.parametrize("overrides", [["+x=shuffle([1,2,3])"], ["hydra.searchpath=[file://{extra}]"]])
def test_random_draws_and_other_search_paths_are_never_remembered(conf, overrides):
    memo = CompositionMemo()
    overrides = [o.format(extra=conf.parent) for o in overrides]
    composed(memo, conf, overrides)
    cfg, hit = composed(memo, conf, overrides)
    assert not hit and "hydra" not in cfg


def test_the_api_compose_remembers_within_a_process():
    from cpsmc.config import compose as module

    compose(["duration=1.25"])
    hits = module.MEMO.hits
    assert compose(["duration=1.25"]).duration == 1.25 and module.MEMO.hits == hits + 1
