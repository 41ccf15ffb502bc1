"""Batched closed loops: N lanes of the analytic plant under one controller law.

Each lane is the very kernel of a single run (the law's
``closed_loop_segment``, :mod:`cpsmc.numerics.lawkernels`) with its own true
parameters, initial state and scenario schedule; lanes run in parallel on all
cores (numba ``prange``). Because the arithmetic per lane is the single-run
arithmetic, a lane reproduces the single run bit for bit (tested for every
registered controller).

==========  ======================================================  ======
array       per lane                                                unit
==========  ======================================================  ======
X0          initial state [θ, θ̇, y, ẏ]                              rad, m
sched_P     packed true parameters of each scenario segment          —
            (``Schedule.packed``; one segment: shape (N, 1, 6))
sched_f     external force on the cart in each segment               N
acc         metric accumulators at the end (``kernels.A_*``)         —
status      ``kernels.ST_*`` at the end; ``k``: steps taken          —
==========  ======================================================  ======

All lanes share the segment starts ``sched_k`` (integration steps).

:func:`step_lanes` is the open-loop twin for environments whose commands
come from outside (the Gymnasium environments, :mod:`cpsmc.gym`): every lane
holds its own command for one control period, through the very
``kernels.plant_advance`` a single run uses, so lane i of a batch is the
single lane bit for bit.
"""

from __future__ import annotations

import dataclasses

import numba
import numpy as np

from cpsmc.controllers.base import Controller
from cpsmc.numerics import kernels


@dataclasses.dataclass
class BatchResult:
    """End state, metric accumulators, status and steps of every lane, and
    the logged rows when a log was asked for (``logs[i, :rows[i]]``)."""

    x: np.ndarray
    acc: np.ndarray
    status: np.ndarray
    steps: np.ndarray
    logs: np.ndarray
    rows: np.ndarray


def run_batch(controller: Controller, X0: np.ndarray, sched_k: np.ndarray, sched_P: np.ndarray,
              sched_f: np.ndarray, dt: float, n_steps: int, settle_band: float = 0.005,
              theta_limit: float = np.pi / 2, y_limit: float = np.inf, log_every: int = 0,
              log_rows: int = 0) -> BatchResult:
    """Run every lane from its X0 for ``n_steps`` integration steps of ``dt`` (s).

    controller: its law, gains, surface, Ts and initial state serve every lane
    (it is not advanced; its law must be numba-compiled). sched_k (S,),
    sched_P (N, S, 6), sched_f (N, S): the lanes' scenario schedules.
    log_every/log_rows: 0 for no log, else a row every ``log_every`` steps (a
    multiple of the control period) into ``log_rows`` rows.
    """
    if not controller.compiled():
        raise ValueError(f"controller: the batched engine needs a numba-compiled law; "
                         f"{controller.name}'s is plain Python")
    X = np.array(X0, dtype=np.float64, order="C", copy=True)
    n = X.shape[0]
    sched_k = np.ascontiguousarray(sched_k, dtype=np.int64)
    sched_P = np.ascontiguousarray(sched_P, dtype=np.float64)
    sched_f = np.ascontiguousarray(np.broadcast_to(np.asarray(sched_f, dtype=np.float64),
                                                   (n, len(sched_k))))
    if X.shape != (n, 4) or sched_P.shape != (n, len(sched_k), kernels.N_PARAMS):
        raise ValueError(f"batch: X0 must be (N, 4) and sched_P (N, {len(sched_k)}, {kernels.N_PARAMS}), "
                         f"got {X.shape} and {sched_P.shape}")
    n_sub = int(round(controller.Ts / dt))
    if n_sub < 1 or abs(n_sub * dt - controller.Ts) > 1e-9 * controller.Ts:
        raise ValueError(f"batch: Ts = {controller.Ts:g} s is not a whole multiple of dt = {dt:g} s")
    if log_every <= 0:
        log_every, log_rows = kernels.NEVER, 1  # only the row at k = 0, into a scratch buffer
    width = kernels.N_LOG + controller.state_size()
    logs = np.zeros((n, max(1, log_rows), width))
    rows = np.zeros(n, dtype=np.int64)
    acc = np.zeros((n, kernels.N_ACC))
    status = np.zeros(n, dtype=np.int64)
    steps = np.zeros(n, dtype=np.int64)
    s = controller.surface
    controller.kernels().batch_kernel(
        X, sched_k, sched_P, sched_f, n_steps, n_sub, dt, controller.gains, controller.state.copy(),
        s.S, s.Keq, s.inv_b, controller.u_limit, settle_band, theta_limit, y_limit, log_every,
        logs, rows, acc, status, steps)
    return BatchResult(X, acc, status, steps, logs, rows)


PARALLEL_LANES = 256  # from this many lanes on, the lanes may run on every core (numba prange)


def step_lanes(threads: int, X, K, A, scale, force_limit, U, n_sub, dt, sched_k, sched_P, sched_f, acc, status,
               accel, settle_band, theta_limit, y_limit, wrap, periods, max_periods, alive_Ts, q_y, r_u,
               fall_penalty, reward, terminated, truncated) -> bool:
    """One control period of every lane with an environment's bookkeeping, in
    one compiled pass: the command U[i] = clip(A[i] · scale, ±force_limit)
    (N), the lane's step (``kernels.lane_advance``), the period count ``periods`` against
    ``max_periods``, and per lane ``reward`` = alive_Ts − Δ(ISE_θ + q_y · ISE_y
    + r_u · energy) (− fall_penalty on a terminal status), ``terminated`` (a
    terminal status) and ``truncated`` (the last period, whether or not it
    also terminated, as Gymnasium's TimeLimit sets it). Returns False, and
    changes nothing, if an action is not finite. ``threads``: 1 runs the lanes
    in this thread; more, on that many numba threads (prange)."""
    args = (X, K, A, scale, force_limit, U, n_sub, dt, sched_k, sched_P, sched_f, acc, status, accel,
            settle_band, theta_limit, y_limit, wrap, periods, max_periods, alive_Ts, q_y, r_u, fall_penalty,
            reward, terminated, truncated)
    if not kernels.all_finite(A):
        return False
    if threads <= 1:
        kernels.lanes_step_serial(*args)
        return True
    previous = numba.get_num_threads()  # a setting of this thread: given back, for its other parallel work
    if threads == previous:
        kernels.lanes_step_parallel(*args)
        return True
    numba.set_num_threads(threads)
    try:
        kernels.lanes_step_parallel(*args)
    finally:
        numba.set_num_threads(previous)
    return True

