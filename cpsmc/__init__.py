"""cpsmc: reproducible sliding-mode control experiments on a cart-pole.

Data flows one way: config -> build -> loop -> record -> report. The API in
five lines:

    >>> import cpsmc
    >>> result = cpsmc.run(controller="sta", scenario="disturbance", duration=4.0)
    >>> result.metrics["status"], f"{result.metrics['ise']:.3e}"
    ('ok', '9.999e-04')
    >>> result.trajectory["t"][:3].tolist(), len(result.trajectory["theta"])
    ([0.0, 0.001, 0.002], 4001)

======================================  ==========================================
name                                    what it is
======================================  ==========================================
:func:`run`                             compose a config as the CLI does, run it
:func:`simulate`                        run objects built by hand
:class:`Result`                         ``.metrics``, ``.trajectory``, ``.config``,
                                        ``.save(dir)``
:class:`Controller`                     base of a state-feedback law (supplies u)
:class:`SlidingModeController`          base of a sliding-mode law (supplies u_sw)
:func:`register_controller`             add a controller class from Python
:data:`CONTROLLERS`                     the controller registry (entry points
                                        ``cpsmc.controllers`` included)
:func:`register_cart`                   add a cart backend (``hal=<name>``) from Python
:class:`CartInterface`                  base of a cart backend (docs/backend.md)
:class:`ControlLoop`                    the one control loop, any cart, any clock
:func:`compose`                         the composed config for CLI overrides
:func:`load_sweep`                      a sweep's results as a pandas DataFrame
:func:`policy`                          a controller as a policy on the Gymnasium
                                        environment ``cpsmc/CartPole-v0``
                                        (:mod:`cpsmc.gym`)
======================================  ==========================================

The science lives in :mod:`cpsmc.core.model` (equations of motion),
:mod:`cpsmc.core.surface` (normal form, sliding surface, u_eq),
:mod:`cpsmc.controllers`, :mod:`cpsmc.plants`, :mod:`cpsmc.core.scenarios`,
:mod:`cpsmc.core.metrics` and :mod:`cpsmc.engine.closed_loop`; the hardware side in
:mod:`cpsmc.engine.control_loop` and :mod:`cpsmc.hal`. docs/paper.md says what the
paper gets wrong and how cpsmc handles it.
"""

__version__ = "0.2.0"

# Before any of cpsmc's kernels is defined: numba's disk cache in a private directory only.
from cpsmc.common import numbacache as _numbacache  # noqa: E402

_numbacache.guard()

__all__ = ["CONTROLLERS", "CartInterface", "ControlLoop", "Controller", "Result", "SlidingModeController",
           "compose", "load_sweep", "policy", "register_cart", "register_controller", "run", "simulate", "__version__"]

_LAZY = {
    "CONTROLLERS": "cpsmc.controllers",
    "Controller": "cpsmc.controllers.base",
    "SlidingModeController": "cpsmc.controllers.base",
    "register_controller": "cpsmc.controllers",
    "register_cart": "cpsmc.hal",
    "CartInterface": "cpsmc.hal.interface",
    "ControlLoop": "cpsmc.engine.control_loop",
    "compose": "cpsmc.config.compose",
    "Result": "cpsmc.app.api",
    "run": "cpsmc.app.api",
    "simulate": "cpsmc.app.api",
    "load_sweep": "cpsmc.app.api",
    "policy": "cpsmc.gym",
}


def __getattr__(name):
    # Imported on first use: `import cpsmc` stays light, and the modules that
    # import cpsmc for its version form no import cycle with this one.
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'cpsmc' has no attribute {name!r}")
    import importlib

    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(__all__))
