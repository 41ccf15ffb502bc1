"""Monte Carlo robustness: every controller on the same seeded parameter draws.

``python experiments/run.py experiment=montecarlo montecarlo.n=10000`` draws,
per lane, the true pendulum and cart masses and the length (as factors of the
nominal values), the initial angle and a force pulse on the cart, from the
distributions in ``montecarlo.*`` (``uniform``: a..b; ``normal``: mean a,
std b; ``fixed``: a), all from the run's one seed. The controllers keep their
nominal design: the draws change the plant, not the model they were designed
on. Each controller runs all lanes through :mod:`cpsmc.engine.batch`.

Outputs in the run directory:

==================  ===========================================================
draws.csv           one row per draw and controller: the draw and its metrics
summary.md / .csv   per controller: fraction that stayed up, quantiles (5, 50,
                    95 %) of ISE, IAE, energy and settling time over those
hist.png            histograms of ISE, energy and settling time per controller
stability_map.png   stayed up (or not) over cart-mass factor × initial angle
metrics.json        the summary, for sweeps (status ok unless nothing ran)
==================  ===========================================================

Sharded: ``-m experiment=montecarlo montecarlo.n=N montecarlo.shards=K`` runs
K jobs through whichever launcher is chosen (the command line adds
``montecarlo.shard=range(0,K)``). Every shard draws the whole seeded sequence
and runs exactly its slice ``[k·N/K, (k+1)·N/K)``, writing ``shard.npz`` (its
draws and per-draw results) and a ``metrics.json`` that says which slice; the
sweep's end (and ``python -m cpsmc.report DIR``) merges the shards into the
same files as above, in the sweep directory, draw for draw those of one
process (tested).

``plant=pymunk``: the rigid-body cart cannot be batched; every draw is one
closed loop of its own (the drawn masses and length in the cart, the drawn
pulse as a scenario event, the controller's nominal design), through the
same shards.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from cpsmc.analysis.report import job_config
from cpsmc.config.build import ConfigError, build_controller, section
from cpsmc.config.compose import SHARED_CONTROLLER_KEYS, controller_config
from cpsmc.core.metrics import STATUS_NAMES
from cpsmc.core.model import CartPoleModel
from cpsmc.core.scenarios import ForcePulse, Scenario, schedule
from cpsmc.engine.batch import run_batch
from cpsmc.numerics import kernels

DRAWN = ("m_factor", "M_factor", "l_factor", "theta0", "disturbance_N")
DISTRIBUTIONS = ("uniform", "normal", "fixed")
CHUNK = 2000  # lanes per batch call: the progress display's granularity


def draw(rng: np.random.Generator, spec, n: int, key: str) -> np.ndarray:
    """n samples of one configured distribution (``spec``: a typed
    ``montecarlo.<key>``, :class:`cpsmc.config.compose.DistConfig`)."""
    dist, a, b = spec.dist, float(spec.a), float(spec.b)
    for name, value in (("a", a), ("b", b)):
        if not math.isfinite(value):
            raise ConfigError(f"montecarlo.{key}.{name}: must be a finite number, got {value!r}")
    if dist == "uniform":
        if not a <= b:
            raise ConfigError(f"montecarlo.{key}: uniform needs a <= b, got a={a:g}, b={b:g}")
        return rng.uniform(a, b, n)
    if dist == "normal":
        if not b >= 0:
            raise ConfigError(f"montecarlo.{key}.b: the normal's std must be >= 0, got {b:g}")
        return rng.normal(a, b, n)
    if dist == "fixed":
        return np.full(n, a)
    raise ConfigError(f"montecarlo.{key}.dist: must be one of {list(DISTRIBUTIONS)}, got {dist!r}")


def draw_all(mc, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Every draw of the typed ``config.montecarlo`` from ``rng``: key → n values."""
    n = mc.n
    if not (isinstance(n, int) and n >= 1):
        raise ConfigError(f"montecarlo.n: must be an integer >= 1, got {n!r}")
    draws = {key: draw(rng, getattr(mc, key), n, key) for key in DRAWN}
    for key in ("m_factor", "M_factor", "l_factor"):
        if np.any(draws[key] <= 0):
            raise ConfigError(f"montecarlo.{key}: draws must be > 0 (a physical mass or length); "
                              f"min drawn {draws[key].min():.3g}")
    return draws


def _progress(label: str, done: int, total: int, t0: float) -> None:
    width = 30
    filled = int(width * done / total)
    end = "\n" if done == total else ""
    print(f"\r{label:6s} [{'#' * filled}{'.' * (width - filled)}] {done}/{total} draws "
          f"{time.perf_counter() - t0:5.1f} s", end=end, file=sys.stderr, flush=True)


def shard_bounds(n: int, shards: int, shard: int) -> tuple[int, int]:
    """The draws [lo, hi) of shard ``shard`` of ``shards`` over ``n`` draws."""
    return shard * n // shards, (shard + 1) * n // shards


def check_shards(mc) -> tuple[int, int]:
    """(shards, shard) of the typed ``config.montecarlo`` validated, in one
    line each; shard None = the whole run."""
    shards, shard = mc.shards, mc.shard
    if not (isinstance(shards, int) and 1 <= shards <= mc.n):
        raise ConfigError(f"montecarlo.shards: must be an integer 1..montecarlo.n ({mc.n}), got {shards!r}")
    if shard is None:
        if shards > 1:
            raise ConfigError(f"montecarlo.shards: {shards} shards run as {shards} jobs: add -m (or pick one "
                              f"with montecarlo.shard=0..{shards - 1})")
        return shards, None
    if not (isinstance(shard, int) and 0 <= shard < shards):
        raise ConfigError(f"montecarlo.shard: must be 0..{shards - 1} (montecarlo.shards - 1), got {shard!r}")
    return shards, shard


def run_montecarlo(exp, out_dir: Path, progress: bool = True, stop=None) -> dict:
    """Run the Monte Carlo (or its shard) of the built experiment ``exp``
    (:func:`cpsmc.app.prepare.prepare` of an ``experiment=montecarlo``
    config) and write its outputs; returns the summary (a shard's: its slice
    and status).

    stop: polled between chunks of CHUNK lanes (between draws on the rigid
    cart); True ends the run there: the outputs hold the draws that ran,
    marked incomplete, status aborted."""
    mc = exp.config.montecarlo
    rng = np.random.default_rng(exp.config.seed)
    draws = draw_all(mc, rng)  # the whole sequence: a shard's slice is the same draws
    shards, shard = check_shards(mc)
    lo, hi = (0, mc.n) if shard is None else shard_bounds(mc.n, shards, shard)
    draws = {k: v[lo:hi] for k, v in draws.items()}
    label = "" if shard is None else f" {shard + 1}/{shards}"
    if exp.config.plant.backend == "ode":
        results, stopped = _run_batched(exp, draws, progress, stop, label)
    else:
        results, stopped = _run_single(exp, draws, progress, stop, label)
    if shard is None:
        return write_outputs(out_dir, draws, results, incomplete=stopped)
    return write_shard(out_dir, draws, results, {"index": shard, "shards": shards, "lo": lo, "hi": hi,
                                                 "n": mc.n}, incomplete=stopped)


def _run_batched(exp, draws, progress, stop, label) -> tuple[dict, bool]:
    """Every controller on all lanes of the analytic plant (cpsmc.engine.batch)."""
    settings, design = exp.settings, exp.design_model
    mc = exp.config.montecarlo
    n = len(draws["theta0"])
    base = design.params
    P = np.array([CartPoleModel(base.__class__(m=base.m * a, M=base.M * b, l=base.l * c, g=base.g,
                                               b_cart=base.b_cart, b_pivot=base.b_pivot),
                                design.convention).packed()
                  for a, b, c in zip(draws["m_factor"], draws["M_factor"], draws["l_factor"])])
    X0 = np.zeros((n, 4))
    X0[:, 0] = draws["theta0"]
    # One unit pulse for every lane, scaled by each lane's drawn amplitude.
    pulse = pulse_schedule(mc, base, settings.dt)
    sched_P = np.repeat(P[:, None, :], len(pulse.k), axis=1)
    sched_f = draws["disturbance_N"][:, None] * pulse.force[None, :]
    results = {}
    stopped = False
    for name, controller in build_controllers(exp).items():
        parts = []
        t0 = time.perf_counter()
        for lo in range(0, n, CHUNK):
            if stop is not None and stop():
                stopped = True
                break
            hi = min(n, lo + CHUNK)
            parts.append(run_batch(controller, X0[lo:hi], pulse.k, sched_P[lo:hi], sched_f[lo:hi],
                                   settings.dt, settings.n_steps,
                                   settle_band=settings.settle_band, theta_limit=settings.theta_limit,
                                   y_limit=settings.y_limit))
            if progress:
                _progress(name + label, hi, n, t0)
        if parts:
            acc = np.concatenate([p.acc for p in parts])
            status = np.concatenate([p.status for p in parts])
            results[name] = _lane_metrics(acc, status, settings.dt)
        if stopped:
            if progress:
                print(file=sys.stderr)
            break
    return results, stopped


def _run_single(exp, draws, progress, stop, label) -> tuple[dict, bool]:
    """Every controller on every draw, one closed loop each (the rigid-body
    cart): the drawn cart, the drawn pulse, the nominal design."""
    from cpsmc.config.build import build_plant, reference_force
    from cpsmc.engine.closed_loop import run_closed_loop

    settings, design = exp.settings, exp.design_model
    mc = exp.config.montecarlo
    pcfg = exp.config.plant
    n = len(draws["theta0"])
    u_ref = reference_force(design)
    results, stopped = {}, False
    for name in list(mc.controllers):
        ccfg = _controller_config(exp, name)
        rows = []
        t0 = time.perf_counter()
        for i in range(n):
            if stop is not None and stop():
                stopped = True
                break
            drawn = dataclasses.replace(pcfg, m=pcfg.m * draws["m_factor"][i], M=pcfg.M * draws["M_factor"][i],
                                        l=pcfg.l * draws["l_factor"][i])
            pulse = ForcePulse(start_s=mc.disturbance_start_s, duration_s=mc.disturbance_duration_s,
                               amplitude_N=float(draws["disturbance_N"][i]))
            x0 = np.array([draws["theta0"][i], 0.0, 0.0, 0.0])
            plant = build_plant(drawn, design, Scenario("montecarlo", (pulse,)), x0)
            controller = build_controller(ccfg, design, settings.Ts)
            rows.append(run_closed_loop(plant, controller, settings, u_ref, engine=exp.config.engine).metrics)
            if progress:
                _progress(name + label, i + 1, n, t0)
        if rows:
            results[name] = _run_metrics(rows)
        if stopped:
            if progress:
                print(file=sys.stderr)
            break
    return results, stopped


def _run_metrics(rows: list[dict]) -> dict[str, np.ndarray]:
    """Single runs' metrics as the per-draw arrays of :func:`_lane_metrics`."""
    def column(key):
        return np.array([np.nan if r.get(key) is None else float(r[key]) for r in rows])

    status = np.array([r["status"] for r in rows])
    return {"status": status, "stayed_up": status == "ok", "ise": column("ise"), "iae": column("iae"),
            "energy": column("energy"), "settling_time_s": column("settling_time_s"),
            "fell_at_s": column("fell_at_s")}


def pulse_schedule(mc, params, dt: float):
    """The schedule of a 1 N pulse at the time and duration of the typed
    ``config.montecarlo`` (the same validation as a single run's force_pulse)."""
    with section("montecarlo"):
        try:
            pulse = ForcePulse(start_s=mc.disturbance_start_s, duration_s=mc.disturbance_duration_s,
                               amplitude_N=1.0)
        except ValueError as exc:
            raise ValueError(f"disturbance_{exc}") from None
    return schedule(Scenario("montecarlo", (pulse,)), params, dt)


def check(exp) -> None:
    """Validate the montecarlo section of the built experiment ``exp`` and the
    cart its draws run on, before anything runs (:func:`cpsmc.app.prepare.prepare`)."""
    config = exp.config
    # The draws run the plant with no cart around it: a cart setting would be ignored.
    hal = config.hal
    for key, value, plain in (("hal", hal.name, "sim"), ("hal.clock", getattr(hal, "clock", None), "sim"),
                              ("hal.sensors", getattr(hal, "sensors", None), "ideal"),
                              ("hal.fault", hal.fault.kind, "none"),
                              ("hal.latency_periods", getattr(hal, "latency_periods", None), 0),
                              ("hal.lag_s", getattr(hal, "lag_s", None), 0)):
        if value != plain:
            raise ConfigError(f"{key}: the Monte Carlo's draws run the simulated plant with no cart around it "
                              f"(hal=sim, clock sim, ideal sensors, no fault, latency or lag), got {value!r}")
    if config.plant.backend not in ("ode", "pymunk"):
        raise ConfigError(f"plant.backend: the Monte Carlo runs ode (batched) or pymunk (one loop per draw), "
                          f"got {config.plant.backend!r}")
    draw_all(config.montecarlo, np.random.default_rng(0))
    check_shards(config.montecarlo)
    pulse_schedule(config.montecarlo, exp.design_model.params, config.plant.dt)
    for name, controller in build_controllers(exp).items():
        if config.plant.backend == "ode" and not controller.compiled():
            raise ConfigError(f"montecarlo.controllers: {name}'s law is plain Python; the batched "
                              "engine needs a numba-compiled law (@numba.njit)")


def build_controllers(exp) -> dict:
    """name → controller for every name in montecarlo.controllers, each on
    the design model of the built experiment ``exp``."""
    names = list(exp.config.montecarlo.controllers)
    if not names:
        raise ConfigError("montecarlo.controllers: name at least one controller")
    twice = sorted({name for name in names if names.count(name) > 1}, key=names.index)
    if twice:  # one column of results a name: a second would silently be the first
        raise ConfigError(f"montecarlo.controllers: {twice[0]} is named more than once")
    return {name: build_controller(_controller_config(exp, name), exp.design_model, exp.settings.Ts)
            for name in names}


def _controller_config(exp, name: str):
    """The typed controller section for ``name``, with the run's shared keys
    (its Ts, surface and force limit).

    ``exp.montecarlo_controllers`` holds the others as the job composes
    them (:func:`cpsmc.app.prepare.montecarlo_controllers`: the job's own
    search path); without it (a config composed by hand), ``controller=name``
    as cpsmc's own ``conf/`` composes it on this plant."""
    from cpsmc.config.typed import typed_group

    own = exp.config.controller
    if name == own.name:
        return own
    shared = {key: getattr(own, key) for key in SHARED_CONTROLLER_KEYS}
    composed = (exp.montecarlo_controllers or {}).get(name)
    if composed is not None:
        return dataclasses.replace(composed, **shared)
    try:
        return typed_group("controller", controller_config(name, exp.config.plant.backend, shared))
    except ValueError as exc:
        raise ConfigError(f"montecarlo.controllers: {exc}") from None


def _lane_metrics(acc: np.ndarray, status: np.ndarray, dt: float) -> dict[str, np.ndarray]:
    steps = acc[:, kernels.A_K]
    up = status == kernels.ST_RUNNING
    settled = up & (acc[:, kernels.A_K_UNSETTLED] < steps)
    finite = status != kernels.ST_DIVERGED
    return {
        "status": np.array([STATUS_NAMES[int(s)] for s in status]),
        "stayed_up": up,
        "ise": np.where(finite, acc[:, kernels.A_ISE_THETA], np.nan),
        "iae": np.where(finite, acc[:, kernels.A_IAE_THETA], np.nan),
        "energy": np.where(finite, acc[:, kernels.A_ENERGY], np.nan),
        "settling_time_s": np.where(settled, acc[:, kernels.A_K_UNSETTLED] * dt, np.nan),
        "fell_at_s": np.where(up, np.nan, steps * dt),
    }


QUANTILES = (5, 50, 95)
SUMMARY_METRICS = ("ise", "iae", "energy", "settling_time_s")


def summarise(results: dict) -> list[dict]:
    rows = []
    for name, r in results.items():
        row = {"controller": name, "n": int(len(r["stayed_up"])),
               "stayed_up": float(np.mean(r["stayed_up"]))}
        for key in SUMMARY_METRICS:
            values = r[key][r["stayed_up"]]
            values = values[np.isfinite(values)]
            for q in QUANTILES:
                row[f"{key}_p{q}"] = float(np.percentile(values, q)) if len(values) else None
        rows.append(row)
    return rows


METRIC_ARRAYS = ("status", "stayed_up", "ise", "iae", "energy", "settling_time_s", "fell_at_s")
SHARD_FILE = "shard.npz"


def write_shard(out_dir: Path, draws: dict, results: dict, info: dict, incomplete: bool = False) -> dict:
    """A shard's ``shard.npz`` (its draws and per-draw results) and
    ``metrics.json`` (its slice, a summary of its own draws, its status)."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    arrays = {f"draw.{k}": v for k, v in draws.items()}
    for name, r in results.items():
        arrays.update({f"{name}.{k}": np.asarray(r[k]) for k in METRIC_ARRAYS})
    tmp = out_dir / (SHARD_FILE + ".tmp.npz")
    np.savez(tmp, controllers=np.array(list(results)), **arrays)
    tmp.replace(out_dir / SHARD_FILE)  # never half a shard
    summary = {"status": "aborted" if incomplete else "ok", "montecarlo_shard": info,
               "montecarlo": summarise(results), "draws_planned": info["hi"] - info["lo"]}
    if incomplete:
        summary.update(abort_reason="stopped by a signal", incomplete=True)
    (out_dir / "metrics.json").write_text(json.dumps(summary, indent=2, allow_nan=False))
    return summary


def read_shard(job_dir: Path) -> tuple[dict, dict, dict]:
    """(slice info, draws, results) of one shard job."""
    info = json.loads((Path(job_dir) / "metrics.json").read_text())["montecarlo_shard"]
    with np.load(Path(job_dir) / SHARD_FILE) as z:
        draws = {k: z[f"draw.{k}"] for k in DRAWN}
        results = {str(name): {k: z[f"{name}.{k}"] for k in METRIC_ARRAYS} for name in z["controllers"]}
    return info, draws, results


def merge_shards(job_dirs: list, out_dir: Path) -> dict:
    """Merge the shards of one Monte Carlo into ``out_dir`` (the files of a
    single-process run, draw for draw). Missing or stopped shards make the
    result incomplete, said in summary.md and metrics.json."""
    parts = sorted((read_shard(d) for d in job_dirs), key=lambda p: p[0]["lo"])
    n, shards = parts[0][0]["n"], parts[0][0]["shards"]
    names = list(parts[0][2])
    draws = {k: np.concatenate([p[1][k] for p in parts]) for k in DRAWN}
    results = {}
    for name in names:
        have = [p[2][name] for p in parts if name in p[2]]
        results[name] = {k: np.concatenate([r[k] for r in have]) for k in METRIC_ARRAYS}
    covered = [(p[0]["lo"], p[0]["hi"]) for p in parts]
    whole = covered[0][0] == 0 and covered[-1][1] == n and all(
        a[1] == b[0] for a, b in zip(covered, covered[1:]))
    full = whole and all(len(r["status"]) == n for r in results.values()) and len(parts) == shards
    note = "" if full else (f"{len(parts)} of {shards} shards merged (draws "
                            + ", ".join(f"{lo}..{hi - 1}" for lo, hi in covered)
                            + f" of 0..{n - 1}); the rows cover those draws")
    summary = write_outputs(out_dir, draws, results, incomplete=not full, note=note)
    summary["shards_merged"] = len(parts)
    return summary


def write_study(sweep_dir: Path, jobs: list[dict]) -> dict:
    """A sharded Monte Carlo sweep: its shards merged into the sweep directory
    (summary.*, draws.csv, figures), one merge per set of shards that differ
    only in montecarlo.shard (more than one set: a subdirectory each)."""
    groups: dict[str, list] = {}
    for job in jobs:
        if job.get("montecarlo_shard"):
            cfg = {k: v for k, v in job_config(job).items() if k != "montecarlo.shard"}
            groups.setdefault(json.dumps(cfg, sort_keys=True, default=str), []).append(job["job_dir"])
    summaries = []
    for i, dirs in enumerate(groups.values()):
        out = sweep_dir if len(groups) == 1 else sweep_dir / f"montecarlo_{i}"
        summaries.append((out, merge_shards(dirs, out)))
    incomplete = any(s.get("incomplete") for _, s in summaries)
    return {"jobs": len(jobs), "table": None, "claims": [], "figures": [], "incomplete": incomplete,
            "montecarlo": [(str(out), s) for out, s in summaries]}


def write_outputs(out_dir: Path, draws: dict, results: dict, incomplete: bool = False, note: str = "") -> dict:
    """draws.csv, summary.md/.csv, the figures and metrics.json. incomplete:
    the run was stopped (or, with ``note``, shards are missing); each
    controller's rows cover the draws it ran."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    with open(out_dir / "draws.csv", "w", newline="") as f:
        writer = csv.writer(f)
        metric_keys = ["status", "ise", "iae", "energy", "settling_time_s", "fell_at_s"]
        writer.writerow(["draw", "controller", *DRAWN, *metric_keys])
        for name, r in results.items():
            for i in range(len(r["status"])):
                writer.writerow([i, name, *(f"{draws[k][i]:.10g}" for k in DRAWN),
                                 r["status"][i], *(_cell(r[k][i]) for k in metric_keys[1:])])
    rows = summarise(results)
    planned = len(next(iter(draws.values())))
    fields = list(rows[0].keys()) if rows else ["controller", "n", "stayed_up"]
    with open(out_dir / "summary.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=fields)
        writer.writeheader()
        writer.writerows([{k: ("" if v is None else v) for k, v in row.items()} for row in rows])
    lines = ["# Monte Carlo robustness\n"]
    if incomplete and note:
        lines.append(f"**Incomplete:** {note}.\n")
    elif incomplete:
        lines.append(f"**Incomplete: stopped by a signal.** {planned} draws were planned per controller; "
                     "each row covers the draws that ran (column n), controllers not reached are missing.\n")
    lines += [f"{rows[0]['n'] if rows else 0} draws per controller, the same draws for each. Quantiles "
              "(5 / 50 / 95 %) are over the draws that stayed up.\n",
             "| controller | stayed up | ISE | IAE | energy (N²s) | settling (s) |", "|---|---|---|---|---|---|"]
    for row in rows:
        cells = [" / ".join(_fmt(row[f"{k}_p{q}"]) for q in QUANTILES) for k in SUMMARY_METRICS]
        lines.append(f"| {row['controller']} | {100 * row['stayed_up']:.1f} % | " + " | ".join(cells) + " |")
    (out_dir / "summary.md").write_text("\n".join(lines) + "\n")
    if results:
        _figures(out_dir, draws, results)
    summary = {"status": "aborted" if incomplete else "ok", "montecarlo": rows, "draws_planned": planned}
    if incomplete:
        summary["abort_reason"] = note or "stopped by a signal"
        summary["incomplete"] = True
    (out_dir / "metrics.json").write_text(json.dumps(summary, indent=2, allow_nan=False))
    return summary


def _cell(v) -> str:
    return "" if (isinstance(v, float) and not math.isfinite(v)) else f"{v:.10g}"


def _fmt(v) -> str:
    return "–" if v is None else f"{v:.3g}"


def _figures(out_dir: Path, draws: dict, results: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(results)
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8))
    for ax, key, label in zip(axes, ("ise", "energy", "settling_time_s"),
                              ("ISE (rad²s)", "energy (N²s)", "settling time (s)")):
        for name in names:
            v = results[name][key][results[name]["stayed_up"]]
            v = v[np.isfinite(v) & (v > 0)] if key != "settling_time_s" else v[np.isfinite(v)]
            if len(v) == 0:
                continue
            if key != "settling_time_s":
                bins = np.logspace(np.log10(v.min()), np.log10(v.max()) + 1e-9, 40)
                ax.set_xscale("log")
            else:
                bins = 40
            ax.hist(v, bins=bins, histtype="step", label=name)
        ax.set_xlabel(label)
        ax.grid(True, alpha=0.3)
    axes[0].set_ylabel("draws")
    axes[0].legend()
    fig.suptitle("Monte Carlo: distribution over the draws that stayed up")
    fig.tight_layout()
    fig.savefig(out_dir / "hist.png", dpi=90)
    plt.close(fig)

    fig, axes = plt.subplots(1, len(names), figsize=(4.2 * len(names), 3.8), squeeze=False)
    for ax, name in zip(axes[0], names):
        up = results[name]["stayed_up"]
        M, th = draws["M_factor"][:len(up)], draws["theta0"][:len(up)]  # the draws this controller ran
        ax.scatter(M[up], th[up], s=4, c="tab:green", label="stayed up")
        ax.scatter(M[~up], th[~up], s=4, c="tab:red", label="fell")
        ax.set_title(f"{name}: {100 * up.mean():.1f} % stayed up")
        ax.set_xlabel("cart mass factor")
        ax.grid(True, alpha=0.3)
    axes[0][0].set_ylabel("initial angle θ0 (rad)")
    axes[0][0].legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    fig.savefig(out_dir / "stability_map.png", dpi=90)
    plt.close(fig)
