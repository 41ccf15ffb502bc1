"""Compiled numerics: the cart-pole right-hand side, RK4, the metric integrals and
the fused closed-loop segment in numba's subset of Python (:mod:`.kernels`), and
one specialised, disk-cached set of those kernels per control law
(:mod:`.lawkernels`). Imports only :mod:`cpsmc.common`.
"""
