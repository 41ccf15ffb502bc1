"""The environment variables cpsmc reads are read in one module
(cpsmc/common/settings.py), which documents each in its table."""

import ast
import re
from pathlib import Path

from cpsmc.common import settings

ROOT = Path(__file__).resolve().parent.parent
SOURCES = [p for top in ("cpsmc", "plugins", "hil") for p in (ROOT / top).rglob("*.py")]


def environment_reads(tree: ast.AST) -> list[int]:
    """Lines that read the environment: os.environ, os.getenv, os.environb."""
    return [node.lineno for node in ast.walk(tree)
            if isinstance(node, ast.Attribute) and node.attr in ("environ", "getenv", "environb")]


def test_only_the_settings_module_reads_the_environment():
    readers = {str(p.relative_to(ROOT)): lines for p in SOURCES
               if (lines := environment_reads(ast.parse(p.read_text())))}
    assert set(readers) == {"cpsmc/common/settings.py"}, readers


def test_every_variable_read_is_in_the_table():
    source = (ROOT / "cpsmc" / "common" / "settings.py").read_text()
    read = set(re.findall(r'os\.environ\.get\("(\w+)"\)', source))
    table = set(re.findall(r"^``(\w+)``", settings.__doc__, flags=re.M))
    assert read and read == table, (read, table)


def test_a_variable_takes_effect_when_set_after_import(monkeypatch, tmp_path):
    monkeypatch.setenv("CPSMC_CACHE_DIR", str(tmp_path))
    assert settings.kernel_cache_dir() == tmp_path
    monkeypatch.delenv("CPSMC_CACHE_DIR")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert settings.kernel_cache_dir() == tmp_path / "xdg" / "cpsmc"
    monkeypatch.setenv("CPSMC_DEBUG", "1")
    assert settings.debug()
