"""Content-addressed results: every finished job filed under its identity.

A job's identity is the SHA-256 of its resolved config (every key that can
change a result: all but ``hydra``, ``sweep`` and ``live``) and of the code
version (:func:`code_version`: the bytes of cpsmc's own sources and configs,
the versions of the libraries that compute, and the git commit with its
dirty flag for the record). Two jobs with one identity compute the same
result, on any machine with the same code.

The store (``sweep.store``, default ``.cpsmc/store/`` in the working
directory; a shared cluster path works too) holds one directory per
identity, ``<store>/<id[:2]>/<id>/``: the job's files (``metrics.json``,
``run.mcap``, a Monte Carlo shard's ``shard.npz``, ...) and ``identity.json``
(the config and code version it was computed from). An entry is written
into a temporary directory and renamed into place, so concurrent jobs and a
crash never leave half an entry.

With ``sweep.reuse=true`` a job whose identity is in the store with a
finished result (status ``ok`` or a fall: ``fell``, ``off_track``,
``diverged``, ...) is copied into its job directory instead of running;
failed, aborted and missing jobs run. ``metrics.json`` then says
``reused_from`` (the entry), and the sweep's ``table.md`` marks those rows.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
from functools import lru_cache
from pathlib import Path
from typing import Optional

IDENTITY_FILE = "identity.json"
NOT_FILED = ("run.log",)  # the job process's own log (Hydra keeps it open): not a result
#: Statuses that are a result (a fall is one): never reused: error, aborted, crashed.
UNFINISHED = ("error", "aborted", "crashed", "unreadable")
#: Config keys that cannot change a result.
NOT_IDENTITY = ("hydra", "sweep", "live")
_PACKAGE = Path(__file__).resolve().parent


@lru_cache(maxsize=1)
def code_version() -> dict:
    """What the results depend on besides the config: a hash of cpsmc's own
    source and data files (as installed or checked out), the versions of the
    numerical libraries, and the git commit (+ dirty) for the record."""
    from cpsmc import __version__
    from cpsmc.recorder import git_commit
    from cpsmc.resources import conf_dir, hil_dir

    digest = hashlib.sha256()
    roots = [_PACKAGE, conf_dir(), hil_dir()]
    for root in roots:
        for path in sorted(root.rglob("*")):
            if path.suffix in (".py", ".yaml", ".dbc", ".json") and "__pycache__" not in path.parts:
                digest.update(str(path.relative_to(root)).encode())
                digest.update(path.read_bytes())
    libraries = {}
    for name in ("numpy", "numba", "pymunk", "scipy"):
        try:
            from importlib.metadata import version

            libraries[name] = version(name)
        except Exception:  # not installed: it computes nothing here
            libraries[name] = None
    return {"cpsmc": __version__, "sources": digest.hexdigest(), "libraries": libraries,
            "git_commit": git_commit()}


def identity_config(cfg: dict) -> dict:
    """The part of a resolved config that is a job's identity."""
    return {k: v for k, v in cfg.items() if k not in NOT_IDENTITY}


def job_identity(cfg: dict) -> str:
    """The job's identity (hex SHA-256) from its resolved config and the code version."""
    code = {k: v for k, v in code_version().items() if k != "git_commit"}  # the sources say it exactly
    text = json.dumps({"config": identity_config(cfg), "code": code}, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()


#: What a job's metrics carry that is not its result (a re-run or a reuse changes them).
VOLATILE_METRICS = ("wall_time_s", "overrides", "reused_from")


def figure_key(spec: dict, members: list[dict]) -> Optional[str]:
    """The content address of a report figure: what it draws (``spec``: its
    panels and titles), the code and matplotlib that draw it, and each job it
    shows (its identity and its metrics but for :data:`VOLATILE_METRICS`), so a
    figure of the same results is the same file. None when a job has no
    identity (it was not run through a results store)."""
    if not members or any(not m.get("identity") for m in members):
        return None
    from importlib.metadata import version

    code = {k: v for k, v in code_version().items() if k != "git_commit"}
    jobs = [{k: v for k, v in m.items() if k not in VOLATILE_METRICS and not k.startswith("_") and k != "job_dir"}
            for m in members]
    text = json.dumps({"spec": spec, "jobs": jobs, "code": code, "matplotlib": version("matplotlib")},
                      sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()


class ResultStore:
    """The store at ``root`` (created on first filing)."""

    def __init__(self, root: str | Path):
        self.root = Path(root)

    @classmethod
    def configured(cls, setting: str | Path, cwd: str | Path) -> "ResultStore":
        """The store of a config's ``sweep.store``: relative to ``cwd``, the
        directory the command runs in, unless absolute."""
        root = Path(setting)
        return cls(root if root.is_absolute() else Path(cwd) / root)

    def figure(self, key: str) -> Path:
        """Where the report figure of content address ``key`` is kept (:func:`figure_key`)."""
        return self.root / "figures" / key[:2] / f"{key}.png"

    def fetch_figure(self, key: str, dest: Path) -> bool:
        """Copy the kept figure ``key`` to ``dest`` (a copy: a later redraw of
        ``dest`` must not touch the store); False if there is none."""
        try:
            shutil.copyfile(self.figure(key), dest)
        except OSError:
            return False
        return True

    def file_figure(self, key: str, src: Path) -> None:
        """Keep the figure ``src`` under ``key`` (through a temp file and a rename)."""
        target = self.figure(key)
        target.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=".fig-", dir=target.parent)
        os.close(fd)
        try:
            shutil.copyfile(src, tmp)
            os.replace(tmp, target)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise

    def entry(self, identity: str) -> Path:
        return self.root / identity[:2] / identity

    def lookup(self, identity: str) -> Optional[Path]:
        """The entry of ``identity`` if it holds a finished result, else None."""
        entry = self.entry(identity)
        try:
            metrics = json.loads((entry / "metrics.json").read_text())
        except (OSError, ValueError):
            return None
        if not isinstance(metrics, dict) or metrics.get("status") in UNFINISHED or "status" not in metrics:
            return None
        return entry

    def file(self, identity: str, job_dir: Path, cfg: dict) -> Optional[Path]:
        """File the finished job in ``job_dir`` under ``identity`` (an entry
        already there stays: it is the same result). Returns the entry, or
        None for an unfinished job."""
        try:
            metrics = json.loads((Path(job_dir) / "metrics.json").read_text())
        except (OSError, ValueError):
            return None
        if metrics.get("status") in UNFINISHED or metrics.get("reused_from"):
            return None
        entry = self.entry(identity)
        if (entry / "metrics.json").exists():
            return entry
        entry.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{identity[:8]}-", dir=entry.parent))
        try:
            for path in Path(job_dir).iterdir():
                if path.is_file() and not path.name.startswith(".") and path.name not in NOT_FILED:
                    _link_or_copy(path, tmp / path.name)
            (tmp / IDENTITY_FILE).write_text(json.dumps(
                {"identity": identity, "config": identity_config(cfg), "code": code_version()},
                indent=2, default=str) + "\n")
            try:
                os.rename(tmp, entry)
            except OSError:  # another job filed the same identity first: the same result
                shutil.rmtree(tmp, ignore_errors=True)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        return entry

    def restore(self, entry: Path, job_dir: Path) -> dict:
        """Copy the entry's files into ``job_dir``; returns its metrics,
        marked ``reused_from`` (written into the job's metrics.json)."""
        job_dir = Path(job_dir)
        job_dir.mkdir(parents=True, exist_ok=True)
        for path in entry.iterdir():
            if path.is_file() and path.name != IDENTITY_FILE:
                _link_or_copy(path, job_dir / path.name)
        metrics = json.loads((job_dir / "metrics.json").read_text())
        metrics["reused_from"] = str(entry)
        return metrics


def _link_or_copy(src: Path, dst: Path) -> None:
    """A hard link where the file system allows it (no second copy of a log), else a copy."""
    if dst.exists():
        dst.unlink()
    try:
        os.link(src, dst)
    except OSError:
        shutil.copy2(src, dst)
