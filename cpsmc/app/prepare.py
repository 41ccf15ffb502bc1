"""Everything a config is checked against before anything runs, in one call."""

from __future__ import annotations

from cpsmc.config.build import Experiment, build


def prepare(cfg) -> Experiment:
    """Build (and so validate) the experiment; for experiment=montecarlo also
    its draws and controllers (:func:`cpsmc.studies.montecarlo.check`)."""
    exp = build(cfg)
    if exp.cfg.get("montecarlo") is not None:
        from cpsmc.studies.montecarlo import check

        check(exp.cfg, exp.design_model, exp.settings.Ts)
    return exp


__all__ = ["prepare"]
