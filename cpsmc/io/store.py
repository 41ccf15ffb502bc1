"""Content-addressed results: every finished job filed under its identity.

A job's identity is the SHA-256 of its resolved config (every key that can
change a result: all but ``hydra``, ``sweep`` and ``live``) and of all the
code that computes it (:func:`job_code`): the bytes of cpsmc's own sources
and configs, the source files of every plug-in the job uses (its
controller and a Monte Carlo's other controllers, plant, scenario events,
cart and study: the files of the distribution that provides the class, or
its package: :func:`cpsmc.common.codehash.class_code`), and the versions of
the libraries that compute. A job whose code cannot be read (a class
defined in ``__main__`` or a notebook) has no identity: it runs, is not
filed and is never reused (:class:`Unfileable`); nor has a job whose result
its config and code do not set, on the wall clock or against a cart
(:class:`NotRepeatable`).

The store (``sweep.store``, default ``.cpsmc/store/`` in the working
directory; a shared cluster path works too) holds one directory per
identity, ``<store>/<id[:2]>/<id>/``: copies of the job's files
(``metrics.json``, ``run.mcap``, a Monte Carlo shard's ``shard.npz``, ...;
a reflink where the file system offers one, never a hard link, so changing
a job's outputs never changes the store nor the other way round) and
``identity.json``: the config and code it was computed from and the size
and SHA-256 of every file. An entry is written into a temporary directory
and renamed into place, so concurrent jobs and a crash never leave half an
entry. The store directory must be this user's and writable by nobody else
(:mod:`cpsmc.common.trust`).

With ``sweep.reuse=true`` a job whose identity is in the store with a
finished result (status ``ok`` or a fall: ``fell``, ``off_track``,
``diverged``, ...) is copied into its job directory instead of running,
after every file of the entry is verified (a regular file, not a symlink,
of the recorded size and SHA-256). An entry that fails (a file edited,
truncated, replaced by a link, missing, or an unreadable ``identity.json``)
is not used: the job runs, one warning names the entry and what was wrong,
and the fresh result replaces the entry. ``metrics.json`` of a reused job
says ``reused_from`` (the entry), and the sweep's ``table.md`` marks those rows.
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
import shutil
import sys
import tempfile
from functools import lru_cache
from importlib.metadata import entry_points
from pathlib import Path
from typing import Optional

from cpsmc.common.codehash import Unfileable, class_code, hash_tree, is_cpsmc_code
from cpsmc.common.resources import PACKAGE
from cpsmc.common.trust import private_dir_problem, require_private_dir

IDENTITY_FILE = "identity.json"
NOT_FILED = ("run.log",)  # the job process's own log (Hydra keeps it open): not a result
#: Statuses that are a result (a fall is one): never reused: error, aborted, crashed.
UNFINISHED = ("error", "aborted", "crashed", "unreadable")
#: Config keys that cannot change a result.
NOT_IDENTITY = ("hydra", "sweep", "live")
#: The libraries whose code computes a result (distribution names).
COMPUTING_LIBRARIES = ("numpy", "numba", "llvmlite", "scipy", "pymunk", "python-can", "cantools", "hydra-core",
                       "omegaconf")
#: Bytes read at a time when hashing or copying a file.
_CHUNK = 1 << 20


class NotRepeatable(Unfileable):
    """A job whose result its config and code do not set (a run on the wall
    clock, or against a cart): it is never filed nor reused."""


class DamagedEntry(Exception):
    """A store entry that fails verification (the message says what is wrong)."""


def sha256_file(path: Path) -> str:
    """The hex SHA-256 of a file's bytes."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        while chunk := f.read(_CHUNK):
            digest.update(chunk)
    return digest.hexdigest()


@lru_cache(maxsize=1)
def code_version() -> dict:
    """What every result depends on besides the config and its plug-ins: a
    hash of cpsmc's own source and data files (as installed or checked out),
    the versions of the libraries that compute, and the git commit (+ dirty)
    for the record. Taken once a process: cpsmc's modules and the libraries
    are imported once a process, so this is the code that runs in it. (A
    plug-in's code is hashed at every job, :func:`cpsmc.common.codehash.class_code`:
    its data files may change while a process runs.)"""
    from importlib.metadata import PackageNotFoundError, version

    from cpsmc import __version__
    from cpsmc.io.recorder import git_commit
    from cpsmc.common.resources import conf_dir, hil_dir

    digest = hashlib.sha256()
    for root in (PACKAGE, conf_dir(), hil_dir()):
        hash_tree(digest, root)
    libraries = {}
    for name in COMPUTING_LIBRARIES:
        try:
            libraries[name] = version(name)
        except PackageNotFoundError:  # not installed: it computes nothing here
            libraries[name] = None
    return {"cpsmc": __version__, "sources": digest.hexdigest(), "libraries": libraries,
            "python": sys.version, "machine": platform.machine(), "git_commit": git_commit()}


def _classes_used(cfg: dict) -> list:
    """The registered code a job's config uses: controller (and a Monte
    Carlo's controllers), plant, scenario events, cart, and a study's
    ``cpsmc.studies`` function."""
    from cpsmc.controllers import CONTROLLERS
    from cpsmc.hal import CARTS
    from cpsmc.plants import PLANTS
    from cpsmc.core.scenarios import EVENTS

    found = []
    for registry, name in ((CONTROLLERS, (cfg.get("controller") or {}).get("name")),
                           (PLANTS, (cfg.get("plant") or {}).get("backend")),
                           (CARTS, (cfg.get("hal") or {}).get("name"))):
        if name is not None and name in registry:
            found.append(registry.get(name))
    for event in (cfg.get("scenario") or {}).get("events") or ():
        kind = event.get("kind") if isinstance(event, dict) else None
        if kind is not None and kind in EVENTS:
            found.append(EVENTS.get(kind))
    for name in (cfg.get("montecarlo") or {}).get("controllers") or ():  # every law a Monte Carlo runs
        if name in CONTROLLERS:
            found.append(CONTROLLERS.get(name))
    study = _study_entry_points().get(cfg.get("experiment_name"))
    if study is not None:  # a study's part of each job's metrics (its cpsmc.studies entry point)
        try:
            found.append(study.load())
        except Exception as exc:  # its code cannot be read, so nothing says what computed the job
            raise Unfileable(f"study {study.name}: its entry point {study.value} does not load ({exc})") from None
    return found


@lru_cache(maxsize=1)
def _study_entry_points() -> dict:
    """name → entry point of every plug-in ``cpsmc.studies`` study, read once a
    process. cpsmc's own are in its sources (never loaded here), and a plug-in
    that takes one of their names is not one (the study registry refuses it)."""
    found = list(entry_points(group="cpsmc.studies"))
    own = {ep.name for ep in found if ep.module.split(".")[0] == "cpsmc"}
    plugins: dict = {}
    for ep in found:
        if ep.name not in own:
            plugins.setdefault(ep.name, ep)
    return plugins


def not_repeatable(cfg: dict) -> Optional[str]:
    """Why a job's result is not set by its config and code (it runs on the
    wall clock: :func:`cpsmc.hal.runs_on_wall_clock`), or None."""
    from cpsmc.hal import CARTS, runs_on_wall_clock

    hal = cfg.get("hal") or {}
    if hal.get("name") not in CARTS or not runs_on_wall_clock(hal["name"], hal.get("clock")):
        return None
    if hal.get("clock") == "wall":
        return "hal.clock=wall runs in real time, so its result is not set by config and code"
    return f"hal={hal['name']} runs on the wall clock against its cart, so its result is not set by config and code"


def job_code(cfg: dict) -> dict:
    """All the code a job's result depends on (:func:`code_version` without
    the git commit, and every plug-in's :func:`cpsmc.common.codehash.class_code`). Raises
    :class:`Unfileable` when a class's code cannot be read."""
    code = {k: v for k, v in code_version().items() if k != "git_commit"}  # the sources say it exactly
    problem = not_repeatable(cfg)
    if problem is not None:
        raise NotRepeatable(problem)
    plugins = [class_code(cls) for cls in _classes_used(cfg) if not is_cpsmc_code(cls)]
    if plugins:
        code["plugins"] = plugins
    return code


def identity_config(cfg: dict) -> dict:
    """The part of a resolved config that is a job's identity."""
    return {k: v for k, v in cfg.items() if k not in NOT_IDENTITY}


def job_identity(cfg: dict) -> str:
    """The job's identity (hex SHA-256) from its resolved config and its code
    (:func:`job_code`; raises :class:`Unfileable` if that cannot be read)."""
    text = json.dumps({"config": identity_config(cfg), "code": job_code(cfg)}, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()


#: What a job's metrics carry that is not its result (a re-run or a reuse changes them).
VOLATILE_METRICS = ("wall_time_s", "overrides", "reused_from")


def figure_key(spec: dict, members: list[dict], inputs: list[Path]) -> Optional[str]:
    """The content address of a report figure: what it draws (``spec``: its
    panels and titles), the code and matplotlib that draw it, each job it
    shows (its identity and its metrics but for :data:`VOLATILE_METRICS`) and
    the SHA-256 of every file it reads (``inputs``: the jobs' logs), so a
    figure is only ever served for the very files it was drawn from. None when
    a job has no identity or an input cannot be read."""
    if not members or any(not m.get("identity") for m in members):
        return None
    from importlib.metadata import version

    try:
        hashes = [sha256_file(Path(p)) for p in inputs]
    except OSError:
        return None
    code = {k: v for k, v in code_version().items() if k != "git_commit"}
    jobs = [{k: v for k, v in m.items() if k not in VOLATILE_METRICS and not k.startswith("_") and k != "job_dir"}
            for m in members]
    text = json.dumps({"spec": spec, "jobs": jobs, "inputs": hashes, "code": code,
                       "matplotlib": version("matplotlib")}, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()


class ResultStore:
    """The store at ``root`` (created, mode 0700, on first filing)."""

    def __init__(self, root: str | Path):
        self.root = Path(root)

    @classmethod
    def configured(cls, setting: str | Path, cwd: str | Path) -> "ResultStore":
        """The store of a config's ``sweep.store``: relative to ``cwd``, the
        directory the command runs in, unless absolute."""
        root = Path(setting)
        return cls(root if root.is_absolute() else Path(cwd) / root)

    def problem(self) -> Optional[str]:
        """Why this store may not be trusted (another user's, or writable by
        others: :mod:`cpsmc.common.trust`), or None."""
        return private_dir_problem(self.root)

    def figure(self, key: str) -> Path:
        """Where the report figure of content address ``key`` is kept (:func:`figure_key`)."""
        return self.root / "figures" / key[:2] / f"{key}.png"

    def fetch_figure(self, key: str, dest: Path) -> bool:
        """Copy the kept figure ``key`` to ``dest`` (a copy: a later redraw of
        ``dest`` must not touch the store) and verify the copy against the
        size and SHA-256 recorded when it was filed; False if there is none,
        or the store or the figure is not to be trusted (a symlink, a record
        missing or unreadable, other bytes: that figure is removed, and the
        report draws and files it afresh)."""
        source = self.figure(key)
        record = source.with_suffix(".json")
        if self.problem() is not None or not source.is_file() or source.is_symlink() or record.is_symlink():
            return False
        try:
            want = _read_json(record)
            _check_record(want, source.name)
        except DamagedEntry:  # no record, or not one
            want = None
        if want is not None:
            try:
                Path(dest).unlink(missing_ok=True)  # never write through a link left at dest
                copy_file(source, dest)
            except OSError:  # the destination's problem (a full disk, say): the entry stays
                Path(dest).unlink(missing_ok=True)
                return False
            try:
                _check_file(Path(dest), source.name, want)
                return True
            except DamagedEntry:
                Path(dest).unlink(missing_ok=True)
        for damaged in (source, record):  # other bytes than filed, or no record: drawn afresh
            damaged.unlink(missing_ok=True)
        return False

    def file_figure(self, key: str, src: Path) -> None:
        """Keep the figure ``src`` under ``key`` (through a temp file and a rename)."""
        require_private_dir(self.root)
        target = self.figure(key)
        target.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
        record = _file_record(Path(src))
        # The record first: a figure a reader finds always has its record.
        for path, write in ((target.with_suffix(".json"), lambda tmp: tmp.write_text(json.dumps(record))),
                            (target, lambda tmp: copy_file(src, tmp))):
            fd, tmp = tempfile.mkstemp(prefix=".fig-", dir=target.parent)
            os.close(fd)
            try:
                write(Path(tmp))
                os.replace(tmp, path)
            except BaseException:
                Path(tmp).unlink(missing_ok=True)
                raise

    def entry(self, identity: str) -> Path:
        return self.root / identity[:2] / identity

    def verify(self, identity: str) -> dict:
        """The verified metrics of the entry of ``identity``; raises
        :class:`DamagedEntry` saying what is wrong, FileNotFoundError if
        there is no entry at all."""
        entry = self.entry(identity)
        problem = self.problem()
        if problem is not None:
            raise DamagedEntry(f"the store cannot be trusted: {problem}")
        if not os.path.lexists(entry):
            raise FileNotFoundError(entry)
        try:
            if entry.is_symlink() or entry.parent.is_symlink() or not entry.is_dir():
                raise DamagedEntry("the entry or its folder is not a directory (a symlink or a file)")
            files = _record_files(_read_json(entry / IDENTITY_FILE), identity)
            return _checked(entry, files)
        except DamagedEntry:
            raise
        except (OSError, ValueError) as exc:  # an entry being replaced, unreadable bytes, ...
            raise DamagedEntry(f"it cannot be read ({exc})") from None

    def lookup(self, identity: str, warn=None) -> Optional[Path]:
        """The entry of ``identity`` if it holds a verified, finished result,
        else None; ``warn(message)`` hears of an entry that failed verification."""
        try:
            metrics = self.verify(identity)
        except FileNotFoundError:
            return None
        except DamagedEntry as exc:
            if warn is not None:
                warn(not_reused(self.entry(identity), exc))
            return None
        if metrics.get("status") in UNFINISHED:
            return None
        return self.entry(identity)

    def file(self, identity: str, job_dir: Path, cfg: dict) -> Optional[Path]:
        """File the finished job in ``job_dir`` under ``identity``: copies of
        its files and their sizes and SHA-256 in identity.json. A verified
        entry already there stays (it is the same result); a damaged one is
        replaced. Returns the entry, or None for an unfinished job."""
        try:
            metrics = json.loads((Path(job_dir) / "metrics.json").read_text())
        except (OSError, ValueError):
            return None
        if metrics.get("status") in UNFINISHED or metrics.get("reused_from"):
            return None
        entry = self.entry(identity)
        try:
            self.verify(identity)
            return entry
        except (FileNotFoundError, DamagedEntry):
            pass
        require_private_dir(self.root)
        entry.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{identity[:8]}-", dir=entry.parent))
        try:
            files = {}
            for path in sorted(Path(job_dir).iterdir()):
                if path.is_file() and not path.is_symlink() and not path.name.startswith(".") \
                        and path.name not in NOT_FILED:
                    copy_file(path, tmp / path.name)
                    files[path.name] = _file_record(tmp / path.name)
            (tmp / IDENTITY_FILE).write_text(json.dumps(
                {"identity": identity, "config": identity_config(cfg), "code": job_code(cfg),
                 "git_commit": code_version()["git_commit"], "files": files},
                indent=2, default=str) + "\n")
            try:
                os.rename(tmp, entry)  # atomic; fails if an entry is there
                return entry
            except OSError:
                pass
            try:  # another job filed the same identity meanwhile: the same result, kept
                self.verify(identity)
                shutil.rmtree(tmp, ignore_errors=True)
                return entry
            except (FileNotFoundError, DamagedEntry):
                pass
            # A damaged entry: moved aside under a unique name (atomic), then the fresh one in.
            aside = Path(tempfile.mkdtemp(prefix=f".damaged-{identity[:8]}-", dir=entry.parent))
            try:
                os.rename(entry, aside / "entry")
            except OSError:
                pass
            shutil.rmtree(aside, ignore_errors=True)
            try:
                os.rename(tmp, entry)
            except OSError:  # a concurrent filer won the race: its entry stands
                shutil.rmtree(tmp, ignore_errors=True)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        return entry

    def restore(self, entry: Path, job_dir: Path) -> dict:
        """Copy the files the entry filed into ``job_dir`` (copies: the job's
        files and the store stay independent) and verify the *copies* against
        the entry's record, so what is restored is what was filed even if the
        entry changed after :meth:`lookup`. Returns the metrics, marked
        ``reused_from`` (written into the job's metrics.json); raises
        :class:`DamagedEntry` (the copies may be partial: the caller runs the
        job instead)."""
        job_dir = Path(job_dir)
        job_dir.mkdir(parents=True, exist_ok=True)
        try:
            files = _record_files(_read_json(entry / IDENTITY_FILE), entry.name)
            for name in files:
                target = job_dir / name
                if target.exists() or target.is_symlink():
                    target.unlink()
                if (entry / name).is_symlink():
                    raise DamagedEntry(f"{name} is a symbolic link")
                copy_file(entry / name, target)
            metrics = _checked(job_dir, files)
        except DamagedEntry:
            raise
        except (OSError, ValueError) as exc:
            raise DamagedEntry(f"it cannot be read ({exc})") from None
        metrics["reused_from"] = str(entry)
        return metrics


def not_reused(entry: Path, damage: DamagedEntry) -> str:
    """The one line that says an entry was not reused, and why."""
    return f"sweep.store: entry {entry} not reused: {damage}; the job runs and replaces it"


def _read_json(path: Path):
    """A JSON file's value; DamagedEntry if it is missing or not JSON."""
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        raise DamagedEntry(f"{path.name} is unreadable or incomplete") from None


def _record_files(record, identity: str) -> dict:
    """The ``files`` of an identity.json record, checked for shape; DamagedEntry otherwise."""
    files = record.get("files") if isinstance(record, dict) else None
    if not isinstance(record, dict) or record.get("identity") != identity or not isinstance(files, dict) \
            or "metrics.json" not in files:
        raise DamagedEntry(f"{IDENTITY_FILE} is unreadable or incomplete")
    for name, want in files.items():
        if not isinstance(name, str) or "/" in name or name.startswith(".") or name in ("", IDENTITY_FILE):
            raise DamagedEntry(f"{IDENTITY_FILE} names a file outside the entry: {name!r}")
        _check_record(want, name)
    return files


def _file_record(path: Path) -> dict:
    """What filing records of a file: its size and SHA-256."""
    return {"size": path.stat().st_size, "sha256": sha256_file(path)}


def _check_record(want, name: str) -> None:
    """A record of :func:`_file_record`'s shape; DamagedEntry otherwise."""
    if not (isinstance(want, dict) and isinstance(want.get("size"), int) and isinstance(want.get("sha256"), str)):
        raise DamagedEntry(f"{IDENTITY_FILE} has no size and SHA-256 for {name!r}")


def _check_file(path: Path, name: str, want: dict, keep: bool = False) -> Optional[bytes]:
    """``path`` is a regular file of the recorded size and SHA-256 (its
    bytes returned with ``keep``: what was hashed is what is used);
    DamagedEntry saying what is wrong."""
    if path.is_symlink():
        raise DamagedEntry(f"{name} is a symbolic link")
    if not path.is_file():
        raise DamagedEntry(f"{name} is missing")
    if path.stat().st_size != want["size"]:
        raise DamagedEntry(f"{name} has {path.stat().st_size} bytes, {want['size']} were filed")
    data = path.read_bytes() if keep else None
    digest = hashlib.sha256(data).hexdigest() if keep else sha256_file(path)
    if digest != want["sha256"]:
        raise DamagedEntry(f"{name} was changed after filing (SHA-256 differs)")
    return data


def _checked(folder: Path, files: dict) -> dict:
    """Check every file of ``files`` in ``folder`` (:func:`_check_file`) and
    return the metrics parsed from the very bytes that were hashed;
    DamagedEntry saying what is wrong."""
    metrics_bytes = None
    for name, want in files.items():
        data = _check_file(folder / name, name, want, keep=name == "metrics.json")
        if data is not None:
            metrics_bytes = data
    try:
        metrics = json.loads(metrics_bytes)
    except ValueError:
        raise DamagedEntry("metrics.json is not JSON") from None
    if not isinstance(metrics, dict) or "status" not in metrics:
        raise DamagedEntry("metrics.json holds no status")
    return metrics


_FICLONE = 0x40049409  # Linux ioctl: share the source's blocks (btrfs, XFS): a copy that costs no space


def copy_file(src: Path, dst: Path) -> None:
    """Copy ``src``'s bytes to a new file ``dst``: a reflink where the file
    system offers one, else an ordinary copy; never a hard or symbolic link."""
    with open(src, "rb") as fin, open(dst, "wb") as fout:
        try:
            import fcntl

            fcntl.ioctl(fout.fileno(), _FICLONE, fin.fileno())
            return
        except (ImportError, OSError):
            pass
        shutil.copyfileobj(fin, fout, _CHUNK)
