"""experiment=discretization: how sampling sets each law's sliding accuracy.

A sampled r-th order sliding mode keeps |σ| = O(Ts^r) (Levant 1993, 2003):
about slope 1 for first-order sliding mode (FOSMC) and about 2 for the
second-order algorithms (STA, ASTA, twisting) on a log-log plot of the
steady-state |σ| against the control period. A boundary layer (fosmc_bl)
gives up finite-time sliding for continuity: its |σ| stays inside the layer,
so no power law is expected. This module turns a sweep of ``controller`` ×
``controller.Ts`` (× ``hal.latency_periods``, an input delay in periods, and
× ``hal.lag_s``, a first-order actuator lag, both applied by the simulated cart)
into:

======================  ==========================================================
discretization.csv      one row per run: controller, Ts, status, ISE, sigma_ss,
                        dsigma_ss and the chattering metrics (cpsmc.core.metrics)
slopes.csv / slopes.md  per controller: the least-squares slope of log σ_ss on
                        log Ts over the runs that stayed up, its 95 % interval
                        (Student t on the slope's standard error), the theory's
                        slope, and whether the interval holds it
fig_discretization.png  σ_ss against Ts per controller, log-log, with the fits
======================  ==========================================================
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

ROW_KEYS = ("status", "ise", "sigma_ss", "dsigma_ss", "chatter_freq_hz", "chatter_amp_N",
            "hf_power_fraction", "sigma_crossings_per_s")
#: Sliding order r of each law: |σ| = O(Ts^r). None: no power law is expected.
THEORY = {"fosmc": 1, "sta": 2, "asta": 2, "twisting": 2, "fosmc_bl": None, "lqr": None}
MIN_POINTS = 3


def study_rows(jobs: list[dict]) -> list[dict]:
    """One row per job of the sweep (its Ts from its resolved config), ordered by controller then Ts."""
    from cpsmc.analysis.report import job_config

    rows = []
    for job in jobs:
        cfg = job_config(job)
        ts = cfg.get("controller.Ts")
        alpha = _alpha_end(job) if job.get("status") == "ok" else None
        rows.append({"controller": job.get("controller"), "Ts": None if ts is None else float(ts), "alpha_end": alpha,
                     "delay": int(cfg.get("hal.latency_periods") or 0), "lag": float(cfg.get("hal.lag_s") or 0.0),
                     **{k: job.get(k) for k in ROW_KEYS}})
    return sorted(rows, key=lambda r: (str(r["controller"]), r["delay"], r["lag"], r["Ts"] or 0.0))


def _alpha_end(job: dict):
    """An adaptive law's gain α at the end of the run (its logged state
    ``alpha``: any registered law that names one), or None."""
    from cpsmc.controllers import controller_class
    from cpsmc.analysis.report import load_trajectory

    try:
        adaptive = "alpha" in controller_class(job.get("controller")).state_labels()
    except ValueError:  # not a registered law (here)
        return None
    traj = load_trajectory(Path(job["job_dir"]), 2000) if adaptive else None
    if not traj or "control.alpha" not in traj or not len(traj["control.alpha"]):
        return None
    return float(traj["control.alpha"][-1])


def fit_slope(ts: np.ndarray, sigma: np.ndarray) -> dict:
    """log σ = a + p log Ts by least squares: p, its standard error and 95 % interval."""
    from scipy import stats

    x, y = np.log(ts), np.log(sigma)
    fit = stats.linregress(x, y)
    n = len(x)
    half = float(stats.t.ppf(0.975, n - 2) * fit.stderr) if n > 2 else math.inf
    return {"slope": float(fit.slope), "stderr": float(fit.stderr), "low": float(fit.slope) - half,
            "high": float(fit.slope) + half, "intercept": float(fit.intercept), "points": n,
            "r2": float(fit.rvalue ** 2)}


def holds(fit: dict, theory: float) -> bool:
    """The verdict's one rule, for every law and every fit: the slope's 95 % interval holds the theory's order."""
    return bool(fit["low"] <= theory <= fit["high"])


def slopes(rows: list[dict]) -> list[dict]:
    """Per controller, input delay (periods) and actuator lag (s): the fitted
    slope over the runs that stayed up with σ_ss > 0."""
    out = []
    for name, delay, lag in dict.fromkeys((r["controller"], r["delay"], r["lag"]) for r in rows):
        group = [r for r in rows if r["controller"] == name and r["delay"] == delay and r["lag"] == lag]
        pts = [(r["Ts"], r["sigma_ss"]) for r in group if r["status"] == "ok" and r["Ts"] and r["sigma_ss"]]
        theory = THEORY.get(name)
        entry = {"controller": name, "delay": delay, "lag": lag, "theory": theory, "runs": len(group),
                 "stayed_up": len(pts)}
        if len(pts) >= MIN_POINTS:
            ts, sig = (np.array(v) for v in zip(*sorted(pts)))
            fit = fit_slope(ts, sig)
            entry.update(fit)
            entry["agrees"] = None if theory is None else holds(fit, theory)
            if theory is not None and len(ts) > WINDOW:
                entry["windows"] = [{"Ts_low": float(ts[i]), "Ts_high": float(ts[i + WINDOW - 1]),
                                     **{k: w[k] for k in ("slope", "low", "high")},
                                     "agrees": holds(w, theory)}
                                    for i in range(len(ts) - WINDOW + 1)
                                    for w in [fit_slope(ts[i:i + WINDOW], sig[i:i + WINDOW])]]
            local = np.diff(np.log(sig)) / np.diff(np.log(ts))  # between neighbouring periods
            entry["local_low"], entry["local_high"] = float(local.min()), float(local.max())
            alphas = [r["alpha_end"] for r in group if r.get("alpha_end") is not None]
            if alphas:
                entry["alpha_end_low"], entry["alpha_end_high"] = min(alphas), max(alphas)
        out.append(entry)
    return out


#: Neighbouring control periods (of the runs that stayed up) in one partial
#: fit: whether a law's verdict depends on which periods are fitted
#: (:func:`depends_on_periods`).
WINDOW = 5


def depends_on_periods(s: dict) -> str:
    """The fits over WINDOW consecutive periods whose verdict differs from the
    fit over all of them, said in one sentence ('' when none does)."""
    other = [w for w in s.get("windows", []) if w["agrees"] != s["agrees"]]
    if not other or abs(s["slope"]) < NOT_SLIDING_SLOPE:  # (that verdict is not about the theory's order)
        return ""
    verb = ("holds" if other[0]["agrees"] else "misses") if len(other) == 1 else \
        ("hold" if other[0]["agrees"] else "miss")
    spans = "; ".join(f"Ts {w['Ts_low']:g} to {w['Ts_high']:g} s: {w['slope']:.2f} [{w['low']:.2f}, "
                      f"{w['high']:.2f}]" for w in other)
    who = s["controller"] + (f" (delay {s['delay']}, lag {s['lag'] * 1e3:g} ms)" if s["delay"] or s["lag"] else "")
    return (f"{who}: the verdict depends on which periods are fitted. Of the {len(s['windows'])} fits over "
            f"{WINDOW} neighbouring periods (of those that stayed up), {len(other)} {verb} r = {s['theory']} ({spans}).")


NOT_SLIDING_SLOPE = 0.3  # |slope| below this: σ_ss does not depend on Ts


def _verdict(s: dict) -> str:
    if "slope" not in s:
        return f"too few runs stayed up ({s['stayed_up']} of {s['runs']})"
    if abs(s["slope"]) < NOT_SLIDING_SLOPE:
        return ("σ_ss does not depend on Ts: the law has not reached sliding within the run (σ_ss is its "
                "transient), so sampling is not what limits it")
    if s["theory"] is None:
        return "no power law expected"
    if s["agrees"]:
        return f"agrees with r = {s['theory']}"
    side = "steeper" if s["low"] > s["theory"] else "shallower"
    return f"{side} than r = {s['theory']}"


def why_not(s: dict) -> str:
    """Why a law's fitted slope misses its theory, from what the study measured."""
    r = s["theory"]
    holds = s["local_low"] <= r <= s["local_high"]
    text = (f"{s['controller']}: the fitted slope {s['slope']:.2f} misses r = {r}, but between neighbouring Ts the "
            f"local slope ranges over [{s['local_low']:.2f}, {s['local_high']:.2f}]"
            + (f", which holds r = {r}" if holds else "") + ". max |σ| of a sampled cycle depends on where the "
            "samples fall in it, a deterministic scatter that the fit's interval (which assumes independent "
            "residuals) does not count")
    if "alpha_end_low" in s:
        text += (f"; its adapted gain α ends in [{s['alpha_end_low']:.3g}, {s['alpha_end_high']:.3g}] at every Ts, so "
                 "the adaptation does not steepen it")
    return text + "."


def write_study(sweep_dir: Path, jobs: list[dict]) -> dict:
    """discretization.csv, slopes.csv/.md and the figure; returns the slopes."""
    sweep_dir = Path(sweep_dir)
    rows = study_rows(jobs)
    with open(sweep_dir / "discretization.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=["controller", "Ts", "delay", "lag", *ROW_KEYS, "alpha_end"])
        writer.writeheader()
        writer.writerows([{k: ("" if v is None else v) for k, v in r.items()} for r in rows])
    fits = slopes(rows)
    fields = ["controller", "delay", "lag", "theory", "runs", "stayed_up", "slope", "stderr", "low", "high", "r2",
              "agrees", "local_low", "local_high"]
    with open(sweep_dir / "slopes.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=fields, extrasaction="ignore")
        writer.writeheader()
        writer.writerows([{k: ("" if s.get(k) is None else s.get(k)) for k in fields} for s in fits])
    lines = ["# Sliding accuracy against the control period\n",
             "Least-squares slope of log σ_ss (max |σ| over the last 20 % of the run) on log Ts, over the runs "
             "that stayed up; 95 % interval from the slope's standard error (Student t). Theory: a sampled "
             "r-th order sliding mode keeps |σ| = O(Ts^r) (Levant 1993, 2003). Verdict, the same rule for every "
             f"law: the 95 % interval against the theory's order; where a fit over {WINDOW} neighbouring periods "
             "gives the other verdict, a sentence below the table says so.\n",
             "| controller | delay (periods) | lag (ms) | theory r | stayed up | slope | 95 % interval | R² | verdict |",
             "|---|---|---|---|---|---|---|---|---|"]
    for s in fits:
        has = "slope" in s
        theory = s["theory"] if s["theory"] is not None else "–"
        head = (f"| {s['controller']} | {s['delay']} | {s['lag'] * 1e3:g} | {theory} | "
                f"{s['stayed_up']} of {s['runs']} | ")
        lines.append(head + (f"{s['slope']:.2f} | " if has else "– | "))
        if has:
            lines[-1] += f"[{s['low']:.2f}, {s['high']:.2f}] | {s['r2']:.3f} | {_verdict(s)} |"
        else:
            lines[-1] += f"– | – | {_verdict(s)} |"
    for s in fits:
        if s.get("agrees") is False:
            lines.append("\n" + why_not(s))
    lines += ["\n" + said for said in map(depends_on_periods, fits) if said]
    if any(s["controller"] == "fosmc_bl" for s in fits):
        lines.append("\nfosmc_bl: inside its boundary layer |σ| < φ the law is linear, not sliding, so the "
                     "theory predicts no power law; its measured slope is shown for reference.")
    (sweep_dir / "slopes.md").write_text("\n".join(lines) + "\n")
    _figure(sweep_dir, rows, fits)
    return {"slopes": fits}


def _figure(sweep_dir: Path, rows: list[dict], fits: list[dict]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.8))
    for i, s in enumerate(fits):
        pts = [(r["Ts"], r["sigma_ss"], r["status"]) for r in rows if r["controller"] == s["controller"]
               and r["delay"] == s["delay"] and r["lag"] == s["lag"] and r["Ts"] and r["sigma_ss"]]
        if not pts:
            continue
        color = f"C{i % 10}"
        ok = [(t, v) for t, v, st in pts if st == "ok"]
        label = (s["controller"] + (f", delay {s['delay']}" if s["delay"] else "")
                 + (f", lag {s['lag'] * 1e3:g} ms" if s["lag"] else "")
                 + (f" (slope {s['slope']:.2f})" if "slope" in s else ""))
        if ok:
            ax.loglog(*zip(*ok), "o", color=color, label=label)
        if "slope" in s:
            t = np.array([min(p[0] for p in ok), max(p[0] for p in ok)])
            ax.loglog(t, np.exp(s["intercept"]) * t ** s["slope"], "-", color=color, lw=1)
    ax.set_xlabel("control period Ts (s)")
    ax.set_ylabel("steady-state max |σ| (m/s)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title("Sliding accuracy against sampling (runs that stayed up)")
    fig.subplots_adjust(left=0.13, right=0.97, bottom=0.12, top=0.92)
    fig.savefig(sweep_dir / "fig_discretization.png", dpi=90)
    plt.close(fig)
