"""Compiled scalar kernels: the cart-pole right-hand side, RK4, the control
laws and the metric integrals, written once in the numba subset of Python.

The control laws and the fused closed loop are compiled per law in
:mod:`cpsmc.numerics.lawkernels` on top of these (keyed by this file's text).
Every function here is plain Python that numba compiles (``njit``, cached on
disk). numba's disk cache sees a change of the file that defines a function,
not of the functions it calls in another file: so every cached kernel that
calls another cached kernel of cpsmc lives in this file (the lanes of an
environment too), and a test holds that rule. With ``NUMBA_DISABLE_JIT=1`` in the environment the very same source
runs interpreted: that is the pure-Python path, and a test proves both give
the same trajectory. Higher-level modules (:mod:`cpsmc.core.model`,
:mod:`cpsmc.controllers`, :mod:`cpsmc.engine.closed_loop`) wrap these kernels; nothing
else re-types the equations.

Array layouts (all float64):

* plant parameters ``P``: ``[m, M, l, g_s, b_cart, b_pivot]`` where
  ``g_s = +g`` (paper, hanging) or ``-g`` (upright), see :mod:`cpsmc.core.model`;
* state ``x``: ``[θ, θ̇, y, ẏ]`` (rad, rad/s, m, m/s);
* controller diagnostics ``diag``: ``[u, u_eq, u_sw, σ]`` (the controller's
  own state, e.g. ASTA's α, is logged from its state array);
* metric accumulators ``acc``: see the ``A_*`` indices (integrals in SI
  units; ``A_K`` counts integration steps, ``A_K_UNSETTLED`` is the step
  count at the last |θ| outside the settling band, so times are exact
  multiples of dt).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

# --- plant parameter layout -------------------------------------------------
P_m, P_M, P_l, P_gs, P_bc, P_bp = 0, 1, 2, 3, 4, 5
N_PARAMS = 6

# --- controller diagnostics --------------------------------------------------
D_U, D_UEQ, D_USW, D_SIGMA = 0, 1, 2, 3
N_DIAG = 4

# --- metric accumulators -----------------------------------------------------
A_ISE_THETA, A_IAE_THETA, A_ISE_Y, A_IAE_Y, A_ENERGY, A_TV_U = 0, 1, 2, 3, 4, 5
A_K_UNSETTLED, A_U_PREV, A_N_CONTROL, A_U_PEAK, A_K = 6, 7, 8, 9, 10
A_U_SUM, A_U_COUNT = 11, 12  # commands since the last log row (for its mean)
N_ACC = 13

# --- run status codes ----------------------------------------------------------
ST_RUNNING, ST_FELL, ST_DIVERGED, ST_OFF_TRACK = 0, 1, 2, 3
ST_HIT_GROUND, ST_WHEEL_LIFTED = 4, 5  # rigid-body plant only

NEVER = 2**62  # a step index no run reaches

# --- log row layout --------------------------------------------------------------
L_T, L_THETA, L_DTHETA, L_Y, L_DY = 0, 1, 2, 3, 4
L_U, L_UEQ, L_USW, L_SIGMA, L_FEXT, L_UAVG = 5, 6, 7, 8, 9, 10
N_LOG = 11  # the controller's own state follows (its ``state_names``), then plant/sensor columns
#: The log row's columns: name and meaning (unit), in column order. The one
#: definition of the record layout: the MCAP channels, the API's named
#: trajectory and the report all take their names from here.
LOG_LAYOUT = (
    ("t", "simulated time, s"), ("theta", "pendulum angle, rad"), ("dtheta", "pendulum rate, rad/s"),
    ("y", "cart position, m"), ("dy", "cart velocity, m/s"), ("u", "force command, N"),
    ("u_eq", "equivalent control, m/s^2"), ("u_sw", "switching control, m/s^2"),
    ("sigma", "sliding variable, m/s"), ("f_ext", "external force on the cart, N"),
    ("u_avg", "mean force command since the previous log row, N"),
)
LOG_COLUMNS = tuple(name for name, _ in LOG_LAYOUT)

jit = njit(cache=True, fastmath=False, nogil=True)


def pack_params(m, M, l, g_signed, b_cart, b_pivot) -> np.ndarray:
    """The plant parameter array ``P`` (layout above)."""
    return np.array([m, M, l, g_signed, b_cart, b_pivot], dtype=np.float64)


@jit
def solve_accelerations(cos_th, f_theta, f_y, P):
    """(θ̈, ÿ) from the generalized forces: solves the 2×2 mass matrix
    [[m l², m l cos θ], [m l cos θ, M + m]] · (θ̈, ÿ) = (f_theta, f_y)."""
    m = P[P_m]
    l = P[P_l]
    mass_total = P[P_M] + m
    coupling = m * l * cos_th
    inertia = m * l * l
    det = inertia * mass_total - coupling * coupling
    ddtheta = (mass_total * f_theta - coupling * f_y) / det
    ddy = (inertia * f_y - coupling * f_theta) / det
    return ddtheta, ddy


@jit
def _rhs(theta, dtheta, dy, force, P):
    """(θ̈, ÿ) of the nonlinear model under cart force ``force`` (N)."""
    m = P[P_m]
    l = P[P_l]
    s = math.sin(theta)
    c = math.cos(theta)
    f_theta = -m * P[P_gs] * l * s - P[P_bp] * dtheta
    f_y = force + m * l * dtheta * dtheta * s - P[P_bc] * dy
    return solve_accelerations(c, f_theta, f_y, P)


@jit
def cartpole_derivs(x, force, P, out):
    """dx/dt into ``out`` (4,) at state ``x`` with cart force ``force`` (N)."""
    ddtheta, ddy = _rhs(x[0], x[1], x[3], force, P)
    out[0] = x[1]
    out[1] = ddtheta
    out[2] = x[3]
    out[3] = ddy


@jit
def rk4_step(x, force, P, dt):
    """Advance ``x`` in place by one classical Runge-Kutta step of ``dt`` s,
    the force held constant over the step."""
    th, dth, y, dy = x[0], x[1], x[2], x[3]
    a1, b1 = _rhs(th, dth, dy, force, P)
    h = 0.5 * dt
    a2, b2 = _rhs(th + h * dth, dth + h * a1, dy + h * b1, force, P)
    a3, b3 = _rhs(th + h * (dth + h * a1), dth + h * a2, dy + h * b2, force, P)
    a4, b4 = _rhs(th + dt * (dth + h * a2), dth + dt * a3, dy + dt * b3, force, P)
    # Position increments use the velocity stages: k_i(θ) = θ̇ at stage i.
    v1, v2, v3, v4 = dth, dth + h * a1, dth + h * a2, dth + dt * a3
    w1, w2, w3, w4 = dy, dy + h * b1, dy + h * b2, dy + dt * b3
    sixth = dt / 6.0
    x[0] = th + sixth * (v1 + 2.0 * v2 + 2.0 * v3 + v4)
    x[1] = dth + sixth * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
    x[2] = y + sixth * (w1 + 2.0 * w2 + 2.0 * w3 + w4)
    x[3] = dy + sixth * (b1 + 2.0 * b2 + 2.0 * b3 + b4)


@jit
def sign(v):
    """sign as defined by the paper's (15): 1, 0 or -1."""
    if v > 0.0:
        return 1.0
    if v < 0.0:
        return -1.0
    return 0.0


@jit
def accumulate_control(acc, u):
    """Record one control update: total variation and peak of u."""
    if acc[A_N_CONTROL] > 0.0:
        acc[A_TV_U] += abs(u - acc[A_U_PREV])
    acc[A_U_PREV] = u
    acc[A_N_CONTROL] += 1.0
    acc[A_U_SUM] += u
    acc[A_U_COUNT] += 1.0
    if abs(u) > acc[A_U_PEAK]:
        acc[A_U_PEAK] = abs(u)


@jit
def accumulate_step(acc, theta0, y0, x1, u, dt, settle_band):
    """Integrate the metrics over one step from (θ0, y0) to state ``x1``
    (trapezoidal rule for θ and y, exact for the piecewise-constant u)."""
    theta1 = x1[0]
    y1 = x1[2]
    acc[A_ISE_THETA] += 0.5 * dt * (theta0 * theta0 + theta1 * theta1)
    acc[A_IAE_THETA] += 0.5 * dt * (abs(theta0) + abs(theta1))
    acc[A_ISE_Y] += 0.5 * dt * (y0 * y0 + y1 * y1)
    acc[A_IAE_Y] += 0.5 * dt * (abs(y0) + abs(y1))
    acc[A_ENERGY] += dt * u * u
    acc[A_K] += 1.0
    if abs(theta1) >= settle_band:
        acc[A_K_UNSETTLED] = acc[A_K]


@jit
def check_status(x, theta_limit, y_limit):
    """ST_DIVERGED for a non-finite state, ST_FELL past |θ| limit, ST_OFF_TRACK
    past |y| limit, else ST_RUNNING."""
    for i in range(4):
        if not math.isfinite(x[i]):
            return ST_DIVERGED
    if abs(x[0]) > theta_limit:
        return ST_FELL
    if abs(x[2]) > y_limit:
        return ST_OFF_TRACK
    return ST_RUNNING


@jit
def schedule_segment(sched_k, k):
    """Index j of the scenario segment in force at integration step ``k``:
    ``sched_k[j] <= k < sched_k[j + 1]`` (``sched_k[0] == 0``, increasing)."""
    j = sched_k.shape[0] - 1
    while j > 0 and k < sched_k[j]:
        j -= 1
    return j


@jit
def lag_step(held, lagged, lag_s, dt, decay):
    """One physics step of a first-order actuator lag (time constant lag_s > 0,
    decay = exp(-dt/lag_s)) behind the held command (N): (the step's mean
    force, the lag's force at the step's end), its exact response."""
    mean = held + (lagged - held) * lag_s / dt * (1.0 - decay)
    return mean, held + (lagged - held) * decay


@jit
def plant_advance(x, k, n, dt, sched_k, sched_P, sched_f, u, acc, settle_band, theta_limit, y_limit):
    """Advance the analytic plant ``n`` steps from step ``k`` under command ``u``
    (N), integrating the metrics. The scenario's schedule (see
    :mod:`cpsmc.core.scenarios`) gives the parameters ``sched_P[j]`` and the
    external force ``sched_f[j]`` (N) of each segment. Stops early on a
    terminal status. Returns (steps taken, status, last external force)."""
    j = schedule_segment(sched_k, k)
    k_next = sched_k[j + 1] if j + 1 < sched_k.shape[0] else NEVER
    f = sched_f[j]
    for i in range(n):
        if k + i >= k_next:
            j += 1
            k_next = sched_k[j + 1] if j + 1 < sched_k.shape[0] else NEVER
        f = sched_f[j]
        theta0 = x[0]
        y0 = x[2]
        rk4_step(x, u + f, sched_P[j], dt)
        accumulate_step(acc, theta0, y0, x, u, dt, settle_band)
        status = check_status(x, theta_limit, y_limit)
        if status != ST_RUNNING:
            return i + 1, status, f
    return n, ST_RUNNING, f


@jit
def saturate_and_record(u, u_limit, diag, acc):
    """Clamp the command to ±u_limit (N), store it as the diagnostic u and
    account it in the metrics. Returns the applied command."""
    if u > u_limit:
        u = u_limit
    elif u < -u_limit:
        u = -u_limit
    diag[D_U] = u
    accumulate_control(acc, u)
    return u


@jit
def write_log_row(row, t, x, diag, f, acc):
    """One log row (layout ``L_*``): time, state, diagnostics, disturbance, and
    the mean command since the previous row (a decimated log of a chattering
    u would otherwise alias)."""
    row[L_T] = t
    for i in range(4):
        row[L_THETA + i] = x[i]
    for i in range(N_DIAG):
        row[L_U + i] = diag[i]
    row[L_FEXT] = f
    row[L_UAVG] = acc[A_U_SUM] / acc[A_U_COUNT] if acc[A_U_COUNT] > 0 else diag[D_U]
    acc[A_U_SUM] = 0.0
    acc[A_U_COUNT] = 0.0


# --- the lanes of an environment (cpsmc.engine.batch.step_lanes) ---------------------------
@njit(cache=True, nogil=True, inline="always")  # inlined: a call per lane would pass every array
def lane_advance(i, X, K, U, n_sub, dt, sched_k, sched_P, sched_f, acc, status, accel,
                  settle_band, theta_limit, y_limit, wrap):
    """Lane i: ``n_sub`` steps of ``dt`` (s) under command U[i] (N) from its
    step count K[i] in the shared scenario schedule (``sched_k`` (S,),
    ``sched_P`` (S, 6), ``sched_f`` (S,) N); metric integrals into acc[i],
    status[i] its ``ST_*`` (a terminal status stops the lane there),
    accel[i] its (θ̈, ÿ) at the end state (``accel`` empty, (0, 2), when no
    accelerometer needs them), and θ wrapped into (−π, π] when ``wrap``."""
    x = X[i]
    accumulate_control(acc[i], U[i])  # the command enters the metrics as in every engine
    steps, st, f = plant_advance(x, K[i], n_sub, dt, sched_k, sched_P, sched_f, U[i], acc[i],
                                 settle_band, theta_limit, y_limit)
    K[i] += steps
    status[i] = st
    if accel.shape[0] > 0:
        j = schedule_segment(sched_k, K[i])
        ddtheta, ddy = _rhs(x[0], x[1], x[3], U[i] + f, sched_P[j])
        accel[i, 0] = ddtheta
        accel[i, 1] = ddy
    if wrap and math.isfinite(x[0]):
        x[0] = math.atan2(math.sin(x[0]), math.cos(x[0]))


@njit(cache=True, nogil=True, inline="always")
def lane_cost(a, q_y, r_u):
    """The reward's cost so far from a lane's metric accumulators: ISE_θ + q_y · ISE_y + r_u · energy."""
    return a[A_ISE_THETA] + q_y * a[A_ISE_Y] + r_u * a[A_ENERGY]


@njit(cache=True, nogil=True, inline="always")  # inlined: a call per lane would pass every array
def lane_step(i, X, K, A, scale, force_limit, U, n_sub, dt, sched_k, sched_P, sched_f, acc, status, accel,
              settle_band, theta_limit, y_limit, wrap, periods, max_periods, alive_Ts, q_y, r_u, fall_penalty,
              reward, terminated, truncated):
    """Lane i: one period under action A[i] · scale, clipped to ±force_limit
    (N), with the episode's bookkeeping (see :func:`cpsmc.engine.batch.step_lanes`)."""
    u = A[i] * scale
    U[i] = min(max(u, -force_limit), force_limit)
    before = lane_cost(acc[i], q_y, r_u)
    lane_advance(i, X, K, U, n_sub, dt, sched_k, sched_P, sched_f, acc, status, accel,
                 settle_band, theta_limit, y_limit, wrap)
    periods[i] += 1
    ended = status[i] != ST_RUNNING
    terminated[i] = ended
    truncated[i] = periods[i] >= max_periods  # (also on a terminal last period, as TimeLimit says it)
    r = alive_Ts - (lane_cost(acc[i], q_y, r_u) - before)
    if ended:
        r -= fall_penalty
    reward[i] = r


@jit
def all_finite(A):
    for i in range(A.shape[0]):
        if not math.isfinite(A[i]):
            return False
    return True


# The lanes of cpsmc.engine.batch.step_lanes in this thread, and on numba's threads (a
# prange launch costs microseconds that a single environment's step would feel).
@jit
def lanes_step_serial(X, K, A, scale, force_limit, U, n_sub, dt, sched_k, sched_P, sched_f, acc, status, accel,
                      settle_band, theta_limit, y_limit, wrap, periods, max_periods, alive_Ts, q_y, r_u, fall_penalty,
                     reward, terminated, truncated):
    for i in range(X.shape[0]):
        lane_step(i, X, K, A, scale, force_limit, U, n_sub, dt, sched_k, sched_P, sched_f, acc, status, accel,
                  settle_band, theta_limit, y_limit, wrap, periods, max_periods, alive_Ts, q_y, r_u, fall_penalty,
                  reward, terminated, truncated)


@njit(cache=True, nogil=True, parallel=True)
def lanes_step_parallel(X, K, A, scale, force_limit, U, n_sub, dt, sched_k, sched_P, sched_f, acc, status,
                        accel, settle_band, theta_limit, y_limit, wrap, periods, max_periods, alive_Ts, q_y, r_u,
                        fall_penalty, reward, terminated, truncated):
    for i in prange(X.shape[0]):
        lane_step(i, X, K, A, scale, force_limit, U, n_sub, dt, sched_k, sched_P, sched_f, acc, status, accel,
                  settle_band, theta_limit, y_limit, wrap, periods, max_periods, alive_Ts, q_y, r_u, fall_penalty,
                  reward, terminated, truncated)
