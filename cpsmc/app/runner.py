"""One Hydra job: build → run → record → write ``metrics.json``.

Called by ``experiments/run.py`` inside Hydra's run (or sweep job)
directory. SIGINT and SIGTERM end the run between segments with status
``aborted``: the log is finalised and ``metrics.json`` written.
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Optional

from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from omegaconf import DictConfig, OmegaConf

from cpsmc.app.prepare import montecarlo_controllers, resolved_job
from cpsmc.app.prepare import prepare as build
from cpsmc.common import settings
from cpsmc.common import stopping
from cpsmc.common.errors import ConfigError
from cpsmc.config.explain import one_line
from cpsmc.config.build import Experiment
from cpsmc.config.typed import typed_config
from cpsmc.io.recorder import RunRecorder
from cpsmc.numerics.kernels import NEVER

METRICS_FILE = "metrics.json"
LOG_FILE = "run.mcap"


def write_json_atomic(path: Path, data: dict) -> None:
    """Write JSON to ``path`` through a temporary file and a rename: never half a file."""
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w") as f:
        json.dump(data, f, indent=2, allow_nan=False)
        f.write("\n")
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def scenario_events(exp: Experiment) -> list[tuple[float, str, str]]:
    """The scenario's plant events with their times (s), for the log."""
    dt = exp.settings.dt
    return [(k * dt, kind, detail) for k, kind, detail in exp.plant.events.times if k != NEVER]


def open_recorder(exp: Experiment, path: Path, overrides: list, config_yaml: str, live=None) -> RunRecorder:
    """The run's MCAP log, with every channel this experiment writes (served
    live too when ``live`` is a :class:`cpsmc.io.live.LiveView`)."""
    recorder = RunRecorder(path, config_yaml, overrides, exp.config.seed, events=scenario_events(exp),
                           extra_metadata={"experiment": exp.config.experiment_name},
                           extra_channels=exp.log_channels(), control_state=exp.state_fields(), live=live)
    if exp.cart_class().logs_frames:
        recorder.can_frames()  # every channel exists before the run (and a live viewer sees it)
    return recorder


def note_signal(metrics: dict, name: str) -> None:
    """Record that signal ``name`` arrived: as the abort reason of a run it
    stopped, or as ``signal_after_run`` when the run had already ended (its
    status stands: status and reason never disagree)."""
    if metrics.get("status") == "aborted" and metrics.get("abort_reason") == "stopped":
        metrics["abort_reason"] = f"signal {name}"
    else:
        metrics["signal_after_run"] = name


def say(line: str, stream=None) -> None:
    """Print a line for the user; a terminal that cannot show it (an ASCII
    encoding, a full or closed stdout) never turns a finished run into a
    traceback: the run's files are what count."""
    stream = stream or sys.stdout
    try:
        print(line, file=stream, flush=True)
    except UnicodeEncodeError:
        encoding = getattr(stream, "encoding", None) or "ascii"
        try:
            print(line.encode(encoding, "backslashreplace").decode(encoding), file=stream, flush=True)
        except OSError:
            pass
    except OSError:
        pass


def summary_line(metrics: dict, out_dir: Path) -> str:
    def fmt(key, spec):
        v = metrics.get(key)
        return "n/a" if v is None else format(v, spec)

    return (f"{metrics.get('controller')}/{metrics.get('scenario')} "
            f"[{metrics.get('plant')} {metrics.get('model')}]: {metrics['status']}  "
            f"ISE {fmt('ise', '.4e')}  IAE {fmt('iae', '.4e')}  energy {fmt('energy', '.4g')} N²s  "
            f"settled {fmt('settling_time_s', '.3f')} s  -> {out_dir}")


def _run_montecarlo_job(exp: Experiment, out_dir: Path, multirun: bool) -> float:
    """experiment=montecarlo: batched lanes instead of one logged run."""
    from cpsmc.studies.montecarlo import run_montecarlo

    t_wall = time.perf_counter()
    try:
        summary = run_montecarlo(exp, out_dir, progress=True,
                                 stop=lambda: stopping.received() is not None)
    except ConfigError as exc:
        print(f"error: {one_line(exc)}", file=sys.stderr)
        if not multirun:
            sys.exit(2)
        return math.inf
    rows = summary["montecarlo"]
    shard = summary.get("montecarlo_shard")
    where = out_dir / ("shard.npz" if shard else "summary.md")
    if summary["status"] == "aborted":
        say(f"montecarlo: stopped by {stopping.received()}; the draws that ran are in {where}", sys.stderr)
        return math.inf
    what = (f"shard {shard['index'] + 1}/{shard['shards']}: draws {shard['lo']}..{shard['hi'] - 1}"
            if shard else f"{rows[0]['n']} draws")
    say(f"montecarlo: {what} x {len(rows)} controllers in "
        f"{time.perf_counter() - t_wall:.1f} s; stayed up: "
        + ", ".join(f"{r['controller']} {100 * r['stayed_up']:.1f} %" for r in rows)
        + f"  -> {where}")
    return -min(r["stayed_up"] for r in rows)


def run_job(cfg: DictConfig) -> float:
    """Run one experiment in Hydra's output directory; returns ISE for sweepers
    (inf when the run did not finish upright)."""
    hc = HydraConfig.get()
    out_dir = Path(hc.runtime.output_dir)
    overrides = list(hc.overrides.task)
    multirun = hc.mode == RunMode.MULTIRUN
    if stopping.received():  # the sweep was stopped before this job: it does not start
        labels = {k: cfg[k].get("name") for k in ("controller", "scenario")}
        write_json_atomic(out_dir / METRICS_FILE, {"status": "aborted", **labels, "overrides": overrides,
                                                   "abort_reason": f"not started: {stopping.received()}"})
        return math.inf

    def refused(exc: ConfigError) -> float:
        message = one_line(exc)
        if not multirun:
            print(f"error: {message}", file=sys.stderr)
            sys.exit(2)
        # In a sweep one bad combination is a row of the table, not a crash.
        labels = {k: cfg[k].get("name") for k in ("controller", "scenario")}
        write_json_atomic(out_dir / METRICS_FILE, {"status": "error", "error": message, **labels,
                                                   "overrides": overrides})
        print(f"error: {message}", file=sys.stderr)
        return math.inf

    try:
        controllers = montecarlo_controllers(cfg, hc)  # (part of a Monte Carlo's identity)
    except ConfigError as exc:
        return refused(exc)
    # A job already in the results store is copied before anything is built
    # (the preflight built it; nothing of it is needed to copy a result but its
    # typed config).
    store, identity, plain, config = None, None, None, None
    try:
        from cpsmc.io.store import NotRepeatable, Unfileable, job_identity

        config = typed_config(cfg)
        plain = resolved_job(config, controllers)
        identity = job_identity(plain)  # (before the store: a job that is never filed does not look at it)
        store = _store(config, hc)
    except NotRepeatable as exc:  # a wall-clock run: never filed; said when a reuse was asked for
        if config.sweep.reuse:
            print(f"note: sweep.reuse: this job is not filed nor reused: {exc}", file=sys.stderr)
        store = None
    except Unfileable as exc:  # it runs, is never filed nor reused
        print(f"note: sweep.store: this job is not filed nor reused: {exc}", file=sys.stderr)
        store = None
    except Exception:  # a config that does not resolve: build says why, below
        store = None
    if store is not None and config.sweep.reuse:
        entry = store.lookup(identity, warn=lambda message: print(f"warning: {message}", file=sys.stderr))
        if entry is not None:
            from cpsmc.io.store import DamagedEntry, not_reused

            try:
                return _reuse(store, entry, out_dir, overrides, config)
            except DamagedEntry as exc:  # changed since the lookup: computed afresh
                print(f"warning: {not_reused(entry, exc)}", file=sys.stderr)

    try:
        exp = build(cfg if config is None else config, controllers=controllers)
    except ConfigError as exc:
        return refused(exc)

    for line in exp.never_happens():
        print(f"warning: {line}", file=sys.stderr)
    if exp.config.montecarlo is not None:
        with stopping.handling():
            value = _run_montecarlo_job(exp, out_dir, multirun)
        _file(store, identity, out_dir, plain)
        return value

    config_yaml = OmegaConf.to_yaml(cfg, resolve=True)
    t_wall = time.perf_counter()
    metrics = None
    live = None
    with stopping.handling():  # SIGINT/SIGTERM: polled between segments (cpsmc.common.stopping)
        try:
            from cpsmc.io.live import open_live, serve  # (the SDK itself only with live=true)

            try:
                live = open_live(exp.config)
            except ConfigError as exc:
                live = _without_live_view(exc, multirun)
            recorder = open_recorder(exp, out_dir / LOG_FILE, overrides, config_yaml, live)
            if live is not None:
                try:
                    serve(live, exp.config)  # every channel exists now
                except ConfigError as exc:
                    live = recorder.live = _without_live_view(exc, multirun, recorder)
            if live is not None and live.wait_for_client(exp.config.live.wait_for_client_s):
                say("live: a viewer subscribed; the run starts", sys.stderr)
        except OSError as exc:  # no room for even the log's header
            recorder = None
            metrics = {**exp.labels(), "status": "error", "error": f"log: cannot write {LOG_FILE} ({exc})"}
            print(f"error: {metrics['error']}", file=sys.stderr)
        try:
            stop = lambda: stopping.received() is not None  # noqa: E731
            try:
                if recorder is not None:
                    metrics = _run(exp, recorder, stop)
            except Exception as exc:  # never a traceback: the run ends with its status
                if settings.debug():
                    raise
                metrics = {**exp.labels(), "status": "error", "error": one_line(exc)}
                print(f"error: {metrics['error']}", file=sys.stderr)
            if stopping.received():
                note_signal(metrics, stopping.received())
        finally:
            if recorder is not None:
                try:
                    recorder.close(metrics)
                except Exception as exc:  # a full disk, say: the run is an error, said once
                    if metrics.get("status") != "error":
                        metrics = {**metrics, "status": "error", "error": f"log: {one_line(exc)}"}
                        print(f"error: {metrics['error']}", file=sys.stderr)
            if live is not None:
                live.close()
    metrics["wall_time_s"] = time.perf_counter() - t_wall
    metrics["overrides"] = overrides
    if identity is not None:
        metrics["identity"] = identity  # its entry in the results store (cpsmc.io.store)
    metrics["seed"] = exp.config.seed
    try:
        write_json_atomic(out_dir / METRICS_FILE, metrics)
    except OSError as exc:
        print(f"error: {METRICS_FILE}: could not be written ({exc.strerror or exc})", file=sys.stderr)
        if not multirun:
            sys.exit(1)
        return math.inf
    if metrics["status"] == "error":
        if not multirun:
            sys.exit(1)
        return math.inf
    _file(store, identity, out_dir, plain)
    say(summary_line(metrics, out_dir))
    return objective_value(metrics, exp.config.objective.energy_weight, exp.config.objective.fall_penalty)


def _store(config, hc):
    """The job's results store (``sweep.store`` of the typed ``config``,
    relative to where the command runs), or None (said once) if that
    directory is not to be trusted."""
    from cpsmc.io.store import ResultStore

    store = ResultStore.configured(config.sweep.store, hc.runtime.cwd)
    problem = store.problem()
    if problem is not None:
        print(f"warning: sweep.store: not used: {problem}", file=sys.stderr)
        return None
    return store


def _file(store, identity, out_dir: Path, cfg: dict) -> None:
    """File a finished job in the store; a store that cannot be written costs
    the reuse, never the run (said in one line)."""
    if store is None or identity is None:
        return
    try:
        store.file(identity, out_dir, cfg)
    except OSError as exc:
        print(f"warning: sweep.store: could not file this job in {store.root} ({exc.strerror or exc})",
              file=sys.stderr)


def _reuse(store, entry: Path, out_dir: Path, overrides: list, config) -> float:
    """The job's result copied from the store instead of computed (``config``: its typed config)."""
    metrics = store.restore(entry, out_dir)
    metrics["overrides"] = overrides
    write_json_atomic(out_dir / METRICS_FILE, metrics)
    if config.montecarlo is not None:
        say(f"montecarlo: reused {entry}")
        rows = metrics.get("montecarlo") or []
        return -min((r["stayed_up"] for r in rows), default=0.0)
    say(summary_line(metrics, out_dir) + " (reused)")
    return objective_value(metrics, config.objective.energy_weight, config.objective.fall_penalty)


def _without_live_view(exc: ConfigError, multirun: bool, recorder: Optional[RunRecorder] = None) -> None:
    """The live view cannot serve (a port in use): a single run ends with one
    line, like any bad input (its log ``recorder``, if opened, closed first);
    a sweep's job runs on without a viewer (its neighbour holds the port) and
    says so."""
    if not multirun:
        print(f"error: {one_line(exc)}", file=sys.stderr)
        if recorder is not None:
            recorder.close()
        sys.exit(2)
    print(f"warning: {one_line(exc)}; this job runs without a live view", file=sys.stderr)
    return None


def _run(exp, recorder: RunRecorder, stop) -> dict:
    """The run, logged: rows to the recorder, and for a cart that logs its
    frames every frame and the files it names (a CAN run: cart.dbc)."""
    cls = exp.cart_class()
    for name, data in cls.attachments(exp.config).items():
        recorder.attach(name, "text/plain", data)
    frames = recorder.can_frames() if cls.logs_frames else None
    metrics = exp.run(sink=recorder.write_rows, stop=stop, on_skip=recorder.skipped, frame_log=frames,
                      writer_gate=recorder.gate).metrics
    if exp.config.experiment_name:  # a study may add its part of the job (and only then is imported)
        from cpsmc.analysis.report import study_job_metrics

        metrics = {**metrics, **study_job_metrics(exp)}
    return metrics


def objective_value(metrics: dict, energy_weight: float, fall_penalty: float) -> float:
    """What a sweeper minimises (``objective.*``): ISE + w · normalised energy
    for a run that stayed up, else fall_penalty · (2 − t_end / duration)."""
    ise, energy = metrics.get("ise"), metrics.get("energy_normalized")
    if metrics["status"] == "ok" and ise is not None and energy is not None:
        return float(ise) + energy_weight * float(energy)
    t_end = metrics.get("fell_at_s") or metrics.get("duration_s") or 0.0
    duration = max(float(metrics.get("duration_s") or 0.0), float(t_end), 1e-9)
    return fall_penalty * (2.0 - float(t_end) / duration) if metrics.get("fell_at_s") else 2.0 * fall_penalty

