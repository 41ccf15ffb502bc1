"""experiment=limit_cycle: FOSMC's chattering behind an actuator lag, predicted
by the relay's describing function and measured in the closed loop.

With a first-order actuator lag τ (``hal.lag_s``) the switching term no
longer acts on σ̇ directly, and first-order sliding mode turns into a limit
cycle. Harmonic balance predicts it: for the loop linearised about the
upright equilibrium, the relay's input σ = G(jω)·v, v = -h·sign(σ) being the
switching term (m/s²), and the ideal relay's describing function is
N(a) = 4h/(πa) (a: the amplitude of σ's fundamental). An oscillation needs
1 + N(a)·G(jω) = 0, so G(jω) is real and negative at the cycle's frequency
and a = 4h·|G(jω)|/π.

The linear loop, with u = inv_b·(Keq·x + v) (the controller's force, N),
a delay T_d on the command and F = u/(τs + 1) the force the cart gets:

    P(s) = (sI - A)^-1 B,   q(s) = inv_b · e^(-s·T_d) / (τs + 1)
    G(s) = q·(S·P) / (1 - q·(Keq·P))

T_d is half a control period (the zero-order hold of a sampled relay) plus
``hal.latency_periods`` whole periods. The command's fundamental then has
amplitude inv_b·(4h/π) / |1 - q·(Keq·P)| (N).

The sweep's report writes ``limit_cycle.csv`` and ``limit_cycle.md``
(prediction beside simulation per lag: frequency (Hz), σ's fundamental
amplitude (m/s), the command's (N)) and ``fig_limit_cycle.png``.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Optional

import numpy as np


def loop_response(A: np.ndarray, B: np.ndarray, S: np.ndarray, Keq: np.ndarray, inv_b: float,
                  lag_s: float, delay_s: float, omega: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(G(jω), U(jω)) at each ω (rad/s): σ per unit switching term (m/s per
    m/s²) and the command per unit switching term (N per m/s²)."""
    omega = np.atleast_1d(np.asarray(omega, dtype=float))
    G = np.empty(len(omega), dtype=complex)
    U = np.empty(len(omega), dtype=complex)
    eye = np.eye(len(B))
    for i, w in enumerate(omega):
        s = 1j * w
        P = np.linalg.solve(s * eye - A, B)
        q = inv_b * np.exp(-s * delay_s) / (lag_s * s + 1.0)
        closing = 1.0 - q * (Keq @ P)
        G[i] = q * (S @ P) / closing
        U[i] = inv_b / closing
    return G, U


def predict(A, B, S, Keq, inv_b: float, h: float, lag_s: float, delay_s: float,
            omega_max: float) -> Optional[dict]:
    """The limit cycle harmonic balance predicts below ``omega_max`` (rad/s; a
    sampled loop: the Nyquist frequency), or None: the highest frequency at
    which G(jω) crosses the negative real axis, refined by bisection, with
    σ's and the command's fundamental amplitudes there."""
    from scipy.optimize import brentq

    grid = np.geomspace(1.0, omega_max, 4000)
    G, _ = loop_response(A, B, S, Keq, inv_b, lag_s, delay_s, grid)
    imag = G.imag
    crossings = [i for i in range(len(grid) - 1) if imag[i] * imag[i + 1] < 0 and G[i].real < 0]
    if not crossings:
        return None
    i = crossings[-1]
    w = brentq(lambda w: loop_response(A, B, S, Keq, inv_b, lag_s, delay_s, [w])[0][0].imag,
               grid[i], grid[i + 1], xtol=1e-9)
    g, u = (v[0] for v in loop_response(A, B, S, Keq, inv_b, lag_s, delay_s, [w]))
    return {"freq_hz": float(w / (2 * math.pi)), "sigma_amp": float(4 * h * abs(g) / math.pi),
            "u_amp_N": float(4 * h * abs(u) / math.pi)}


def predict_for(exp) -> Optional[dict]:
    """:func:`predict` for a built experiment (FOSMC on the analytic plant
    with ``hal.lag_s``): the design model's linearisation about the upright
    equilibrium, the built controller's surface and gain; None for another
    law (its switching term is no ideal relay)."""
    hal = exp.config.hal
    if exp.controller.name != "fosmc":  # the ideal relay's describing function: FOSMC's switching term
        return None
    A, B = exp.design_model.linearise()
    surface, ctrl = exp.controller.surface, exp.controller
    Ts = ctrl.Ts
    delay = (0.5 + int(hal.latency_periods)) * Ts
    return predict(A, B, surface.S, surface.Keq, surface.inv_b, float(ctrl.config_gains.h),
                   float(hal.lag_s), delay, math.pi / Ts)


def steady_line(t: np.ndarray, x: np.ndarray, steady_fraction: float) -> Optional[dict]:
    """:func:`cpsmc.core.metrics.spectral_line` of x over the last ``steady_fraction`` of t."""
    from cpsmc.core.metrics import spectral_line

    keep = t >= t[0] + (1.0 - steady_fraction) * (t[-1] - t[0])
    t, x = t[keep], x[keep]
    if len(t) < 16 or not np.all(np.isfinite(x)):
        return None
    return spectral_line(x - x.mean(), 1.0 / float(np.median(np.diff(t))))


FIELDS = ("lag_s", "Ts", "delay", "status", "df_freq_hz", "sim_freq_hz", "freq_error", "df_sigma_amp",
          "sim_sigma_amp", "sigma_amp_error", "df_u_amp_N", "sim_u_amp_N", "u_amp_error")


def study_rows(jobs: list[dict]) -> list[dict]:
    """Prediction beside simulation for each job of the sweep, by lag."""
    from omegaconf import OmegaConf

    from cpsmc.core.metrics import STEADY_FRACTION
    from cpsmc.analysis.report import load_trajectory

    rows = []
    for job in jobs:
        job_dir = Path(job["job_dir"])
        cfg = OmegaConf.to_container(OmegaConf.load(job_dir / ".hydra" / "config.yaml"), resolve=True)
        row = dict.fromkeys(FIELDS)
        row.update(lag_s=float(cfg["hal"]["lag_s"]), Ts=float(cfg["controller"]["Ts"]),
                   delay=int(cfg["hal"]["latency_periods"]), status=job.get("status"))
        df = job.get("describing_function")  # predicted when the job ran (job_metrics)
        if df:
            row.update(df_freq_hz=df["freq_hz"], df_sigma_amp=df["sigma_amp"], df_u_amp_N=df["u_amp_N"])
        traj = load_trajectory(job_dir) if job.get("status") == "ok" else None
        if traj is not None:
            u = steady_line(traj["control.t"], traj["control.u_avg"], STEADY_FRACTION)
            sigma = steady_line(traj["control.t"], traj["control.sigma"], STEADY_FRACTION)
            if u and sigma:
                row.update(sim_freq_hz=u["centroid_hz"], sim_u_amp_N=u["amplitude"],
                           sim_sigma_amp=sigma["amplitude"])
        for key in ("freq", "sigma_amp", "u_amp"):
            unit = "_N" if key == "u_amp" else ("_hz" if key == "freq" else "")
            df_v, sim_v = row[f"df_{key}{unit}"], row[f"sim_{key}{unit}"]
            if df_v and sim_v:
                row[f"{key}_error"] = df_v / sim_v - 1.0
        rows.append(row)
    return sorted(rows, key=lambda r: (r["Ts"], r["delay"], r["lag_s"]))


def summary(rows: list[dict]) -> str:
    """The study's result in words, from its rows."""
    up = [r for r in rows if r["status"] == "ok" and r["freq_error"] is not None]
    parts = []
    if up:
        for key, what in (("freq_error", "frequency"), ("sigma_amp_error", "σ amplitude"),
                          ("u_amp_error", "command amplitude")):
            errs = [abs(r[key]) for r in up if r[key] is not None]
            if errs:
                parts.append(f"{what} within {100 * max(errs):.0f} % (median {100 * float(np.median(errs)):.0f} %)")
        text = f"Over the {len(up)} runs that stayed up, the describing function predicts the " + \
            ", ".join(parts) + "."
    else:
        text = "No run stayed up with a measurable cycle."
    fell = sorted({r["lag_s"] * 1e3 for r in rows if r["status"] != "ok"})
    if fell:
        text += (f" With τ = {', '.join(f'{v:g}' for v in fell)} ms the loop did not stay up: harmonic balance "
                 "predicts the cycle's frequency and size, not whether the slow motion around it stays stable.")
    return text


def job_metrics(exp) -> dict:
    """What each job of ``experiment=limit_cycle`` adds to its metrics.json when
    it runs: the describing function's prediction for its loop (the report
    then reads it instead of building the experiment again)."""
    return {"describing_function": predict_for(exp)}


def write_study(sweep_dir: Path, jobs: list[dict]) -> list[dict]:
    """limit_cycle.csv, limit_cycle.md and fig_limit_cycle.png; returns the rows."""
    sweep_dir = Path(sweep_dir)
    rows = study_rows(jobs)
    with open(sweep_dir / "limit_cycle.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(FIELDS))
        writer.writeheader()
        writer.writerows([{k: ("" if v is None else v) for k, v in r.items()} for r in rows])

    def num(v, spec):
        return "–" if v is None else format(v, spec)

    def pct(v):
        return "–" if v is None else f"{100 * v:+.0f} %"

    lines = ["# FOSMC's limit cycle behind an actuator lag: describing function against simulation\n",
             "Prediction: harmonic balance of the ideal relay, N(a) = 4h/(πa), with the loop linearised about "
             "the upright equilibrium (surface, equivalent control, lag τ, and a delay of half a control "
             "period for the zero-order hold plus hal.latency_periods; cpsmc.studies.describing). Simulation: the "
             "closed loop on the nonlinear model; the strongest line of the Welch spectra of u and σ over "
             "the last 20 % of the run (cpsmc.core.metrics.spectral_line: the power-weighted frequency of its "
             "main lobe, and the amplitude of a sine with the lobe's power).\n",
             "| lag τ (ms) | Ts (ms) | delay (periods) | status | f DF (Hz) | f sim (Hz) | error | "
             "σ amp DF (m/s) | σ amp sim | error | u amp DF (N) | u amp sim | error |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['lag_s'] * 1e3:g} | {r['Ts'] * 1e3:g} | {r['delay']} | {r['status']} | "
                     f"{num(r['df_freq_hz'], '.1f')} | {num(r['sim_freq_hz'], '.1f')} | {pct(r['freq_error'])} | "
                     f"{num(r['df_sigma_amp'], '.3g')} | {num(r['sim_sigma_amp'], '.3g')} | "
                     f"{pct(r['sigma_amp_error'])} | {num(r['df_u_amp_N'], '.3g')} | "
                     f"{num(r['sim_u_amp_N'], '.3g')} | {pct(r['u_amp_error'])} |")
    lines.append("\nError: prediction / simulation - 1. " + summary(rows))
    (sweep_dir / "limit_cycle.md").write_text("\n".join(lines) + "\n")
    _figure(sweep_dir, rows)
    return rows


def _figure(sweep_dir: Path, rows: list[dict]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(9, 3.8))
    groups = dict.fromkeys((r["Ts"], r["delay"]) for r in rows)
    for i, (ts, delay) in enumerate(groups):
        group = [r for r in rows if r["Ts"] == ts and r["delay"] == delay]
        lag = np.array([r["lag_s"] * 1e3 for r in group])
        color = f"C{i % 10}"
        label = f"Ts {ts * 1e3:g} ms" + (f", delay {delay}" if delay else "")
        for ax, key in zip(axes, ("freq_hz", "sigma_amp")):
            df = np.array([np.nan if r[f"df_{key}"] is None else r[f"df_{key}"] for r in group])
            sim = np.array([np.nan if r[f"sim_{key}"] is None else r[f"sim_{key}"] for r in group])
            ax.loglog(lag, df, "-", color=color, label=f"{label}: describing function")
            ax.loglog(lag, sim, "o", color=color, label=f"{label}: simulation")
    axes[0].set_ylabel("chattering frequency (Hz)")
    axes[1].set_ylabel("σ fundamental amplitude (m/s)")
    from matplotlib.ticker import NullFormatter

    lags = sorted({r["lag_s"] * 1e3 for r in rows})
    for ax in axes:
        ax.set_xticks(lags, [f"{v:g}" for v in lags])
        ax.xaxis.set_minor_formatter(NullFormatter())
        ax.set_xlabel("actuator lag τ (ms)")
        ax.grid(True, which="both", alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.suptitle("FOSMC behind a first-order actuator lag")
    fig.subplots_adjust(left=0.09, right=0.98, bottom=0.14, top=0.88, wspace=0.3)
    fig.savefig(sweep_dir / "fig_limit_cycle.png", dpi=90)
    plt.close(fig)


write_study.job_metrics = job_metrics  # the study's part of each job (cpsmc.analysis.report.STUDIES)
