"""What the paper leaves open, identified against its own numbers.

    python -m cpsmc.identify [--out DIR] [--quick]

Three questions the paper's text does not answer, each settled by fitting
our closed loops (Table 1's configuration: the printed model, section 3.1
gains, Ts = dt = 0.1 ms, 10 s) to the numbers it prints:

=====================  ==============================================================
energy normalisation   a stated list of candidates (raw ∫u² dt, over (M g)², per
                       unit time, over each run's own peak force, ∫|u| dt, the
                       mechanical work ∫|u ẏ| dt, the switching part ∫u_sw² dt),
                       each against the six STA and ASTA rows with the scale
                       the table states (its "×10²", read either way) and with
                       a fitted one: the first that fits within 5 %, a stated
                       scale before a fitted one
scenario sizes         which masses change, by what factor and from when; the
                       pulse's amplitude, duration and time: least squares on
                       the paper's per-scenario changes (Table 1's rows against
                       its nominal row, in percent: the numbers section 3.1
                       quotes), one set for all three controllers, and the best
                       set for each controller alone
FOSMC's row            its gain h, a boundary layer φ, the control period and
                       the integration step; then the surface, the initial
                       condition, the switching function (sign, saturation,
                       tanh) and the equivalent control (on, off), each scored
                       on θ, y, σ and the state norm: the
                       reachable ISE/IAE closest to the printed row, and
                       whether any setting has both what the text says of
                       FOSMC (its angle converges more slowly) and what the
                       table says (the smallest ISE)
=====================  ==============================================================

Every candidate scenario runs as a lane of the batched engine
(:mod:`cpsmc.engine.batch`: the single run's arithmetic, lane by lane). Outputs in
``--out`` (default ``identify/``): ``identified.json`` (what the Table 1
report reads when it is installed as ``cpsmc/data/identified.json``, which
``--install`` does) and ``identify.md`` (the text of docs/paper.md §6).
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import math
import sys
import time
from pathlib import Path
from typing import Optional

import numpy as np
from numba import njit

from cpsmc.analysis.report import paper_tables, scenario_text
from cpsmc.common.errors import refuse_output
from cpsmc.controllers.base import SlidingModeController
from cpsmc.core.scenarios import Scenario, scenario_of, schedule
from cpsmc.numerics import kernels

CONTROLLERS = ("fosmc", "sta", "asta")
SCENARIOS = ("nominal", "uncertainty", "disturbance")
METRICS = ("ise", "iae", "energy")
ENERGY_FIT_TOLERANCE = 0.05  # a normalisation "fits" when it puts STA and ASTA within 5 %


# --- the closed loops -------------------------------------------------------------------
class Table1Loops:
    """Table 1's closed loop for one controller, on as many scenario lanes as asked."""

    def __init__(self, controller: str, overrides: tuple = ()):
        from cpsmc.config.build import build
        from cpsmc.config.compose import compose

        self.exp = build(compose(["experiment=table1", f"controller={controller}", *overrides]))
        self.name = controller
        self.x0 = np.array(self.exp.config.x0, dtype=float)

    def run(self, scenarios: list[Scenario], log: bool = False, controller=None,
            dt: Optional[float] = None, x0: Optional[np.ndarray] = None) -> dict:
        """Metrics (arrays over lanes) of every scenario; ``log``: also the
        per-period log rows; ``controller``/``dt``: another law or step;
        ``x0``: each lane's initial state (lanes × 4), else the config's."""
        from cpsmc.engine.batch import run_batch

        s = self.exp.settings
        dt = s.dt if dt is None else dt
        ctrl = self.exp.controller if controller is None else controller
        params, convention = self.exp.design_model.params, self.exp.design_model.convention
        k, P, f = lane_schedules(scenarios, params, convention, dt)
        n_steps = int(round(s.duration_s / dt))
        n_sub = int(round(ctrl.Ts / dt))
        X0 = np.repeat(self.x0[None, :], len(scenarios), axis=0) if x0 is None else np.asarray(x0, dtype=float)
        out = run_batch(ctrl, X0, k, P, f, dt, n_steps, settle_band=s.settle_band, theta_limit=s.theta_limit,
                        y_limit=s.y_limit, log_every=n_sub if log else 0,
                        log_rows=n_steps // n_sub + 1 if log else 0)
        acc, ok = out.acc, out.status == kernels.ST_RUNNING
        result = {m: np.where(ok, acc[:, i], np.nan) for m, i in
                  (("ise", kernels.A_ISE_THETA), ("iae", kernels.A_IAE_THETA), ("energy", kernels.A_ENERGY))}
        result["ok"] = ok
        if log:
            result["logs"] = [out.logs[i, :out.rows[i]] for i in range(len(scenarios))]
        return result


def lane_schedules(scenarios: list[Scenario], params, convention: str, dt: float):
    """One shared set of segment starts (the union of every lane's) and each
    lane's parameters and force in every segment: the batched engine's
    (sched_k, sched_P, sched_f)."""
    from cpsmc.core.model import CartPoleModel

    lanes = [schedule(sc, params, dt) for sc in scenarios]
    bounds = np.array(sorted({int(b) for lane in lanes for b in lane.k}), dtype=np.int64)
    packed = {}
    P = np.empty((len(lanes), len(bounds), kernels.N_PARAMS))
    F = np.empty((len(lanes), len(bounds)))
    for i, lane in enumerate(lanes):
        for j, b in enumerate(bounds):
            seg = lane.segment(int(b))
            p = lane.params[seg]
            if p not in packed:
                packed[p] = CartPoleModel(p, convention).packed()
            P[i, j] = packed[p]
            F[i, j] = lane.force[seg]
    return bounds, P, F


def default_scenario(name: str) -> Scenario:
    """Our default scenario ``name`` (conf/scenario/, cpsmc.core.scenarios defaults)."""
    from cpsmc.core.scenarios import make_scenario

    return make_scenario(name)


def paper_rows() -> dict:
    return {(r["controller"], r["scenario"]): r for r in paper_tables()["table1"]["rows"]}


def percent_changes(metrics: dict, nominal: dict) -> dict:
    """Percent change of each metric against the nominal run's."""
    return {m: 100.0 * (metrics[m] / nominal[m] - 1.0) for m in METRICS}


def changes(rows: dict, controller: str, scenario: str) -> dict:
    """Percent change of each metric of ``scenario`` against nominal."""
    return percent_changes(rows[(controller, scenario)], rows[(controller, "nominal")])


# --- 1. energy normalisation --------------------------------------------------------------
def energy_candidates(log: np.ndarray, Ts: float, M: float, g: float, duration: float) -> dict:
    """Each candidate energy of one run from its per-period log rows (N, N·s, J ...)."""
    u, dy, usw = log[:, kernels.L_U], log[:, kernels.L_DY], log[:, kernels.L_USW]
    raw = float(np.sum(u * u) * Ts)
    peak = float(np.max(np.abs(u)))
    return {
        "raw ∫u² dt (N²·s)": raw,
        "∫u² dt / (M g)² (s)": raw / (M * g) ** 2,
        "∫u² dt / T, mean power (N²)": raw / duration,
        "∫(u / max|u|)² dt, own peak (s)": raw / peak ** 2 if peak > 0 else math.nan,
        "∫|u| dt (N·s)": float(np.sum(np.abs(u)) * Ts),
        "∫|u ẏ| dt, mechanical work (J)": float(np.sum(np.abs(u * dy)) * Ts),
        "∫u_sw² dt, switching part ((m/s²)²·s)": float(np.sum(usw * usw) * Ts),
    }


def readings(multiplier: float) -> dict:
    """The scales the table itself fixes (ours × scale = printed). Its energy
    column is printed "×10²" (a multiplier m), which reads two ways: the value
    in units of m (true = printed × m: scale 1/m), or the value multiplied by m
    for print (true = printed / m: scale m). The paper says neither."""
    return {f"printed × {multiplier:g}": 1.0 / multiplier, f"printed ÷ {multiplier:g}": multiplier}


def fit_energy(ours: dict, printed: dict, multiplier: float) -> list[dict]:
    """Each candidate against the six STA and ASTA rows (where our runs
    reproduce the paper's ISE and IAE; FOSMC's run differs from the paper's in
    more than its unit, see FOSMC's row):

    * ``free``: one free scale (least squares on log(scale·ours/printed)) and
      the largest error of the six rows under it;
    * ``fixed``: per reading of the table's multiplier (:func:`readings`), the
      largest error of the six rows under that fixed scale;
    * ``fit``: how the candidate fits the six rows within ENERGY_FIT_TOLERANCE:
      ``"fixed"`` (its best reading fits), ``"free"`` (only a fitted scale
      does) or None; ``scale`` and ``reading`` are the scale that fit uses (the
      free one when nothing fits) and its reading;
    * ``sta_asta_max_error``, ``fosmc_max_error``, ``errors``: the six rows'
      largest error, FOSMC's largest (the prediction for its three rows) and
      every row's, under ``scale``;
    * ``as_printed``: the median of ours / (printed × multiplier).

    Ordered best first: a fixed-scale fit before a free one (a scale the table
    states over one fitted to it), each by its six rows' largest error, then
    the candidates that fit neither way; candidates the six rows cannot tell
    apart (the same error to 1e-12, as a candidate and its rescaling) keep the
    order of :func:`energy_candidates`, the paper's own ∫u² dt (35) first."""
    keys = sorted(printed)
    second = np.array([k[0] != "fosmc" for k in keys])
    fixed_scales = readings(multiplier)
    out = []
    for name in next(iter(ours.values())):
        c = np.array([ours[k][name] for k in keys])
        p = np.array([printed[k] for k in keys])

        def worst(scale, rows):
            return float(np.max(np.abs(scale * c[rows] / p[rows] - 1.0)))

        free = float(np.exp(np.mean(np.log(p[second] / c[second]))))
        fixed = {reading: worst(scale, second) for reading, scale in fixed_scales.items()}
        reading = min(fixed, key=fixed.get)
        if fixed[reading] <= ENERGY_FIT_TOLERANCE:
            fit, scale = "fixed", fixed_scales[reading]
        else:
            fit, scale, reading = ("free" if worst(free, second) <= ENERGY_FIT_TOLERANCE else None), free, None
        err = scale * c / p - 1.0
        out.append({"candidate": name, "fit": fit, "scale": scale, "reading": reading,
                    "free": {"scale": free, "sta_asta_max_error": worst(free, second)},
                    "fixed": fixed,
                    "sta_asta_max_error": float(np.max(np.abs(err[second]))),
                    "fosmc_max_error": float(np.max(np.abs(err[~second]))),
                    "as_printed": float(np.median(c / (p * multiplier))),
                    "errors": {f"{k[0]}/{k[1]}": float(e) for k, e in zip(keys, err)},
                    "values": {f"{k[0]}/{k[1]}": float(v) for k, v in zip(keys, c)}})
    rank = {"fixed": 0, "free": 1, None: 2}
    return sorted(out, key=lambda r: (rank[r["fit"]], round(r["sta_asta_max_error"], 12)))  # stable: ties keep order


# --- 2. scenario sizes ----------------------------------------------------------------------
MASSES = ("pendulum", "cart", "both")


def uncertainty_grid(quick: bool) -> list[dict]:
    factors = (0.5, 0.8, 1.2, 1.6, 2.0) if quick else (0.25, 0.5, 0.7, 0.8, 0.9, 1.1, 1.2, 1.4, 1.6, 2.0, 2.5, 3.0)
    starts = (0.0, 1.0, 3.0) if quick else (0.0, 0.25, 0.5, 1.0, 2.0, 3.0, 5.0)
    return [{"masses": m, "factor": f, "start_s": s} for m, f, s in itertools.product(MASSES, factors, starts)]


def disturbance_grid(quick: bool) -> list[dict]:
    amps = (-10.0, -2.0, 2.0, 10.0) if quick else (-50.0, -20.0, -10.0, -5.0, -2.0, -1.0, 1.0, 2.0, 5.0, 10.0,
                                                   20.0, 50.0)
    durations = (0.01, 0.1) if quick else (0.01, 0.05, 0.1, 0.2, 0.5, 1.0)
    starts = (1.0, 3.0) if quick else (0.5, 1.0, 2.0, 3.0, 5.0)
    return [{"amplitude_N": a, "duration_s": d, "start_s": s} for a, d, s in itertools.product(amps, durations, starts)]


def refine(best: dict, kind: str, quick: bool = False) -> list[dict]:
    """A finer grid around a grid point (``quick``: three points an axis)."""
    n = 3 if quick else 7
    if kind == "uncertainty":
        f, s = best["factor"], best["start_s"]
        shifts = (-0.5, 0.0, 0.5) if quick else (-0.5, -0.2, 0.0, 0.2, 0.5)
        return [{"masses": best["masses"], "factor": float(a), "start_s": float(b)}
                for a in np.linspace(0.85 * f, 1.15 * f, n) for b in sorted({max(0.0, s + d) for d in shifts})]
    a, d, s = best["amplitude_N"], best["duration_s"], best["start_s"]
    return [{"amplitude_N": float(x), "duration_s": float(y), "start_s": float(z)}
            for x in np.linspace(0.7 * a, 1.3 * a, n) for y in np.geomspace(0.6 * d, 1.6 * d, 3 if quick else 5)
            for z in sorted({max(0.05, s + e) for e in (-0.5, 0.0, 0.5)})]


def scenario_fit(loops: dict, kind: str, candidates: list[dict], nominal: dict, target: dict,
                 progress: bool) -> list[dict]:
    """Each candidate's percent changes against our nominal run, per controller
    and metric, and their squared distance (percentage points²) from the
    paper's, per controller and summed."""
    results = []
    per_ctrl = {}
    for name, loop in loops.items():
        t0 = time.perf_counter()
        per_ctrl[name] = loop.run([scenario_of(kind, c) for c in candidates])
        if progress:
            print(f"  {kind}: {len(candidates)} candidates x {name} in {time.perf_counter() - t0:.1f} s",
                  file=sys.stderr)
    for i, cand in enumerate(candidates):
        entry = {"values": cand, "changes": {}, "sse": {}}
        for name in loops:
            r = per_ctrl[name]
            ch = percent_changes({m: float(r[m][i]) for m in METRICS}, nominal[name]) if r["ok"][i] \
                else dict.fromkeys(METRICS, math.nan)
            entry["changes"][name] = ch
            entry["sse"][name] = float(sum((ch[m] - target[name][m]) ** 2 for m in METRICS))
        entry["total"] = float(sum(entry["sse"].values()))
        results.append(entry)
    return results


def best_of(results: list[dict], key=lambda e: e["total"]) -> dict:
    finite = [e for e in results if math.isfinite(key(e))]
    return min(finite, key=key)


def fit_scenario(loops, kind, nominal, target, quick, progress) -> dict:
    grid = scenario_fit(loops, kind, uncertainty_grid(quick) if kind == "uncertainty" else disturbance_grid(quick),
                        nominal, target, progress)
    joint = best_of(grid)
    fine = scenario_fit(loops, kind, refine(joint["values"], kind, quick), nominal, target, progress)
    joint = best_of(grid + fine)
    alone = {name: best_of(grid + fine, key=lambda e, n=name: e["sse"][n]) for name in loops}
    return {"joint": joint, "alone": alone, "evaluated": len(grid) + len(fine)}


# --- 3. FOSMC's row ----------------------------------------------------------------------
def fosmc_search(quick: bool, progress: bool) -> list[dict]:
    """ISE, IAE, energy of FOSMC over h × φ × Ts × dt, nominal scenario."""
    from cpsmc.config.build import build_controller

    loops = {"fosmc": Table1Loops("fosmc"), "fosmc_bl": Table1Loops("fosmc_bl")}
    hs = (0.68, 1.36, 2.72) if quick else (0.17, 0.34, 0.68, 1.0, 1.36, 2.0, 2.72, 5.44)
    phis = (0.0, 0.01) if quick else (0.0, 1e-3, 1e-2, 0.05, 0.1)
    steps = ((1e-4, 1e-4), (1e-3, 1e-4)) if quick else ((1e-5, 1e-5), (1e-4, 1e-5), (1e-4, 1e-4), (1e-3, 1e-4),
                                                         (1e-2, 1e-4), (1e-3, 1e-3), (1e-2, 1e-3))
    out = []
    t0 = time.perf_counter()
    for h, phi, (Ts, dt) in itertools.product(hs, phis, steps):
        loop = loops["fosmc_bl" if phi else "fosmc"]
        ccfg = dataclasses.replace(loop.exp.config.controller, h=h, **({"phi": phi} if phi else {}))
        ctrl = build_controller(ccfg, loop.exp.design_model, Ts)
        r = loop.run([Scenario("nominal")], controller=ctrl, dt=dt)
        out.append({"h": h, "phi": phi, "Ts": Ts, "dt": dt, "ok": bool(r["ok"][0]),
                    **{m: float(r[m][0]) for m in METRICS}})
    if progress:
        print(f"  FOSMC: {len(out)} settings in {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    return out


@dataclasses.dataclass
class TanhGains:
    h: float = 1.36
    phi: float = 0.01


class TanhFOSMC(SlidingModeController):
    """FOSMC with a smooth switching function, u_sw = -h tanh(σ/φ): one of the
    switching functions the paper may have used (a lane of the FOSMC search
    only, not a registered controller)."""

    name = "fosmc_tanh"
    Gains = TanhGains

    @staticmethod
    @njit(nogil=True)
    def law(gains, state, sigma, Ts):
        return -gains.h * np.tanh(sigma / gains.phi)


#: The error signals an ISE/IAE may be computed on: log columns → e(t) per row.
ERROR_SIGNALS = {
    "θ": lambda L: L[:, kernels.L_THETA],
    "y": lambda L: L[:, kernels.L_Y],
    "σ": lambda L: L[:, kernels.L_SIGMA],
    "|x|": lambda L: np.sqrt(L[:, kernels.L_THETA] ** 2 + L[:, kernels.L_DTHETA] ** 2 + L[:, kernels.L_Y] ** 2
                             + L[:, kernels.L_DY] ** 2),
}


def log_metrics(log: np.ndarray, Ts: float, band: float) -> dict:
    """ISE and IAE of every error signal from a run's per-period log (the
    rectangle rule at Ts over the rows before the last), and θ's settling
    time (s): the first row after the last one outside ``band`` (inf if it
    never comes back within it, 0 if it never leaves)."""
    out = {}
    for name, signal in ERROR_SIGNALS.items():
        e = signal(log)[:-1]
        out[name] = {"ise": float(np.sum(e * e) * Ts), "iae": float(np.sum(np.abs(e)) * Ts)}
    outside = np.nonzero(np.abs(log[:, kernels.L_THETA]) > band)[0]
    out["settle_s"] = float(log[outside[-1] + 1, kernels.L_T]) if len(outside) and outside[-1] + 1 < len(log) \
        else (0.0 if not len(outside) else math.inf)
    return out


def widened_search(quick: bool, progress: bool) -> dict:
    """FOSMC at the paper's h, Ts and dt over what else the paper leaves open:
    the sliding surface, the initial condition, the switching function and
    the equivalent control (added, or left out: u = u_sw / b, the surface's
    Keq zeroed), each lane scored on every error signal (:data:`ERROR_SIGNALS`); and STA
    and ASTA (the paper's settings) from the same initial conditions, to test
    the paper's text against its table."""
    from cpsmc.config.build import build_controller, build_surface, resolve_surface_c
    from cpsmc.config.typed import typed_group

    # The plants: Table 1's (the printed, hanging model) and the upright one, where
    # section 3.1's surface is carried with its sliding poles (the preset surface).
    plants = {"printed": (), "upright": ("plant.model=upright",)}
    loops = {p: Table1Loops("fosmc", o) for p, o in plants.items()}
    loop = loops["printed"]
    Ts, band = loop.exp.controller.Ts, loop.exp.settings.settle_band
    printed_c = np.asarray(loop.exp.config.controller.paper_c, dtype=float)
    up = loops["upright"]
    surfaces = {"printed c (3.1)": ("printed", printed_c),
                "section 3.2's c": ("printed", np.array([0.2526, 16.37, 6.45])),
                "3.1's poles, upright plant": ("upright", resolve_surface_c(up.exp.config.controller,
                                                                           up.exp.design_model))}
    x0s = {"θ0 = 0.1": [0.1, 0, 0, 0], "θ0 = -0.1": [-0.1, 0, 0, 0], "θ0 = 0.1, θ̇0 = 0.1": [0.1, 0.1, 0, 0],
           "θ0 = 0.1, y0 = 0.1": [0.1, 0, 0.1, 0]}
    switches = {"sign": ("fosmc", {}), "sat φ = 0.001": ("fosmc_bl", {"phi": 1e-3}),
                "sat φ = 0.01": ("fosmc_bl", {"phi": 1e-2}), "tanh φ = 0.001": (TanhFOSMC, {"phi": 1e-3}),
                "tanh φ = 0.01": (TanhFOSMC, {"phi": 1e-2})}
    equivalent = ("on", "off")
    if quick:
        surfaces = {k: surfaces[k] for k in ("printed c (3.1)", "3.1's poles, upright plant")}
        x0s = dict(list(x0s.items())[:2])
        switches = {k: switches[k] for k in ("sign", "tanh φ = 0.01")}
    X0 = np.array(list(x0s.values()), dtype=float)
    scenarios = [Scenario("nominal")] * len(X0)
    t0 = time.perf_counter()
    rows = []
    for (sname, (plant, c)), (wname, (law, extra)), ueq in itertools.product(surfaces.items(), switches.items(),
                                                                              equivalent):
        lp = loops[plant]
        design = lp.exp.design_model
        base = dataclasses.replace(lp.exp.config.controller, c=[float(v) for v in c], allow_unstable_surface=True)
        if isinstance(law, str):  # that registered law with the loop's gains and this switch's own
            ctrl = build_controller(typed_group("controller", {**dataclasses.asdict(base), "name": law, **extra}),
                                    design, Ts)
        else:
            ctrl = law(build_surface(base, design), Ts, u_limit=base.u_limit, model=design, h=base.h, **extra)
        if ueq == "off":  # the kernels add Keq·x: with Keq = 0 the law's u_sw alone drives the cart
            ctrl.surface = dataclasses.replace(ctrl.surface, Keq=np.zeros_like(ctrl.surface.Keq))
        r = lp.run(scenarios, log=True, controller=ctrl, x0=X0)
        for j, xname in enumerate(x0s):
            rows.append({"surface": sname, "plant": plant, "x0": xname, "switch": wname, "u_eq": ueq,
                         "ok": bool(r["ok"][j]), **log_metrics(r["logs"][j], Ts, band)})
    others = {}  # STA and ASTA with the paper's settings, on each plant, from the same initial conditions
    for plant in dict.fromkeys(p for p, _ in surfaces.values()):
        for name in ("sta", "asta"):
            r = Table1Loops(name, plants[plant]).run(scenarios, log=True, x0=X0)
            others[(plant, name)] = {xname: {"ok": bool(r["ok"][j]), **log_metrics(r["logs"][j], Ts, band)}
                                     for j, xname in enumerate(x0s)}
    if progress:
        print(f"  FOSMC widened: {len(rows)} settings x {len(ERROR_SIGNALS)} error signals in "
              f"{time.perf_counter() - t0:.1f} s", file=sys.stderr)
    return {"rows": rows, "others": others, "band": band,
            "axes": {"surface": list(surfaces), "x0": list(x0s), "switch": list(switches),
                     "u_eq": list(equivalent), "signal": list(ERROR_SIGNALS)}}


#: The error signals FOSMC's ISE is compared on with STA's and ASTA's: σ is left
#: out, each law's σ being measured on its own surface.
COMPARABLE_SIGNALS = ("θ", "y", "|x|")


def widened_verdict(search: dict, target: dict) -> dict:
    """The searched settings closest to the printed FOSMC row (log distance on
    ISE and IAE, each setting on each error signal; settings with the same
    numbers, as mirrored initial conditions give, listed once), whether any is
    within 10 % on both, and the paper against itself: the settings where
    FOSMC's angle settles later than both STA's and ASTA's (its Fig. 3 and
    text), those where its ISE is below both (its Table 1) on a signal of
    :data:`COMPARABLE_SIGNALS`, and both at once. STA and ASTA run on the same
    plant, from the same initial condition."""
    scored, both, smallest, pairs, slower = [], [], 0, 0, 0
    for r in search["rows"]:
        if not r["ok"]:
            continue
        sta, asta = (search["others"][(r["plant"], n)][r["x0"]] for n in ("sta", "asta"))
        later = r["settle_s"] > max(sta["settle_s"], asta["settle_s"])
        slower += later
        for sig in search["axes"]["signal"]:
            m = r[sig]
            d = math.hypot(math.log(m["ise"] / target["ise"]), math.log(m["iae"] / target["iae"]))
            scored.append({"surface": r["surface"], "x0": r["x0"], "switch": r["switch"], "u_eq": r["u_eq"],
                           "signal": sig, "ise": m["ise"], "iae": m["iae"], "distance": d})
            if sig not in COMPARABLE_SIGNALS:
                continue
            pairs += 1
            smaller = m["ise"] < min(sta[sig]["ise"], asta[sig]["ise"])
            smallest += smaller
            if later and smaller:
                both.append({"surface": r["surface"], "x0": r["x0"], "switch": r["switch"], "u_eq": r["u_eq"],
                             "signal": sig})
    scored.sort(key=lambda e: e["distance"])
    closest, seen = [], set()
    for e in scored:
        if (e["ise"], e["iae"]) not in seen and len(closest) < 5:
            seen.add((e["ise"], e["iae"]))
            closest.append(e)
    best = closest[0] if closest else None
    close = best is not None and abs(best["ise"] / target["ise"] - 1) <= 0.1 \
        and abs(best["iae"] / target["iae"] - 1) <= 0.1
    return {"closest": closest, "reproduces": close, "evaluated": len(scored), "compared": pairs,
            "stayed_up": sum(r["ok"] for r in search["rows"]), "settings": len(search["rows"]),
            "stayed_up_by_u_eq": {v: sum(r["ok"] for r in search["rows"] if r["u_eq"] == v)
                                  for v in search["axes"]["u_eq"]},
            "fosmc_slower": slower, "smallest_ise": smallest, "slower_and_smaller_ise": both,
            "band": search["band"]}


# --- the whole identification ----------------------------------------------------------------
def identify(quick: bool = False, progress: bool = True) -> dict:
    paper = paper_rows()
    multiplier = _multiplier()
    loops = {name: Table1Loops(name) for name in CONTROLLERS}
    design = loops["fosmc"].exp.design_model.params
    Ts = loops["fosmc"].exp.controller.Ts
    duration = loops["fosmc"].exp.settings.duration_s

    # Our defaults: the nine runs, with their per-period logs.
    defaults, ours_energy = {}, {}
    for name, loop in loops.items():
        r = loop.run([default_scenario(s) for s in SCENARIOS], log=True)
        for j, s in enumerate(SCENARIOS):
            defaults[(name, s)] = {m: float(r[m][j]) for m in METRICS}
            ours_energy[(name, s)] = energy_candidates(r["logs"][j], Ts, design.M, design.g, duration)
    printed_energy = {k: v["energy"] for k, v in paper.items()}
    energy = fit_energy(ours_energy, printed_energy, multiplier)
    best = energy[0]
    chosen = best["fit"] and {"candidate": best["candidate"], "scale": best["scale"], "fit": best["fit"],
                              "reading": best["reading"],
                              "ratio": {k: best["scale"] * v / printed_energy[tuple(k.split("/"))]
                                        for k, v in best["values"].items()}}

    nominal = {name: defaults[(name, "nominal")] for name in CONTROLLERS}
    fits = {}
    for kind in ("uncertainty", "disturbance"):
        target = {name: changes(paper, name, kind) for name in CONTROLLERS}
        fits[kind] = fit_scenario(loops, kind, nominal, target, quick, progress)
        fits[kind]["target"] = target
        fits[kind]["defaults"] = {name: percent_changes(defaults[(name, kind)], nominal[name])
                                  for name in CONTROLLERS}

    fosmc = fosmc_search(quick, progress)
    target_row = paper[("fosmc", "nominal")]
    widened = widened_search(quick, progress)

    def distance(r):  # log distance on ISE and IAE (the energy's unit is what part 1 identifies)
        return math.hypot(math.log(r["ise"] / target_row["ise"]), math.log(r["iae"] / target_row["iae"])) \
            if r["ok"] else math.inf

    closest = sorted(fosmc, key=distance)[:5]

    # Table 1 under the identified scenarios: the rows the report sets beside ours.
    identified_rows = {}
    for name, loop in loops.items():
        r = loop.run([Scenario("nominal"), scenario_of("uncertainty", fits["uncertainty"]["joint"]["values"]),
                      scenario_of("disturbance", fits["disturbance"]["joint"]["values"])])
        for j, s in enumerate(SCENARIOS):
            identified_rows[f"{name}/{s}"] = {m: float(r[m][j]) for m in METRICS}
    return {
        "command": "python -m cpsmc.identify" + (" --quick" if quick else ""),
        "quick": quick,
        "energy": {"candidates": energy, "chosen": chosen, "tolerance": ENERGY_FIT_TOLERANCE, "multiplier": multiplier},
        "scenarios": {kind: {"joint": fits[kind]["joint"], "alone": fits[kind]["alone"],
                             "target": fits[kind]["target"], "defaults": fits[kind]["defaults"],
                             "evaluated": fits[kind]["evaluated"]} for kind in fits},
        "fosmc": {"target": {m: target_row[m] for m in METRICS}, "closest": closest, "searched": len(fosmc),
                  "stayed_up": sum(r["ok"] for r in fosmc),
                  "ise_range": [min(r["ise"] for r in fosmc if r["ok"]), max(r["ise"] for r in fosmc if r["ok"])],
                  "default": defaults[("fosmc", "nominal")],
                  "widened": {**widened_verdict(widened, target_row), "axes": widened["axes"],
                              "settle_s": {"fosmc": next(r["settle_s"] for r in widened["rows"]
                                                         if r["surface"] == widened["axes"]["surface"][0]
                                                         and r["switch"] == "sign" and r["u_eq"] == "on"
                                                         and r["x0"] == widened["axes"]["x0"][0]),
                                           **{n: widened["others"][("printed", n)][widened["axes"]["x0"][0]]
                                              ["settle_s"] for n in ("sta", "asta")}}}},
        "identified_rows": identified_rows,
        "default_rows": {f"{k[0]}/{k[1]}": v for k, v in defaults.items()},
    }


def _multiplier() -> float:
    return float(paper_tables()["table1"]["energy_multiplier"])


# --- the report --------------------------------------------------------------------------------
def markdown(result: dict) -> str:
    e = result["energy"]
    m = e["multiplier"]
    tol = 100 * e["tolerance"]
    lines = [f"Generated by `{result['command']}` (the closed loops of `experiment=table1`; "
             "every candidate a lane of the batched engine).", "",
             "### Energy normalisation", "",
             "Each candidate is judged on the six STA and ASTA rows, where our runs reproduce the paper's ISE "
             "and IAE (FOSMC's run differs from the paper's in more than its unit: its row, below). *Free "
             "scale*: one scale fitted to those rows (least squares on the log ratio) and their largest error "
             f"under it. *Fixed*: the largest error under the scale the table itself states, its energy "
             f"column's ×{m:g} read either way (the value in units of {m:g}, or the value multiplied by {m:g} "
             f"for print). A candidate fits when its six rows are within {tol:.0f} %; a fixed scale that fits "
             "is preferred to a fitted one. *FOSMC*: the largest error of FOSMC's three rows under the "
             "candidate's scale (fixed if it fits, else free), its prediction for them.", "",
             f"| candidate | free scale | STA/ASTA, free | STA/ASTA, printed × {m:g} | STA/ASTA, printed ÷ {m:g} "
             "| fits | FOSMC max error |",
             "|---|---|---|---|---|---|---|"]
    for c in e["candidates"]:
        fixed = [c["fixed"][k] for k in readings(m)]
        fits = {"fixed": f"fixed ({c['reading']})", "free": "free scale", None: "no"}[c["fit"]]
        lines.append(f"| {c['candidate']} | {c['free']['scale']:.4g} | {100 * c['free']['sta_asta_max_error']:.1f} % | "
                     f"{100 * fixed[0]:.1f} % | {100 * fixed[1]:.1f} % | {fits} | "
                     f"{100 * c['fosmc_max_error']:.0f} % |")
    best = e["candidates"][0]
    chosen = e["chosen"]
    if chosen:
        fixed_fits = [c for c in e["candidates"] if c["fit"] == "fixed"]
        free_fits = [c for c in e["candidates"] if c["fit"] == "free"]
        nearest = min(e["candidates"], key=lambda c: min(c["fixed"].values()))
        reading = min(nearest["fixed"], key=nearest["fixed"].get)
        tied = [c["candidate"] for c in e["candidates"][1:]
                if c["fit"] == best["fit"] and abs(c["sta_asta_max_error"] - best["sta_asta_max_error"]) < 1e-12]
        why = (f"its scale is the table's own ({chosen['reading']})" if chosen["fit"] == "fixed" else
               f"no candidate fits with the table's own scale (the closest: {nearest['candidate']}, "
               f"{reading}, {100 * nearest['fixed'][reading]:.1f} %), and it fits best with a scale of its own")
        if tied:
            why += (f"; the six rows do not tell it from {', '.join(tied)} (the same errors: one candidate up to a "
                    "constant), and the first of the stated list is taken"
                    + (", the paper's own definition ∫u² dt (35)" if best["candidate"].startswith("raw ∫u² dt")
                       else ""))
        lines += ["", f"{len(fixed_fits)} of {len(e['candidates'])} candidates fit STA and ASTA within {tol:.0f} % "
                      f"with the table's scale, {len(free_fits)} more only with a scale of their own. Chosen: "
                      f"**{best['candidate']}** × {best['scale']:.4g} (largest STA/ASTA error "
                      f"{100 * best['sta_asta_max_error']:.1f} %): {why}. The Table 1 report's *identified* "
                      f"energy ratio uses it. Under it FOSMC is off by {100 * best['fosmc_max_error']:.0f} %, "
                      "and under every candidate that fits by at least "
                      f"{100 * min(c['fosmc_max_error'] for c in fixed_fits + free_fits):.0f} %: that difference "
                      "is in the run (FOSMC's row, below), not in the unit."]
    else:
        lines += ["", f"No candidate fits STA and ASTA within {tol:.0f} % (best: {best['candidate']}, "
                      f"{100 * best['sta_asta_max_error']:.1f} %): the energy column stays compared by ranking only."]
    for kind in ("uncertainty", "disturbance"):
        s = result["scenarios"][kind]
        joint = s["joint"]
        lines += ["", f"### The {kind} scenario", "",
                  f"Least squares over {s['evaluated']} candidates (a grid, then a finer grid around its best) on "
                  f"the paper's percent changes of ISE, IAE and energy against its nominal row, all three "
                  "controllers at once. Identified: **" + scenario_text(kind, joint["values"]) + "** "
                  f"(residual {math.sqrt(joint['total'] / 9):.2f} percentage points RMS over 9 changes).", "",
                  "| controller | metric | paper | ours, defaults | ours, identified |", "|---|---|---|---|---|"]
        for name in CONTROLLERS:
            for m in METRICS:
                lines.append(f"| {name} | {m} | {s['target'][name][m]:+.2f} % | {s['defaults'][name][m]:+.2f} % | "
                             f"{joint['changes'][name][m]:+.2f} % |")
        lines += ["", "Each controller alone:", ""]
        for name in CONTROLLERS:
            a = s["alone"][name]
            lines.append(f"- {name}: {scenario_text(kind, a['values'])} (residual "
                         f"{math.sqrt(a['sse'][name] / 3):.2f} points RMS over its 3 changes; the joint set: "
                         f"{math.sqrt(joint['sse'][name] / 3):.2f})")
        worst = max(math.sqrt(joint["sse"][n] / 3) for n in CONTROLLERS)
        lines += ["", ("One set explains all three controllers" if worst <= 2.0 else
                       "No one set explains all three controllers") +
                  f" (largest per-controller residual of the joint set: {worst:.2f} points RMS; bar 2 points)."]
    f = result["fosmc"]
    t, d = f["target"], f["default"]
    lines += ["", "### FOSMC's row", "",
              f"Searched {f['searched']} settings: gain h, boundary layer φ (0: the ideal sign), control period "
              "Ts and integration step dt (RK4; Simulink's variable-step solver is not available here), nominal "
              f"scenario. Printed: ISE {t['ise']:.4g}, IAE {t['iae']:.4g}; ours with the paper's settings: ISE "
              f"{d['ise']:.4g}, IAE {d['iae']:.4g}. Closest (log distance on ISE and IAE):", "",
              "| h | φ | Ts (s) | dt (s) | ISE | IAE | energy (N²s) |", "|---|---|---|---|---|---|---|"]
    for r in f["closest"]:
        lines.append(f"| {r['h']:g} | {r['phi']:g} | {r['Ts']:g} | {r['dt']:g} | {r['ise']:.4g} | {r['iae']:.4g} | "
                     f"{r['energy']:.4g} |")
    c = f["closest"][0]
    close = abs(c["ise"] / t["ise"] - 1) <= 0.1 and abs(c["iae"] / t["iae"] - 1) <= 0.1
    lines += ["", (f"A setting reproduces the printed ISE and IAE within 10 %: h = {c['h']:g}, φ = {c['phi']:g}, "
                   f"Ts = {c['Ts']:g} s, dt = {c['dt']:g} s." if close else
                   f"No searched setting reproduces the printed row within 10 %: the closest is off by "
                   f"{100 * (c['ise'] / t['ise'] - 1):+.0f} % in ISE and {100 * (c['iae'] / t['iae'] - 1):+.0f} % "
                   "in IAE.")]
    low, high = f["ise_range"]
    lines += ["", f"Over the {f['stayed_up']} searched settings that stayed up, ISE lies between {low:.4g} and "
                  f"{high:.4g}: {'none' if low > t['ise'] else 'some'} below the printed {t['ise']:.4g}. The ISE is "
                  "set by the reaching phase and the sliding poles of the surface, which none of these settings "
                  "moves much; the ideal sign's chattering (which the boundary layer removes) changes the energy, "
                  "not the ISE."]
    w = f["widened"]
    axes = w["axes"]
    lines += ["", f"Widened, at the paper's h, Ts and dt: {len(axes['surface'])} surfaces ({'; '.join(axes['surface'])}) × "
                  f"{len(axes['x0'])} initial conditions ({'; '.join(axes['x0'])}) × {len(axes['switch'])} switching "
                  f"functions ({'; '.join(axes['switch'])}) × the equivalent control {' or '.join(axes['u_eq'])} "
                  f"(off: u = u_sw / b, the surface's u_eq = Keq·x left out), {w['settings']} settings, "
                  f"{w['stayed_up']} of them stayed up ("
                  + "; ".join(f"u_eq {v}: {w['stayed_up_by_u_eq'][v]}" for v in axes["u_eq"])
                  + f"); each scored with ISE and IAE on {len(axes['signal'])} error "
                  f"signals ({', '.join(axes['signal'])}; from the log at Ts), so the printed row could be of another "
                  "signal than θ. Closest:", "",
              "| surface | initial condition | switching | u_eq | signal | ISE | IAE |",
              "|---|---|---|---|---|---|---|"]
    for r in w["closest"]:
        lines.append(f"| {r['surface']} | {r['x0']} | {r['switch']} | {r['u_eq']} | {r['signal']} | {r['ise']:.4g} "
                     f"| {r['iae']:.4g} |")
    if not w["closest"]:
        verdict = "None stayed up."
    elif w["reproduces"]:
        verdict = "The first reproduces the printed FOSMC row within 10 % on ISE and IAE."
    else:
        c = w["closest"][0]
        verdict = (f"None reproduces it within 10 %: the closest is off by {100 * (c['ise'] / t['ise'] - 1):+.0f} % "
                   f"in ISE and {100 * (c['iae'] / t['iae'] - 1):+.0f} % in IAE.")
    lines += ["", verdict,
              "", "The paper against itself. Its text says FOSMC's angle converges more slowly than STA's and "
                  "ASTA's (its Fig. 3), while its Table 1 gives FOSMC the smallest ISE. With the paper's settings our "
                  f"θ settles (|θ| < {w['band']:g} rad for good) at {w['settle_s']['fosmc']:.3g} s for FOSMC, "
                  f"{w['settle_s']['sta']:.3g} s for STA and {w['settle_s']['asta']:.3g} s for ASTA. Over the "
                  f"{w['stayed_up']} settings that stayed up, FOSMC settles later than both STA and ASTA (on the same "
                  f"plant, from the same initial condition) in {w['fosmc_slower']}; its ISE is below both theirs (on "
                  f"the same error signal: {', '.join(COMPARABLE_SIGNALS)}; σ is each law's own) in "
                  f"{w['smallest_ise']} of the {w['compared']} pairs of setting and signal; both at once in "
                  f"{len(w['slower_and_smaller_ise'])}: "
                  + ("no searched setting has both, so no run of these reproduces the text and the table at once."
                     if not w["slower_and_smaller_ise"] else "some settings have both.")]
    return "\n".join(lines) + "\n"


def main(argv: Optional[list[str]] = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m cpsmc.identify", description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default="identify", help="output directory (default: identify/)")
    ap.add_argument("--quick", action="store_true", help="coarse grids and coarse refinements (for tests and a first look)")
    ap.add_argument("--install", action="store_true",
                    help="also write cpsmc/data/identified.json and docs/paper.md §6 (a source checkout)")
    args = ap.parse_args(argv)
    out = Path(args.out)
    refuse_output("--out", out, "directory")
    out.mkdir(exist_ok=True)
    t0 = time.perf_counter()
    result = identify(quick=args.quick)
    (out / "identified.json").write_text(json.dumps(result, indent=1, sort_keys=True) + "\n")
    text = markdown(result)
    (out / "identify.md").write_text(text)
    if args.install:
        install(result, text)
    print(f"identify: {out / 'identify.md'} ({time.perf_counter() - t0:.0f} s)")
    return 0


DOC_START = "<!-- generated by python -m cpsmc.identify --install: do not edit below -->"
DOC_END = "<!-- end of python -m cpsmc.identify -->"


def install(result: dict, text: str) -> None:
    """The result into the package (the Table 1 report's identified columns)
    and its text into docs/paper.md between the markers."""
    from cpsmc.common.resources import PACKAGE as root

    doc = root.parent / "docs" / "paper.md"
    if not doc.exists():
        raise SystemExit(f"error: --install: {doc} not found (it writes into a source checkout of cpsmc)")
    (root / "data" / "identified.json").write_text(json.dumps(result, indent=1, sort_keys=True) + "\n")
    body = doc.read_text()
    if DOC_START in body:
        head, _, rest = body.partition(DOC_START)
        _, _, tail = rest.partition(DOC_END)
        body = head + DOC_START + "\n" + text + DOC_END + tail
    else:
        section = "## §6 What the paper leaves open, identified\n\n" + DOC_START + "\n" + text + DOC_END + "\n\n"
        anchor = "## Where each fact is checked"
        body = body.replace(anchor, section + anchor) if anchor in body else body.rstrip("\n") + "\n\n" + section
    doc.write_text(body)
