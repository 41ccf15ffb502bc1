"""Where cpsmc's data files are: in the installed package or in a checkout.

A wheel carries the checkout's top-level ``conf/`` as ``cpsmc/conf`` and
``hil/`` (the CAN database, the virtual cart's script) as ``cpsmc/cart``
(``[tool.setuptools.package-dir]`` in pyproject.toml maps them; nothing is
copied in the repository). In a checkout, or an editable install, the
top-level folders are used.
"""

from __future__ import annotations

from pathlib import Path

#: The cpsmc package's folder; its parent is a checkout's root (or site-packages).
PACKAGE = Path(__file__).resolve().parents[1]


def _find(packaged: str, checkout: str, marker: str) -> Path:
    inside = PACKAGE / packaged
    return inside if (inside / marker).is_file() else PACKAGE.parent / checkout


def conf_dir() -> Path:
    """cpsmc's Hydra config directory (holds config.yaml)."""
    return _find("conf", "conf", "config.yaml")


def hil_dir() -> Path:
    """The CAN database and the virtual cart's program."""
    return _find("cart", "hil", "cart.dbc")


def dbc_path() -> Path:
    """The cart's CAN database, cart.dbc."""
    return hil_dir() / "cart.dbc"
