"""Shared validation of physical parameters: one message format everywhere.

The messages start with the field name, so :func:`cpsmc.config.build.section` can
prefix the config path (``plant.motor.R: must be ...``).
"""

from __future__ import annotations

import math
import numbers
from typing import Any, Iterable

import numpy as np

from cpsmc.common.errors import ConfigError


def finite_number(value: Any) -> bool:
    """Whether ``value`` is a finite real number (Python's or NumPy's), not a bool."""
    return isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_)) and math.isfinite(value)


def whole_number(value: Any, low: int, high: float = math.inf) -> bool:
    """Whether ``value`` is an integer (not a bool, Python's or NumPy's) in ``low .. high``."""
    return isinstance(value, numbers.Integral) and not isinstance(value, bool) and low <= value <= high


def positive(name: str, value: Any) -> float:
    """``value`` as a float if it is a finite number > 0, else ValueError naming ``name``."""
    if not (finite_number(value) and value > 0):
        raise ValueError(f"{name}: must be a finite number > 0, got {value!r}")
    return float(value)


def require_positive(obj: Any, names: Iterable[str], prefix: str = "") -> None:
    """Raise ValueError unless every attribute ``names`` of ``obj`` is a finite number > 0."""
    for name in names:
        positive(f"{prefix}{name}", getattr(obj, name))


def require_non_negative(obj: Any, names: Iterable[str], prefix: str = "") -> None:
    """Raise ValueError unless every attribute ``names`` of ``obj`` is a finite number >= 0."""
    for name in names:
        value = getattr(obj, name)
        if not (finite_number(value) and value >= 0):
            raise ValueError(f"{prefix}{name}: must be a finite number >= 0, got {value!r}")


def require(key: str, ok: bool, what: str, value: Any) -> None:
    """A config value's check: unless ``ok``, ConfigError ``key: must be WHAT, got VALUE``."""
    if not ok:
        raise ConfigError(f"{key}: must be {what}, got {value!r}")


def positive_setting(key: str, value: Any) -> float:
    """:func:`positive` for a config key: ConfigError naming ``key``."""
    try:
        return positive(key, value)
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
