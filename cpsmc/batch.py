"""Batched closed loops: N lanes of the analytic plant under one controller law.

Each lane is the very kernel of a single run (:func:`cpsmc.kernels.closed_loop_segment`)
with its own true parameters, initial state and disturbance; lanes run in
parallel on all cores (numba ``prange``). Because the arithmetic per lane is
the single-run arithmetic, a lane reproduces the single run bit for bit; the
tests check it to 1e-9 for every controller.

========  =========================================================  ======
array     per lane                                                   unit
========  =========================================================  ======
X0        initial state [θ, θ̇, y, ẏ]                                 rad, m
P         packed true parameters (``CartPoleModel.packed``)           —
f_pulse   force pulse amplitude on the cart (k_pulse0 ≤ k < k_pulse1)  N
acc       metric accumulators at the end (``kernels.A_*``)            —
status    ``kernels.ST_*`` at the end; ``k``: steps taken             —
========  =========================================================  ======
"""

from __future__ import annotations

import dataclasses

import numpy as np
from numba import njit, prange

from cpsmc import kernels
from cpsmc.controllers.base import Controller
from cpsmc.scenarios import NEVER


@njit(parallel=True, cache=True, nogil=True)
def _batch_kernel(X, P, k_change, k_pulse0, k_pulse1, f_pulse, k_end, n_sub, dt, law, gains,
                  cstate0, diag0, S, Keq, inv_b, u_limit, settle_band, theta_limit, y_limit,
                  log_every, logs, rows_out, acc_out, status_out, k_out):
    for i in prange(X.shape[0]):
        x = X[i].copy()
        cstate = cstate0.copy()
        diag = diag0.copy()
        acc = np.zeros(kernels.N_ACC)
        k, rows, status = kernels.closed_loop_segment(
            x, 0, k_end, n_sub, dt, P[i], P[i], k_change, k_pulse0, k_pulse1, f_pulse[i],
            law, gains, cstate, S, Keq, inv_b, u_limit, diag, acc, settle_band, theta_limit,
            y_limit, log_every, logs[i])
        X[i] = x
        acc_out[i] = acc
        status_out[i] = status
        k_out[i] = k
        rows_out[i] = rows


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


def run_batch(controller: Controller, X0: np.ndarray, P: np.ndarray, f_pulse: np.ndarray,
              dt: float, n_steps: int, pulse_steps: tuple[int, int] = (NEVER, NEVER),
              settle_band: float = 0.005, theta_limit: float = np.pi / 2,
              y_limit: float = np.inf, log_every: int = 0, log_rows: int = 0) -> BatchResult:
    """Run every lane from its X0 for ``n_steps`` integration steps of ``dt`` (s).

    controller: its law, gains, surface, Ts and initial state serve every lane
    (it is not advanced). log_every/log_rows: 0 for no log, else a row every
    ``log_every`` steps (a multiple of the control period) into ``log_rows`` rows.
    """
    X = np.array(X0, dtype=np.float64, order="C", copy=True)
    n = X.shape[0]
    P = np.ascontiguousarray(P, dtype=np.float64)
    f_pulse = np.ascontiguousarray(np.broadcast_to(np.asarray(f_pulse, dtype=np.float64), (n,)))
    if X.shape != (n, 4) or P.shape[0] != n:
        raise ValueError(f"batch: X0 must be (N, 4) and P (N, ...), got {X.shape} and {P.shape}")
    n_sub = int(round(controller.Ts / dt))
    if n_sub < 1 or abs(n_sub * dt - controller.Ts) > 1e-9 * controller.Ts:
        raise ValueError(f"batch: Ts = {controller.Ts:g} s is not a whole multiple of dt = {dt:g} s")
    if log_every <= 0:
        log_every, log_rows = NEVER, 1  # only the row at k = 0, into a scratch buffer
    logs = np.zeros((n, max(1, log_rows), kernels.N_LOG))
    rows = np.zeros(n, dtype=np.int64)
    acc = np.zeros((n, kernels.N_ACC))
    status = np.zeros(n, dtype=np.int64)
    steps = np.zeros(n, dtype=np.int64)
    s = controller.surface
    _batch_kernel(X, P, NEVER, pulse_steps[0], pulse_steps[1], f_pulse, n_steps, n_sub, dt,
                  controller.law, controller.gains, controller.state.copy(), controller.diag.copy(),
                  s.S, s.Keq, s.inv_b, controller.u_limit, settle_band, theta_limit, y_limit,
                  log_every, logs, rows, acc, status, steps)
    return BatchResult(X, acc, status, steps, logs, rows)
