"""Every repository path that code, configs and docs name exists: a moved or
removed file leaves no pointer behind."""

import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

#: The folders of the repository a path can start with.
TOP = ("cpsmc", "conf", "docs", "hil", "examples", "benchmarks", "tests", "experiments", "foxglove",
       "plugins", ".ci")
PATH = re.compile(rf"(?<![\w/.-])((?:{'|'.join(re.escape(t) for t in TOP)})/[\w./-]*\w)")
#: Names that look like repository paths and are not: the Gymnasium environment's id, and
#: where pyproject.toml installs hil/ and conf/ inside the package.
NOT_PATHS = {"cpsmc/CartPole-v0", "cpsmc/cart", "cpsmc/conf"}
TEXT = (".py", ".md", ".yaml", ".yml", ".toml", ".json", ".txt", ".dbc")


def named_paths() -> dict[str, set[str]]:
    """{path named: the tracked files that name it}."""
    files = subprocess.run(["git", "-C", str(ROOT), "ls-files"], capture_output=True, text=True,
                           check=True).stdout.split()
    named: dict[str, set[str]] = {}
    for rel in files:
        if rel == "tests/test_paths.py":  # its own examples of paths that do not exist
            continue
        if rel.endswith(TEXT) or rel == ".ci/run":
            for match in PATH.finditer((ROOT / rel).read_text(errors="replace")):
                named.setdefault(match.group(1).rstrip("."), set()).add(rel)
    return named


def test_every_repository_path_named_exists():
    named = named_paths()
    assert "docs/paper.md" in named and "hil/cart.dbc" in named  # the scan finds what it should
    missing = {path: sorted(where) for path, where in named.items()
               if path not in NOT_PATHS and not (ROOT / path).exists()}
    assert not missing, f"named but not in the repository: {missing}"


def test_the_scan_sees_a_path_that_does_not_exist(tmp_path):
    text = "see docs/nowhere.md and cpsmc/core/model.py, not outputs/x or a.cpsmc/y"
    assert [m.group(1) for m in PATH.finditer(text)] == ["docs/nowhere.md", "cpsmc/core/model.py"]


def test_the_wheel_lists_every_folder_of_configs_and_data():
    """pyproject.toml names each folder of conf/ (and cpsmc/data) as a package with
    its files: a new config group left out would be missing from the wheel."""
    tomllib = pytest.importorskip("tomllib", reason="tomllib is in the standard library from Python 3.11")

    setup = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    folders = {"cpsmc.conf" + ("." + ".".join(p.relative_to(ROOT / "conf").parts) if p != ROOT / "conf" else "")
               for p in [*(ROOT / "conf").rglob("*"), ROOT / "conf"] if p.is_dir() and any(p.glob("*.yaml"))}
    folders.add("cpsmc.data")
    assert folders <= set(setup["packages"]), sorted(folders - set(setup["packages"]))
    data = setup["package-data"]
    assert "*.yaml" in data["*"] and "*.json" in data["cpsmc.data"]  # and their files with them
