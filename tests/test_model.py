"""The equations of motion against an independent symbolic derivation."""

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.linalg import expm

from cpsmc.core.model import CartPoleModel, CartPoleParams
from cpsmc.numerics import kernels


def lagrange_accelerations(convention):
    """θ̈, ÿ from the Lagrangian of a point mass on a rod, derived by sympy,
    with Rayleigh dissipation for the viscous frictions."""
    import sympy as sp  # (imported by the tests that derive, not by every worker's collection)

    t = sp.symbols("t")
    m, M, l, g, bc, bp, tau = sp.symbols("m M l g b_c b_p tau", positive=True)
    th = sp.Function("theta")(t)
    y = sp.Function("y")(t)
    height = -l * sp.cos(th) if convention == "paper" else l * sp.cos(th)
    xp = y + l * sp.sin(th)
    T = sp.Rational(1, 2) * M * y.diff(t) ** 2 + sp.Rational(1, 2) * m * (
        xp.diff(t) ** 2 + height.diff(t) ** 2)
    V = m * g * height
    L = T - V
    R = sp.Rational(1, 2) * (bc * y.diff(t) ** 2 + bp * th.diff(t) ** 2)
    eqs = []
    for q, Q in ((th, 0), (y, tau)):
        eqs.append(sp.diff(L.diff(q.diff(t)), t) - L.diff(q) + R.diff(q.diff(t)) - Q)
    a_th, a_y, w, v, q_th = sp.symbols("a_th a_y w v q_th")
    subs = {th.diff(t, 2): a_th, y.diff(t, 2): a_y}
    eqs = [e.subs(subs) for e in eqs]
    eqs = [e.subs({th.diff(t): w, y.diff(t): v}).subs(th, q_th) for e in eqs]
    sol = sp.solve(eqs, [a_th, a_y], dict=True)[0]
    args = (q_th, w, v, tau, m, M, l, g, bc, bp)
    return sp.lambdify(args, sol[a_th]), sp.lambdify(args, sol[a_y])


@pytest.mark.parametrize("convention", ["paper", "upright"])
def test_rhs_matches_symbolic_lagrange(convention, rng):
    f_th, f_y = lagrange_accelerations(convention)
    for _ in range(50):
        p = CartPoleParams(m=rng.uniform(0.1, 2), M=rng.uniform(0.5, 5), l=rng.uniform(0.1, 1.5),
                           g=9.81, b_cart=rng.uniform(0, 1), b_pivot=rng.uniform(0, 0.1))
        x = rng.uniform(-3, 3, 4)
        u = rng.uniform(-20, 20)
        dx = CartPoleModel(p, convention).derivatives(x, u)
        args = (x[0], x[1], x[3], u, p.m, p.M, p.l, p.g, p.b_cart, p.b_pivot)
        assert_allclose(dx[1], f_th(*args), rtol=1e-12, atol=1e-12 * (1 + abs(f_th(*args))))
        assert_allclose(dx[3], f_y(*args), rtol=1e-12, atol=1e-12 * (1 + abs(f_y(*args))))
        assert dx[0] == x[1] and dx[2] == x[3]


def test_paper_convention_is_equation_2_as_printed(rng):
    m, M, l, g = 0.25, 1.0, 0.45, 9.8
    model = CartPoleModel(CartPoleParams(m, M, l, g), "paper")
    for _ in range(20):
        th, dth, y, dy = rng.uniform(-2, 2, 4)
        tau = rng.uniform(-10, 10)
        D = M + m * np.sin(th) ** 2
        ddy = (l * dth**2 + g * np.cos(th)) * m * np.sin(th) / D + tau / D
        ddth = (-((m + M) * g + m * l * dth**2 * np.cos(th)) * np.sin(th) / (M * l + m * l * np.sin(th) ** 2)
                - np.cos(th) * tau / (M * l + m * l * np.sin(th) ** 2))
        dx = model.derivatives([th, dth, y, dy], tau)
        assert_allclose(dx[[1, 3]], [ddth, ddy], rtol=1e-12, atol=1e-12)


def test_open_loop_poles():
    # docs/paper.md §1: hanging 0, 0, ±5.217j; upright 0, 0, ±5.217.
    paper = CartPoleModel(convention="paper").open_loop_poles()
    upright = CartPoleModel(convention="upright").open_loop_poles()
    assert_allclose(sorted(paper.imag), [-5.2175, 0, 0, 5.2175], atol=1e-4)
    assert_allclose(paper.real, 0, atol=1e-12)
    assert_allclose(sorted(upright.real), [-5.2175, 0, 0, 5.2175], atol=1e-4)


@pytest.mark.parametrize("convention", ["paper", "upright"])
def test_linearisation_is_the_jacobian(convention):
    model = CartPoleModel(CartPoleParams(b_cart=0.3, b_pivot=0.02), convention)
    A, B = model.linearise()
    h = 1e-6
    J = np.column_stack([(model.derivatives(h * e) - model.derivatives(-h * e)) / (2 * h)
                         for e in np.eye(4)])
    Bn = (model.derivatives(np.zeros(4), h) - model.derivatives(np.zeros(4), -h)) / (2 * h)
    # Central differences of a smooth function: error O(h²) ≈ 1e-12, plus rounding ≈ 1e-10.
    assert_allclose(A, J, atol=1e-8)
    assert_allclose(B, Bn, atol=1e-8)


@pytest.mark.parametrize("convention,duration", [("paper", 2.0), ("upright", 0.5)])
def test_nonlinear_matches_linear_for_small_angles(convention, duration):
    model = CartPoleModel(convention=convention)
    A, _ = model.linearise()
    x0 = np.array([1e-3, 0.0, 0.0, 0.0])
    x = x0.copy()
    dt = 1e-4
    P = model.packed()
    for k in range(1, int(round(duration / dt)) + 1):
        kernels.rk4_step(x, 0.0, P, dt)
    x_lin = expm(A * duration) @ x0
    # Neglected terms are O(θ³): relative size θ² ≈ 1e-6, grown by the
    # unstable mode over 0.5 s (e^{5.2·0.5} ≈ 14) for the upright model.
    assert_allclose(x, x_lin, rtol=5e-5, atol=1e-9)
