"""The Python API (docstring examples included), plain-Python laws, and the
package's import graph."""

import ast
import dataclasses
import doctest
import importlib
import json
import math
import os
import re
from pathlib import Path

import numpy as np
import pytest

from cpsmc.common.errors import ConfigError
import cpsmc

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.parametrize("module", ["cpsmc", "cpsmc.app.api", "cpsmc.controllers", "cpsmc.gym.cartpole"])
def test_docstring_examples_run(module):
    result = doctest.testmod(importlib.import_module(module), optionflags=doctest.ELLIPSIS)
    assert result.attempted > 0 and result.failed == 0


def test_all_lists_the_api_and_every_name_resolves():
    for name in cpsmc.__all__:
        assert getattr(cpsmc, name) is not None


def test_run_composes_like_the_cli_and_saves_the_same_files(tmp_path):
    with pytest.warns(UserWarning, match="never happens"):  # (the mass change is at 3 s)
        r = cpsmc.run("asta", "uncertainty", duration=1.0, overrides={"plant.model": "upright"})
    assert r.config["plant"]["model"] == "upright" and r.config["scenario"]["name"] == "uncertainty"
    t = r.trajectory["t"]
    assert t[0] == 0.0 and t[-1] == pytest.approx(1.0) and np.all(np.diff(t) > 0)
    frame = r.trajectory.to_pandas()
    assert list(frame.columns[:4]) == ["theta", "dtheta", "y", "dy"] and frame.index.name == "t"
    out = r.save(tmp_path / "run")
    with pytest.raises(FileExistsError, match="already holds a finished run"):
        r.save(out)
    assert r.save(out, overwrite=True) == out
    saved = json.loads((out / "metrics.json").read_text())
    assert saved["ise"] == r.metrics["ise"] and saved["status"] == "ok"
    from cpsmc.analysis.report import load_trajectory

    series = load_trajectory(out)
    np.testing.assert_allclose(series["state.theta"], r.trajectory["theta"], rtol=1e-9)
    np.testing.assert_allclose(series["control.alpha"], r.trajectory["alpha"], rtol=1e-9)
    # Saved over another run's directory (a command line's, .hydra/ and all): load_sweep
    # reads this run's config, not the old one's.
    (out / ".hydra" / "hydra.yaml").write_text("hydra: {job: {num: 7}}\n")
    (out / ".hydra" / "config.yaml").write_text("controller: {name: sta}\nduration: 8.0\n")
    r.save(out, overwrite=True)
    frame = cpsmc.load_sweep(tmp_path, all_config=True)
    assert list(frame["config.controller.name"]) == ["asta"] and list(frame["config.duration"]) == [1.0]
    assert not (out / ".hydra" / "hydra.yaml").exists()


def test_run_refuses_a_bad_value_in_one_line():
    with pytest.raises(ConfigError, match=r"^plant\.m: must be a finite number > 0"):
        cpsmc.run(overrides=["plant.m=-1"])
    with pytest.raises(ConfigError, match=r"^controller: no option 'nosuch'"):
        cpsmc.run("nosuch")
    for deleted in ("duration", "log", "seed"):  # a key the run needs, deleted with ~ (a schema node refuses it)
        with pytest.raises(ConfigError, match=rf"^{deleted}: missing \(deleted with ~{deleted}\?\)"):
            cpsmc.run(overrides=[f"~{deleted}"])
    with pytest.raises(ConfigError, match=r"^live: the live view is served by the command line"):
        cpsmc.run(overrides=["live=true"])  # (it would serve nothing, silently)


def test_compose_takes_the_command_line_s_overrides_and_says_its_errors_in_one_line():
    assert cpsmc.compose("hal=can").hal.name == "can"  # one override, not its characters
    for overrides, said in ((["hal=nosuch"], "hal: no option 'nosuch' (available: can, sim)"),
                            (["plant.m=abc"], "plant.m: Value 'abc' of type 'str' could not be converted")):
        with pytest.raises(ConfigError) as caught:
            cpsmc.compose(overrides)
        assert str(caught.value).startswith(said) and "\n" not in str(caught.value)


def test_simulate_runs_objects_built_by_hand():
    from cpsmc.controllers import FOSMC
    from cpsmc.core.model import CartPoleModel
    from cpsmc.core.scenarios import ForcePulse, Scenario
    from cpsmc.core.surface import sliding_surface

    model = CartPoleModel(convention="paper")
    ctrl = FOSMC(sliding_surface(model, [1.0, 3.2, 8.2]), Ts=1e-4)
    scenario = Scenario("two pulses", (ForcePulse(start_s=0.5, amplitude_N=5), ForcePulse(start_s=0.7, amplitude_N=-5)))
    r = cpsmc.simulate(model, ctrl, scenario, duration=1.0)
    f = r.trajectory["f_ext"]
    assert r.metrics["status"] == "ok" and f.max() == 5.0 and f.min() == -5.0


@dataclasses.dataclass
class _PGains:
    k: float = 20.0
    d: float = 4.0


class PlainPD(cpsmc.Controller):
    """A plain-Python state-feedback law (no numba): u = k θ + d θ̇."""

    Gains = _PGains

    @staticmethod
    def law(gains, state, x, Ts):
        return gains.k * x[0] + gains.d * x[1]


def test_a_plain_python_law_runs_in_the_loop_engine_and_fused_says_why_not():
    cpsmc.register_controller(PlainPD, "plain_pd")
    r = cpsmc.run("plain_pd", duration=1.0, overrides=["plant.dt=1e-3"])
    assert r.metrics["status"] in ("ok", "fell")  # it ran, through the Python loop engine
    with pytest.raises(ValueError, match="plain_pd's law is plain Python, not numba-compiled"):
        cpsmc.run("plain_pd", duration=1.0, overrides=["plant.dt=1e-3", "engine=fused"])


def test_a_class_that_breaks_the_contract_is_refused_in_one_line():
    class NoGains(cpsmc.SlidingModeController):
        @staticmethod
        def law(gains, state, sigma, Ts):
            return 0.0

    with pytest.raises(TypeError, match="declares its Gains"):
        cpsmc.register_controller(NoGains)

    @dataclasses.dataclass
    class G:
        k: float = 1.0

    class ThreeArgs(cpsmc.SlidingModeController):
        Gains = G

        @staticmethod
        def law(gains, sigma, Ts):
            return 0.0

    with pytest.raises(TypeError, match=r"law\(gains, state, sigma, Ts\)"):
        cpsmc.register_controller(ThreeArgs)


def _imports(path: Path) -> set[str]:
    """cpsmc modules imported at module level (not inside functions)."""
    tree = ast.parse(path.read_text())
    out = set()
    for node in tree.body:
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("cpsmc") and node.level == 0:
            out.add(node.module)
            out.update(f"{node.module}.{a.name}" for a in node.names)
        elif isinstance(node, ast.Import):
            out.update(a.name for a in node.names if a.name.startswith("cpsmc"))
    return out


def test_no_import_cycles_in_the_package():
    modules = {}
    for path in (ROOT / "cpsmc").rglob("*.py"):
        rel = path.relative_to(ROOT).with_suffix("")
        parts = list(rel.parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        modules[".".join(parts)] = path
    graph = {m: {i for i in _imports(p) if i in modules and i != m} for m, p in modules.items()}
    # The package __init__ files import their submodules: a submodule importing
    # its own package is not a cycle of the code's logic. Drop those edges.
    graph = {m: {i for i in deps if not m.startswith(i + ".")} for m, deps in graph.items()}
    state: dict[str, int] = {}

    def visit(m, stack):
        state[m] = 1
        for dep in graph[m]:
            if state.get(dep) == 1:
                raise AssertionError("import cycle: " + " -> ".join(stack[stack.index(dep):] + [dep]))
            if dep not in state:
                visit(dep, stack + [dep])
        state[m] = 2

    for m in graph:
        if m not in state:
            visit(m, [m])


@dataclasses.dataclass
class _RelayGains:
    h: float = 1.0


class CachedRelay(cpsmc.SlidingModeController):
    """A compiled relay law for the cache tests."""

    Gains = _RelayGains

    @staticmethod
    @__import__("numba").njit
    def law(gains, state, sigma, Ts):
        return -gains.h if sigma > 0 else gains.h


def test_kernels_are_compiled_in_memory_when_the_cache_directory_is_unusable(monkeypatch):
    from cpsmc.numerics import lawkernels
    monkeypatch.setenv("CPSMC_CACHE_DIR", "/dev/null/cpsmc")  # below a file: mkdir fails
    with pytest.warns(UserWarning, match="not cached on disk"):
        k = lawkernels.kernels_for(CachedRelay, ("h",), 0)
    assert k.compiled and k.module.__name__ == "cpsmc_law_CachedRelay"


@dataclasses.dataclass
class _ShippedGains:
    h: float = 1.0


class ShipsPlantGains(cpsmc.SlidingModeController):
    """A plug-in that ships its own default gains for the rigid-body cart."""

    Gains = _ShippedGains
    plant_gains = {"pymunk": {"h": 2.5, "Ts": 0.01}}

    @staticmethod
    @__import__("numba").njit
    def law(gains, state, sigma, Ts):
        return -gains.h * (1.0 if sigma > 0 else -1.0)


def test_a_plugin_ships_default_gains_per_plant_and_monte_carlo_runs_it(tmp_path):
    cpsmc.register_controller(ShipsPlantGains, "ships_gains")
    assert cpsmc.compose(["controller=ships_gains"]).controller.h == 1.0
    on_cart = cpsmc.compose(["controller=ships_gains", "plant=pymunk"]).controller
    assert on_cart.h == 2.5 and on_cart.Ts == 0.01
    from cpsmc.config.compose import controller_config

    assert controller_config("ships_gains", "pymunk", {})["h"] == 2.5
    from cpsmc.app.prepare import prepare
    from cpsmc.studies.montecarlo import run_montecarlo

    exp = prepare(cpsmc.compose(["experiment=montecarlo", "montecarlo.n=8", "duration=1",
                                 "montecarlo.controllers=[ships_gains,asta]"]))
    summary = run_montecarlo(exp, tmp_path, progress=False)
    assert [row["controller"] for row in summary["montecarlo"]] == ["ships_gains", "asta"]


def test_load_sweep_gives_one_row_per_job_with_metrics_and_the_varied_config(tmp_path):
    from tests.test_cli import run_cli

    sweep = tmp_path / "sweep"
    proc = run_cli("-m", "controller=fosmc,sta", "scenario.amplitude_N=2,4", "scenario=disturbance",
                   "duration=0.5", f"hydra.sweep.dir={sweep}", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    frame = cpsmc.load_sweep(sweep)
    assert len(frame) == 4 and set(frame["status"]) == {"ok"}
    assert sorted(frame["config.controller.name"]) == ["fosmc", "fosmc", "sta", "sta"]
    assert sorted(frame["config.scenario.amplitude_N"]) == [2.0, 2.0, 4.0, 4.0]
    assert "config.plant.m" not in frame.columns  # the same in every job
    assert frame["ise"].notna().all() and all(Path(p).name == "run.mcap" for p in frame["log"])
    assert "config.plant.m" in cpsmc.load_sweep(sweep, all_config=True).columns
    header = (sweep / "table.csv").read_text().splitlines()[0].split(",")
    assert "controller.name" in header and "scenario.amplitude_N" in header  # table.csv has them too


def test_a_can_config_run_from_python_drives_the_cart_as_the_command_line_does(request):
    """``hal=can`` from Python (built then run, or cpsmc.run) drives the
    virtual CAN cart in wall-clock time and returns the loop's statistics;
    it never silently simulates."""
    from cpsmc.config.build import build
    from cpsmc.config.compose import compose
    from tests.wallclock import once_more_after_a_stall

    channel = f"api-{request.node.name}-{os.getpid()}"

    def both(attempt):
        built = build(compose(["hal=can", "duration=0.5", f"hal.can.channel={channel}-{attempt}"])).run()
        api = cpsmc.run("asta", duration=0.5, hal="can", overrides={"hal.can.channel": f"{channel}-api-{attempt}"})
        return built, api

    built, api = once_more_after_a_stall(
        both, good=lambda r: all(x.metrics["status"] == "ok" for x in r),
        loop=lambda r: next((x.metrics["loop"] for x in r if x.metrics["status"] != "ok"), r[0].metrics["loop"]))
    for metrics in (built.metrics, api.metrics):
        loop = metrics["loop"]
        assert metrics["status"] == "ok", metrics
        assert metrics["metrics_source"] == "estimate (the controller's view over CAN)"
        assert loop["cycles"] + loop["skipped_periods"] == 50
        assert "rejected_frames" in metrics["cart"]  # the run's own virtual cart served the session
    assert built.loop is not None and len(api.trajectory["t"]) == api.metrics["loop"]["cycles"]


def test_the_api_refuses_a_key_given_twice_and_takes_numpy_values():
    with pytest.raises(ConfigError, match=r"^duration: given twice"):
        cpsmc.run(duration=0.1, overrides={"duration": 0.2})
    with pytest.raises(ConfigError, match=r"^controller: given twice"):
        cpsmc.run("asta", overrides=["controller=sta"], duration=0.1)
    with pytest.raises(ConfigError, match=r"^overrides: each one a 'key=value' string, got 1"):
        cpsmc.run("sta", overrides=["duration=0.1", 1])
    with pytest.raises(ConfigError, match=r"^duration: given twice"):
        cpsmc.run(duration=0.1, overrides=[" duration=0.2"])
    r = cpsmc.run("sta", duration=0.1, x0=np.array([0.05, 0.0, 0.0, 0.0]), seed=np.int64(3))
    assert r.config["x0"] == [0.05, 0.0, 0.0, 0.0] and r.config["seed"] == 3
    assert r.metrics["status"] == "ok"


def test_simulate_names_the_argument_of_the_wrong_kind():
    from cpsmc.core.model import CartPoleModel

    with pytest.raises(TypeError, match=r"^model: a cpsmc.core.model.CartPoleModel, got str"):
        cpsmc.simulate("x", None)
    with pytest.raises(TypeError, match=r"^controller: a controller instance"):
        cpsmc.simulate(CartPoleModel(), "asta")


@pytest.mark.parametrize("duration,problem", [
    (math.inf, "a finite number > 0"), (math.nan, "a finite number > 0"), (0.0, "a finite number > 0"),
    (-1.0, "a finite number > 0"), ("10", "a finite number > 0"), (True, "a finite number > 0"),
    (1e300, "at most 1e+10 steps of dt")])
def test_simulate_refuses_a_duration_that_is_no_finite_positive_number(duration, problem):
    from cpsmc.controllers import STA
    from cpsmc.core.model import CartPoleModel
    from cpsmc.core.surface import sliding_surface

    model = CartPoleModel(convention="paper")
    sta = STA(sliding_surface(model, [1.0, 3.2, 8.2]), Ts=1e-3, lam=0.5, W=0.5)
    with pytest.raises(ValueError, match=rf"^duration: must be {re.escape(problem)}"):
        cpsmc.simulate(model, sta, duration=duration, dt=1e-3)


def test_a_save_into_a_directory_another_writer_holds_is_refused(tmp_path):
    """Result.save takes the run-directory lock the command line takes: two
    writers into one directory at once, one is refused, nothing interleaves."""
    from cpsmc.io.rundir import claimed

    result = cpsmc.run("sta", duration=0.1)
    out = tmp_path / "run"
    with claimed(out, "hydra.run.dir"):  # a run (or another save) writing there now
        with pytest.raises(ConfigError, match="another run is writing into"):
            result.save(out)
        assert not (out / "metrics.json").exists() and not (out / "run.mcap").exists()
    assert result.save(out) == out and (out / "metrics.json").exists()
    with pytest.raises(FileExistsError, match="already holds a finished run"):
        result.save(out)
    result.save(out, overwrite=True)


def test_a_plugin_that_collides_fails_or_misnames_its_gains_is_told_so(tmp_path, monkeypatch):
    """An entry point named like a built-in is skipped with a warning naming
    both; one whose import fails makes ``controller=<it>`` say why it is
    missing; a gain named like a Hydra key is refused at registration."""
    from cpsmc.controllers import CONTROLLERS
    from tests.conftest import cli_refusal

    dist = tmp_path / "cpsmc_probe-1.0.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: cpsmc-probe\nVersion: 1.0\n")
    (dist / "entry_points.txt").write_text(
        "[cpsmc.controllers]\nasta = cpsmc_probe_laws:Asta\nboom = cpsmc_probe_missing_module:Boom\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setattr(CONTROLLERS, "_loaded", False)
    monkeypatch.setattr(CONTROLLERS, "broken", {})
    with pytest.warns(UserWarning) as caught:
        names = CONTROLLERS.names()
    messages = [str(w.message) for w in caught]
    assert any("'asta' (cpsmc_probe_laws:Asta) not loaded: 'asta' is cpsmc's own controller" in m
               and "cpsmc.controllers.asta.ASTA" in m for m in messages), messages
    assert any("'boom'" in m and "No module named 'cpsmc_probe_missing_module'" in m for m in messages), messages
    assert "boom" not in names and CONTROLLERS.get("asta").__module__ == "cpsmc.controllers.asta"
    proc = cli_refusal("controller=boom", cwd=tmp_path)
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert ("controller: no option 'boom': its plug-in is installed but entry point "
            "cpsmc_probe_missing_module:Boom failed to load: No module named") in proc.stderr, proc.stderr

    @dataclasses.dataclass
    class Gains:
        defaults: float = 1.0

    class Clash(cpsmc.SlidingModeController):
        @staticmethod
        def law(gains, state, sigma, Ts):
            return 0.0

    Clash.Gains = Gains
    with pytest.raises(TypeError, match=r"Clash.Gains.defaults: a gain may not be named like a Hydra key"):
        cpsmc.register_controller(Clash)


def test_a_cart_backend_that_does_not_import_is_skipped_and_one_that_is_no_cart_interface_refused(monkeypatch):
    """A broken cart plug-in never takes a composition down (hal=sim composes, with a
    warning naming it); a class that is not a CartInterface is refused when registered."""
    from cpsmc.config.compose import compose
    from cpsmc.hal import CARTS

    CARTS.names()  # the entry points loaded first, as in any run
    monkeypatch.setitem(CARTS._items, "brokencart", "cpsmc_no_such_module:Cart")
    monkeypatch.setattr(CARTS, "broken", dict(CARTS.broken))  # what this test breaks, undone after it
    with pytest.warns(UserWarning, match="brokencart"):
        cfg = compose(["duration=0.1"])
    assert cfg["hal"]["name"] == "sim"
    with pytest.raises(ValueError, match="brokencart.*failed to load"):
        CARTS.get("brokencart")

    class NotACart:
        name = "notacart"
        Config = object

        @classmethod
        def from_config(cls, hal_cfg, exp):
            return cls()

    with pytest.raises(TypeError, match="subclasses cpsmc.hal.interface.CartInterface"):
        cpsmc.register_cart(NotACart)
    assert "notacart" not in CARTS


def test_an_event_or_a_fault_after_the_run_s_end_is_said_never_to_happen(tmp_path):
    import warnings

    from tests.test_cli import run_cli

    with pytest.warns(UserWarning, match=r"scenario\.events\[0\]: .*never happens"):
        cpsmc.run("asta", "uncertainty", overrides=["duration=1"])  # the mass change is at 3 s
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        cpsmc.run("asta", "uncertainty", overrides=["duration=3.5"])
    proc = run_cli("duration=0.1", "hal.fault.kind=sensor_silent", f"hydra.run.dir={tmp_path / 'run'}", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "warning: hal.fault.start_s: the sensor_silent fault at t = 1 s starts at or after" in proc.stderr


def test_a_save_over_a_run_that_fails_in_its_log_leaves_no_old_metrics(tmp_path, monkeypatch):
    import cpsmc.app.runner as runner

    r = cpsmc.run("asta", duration=0.2)
    out = r.save(tmp_path / "run")
    real = runner.open_recorder

    def failing(*args, **kwargs):
        recorder = real(*args, **kwargs)

        def full(rows):
            raise OSError(28, "No space left on device")

        recorder.write_rows = full
        return recorder

    monkeypatch.setattr(runner, "open_recorder", failing)
    with pytest.raises(OSError, match="No space left"):
        r.save(out, overwrite=True)
    assert not (out / "metrics.json").exists()  # no metrics beside a log they do not describe
