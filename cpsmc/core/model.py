"""Cart-pole parameters and equations of motion, in two conventions.

This module is the one source of truth for the dynamics: the analytic plant,
the controllers' design (normal form, u_eq, LQR) and the tests all call it.

State and input (the paper's ordering, equation (3)):

=====  ======  ==========================================  ======
index  symbol  meaning                                     unit
=====  ======  ==========================================  ======
0      θ       pendulum angle from the convention's θ = 0  rad
1      θ̇       pendulum angular rate                       rad/s
2      y       cart position                               m
3      ẏ       cart velocity                               m/s
input  τ (u)   horizontal force on the cart, along +y      N
=====  ======  ==========================================  ======

Conventions (docs/paper.md §1):

``paper``
    Equation (2) exactly as printed. It is the Lagrange equation of a point
    mass at ``(y + l sin θ, -l cos θ)``: the pendulum *hangs* below the cart
    and θ = 0 is the stable equilibrium (open-loop poles 0, 0, ±5.217j).
``upright``
    The physical inverted pendulum, point mass at ``(y + l sin θ, +l cos θ)``;
    θ = 0 is the unstable upright equilibrium (poles 0, 0, ±5.217).

Both have the same kinetic energy and opposite potential energy, so the
upright model is the printed one with g → -g. The code therefore carries one
set of equations with a *signed* gravity ``g_s = +g`` (paper) or ``-g``
(upright):

    m l² θ̈ + m l cos θ ÿ = -m g_s l sin θ - b_pivot θ̇
    m l cos θ θ̈ + (M + m) ÿ = τ + m l θ̇² sin θ - b_cart ẏ

Optional viscous friction: ``b_cart`` (N·s/m) on the cart, ``b_pivot``
(N·m·s/rad) at the pivot; both default to 0 as in the paper.
"""

from __future__ import annotations

import dataclasses
from typing import Literal

import numpy as np

from cpsmc.common.checks import require_non_negative, require_positive
from cpsmc.numerics import kernels

Convention = Literal["paper", "upright"]
CONVENTIONS: tuple[str, ...] = ("paper", "upright")

#: Index of each state in the state vector.
THETA, DTHETA, Y, DY = 0, 1, 2, 3
STATE_NAMES = ("theta", "dtheta", "y", "dy")
STATE_UNITS = ("rad", "rad/s", "m", "m/s")


@dataclasses.dataclass(frozen=True)
class CartPoleParams:
    """Physical parameters (SI units). Defaults are the paper's section 3 values.

    m: pendulum (point) mass, kg; M: cart mass, kg; l: pendulum length, m;
    g: gravitational acceleration, m/s²; b_cart: cart viscous friction, N·s/m;
    b_pivot: pivot viscous friction, N·m·s/rad.
    """

    m: float = 0.25
    M: float = 1.0
    l: float = 0.45
    g: float = 9.8
    b_cart: float = 0.0
    b_pivot: float = 0.0

    def __post_init__(self) -> None:
        require_positive(self, ("m", "M", "l", "g"))
        require_non_negative(self, ("b_cart", "b_pivot"))

    def scaled(self, m_factor: float = 1.0, M_factor: float = 1.0) -> "CartPoleParams":
        """A copy with the masses multiplied by the given factors."""
        return dataclasses.replace(self, m=self.m * m_factor, M=self.M * M_factor)


def gravity_sign(convention: str) -> float:
    """+1 for the printed (hanging) model, -1 for the upright one."""
    if convention == "paper":
        return 1.0
    if convention == "upright":
        return -1.0
    raise ValueError(f"model: must be one of {CONVENTIONS}, got {convention!r}")


@dataclasses.dataclass(frozen=True)
class CartPoleModel:
    """Parameters plus a convention: everything needed to evaluate the dynamics."""

    params: CartPoleParams = dataclasses.field(default_factory=CartPoleParams)
    convention: str = "paper"

    def __post_init__(self) -> None:
        gravity_sign(self.convention)  # validates

    def packed(self) -> np.ndarray:
        """Parameters as the float64 array the compiled kernels take
        (layout :data:`cpsmc.numerics.kernels.P_M` ...)."""
        p = self.params
        return kernels.pack_params(
            p.m, p.M, p.l, gravity_sign(self.convention) * p.g, p.b_cart, p.b_pivot
        )

    def derivatives(self, x: np.ndarray, force: float = 0.0) -> np.ndarray:
        """dx/dt of the nonlinear model at state ``x`` under cart force ``force`` (N)."""
        out = np.empty(4)
        x = np.asarray(x, dtype=float)
        kernels.cartpole_derivs(x, float(force), self.packed(), out)
        return out

    def linearise(self) -> tuple[np.ndarray, np.ndarray]:
        """(A, B) of the linearisation about x = 0, u = 0: ẋ ≈ A x + B u.

        The generalized forces' partial derivatives at the origin are few and
        exact (gravity stiffness, friction, input); the mass-matrix solve is
        the same function the nonlinear kernel uses.
        """
        P = self.packed()
        m, l, g_s = P[kernels.P_m], P[kernels.P_l], P[kernels.P_gs]
        # Columns: d(f_theta, f_y)/d(theta, dtheta, y, dy, u) at the origin.
        partials = {
            0: (-m * g_s * l, 0.0),
            1: (-P[kernels.P_bp], 0.0),
            2: (0.0, 0.0),
            3: (0.0, -P[kernels.P_bc]),
            4: (0.0, 1.0),
        }
        A = np.zeros((4, 4))
        A[THETA, DTHETA] = 1.0
        A[Y, DY] = 1.0
        B = np.zeros(4)
        for col, (f_theta, f_y) in partials.items():
            ddtheta, ddy = kernels.solve_accelerations(1.0, f_theta, f_y, P)
            if col < 4:
                A[DTHETA, col], A[DY, col] = ddtheta, ddy
            else:
                B[DTHETA], B[DY] = ddtheta, ddy
        return A, B

    def open_loop_poles(self) -> np.ndarray:
        """Eigenvalues of A (1/s), sorted by real part."""
        A, _ = self.linearise()
        poles = np.linalg.eigvals(A)
        return poles[np.lexsort((poles.imag, poles.real))]
