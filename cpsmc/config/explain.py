"""Hydra's and OmegaConf's exceptions as the one line a person reads: the key first."""

from __future__ import annotations

import re

from cpsmc.common.errors import ConfigError, first_line
from cpsmc.common.registry import why_missing
from cpsmc.common.resources import conf_dir


def no_option_chosen(group: str) -> str:
    """The one line for a config group left without an option (``~controller``)."""
    return f"{group}: no option chosen for this config group (a ~{group} override removes it; choose one with {group}=<name>)"


def one_line(exc: BaseException) -> str:
    """A one-line, key-first description of a config error."""
    from hydra.errors import MissingConfigException, OverrideParseException
    from omegaconf.errors import OmegaConfBaseException

    if isinstance(exc, ConfigError):
        return str(exc)
    if isinstance(exc, MissingConfigException):
        text = str(exc)
        found = re.search(r"Could not find '([^']+)'", text)
        options = [o for o in (getattr(exc, "options", None) or []) if not o.endswith("_schema")]
        if found and "/" in found.group(1):
            group, name = found.group(1).rsplit("/", 1)
            why = why_missing(group, name)
            if why:
                return f"{group}: no option {name!r}: its plug-in is installed but {why}"
            return f"{group}: no option {name!r} (available: {', '.join(options) or 'none'})"
        return text.splitlines()[0]
    if isinstance(exc, OverrideParseException):
        return f"override syntax: {str(exc).splitlines()[0]}"
    if getattr(exc, "problem_mark", None) is not None:  # a YAML file that is no YAML: where, and what
        return first_line(exc)
    if isinstance(exc, UnicodeDecodeError):
        return f"a config file is {first_line(exc)}"
    chain = []
    cur: BaseException | None = exc
    while cur is not None and len(chain) < 10:
        chain.append(cur)
        cur = cur.__cause__ or cur.__context__
    for err in chain:
        key = getattr(err, "full_key", None)
        msg = getattr(err, "msg", None)
        if isinstance(err, OmegaConfBaseException) and key and msg:
            first = msg.splitlines()[0]
            group = re.match(r"Interpolation key '([\w/]+)' not found", first)
            if key == "_dummy_" and group:  # (the node Hydra resolves a defaults-list interpolation on)
                name = group.group(1)
                from hydra.core.config_store import ConfigStore

                if (conf_dir() / name).is_dir() or isinstance(ConfigStore.instance().repo.get(name), dict):
                    return no_option_chosen(name)
                return f"defaults list: {name!r} is no config group to interpolate (${{{name}}})"
            if "not in" in first or "Missing key" in first:
                return f"{key}: unknown key"
            return f"{key}: {first}"
    text = str(exc)
    found = re.search(r"Could not override '([^']+)'", text)
    if found:
        return f"{found.group(1)}: unknown key (see the schema in cpsmc/config/compose.py)"
    return first_line(exc)
