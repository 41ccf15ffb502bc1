"""Normal form, equivalent control and the sliding surfaces (docs/paper.md §2-3)."""

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.integrate import solve_ivp

from cpsmc.core.model import CartPoleModel
from cpsmc.core.surface import (SurfaceNotHurwitz, design_surface, map_surface, normal_form,
                           sliding_poles, sliding_surface)

PAPER_C_SIMULINK = (1.0, 3.2, 8.2)
PAPER_C_ODE = (0.2526, 16.37, 6.45)


def corrected_eq_12(x, u, c, m=0.25, M=1.0, l=0.45, g=9.8):
    """σ̇ by (12) with c1 z2 for the misprinted c1 z1 (paper convention, typed by hand)."""
    z1, z2, z3, z4 = x[0] + x[2] / l, x[1] + x[3] / l, x[2], x[3]
    c1, c2, c3 = c
    return (c1 * z2 + c2 * (-g / l * z1 + g / l**2 * z3) + c3 * z4
            + m * g / M * z1 - m * g / (M * l) * z3 + u / M)


def test_transform_is_equation_7():
    T, Az, Bz = normal_form(CartPoleModel(convention="paper"))
    l = 0.45
    assert_allclose(T[0], [1, 0, 1 / l, 0])
    assert_allclose(T[1], [0, 1, 0, 1 / l])
    assert_allclose(Bz, [0, 0, 0, 1.0], atol=1e-15)
    # (8): ż2 = -(g/l) z1 + (g/l²) z3, ż4 = (mg/M) z1 - mg/(Ml) z3 + u/M
    assert_allclose(Az[1], [-9.8 / l, 0, 9.8 / l**2, 0], rtol=1e-12, atol=1e-12)
    assert_allclose(Az[3], [0.25 * 9.8, 0, -0.25 * 9.8 / l, 0], rtol=1e-12, atol=1e-12)


def test_upright_normal_form_is_paper_with_g_negated():
    _, Az_p, _ = normal_form(CartPoleModel(convention="paper"))
    _, Az_u, _ = normal_form(CartPoleModel(convention="upright"))
    flip = Az_p.copy()
    flip[1] *= -1
    flip[3] *= -1
    assert_allclose(Az_u, flip, atol=1e-12)


def test_equivalent_control_is_equation_14():
    m, M, l, g = 0.25, 1.0, 0.45, 9.8
    c1, c2, c3 = PAPER_C_SIMULINK
    s = sliding_surface(CartPoleModel(convention="paper"), PAPER_C_SIMULINK)
    x = np.array([0.07, -0.3, 0.2, 0.5])
    z = np.array([x[0] + x[2] / l, x[1] + x[3] / l, x[2], x[3]])
    u_eq_14 = (-(m * g / M - c2 * g / l) * z[0] - c1 * z[1]
               - (g * c2 / l**2 - m * g / (M * l)) * z[2] - c3 * z[3])
    assert_allclose(s.Keq @ x, u_eq_14, rtol=1e-12)
    assert_allclose(s.inv_b, M, rtol=1e-12)


def test_sigma_dot_along_a_trajectory_is_corrected_eq_12(rng):
    """On the linear model σ̇ = (12) exactly; differentiate σ along a simulated
    trajectory under a random smooth input and compare."""
    model = CartPoleModel(convention="paper")
    A, B = model.linearise()
    s = sliding_surface(model, PAPER_C_SIMULINK)
    freqs = rng.uniform(0.5, 3, 3)

    def u(t):
        return float(np.sum(np.sin(freqs * t)))

    t_eval = np.linspace(0, 2, 2001)
    sol = solve_ivp(lambda t, x: A @ x + B * u(t), (0, 2), [0.1, 0, 0, 0], t_eval=t_eval,
                    rtol=1e-11, atol=1e-13)
    sigma = s.S @ sol.y
    sigma_dot = np.gradient(sigma, t_eval, edge_order=2)
    expected = np.array([corrected_eq_12(sol.y[:, i], u(t), PAPER_C_SIMULINK) for i, t in enumerate(t_eval)])
    # Second-order finite differences with h = 1 ms: error ~ h² σ''' ≈ 1e-5.
    assert_allclose(sigma_dot[5:-5], expected[5:-5], atol=1e-4)


@pytest.mark.parametrize("convention", ["paper", "upright"])
def test_u_eq_keeps_sigma_constant_on_linear_model(convention):
    model = CartPoleModel(convention=convention)
    A, B = model.linearise()
    c = PAPER_C_SIMULINK if convention == "paper" else map_surface(PAPER_C_SIMULINK,
                                                                  CartPoleModel(convention="paper"), model)
    s = sliding_surface(model, c)
    closed = A + s.inv_b * np.outer(B, s.Keq)  # u = M u_eq
    x0 = np.array([0.1, 0.2, -0.1, 0.3])
    sol = solve_ivp(lambda t, x: closed @ x, (0, 1), x0, rtol=1e-12, atol=1e-14, dense_output=True)
    sigma = s.S @ sol.sol(np.linspace(0, 1, 50))
    assert_allclose(sigma, s.S @ x0, atol=1e-9)


def test_paper_surfaces_on_both_models():
    paper = CartPoleModel(convention="paper")
    upright = CartPoleModel(convention="upright")
    # docs/paper.md §3: -1.356, -3.42 ± 12.48j and -0.188, -3.13 ± 28.34j on the
    # printed model; the notes round to 4 significant digits, hence atol 5e-3.
    assert_allclose(sliding_poles(paper, PAPER_C_SIMULINK), [-3.422 - 12.48j, -3.422 + 12.48j, -1.356],
                    atol=5e-3)
    assert_allclose(sliding_poles(paper, PAPER_C_ODE), [-3.131 - 28.34j, -3.131 + 28.34j, -0.1879],
                    atol=5e-3)
    for c in (PAPER_C_SIMULINK, PAPER_C_ODE):
        assert sliding_surface(paper, c).hurwitz
        with pytest.raises(SurfaceNotHurwitz) as err:
            sliding_surface(upright, c)
        msg = str(err.value)
        assert "not Hurwitz" in msg and "upright" in msg and "\n" not in msg
        worst = max(sliding_poles(upright, c).real)
        assert f"{worst:+.4g}" in msg
        assert sliding_surface(upright, c, allow_unstable=True).hurwitz is False
    assert max(sliding_poles(upright, PAPER_C_SIMULINK).real) == pytest.approx(10.56, abs=0.01)
    assert max(sliding_poles(upright, PAPER_C_ODE).real) == pytest.approx(25.59, abs=0.01)


def test_reduced_characteristic_polynomial():
    # s³ + c3 s² + (g/l)(1 + c2/l) s + (g/l)(c3 + c1/l) on the printed model.
    g, l = 9.8, 0.45
    c1, c2, c3 = 0.7, 2.0, 5.0
    poly = np.poly(sliding_poles(CartPoleModel(convention="paper"), (c1, c2, c3))).real
    assert_allclose(poly, [1, c3, g / l * (1 + c2 / l), g / l * (c3 + c1 / l)], rtol=1e-10)


@pytest.mark.parametrize("convention", ["paper", "upright"])
def test_designed_surface_has_requested_poles(convention):
    model = CartPoleModel(convention=convention)
    for poles in ([-1.0, -2.0, -3.0], [-4 + 10j, -4 - 10j, -0.5]):
        c = design_surface(model, poles)
        assert_allclose(np.sort_complex(sliding_poles(model, c)), np.sort_complex(poles), atol=1e-8)


def test_mapped_surface_matches_closed_form():
    # docs/paper.md §3: c' = (-(c1 + 2 c3 l), -(c2 + 2 l), c3) gives the upright
    # model the poles c gives the printed one.
    l = 0.45
    for c1, c2, c3 in (PAPER_C_SIMULINK, PAPER_C_ODE):
        mapped = map_surface((c1, c2, c3), CartPoleModel(convention="paper"),
                             CartPoleModel(convention="upright"))
        assert_allclose(mapped, [-(c1 + 2 * c3 * l), -(c2 + 2 * l), c3], rtol=1e-10)


def test_design_rejects_non_conjugate_poles():
    with pytest.raises(ValueError, match="conjugation"):
        design_surface(CartPoleModel(), [-1 + 1j, -2, -3])
