"""The config is typed once (cpsmc.config.typed): what Hydra's structured configs
would make, one-line refusals on the way, and nothing past build reads a config dict."""

import collections.abc
import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Dict, List, Optional

import pytest
from omegaconf import OmegaConf

from cpsmc.app.prepare import prepare
from cpsmc.common.errors import ConfigError
from cpsmc.config import compose as schemas
from cpsmc.config.build import build
from cpsmc.config.compose import compose
from cpsmc.config.typed import to_dict, typed_config, typed_section
from cpsmc.plants import PLANTS
from tests.test_control_loop import AT_100HZ
from tests.wallclock import once_more_after_a_stall

ROOT = Path(__file__).resolve().parent.parent
OVERRIDES = ([], ["plant=pymunk"], ["hal=can"], ["experiment=montecarlo"], ["controller=lqr"],
             ["scenario=disturbance", "hal.sensors=realistic", "hal/fault=sensor_silent"],
             ["scenario=uncertainty", "+scenario.events=[{kind: force_pulse, start_s: 1.0}]"])


@pytest.mark.parametrize("overrides", OVERRIDES, ids=" ".join)
def test_the_typed_config_is_what_hydra_s_structured_configs_make_from_the_composition_or_its_file(overrides):
    cfg = compose(overrides)
    config = typed_config(cfg)
    assert config == OmegaConf.to_object(cfg)  # (cpsmc.compose leaves Hydra's own node out)
    assert typed_config(to_dict(cfg)) == config  # a saved config.yaml reads as the same objects
    assert type(config.plant) is PLANTS.get(config.plant.backend).Config
    assert type(config.hal) is schemas.cart_schemas()[config.hal.name]
    assert type(config.controller) is schemas.controller_schema(config.controller.name)
    assert type(config.scenario) is schemas.SCENARIO_SCHEMAS[config.scenario.name]
    assert isinstance(config.hal.sensor, schemas.SensorConfig) and isinstance(config.metrics, schemas.MetricsConfig)
    assert config.montecarlo is None or isinstance(config.montecarlo.theta0, schemas.DistConfig)


def _plain(*overrides, change=None) -> dict:
    plain = to_dict(compose(list(overrides)))
    change(plain)
    return plain


@pytest.mark.parametrize("change, line", [
    (lambda c: c["hal"]["sensor"].update(typo=1), "hal.sensor.typo: unknown key"),
    (lambda c: c.update(typo=1), "typo: unknown key"),
    (lambda c: c["plant"].pop("dt"), "plant.dt: missing (deleted with ~plant.dt?); the run needs it"),
    (lambda c: c["metrics"].pop("y_limit"), "metrics.y_limit: missing (deleted with ~metrics.y_limit?)"),
    (lambda c: c.pop("seed"), "seed: missing (deleted with ~seed?); the run needs it"),
    (lambda c: c.update(montecarlo=3), "montecarlo: must be a mapping of its keys, got 3"),
    (lambda c: c["controller"].update(name="nosuch"), "controller.name: must be one of"),
    (lambda c: c["hal"].update(name="nosuch"), "hal.name: must be one of"),
    (lambda c: c.update(plant=None), "plant: no option chosen"),
    (lambda c: c.update(objective=None), "objective: must be a mapping of its keys, got None"),
    (lambda c: c["hal"].update(realtime=None), "hal.realtime: must be a mapping of its keys, got None"),
    (lambda c: c["hal"].update(sensor=5), "hal.sensor: must be a mapping of its keys, got 5"),
])
def test_a_saved_config_that_no_schema_fits_is_refused_in_one_line_naming_the_key(change, line):
    with pytest.raises(ConfigError) as exc:
        typed_config(_plain(change=change))
    assert str(exc.value).startswith(line) and "\n" not in str(exc.value), str(exc.value)


def test_a_monte_carlo_distribution_is_a_section_too():
    with pytest.raises(ConfigError, match=r"^montecarlo\.m_factor\.typo: unknown key$"):
        typed_config(_plain("experiment=montecarlo", change=lambda c: c["montecarlo"]["m_factor"].update(typo=1)))


@dataclasses.dataclass
class Inner:
    a: int = 1


@dataclasses.dataclass
class PluginSchema:
    """The annotations a plug-in's schema may use for nested sections."""

    sub: Inner | None = None
    items: List[Inner] = dataclasses.field(default_factory=list)
    maybe: Optional[List[Inner]] = None
    table: Dict[str, float] = dataclasses.field(default_factory=dict)
    named: Dict[str, Inner] = dataclasses.field(default_factory=dict)
    optional_default: Optional[Inner] = dataclasses.field(default_factory=Inner)


@dataclasses.dataclass
class ForwardSchema:
    """Forward references in annotations that are not strings (no postponed annotations)."""

    items: List["Inner"] = dataclasses.field(default_factory=list)
    sub: Optional["Inner"] = None


def test_a_plug_in_s_nested_sections_are_typed_as_omegaconf_types_them():
    node = {"sub": {"a": 2}, "items": [{"a": 3}], "maybe": [{"a": 4}, {"a": 5}], "table": {"k": 1.0},
            "named": {"x": {"a": 6}}, "optional_default": None}
    typed = typed_section("hal", node, PluginSchema)
    assert typed == OmegaConf.to_object(OmegaConf.merge(OmegaConf.structured(PluginSchema), node))
    assert typed.sub == Inner(2) and typed.maybe[1] == Inner(5) and typed.table == {"k": 1.0}
    assert typed.named == {"x": Inner(6)} and typed.optional_default is None
    for change, line in (({"items": [{"a": 3, "b": 1}]}, r"^hal\.items\[0\]\.b: unknown key$"),
                         ({"named": {"x": {"b": 1, "a": 1}}}, r"^hal\.named\.x\.b: unknown key$")):
        with pytest.raises(ConfigError, match=line):
            typed_section("hal", {**node, **change}, PluginSchema)
    forward = {"items": [{"a": 3}], "sub": {"a": 4}}
    assert typed_section("hal", forward, ForwardSchema) == ForwardSchema([Inner(3)], Inner(4))
    with pytest.raises(ConfigError, match=r"^hal\.sub\.zz: unknown key$"):
        typed_section("hal", {**forward, "sub": {"a": 4, "zz": 1}}, ForwardSchema)


class SealedDocument(collections.abc.Mapping):
    """A resolved config that fails on any read: what the run path must not need."""

    def __init__(self, plain):
        self._plain = plain

    def __getitem__(self, key):
        raise AssertionError(f"the run read {key!r} from the config document, not the typed config")

    def __iter__(self):
        raise AssertionError("the run iterated the config document, not the typed config")

    def __len__(self):
        return len(self._plain)


@pytest.mark.parametrize("overrides", [["duration=0.5"], ["duration=0.5", "engine=loop", "hal.sensors=realistic"],
                                       ["plant=pymunk", "duration=0.2"],
                                       ["hal=can", *AT_100HZ, "duration=0.3", "hal.virtual_cart_process=false"]],
                         ids=" ".join)
def test_past_build_a_run_reads_only_the_typed_config(overrides):
    def run(attempt):
        exp = build(compose(overrides))
        exp.resolved = SealedDocument(exp.resolved)
        return exp.run().metrics

    # (the hal=can run is on the wall clock: one the machine stalled may stop on stale data, and runs once more)
    metrics = once_more_after_a_stall(run, good=lambda m: m["status"] == "ok", loop=lambda m: m.get("loop"))
    assert metrics["status"] == "ok", metrics.get("abort_reason")


def test_a_monte_carlo_reads_only_the_typed_config(tmp_path):
    from cpsmc.studies.montecarlo import run_montecarlo

    exp = prepare(compose(["experiment=montecarlo", "montecarlo.n=8", "duration=0.5"]))
    exp.resolved = SealedDocument(exp.resolved)
    summary = run_montecarlo(exp, tmp_path, progress=False)
    assert [row["controller"] for row in summary["montecarlo"]] == ["fosmc", "sta", "asta"]


TYPED_CART = """
import dataclasses, json, sys
import cpsmc
from cpsmc.config.compose import Config
from fakecart import FakeCart, FakeCartConfig

seen = {}

@dataclasses.dataclass
class TypedCartConfig(FakeCartConfig):
    name: str = "typedcart"

class TypedCart(FakeCart):
    name = "typedcart"
    Config = TypedCartConfig

    @classmethod
    def check_config(cls, config, Ts):
        seen["check_config"] = [type(config) is Config, type(config.hal) is TypedCartConfig, Ts]

    @classmethod
    def from_config(cls, hal_config, exp):
        seen["from_config"] = type(hal_config) is TypedCartConfig
        return super().from_config(hal_config, exp)

cpsmc.register_cart(TypedCart)
result = cpsmc.run(overrides=sys.argv[1:])
print(json.dumps({"status": result.metrics["status"], **seen}))
"""


def test_a_cart_plug_in_gets_its_own_config_object_and_the_typed_config(tmp_path):
    """In a process of its own: a registered cart stays in Hydra's ConfigStore."""
    env = {**os.environ, "PYTHONPATH": f"{ROOT / 'tests'}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}
    proc = subprocess.run([sys.executable, "-c", TYPED_CART, "hal=typedcart", *AT_100HZ, "duration=0.3"],
                          cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout.splitlines()[-1]) == {"status": "ok", "check_config": [True, True, 0.01],
                                                        "from_config": True}
