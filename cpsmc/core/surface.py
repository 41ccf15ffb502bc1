"""Normal form, sliding surface and equivalent control, derived from a model.

Nothing here is typed per convention: every matrix comes from the model's
linearisation (A, B) (:meth:`cpsmc.core.model.CartPoleModel.linearise`).

* Transform (7): with k = B_θ̇ / B_ẏ (= -1/l for both conventions, the
  linearised g1/g2 of (6)), ``z = T x`` with
  z1 = θ - k y, z2 = θ̇ - k ẏ, z3 = y, z4 = ẏ. In z the input enters only ż4
  (8). The transform is exact for the linearised model only; the rest is the
  Δ of (9) (docs/paper.md §2).
* Surface (10): σ = c1 z1 + c2 z2 + c3 z3 + z4 = C z = S x with S = C T.
* Equivalent control (corrected (12) and (14)): σ̇ = C A_z z + (C B_z) u on
  the linear model, so with u = (u_eq + u_sw) / (C B_z) (13)/(31),
  u_eq = -C A_z z and σ̇ = u_sw. For the paper's design C B_z = 1/M, so the
  factor is M exactly as in (13).
* Reduced sliding dynamics: on σ = 0, z4 = -(c1 z1 + c2 z2 + c3 z3) and
  (z1, z2, z3) obey ``A_r = A_z[:3,:3] - A_z[:3,3] cᵀ``. A surface is usable
  only if A_r is Hurwitz on the model it is used with (docs/paper.md §3).

Units: c1 in 1/s² ... c is dimensionally mixed because z mixes rad and m;
σ has the unit of z4 (m/s), u_eq of an acceleration (m/s²), u of a force (N).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from cpsmc.core.model import CartPoleModel


#: 1/s: a sliding pole must have Re(p) < -HURWITZ_MARGIN to count as stable
#: (a time constant under about 12 days); a zero pole computes as ±1e-14.
HURWITZ_MARGIN = 1e-6


class SurfaceNotHurwitz(ValueError):
    """A sliding surface whose reduced dynamics are unstable on the model."""


def normal_form(model: CartPoleModel) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(T, A_z, B_z): the transform (7) and the linear dynamics in z, (8)."""
    A, B = model.linearise()
    k = B[1] / B[3]
    T = np.eye(4)
    T[0, 2] = -k
    T[1, 3] = -k
    T_inv = np.linalg.inv(T)
    return T, T @ A @ T_inv, T @ B


def reduced_matrix(model: CartPoleModel, c) -> np.ndarray:
    """A_r of the reduced (3rd order) dynamics on σ = 0."""
    c = np.asarray(c, dtype=float)
    _, Az, _ = normal_form(model)
    return Az[:3, :3] - np.outer(Az[:3, 3], c)


def sliding_poles(model: CartPoleModel, c) -> np.ndarray:
    """Poles (1/s) of the sliding dynamics for surface c on ``model``, sorted."""
    poles = np.linalg.eigvals(reduced_matrix(model, c))
    return poles[np.lexsort((poles.imag, poles.real))]


def design_surface(model: CartPoleModel, poles) -> np.ndarray:
    """The surface c = (c1, c2, c3) whose sliding dynamics on ``model`` have
    the given three poles (a conjugate-closed set, 1/s).

    The characteristic polynomial of A_r is affine in c (c enters one rank-one
    term), so three evaluations give the linear map and one solve gives c.
    """
    poles = np.asarray(poles, dtype=complex)
    if poles.shape != (3,):
        raise ValueError(f"poles: need exactly 3 poles, got {poles.shape[0] if poles.ndim else 0}")
    target = np.poly(poles)
    if np.max(np.abs(target.imag)) > 1e-9 * max(1.0, np.max(np.abs(target))):
        raise ValueError(f"poles: must be closed under complex conjugation, got {poles.tolist()}")
    target = target.real[1:]
    base = np.poly(reduced_matrix(model, np.zeros(3))).real[1:]
    J = np.column_stack([np.poly(reduced_matrix(model, e)).real[1:] - base for e in np.eye(3)])
    return np.linalg.solve(J, target - base)


def map_surface(c, from_model: CartPoleModel, to_model: CartPoleModel) -> np.ndarray:
    """The surface that gives ``to_model`` the sliding poles that c gives
    ``from_model`` (used to carry the paper's surfaces to the upright cart)."""
    return design_surface(to_model, sliding_poles(from_model, c))


def format_poles(poles) -> str:
    """Poles as a short human-readable list, e.g. ``+10.6, -3.4±12.5j``."""
    parts = []
    for p in poles:
        if abs(p.imag) < 1e-9:
            parts.append(f"{p.real:+.4g}")
        elif p.imag > 0:
            parts.append(f"{p.real:+.4g}±{p.imag:.4g}j")
    return ", ".join(parts)


@dataclasses.dataclass(frozen=True)
class SlidingSurface:
    """A surface c on a design model, with everything a controller needs.

    S: σ = S·x; Keq: u_eq = Keq·x (m/s²); inv_b: the input factor 1/(C B_z)
    (kg; M for the paper's design); poles: the sliding poles on the design
    model (1/s).
    """

    c: tuple[float, float, float]
    S: np.ndarray
    Keq: np.ndarray
    inv_b: float
    poles: np.ndarray

    @property
    def hurwitz(self) -> bool:
        """Every sliding pole left of -HURWITZ_MARGIN (a pole on the imaginary
        axis, computed as -2e-14 say, is not stable)."""
        return bool(np.all(self.poles.real < -HURWITZ_MARGIN))


def sliding_surface(model: CartPoleModel, c, allow_unstable: bool = False,
                    key: str = "c") -> SlidingSurface:
    """Build the surface c on the design ``model``.

    Raises :class:`SurfaceNotHurwitz` naming the poles unless the reduced
    dynamics are Hurwitz or ``allow_unstable`` is set (to demonstrate the
    failure on purpose).
    """
    c = np.asarray(c, dtype=float)
    if c.shape != (3,) or not np.all(np.isfinite(c)):
        raise ValueError(f"{key}: need three finite numbers [c1, c2, c3], got {c.tolist()}")
    T, Az, Bz = normal_form(model)
    C = np.array([c[0], c[1], c[2], 1.0])
    b_sigma = float(C @ Bz)
    poles = sliding_poles(model, c)
    surface = SlidingSurface(
        c=(float(c[0]), float(c[1]), float(c[2])),
        S=C @ T,
        Keq=-(C @ Az @ T),
        inv_b=1.0 / b_sigma,
        poles=poles,
    )
    if not surface.hurwitz and not allow_unstable:
        raise SurfaceNotHurwitz(
            f"{key}: surface {list(surface.c)} is not Hurwitz on the {model.convention} model "
            f"(sliding poles {format_poles(poles)}); design one with cpsmc.core.surface.design_surface "
            f"or set controller.allow_unstable_surface=true to run it anyway"
        )
    return surface
