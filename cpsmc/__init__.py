"""cpsmc: reproducible sliding-mode control experiments on a cart-pole.

Data flows one way: config -> build -> loop -> record -> report.
The scientific core lives in :mod:`cpsmc.model` (equations of motion),
:mod:`cpsmc.surface` (normal form, sliding surface, u_eq),
:mod:`cpsmc.controllers` (FOSMC, STA, ASTA, LQR), :mod:`cpsmc.plants`
(the true systems), :mod:`cpsmc.scenarios`, :mod:`cpsmc.metrics` and
:mod:`cpsmc.simulate` (the closed loop in simulated time).
"""

__version__ = "0.1.0"
