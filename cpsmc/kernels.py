"""Compiled scalar kernels: the cart-pole right-hand side, RK4, the control
laws and the metric integrals, written once in the numba subset of Python.

Every function here is plain Python that numba compiles (``njit``, cached on
disk). With ``NUMBA_DISABLE_JIT=1`` in the environment the very same source
runs interpreted: that is the pure-Python path, and a test proves both give
the same trajectory. Higher-level modules (:mod:`cpsmc.model`,
:mod:`cpsmc.controllers`, :mod:`cpsmc.simulate`) wrap these kernels; nothing
else re-types the equations.

Array layouts (all float64):

* plant parameters ``P``: ``[m, M, l, g_s, b_cart, b_pivot]`` where
  ``g_s = +g`` (paper, hanging) or ``-g`` (upright), see :mod:`cpsmc.model`;
* state ``x``: ``[θ, θ̇, y, ẏ]`` (rad, rad/s, m, m/s);
* controller diagnostics ``diag``: ``[u, u_eq, u_sw, σ, α, β]``;
* metric accumulators ``acc``: see the ``A_*`` indices (integrals in SI
  units; ``A_K`` counts integration steps, ``A_K_UNSETTLED`` is the step
  count at the last |θ| outside the settling band, so times are exact
  multiples of dt).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# --- plant parameter layout -------------------------------------------------
P_m, P_M, P_l, P_gs, P_bc, P_bp = 0, 1, 2, 3, 4, 5
N_PARAMS = 6

# --- control laws -------------------------------------------------------------
LAW_FOSMC, LAW_STA, LAW_ASTA, LAW_LQR = 0, 1, 2, 3
# gains layouts per law
#   FOSMC: [h]
#   STA:   [lambda, W, u_m]
#   ASTA:  [omega1, gamma1, epsilon, mu0, alpha_m, u_m, eta]   (eta = 0: law (17) as printed)
#   LQR:   [k_theta, k_dtheta, k_y, k_dy]                      (u = -K x)
# controller state: [u2, alpha]
D_U, D_UEQ, D_USW, D_SIGMA, D_ALPHA, D_BETA = 0, 1, 2, 3, 4, 5
N_DIAG = 6

# --- metric accumulators -----------------------------------------------------
A_ISE_THETA, A_IAE_THETA, A_ISE_Y, A_IAE_Y, A_ENERGY, A_TV_U = 0, 1, 2, 3, 4, 5
A_K_UNSETTLED, A_U_PREV, A_N_CONTROL, A_U_PEAK, A_K = 6, 7, 8, 9, 10
A_U_SUM, A_U_COUNT = 11, 12  # commands since the last log row (for its mean)
N_ACC = 13

# --- run status codes ----------------------------------------------------------
ST_RUNNING, ST_FELL, ST_DIVERGED, ST_OFF_TRACK = 0, 1, 2, 3
ST_HIT_GROUND, ST_WHEEL_LIFTED = 4, 5  # rigid-body plant only

# --- log row layout --------------------------------------------------------------
L_T, L_THETA, L_DTHETA, L_Y, L_DY = 0, 1, 2, 3, 4
L_U, L_UEQ, L_USW, L_SIGMA, L_ALPHA, L_BETA, L_FDIST, L_UAVG = 5, 6, 7, 8, 9, 10, 11, 12
N_LOG = 13
LOG_COLUMNS = (
    "t", "theta", "dtheta", "y", "dy", "u", "u_eq", "u_sw", "sigma", "alpha", "beta", "f_dist",
    "u_avg",
)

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
def control_step(law, gains, cstate, S, Keq, inv_b, x, Ts, diag):
    """One control period: compute the force u (N) from state ``x`` and advance
    the controller's own state ``cstate`` = [u2, α] by forward Euler over Ts.

    Sliding modes, eq. (13)/(31): u = (u_eq + u_sw) / b_σ with σ = S·x (10),
    u_eq = Keq·x (14), and 1/b_σ = ``inv_b`` (= M for the paper's design).
    The switching term u_sw is (32) for FOSMC, (33) for STA, (15)-(17) for
    ASTA. Outputs use the states at the start of the period; the integrals
    (u2, α) are then advanced, as a sampled controller does.
    Writes [u, u_eq, u_sw, σ, α, β] into ``diag`` and returns u.
    """
    sigma = S[0] * x[0] + S[1] * x[1] + S[2] * x[2] + S[3] * x[3]
    u_eq = Keq[0] * x[0] + Keq[1] * x[1] + Keq[2] * x[2] + Keq[3] * x[3]
    alpha = 0.0
    beta = 0.0
    if law == LAW_LQR:
        u = -(gains[0] * x[0] + gains[1] * x[1] + gains[2] * x[2] + gains[3] * x[3])
        u_sw = u / inv_b - u_eq
    elif law == LAW_FOSMC:
        u_sw = -gains[0] * sign(sigma)
        u = inv_b * (u_eq + u_sw)
    else:
        sgn = sign(sigma)
        root = math.sqrt(abs(sigma))
        u2 = cstate[0]
        if law == LAW_STA:
            alpha = gains[0]
            beta = gains[1]
            u_m = gains[2]
            dalpha = 0.0
        else:  # ASTA, eq. (17); eta > 0 is Shtessel et al.'s variant below alpha_m
            alpha = cstate[1]
            omega1, gamma1, eps, mu0, alpha_m = gains[0], gains[1], gains[2], gains[3], gains[4]
            u_m = gains[5]
            beta = 2.0 * eps * alpha
            if alpha > alpha_m:
                dalpha = omega1 * math.sqrt(0.5 * gamma1) * sign(abs(sigma) - mu0)
            else:
                dalpha = gains[6]
        u1 = -alpha * root * sgn
        u_sw = u1 + u2
        if abs(u_sw) > u_m:
            du2 = -u_sw
        else:
            du2 = -beta * sgn
        cstate[0] = u2 + Ts * du2
        cstate[1] = alpha + Ts * dalpha
        u = inv_b * (u_eq + u_sw)
    diag[D_U] = u
    diag[D_UEQ] = u_eq
    diag[D_USW] = u_sw
    diag[D_SIGMA] = sigma
    diag[D_ALPHA] = alpha
    diag[D_BETA] = beta
    return u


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
def plant_inputs(k, P0, P1, k_change, k_pulse0, k_pulse1, f_pulse):
    """Parameters and external force at integration step ``k``: the scenario
    switches from ``P0`` to ``P1`` at step ``k_change`` and adds ``f_pulse`` (N)
    on the cart for steps ``k_pulse0 <= k < k_pulse1``."""
    P = P0 if k < k_change else P1
    f = f_pulse if (k >= k_pulse0 and k < k_pulse1) else 0.0
    return P, f


@jit
def plant_advance(x, k, n, dt, P0, P1, k_change, k_pulse0, k_pulse1, f_pulse, u,
                  acc, settle_band, theta_limit, y_limit):
    """Advance the analytic plant ``n`` steps from step ``k`` under command ``u``
    (N), integrating the metrics. Stops early on a terminal status.
    Returns (steps taken, status, last disturbance force)."""
    f = 0.0
    for i in range(n):
        P, f = plant_inputs(k + i, P0, P1, k_change, k_pulse0, k_pulse1, f_pulse)
        theta0 = x[0]
        y0 = x[2]
        rk4_step(x, u + f, P, dt)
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
    row[L_FDIST] = f
    row[L_UAVG] = acc[A_U_SUM] / acc[A_U_COUNT] if acc[A_U_COUNT] > 0 else diag[D_U]
    acc[A_U_SUM] = 0.0
    acc[A_U_COUNT] = 0.0


@jit
def closed_loop_segment(x, k, k_end, n_sub, dt, P0, P1, k_change, k_pulse0, k_pulse1, f_pulse,
                        law, gains, cstate, S, Keq, inv_b, u_limit, diag, acc,
                        settle_band, theta_limit, y_limit, log_every, log):
    """The whole closed loop from step ``k`` (a multiple of ``n_sub``) to
    ``k_end``, fused for speed: the controller every ``n_sub`` integration
    steps with zero-order hold, the RK4 plant in between. The same calls, in
    the same order, as the step-by-step loop of :mod:`cpsmc.simulate`.

    Logs a row every ``log_every`` steps (a multiple of ``n_sub``) into
    ``log``. Returns (step reached, rows logged, status).
    """
    rows = 0
    Ts = n_sub * dt
    while k < k_end:
        u = control_step(law, gains, cstate, S, Keq, inv_b, x, Ts, diag)
        u = saturate_and_record(u, u_limit, diag, acc)
        if k % log_every == 0 and rows < log.shape[0]:
            f = plant_inputs(k, P0, P1, k_change, k_pulse0, k_pulse1, f_pulse)[1]
            write_log_row(log[rows], k * dt, x, diag, f, acc)
            rows += 1
        n = min(n_sub, k_end - k)
        taken, status, f = plant_advance(x, k, n, dt, P0, P1, k_change, k_pulse0, k_pulse1,
                                         f_pulse, u, acc, settle_band, theta_limit, y_limit)
        k += taken
        if status != ST_RUNNING:
            return k, rows, status
    return k, rows, ST_RUNNING
