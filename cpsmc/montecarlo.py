"""Monte Carlo robustness: every controller on the same seeded parameter draws.

``python experiments/run.py experiment=montecarlo montecarlo.n=10000`` draws,
per lane, the true pendulum and cart masses and the length (as factors of the
nominal values), the initial angle and a force pulse on the cart, from the
distributions in ``montecarlo.*`` (``uniform``: a..b; ``normal``: mean a,
std b; ``fixed``: a), all from the run's one seed. The controllers keep their
nominal design: the draws change the plant, not the model they were designed
on. Each controller runs all lanes through :mod:`cpsmc.batch`.

Outputs in the run directory:

==================  ===========================================================
draws.csv           one row per draw and controller: the draw and its metrics
summary.md / .csv   per controller: fraction that stayed up, quantiles (5, 50,
                    95 %) of ISE, IAE, energy and settling time over those
hist.png            histograms of ISE, energy and settling time per controller
stability_map.png   stayed up (or not) over cart-mass factor × initial angle
metrics.json        the summary, for sweeps (status ok unless nothing ran)
==================  ===========================================================
"""

from __future__ import annotations

import csv
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from cpsmc import kernels
from cpsmc.batch import run_batch
from cpsmc.config import controller_config
from cpsmc.build import ConfigError, build_controller, build_design_model, build_settings, section
from cpsmc.metrics import STATUS_NAMES
from cpsmc.model import CartPoleModel
from cpsmc.scenarios import ForcePulse, Scenario, schedule

DRAWN = ("m_factor", "M_factor", "l_factor", "theta0", "disturbance_N")
DISTRIBUTIONS = ("uniform", "normal", "fixed")
CHUNK = 2000  # lanes per batch call: the progress display's granularity


def draw(rng: np.random.Generator, spec: dict, n: int, key: str) -> np.ndarray:
    """n samples of one configured distribution {dist, a, b}."""
    dist, a, b = spec["dist"], float(spec["a"]), float(spec["b"])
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


def draw_all(mc: dict, rng: np.random.Generator) -> dict[str, np.ndarray]:
    n = mc["n"]
    if not (isinstance(n, int) and n >= 1):
        raise ConfigError(f"montecarlo.n: must be an integer >= 1, got {n!r}")
    draws = {key: draw(rng, mc[key], n, key) for key in DRAWN}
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


def run_montecarlo(cfg: dict, out_dir: Path, progress: bool = True, stop=None) -> dict:
    """Run the configured Monte Carlo and write its outputs; returns the summary.

    stop: polled between chunks of CHUNK lanes; True ends the run there: the
    outputs hold the draws that ran, marked incomplete, status aborted."""
    mc = cfg["montecarlo"]
    settings = build_settings(cfg)
    design = build_design_model(cfg["plant"])
    rng = np.random.default_rng(cfg["seed"])
    draws = draw_all(mc, rng)
    n = mc["n"]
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
    for name, controller in build_controllers(cfg, design, settings.Ts).items():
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
                _progress(name, hi, n, t0)
        if parts:
            acc = np.concatenate([p.acc for p in parts])
            status = np.concatenate([p.status for p in parts])
            results[name] = _lane_metrics(acc, status, settings.dt)
        if stopped:
            if progress:
                print(file=sys.stderr)
            break
    return write_outputs(out_dir, draws, results, incomplete=stopped)


def pulse_schedule(mc: dict, params, dt: float):
    """The schedule of a 1 N pulse at the configured time and duration (the
    same validation as a single run's force_pulse)."""
    with section("montecarlo"):
        try:
            pulse = ForcePulse(start_s=mc["disturbance_start_s"], duration_s=mc["disturbance_duration_s"],
                               amplitude_N=1.0)
        except ValueError as exc:
            raise ValueError(f"disturbance_{exc}") from None
    return schedule(Scenario("montecarlo", (pulse,)), params, dt)


def check(cfg: dict, design, Ts: float) -> None:
    """Validate the montecarlo section before anything runs (called by build)."""
    if cfg["plant"]["backend"] != "ode":
        raise ConfigError("plant: the Monte Carlo runs the analytic plant (plant=ode)")
    draw_all(cfg["montecarlo"], np.random.default_rng(0))
    pulse_schedule(cfg["montecarlo"], design.params, cfg["plant"]["dt"])
    for name, controller in build_controllers(cfg, design, Ts).items():
        if not controller.compiled():
            raise ConfigError(f"montecarlo.controllers: {name}'s law is plain Python; the batched "
                              "engine needs a numba-compiled law (@numba.njit)")


def build_controllers(cfg: dict, design, Ts: float) -> dict:
    """name → controller for every name in montecarlo.controllers."""
    names = list(cfg["montecarlo"]["controllers"])
    if not names:
        raise ConfigError("montecarlo.controllers: name at least one controller")
    return {name: build_controller(_controller_config(cfg, name), design, Ts) for name in names}


def _controller_config(cfg: dict, name: str) -> dict:
    """The controller config for ``name`` with this plant's gains file applied."""
    if name == cfg["controller"]["name"]:
        return cfg["controller"]
    try:
        return controller_config(name, cfg["plant"]["backend"], cfg["controller"])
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


def write_outputs(out_dir: Path, draws: dict, results: dict, incomplete: bool = False) -> dict:
    """draws.csv, summary.md/.csv, the figures and metrics.json. incomplete:
    the run was stopped; each controller's rows cover the draws it ran."""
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
    if incomplete:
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
        summary["abort_reason"] = "stopped by a signal"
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
