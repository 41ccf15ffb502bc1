"""Numbers quoted in the docs come from the commands they name: the tutorial's Table 1
and Table 2 are the rows ``python -m cpsmc.report DIR --readme`` prints for
a fresh run of ``-m experiment=table1`` / ``table2``, digit for digit (our
numbers to 4 significant digits, ratios to 2 decimals: the precision the
page states by printing them)."""

from pathlib import Path

import pytest

from cpsmc.analysis.report import readme_table
from tests.conftest import shared_run

ROOT = Path(__file__).resolve().parent.parent


TABLES = ROOT / "docs" / "tutorials" / "reproduce.md"


def quoted_rows(heading: str, first_cells: tuple) -> list[str]:
    """The tutorial's table rows after the line starting ``heading`` whose first cell is in ``first_cells``."""
    lines = TABLES.read_text().splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith(heading))
    rows = []
    for line in lines[start + 1:]:
        if line.startswith("#"):
            break
        if line.startswith("|") and line.strip("|").split("|")[0].strip() in first_cells:
            rows.append(line.strip())
    return rows


@pytest.mark.parametrize("experiment,heading,first", [
    ("table1", "## Our Table 1 against the paper's", ("fosmc", "sta", "asta")),
    ("table2", "Our Table 2 (`experiment=table2`", ("fosmc", "sta", "asta", "fosmc, sta, asta")),
])
def test_readme_tables_are_what_their_command_gives(tmp_path_factory, experiment, heading, first):
    quoted = quoted_rows(heading, first)
    assert len(quoted) >= 4, f"{TABLES.name}: no {experiment} rows after {heading!r}"
    generated = readme_table(shared_run(tmp_path_factory, "-m", f"experiment={experiment}"))
    assert quoted == generated, (f"{TABLES.name}'s {experiment} drifted from the command; regenerate with "
                                 f"python -m cpsmc.report <sweep> --readme")



def test_the_tutorial_s_summary_of_table1_is_what_the_table_gives(tmp_path_factory):
    """The sentence under the tutorial's Table 1: the ISE ratios' range per group
    of controllers, and FOSMC the most energetic in every scenario."""
    import csv

    sweep = shared_run(tmp_path_factory, "-m", "experiment=table1")
    rows = list(csv.DictReader((sweep / "table.csv").open()))
    ratios = {"smooth": [float(r["ise_ratio"]) for r in rows if r["controller"] in ("sta", "asta")],
              "fosmc": [float(r["ise_ratio"]) for r in rows if r["controller"] == "fosmc"]}
    text = " ".join(TABLES.read_text().split())
    said = (f"Our ISE is {min(ratios['smooth']):.2f} to {max(ratios['smooth']):.2f} times the paper's for STA "
            f"and ASTA and {min(ratios['fosmc']):.2f} to {max(ratios['fosmc']):.2f} times it for FOSMC, whose "
            "energy is the largest of the three in every scenario")
    assert said in text, f"{TABLES.name}: expected {said!r}"
    energy = {(r["controller"], r["scenario"]): float(r["energy"]) for r in rows}
    for scenario in ("nominal", "uncertainty", "disturbance"):
        assert energy[("fosmc", scenario)] > max(energy[("sta", scenario)], energy[("asta", scenario)])


def test_the_gymnasium_tutorial_runs_and_says_what_its_code_gives(tmp_path, monkeypatch, capsys):
    """docs/tutorials/gym.md's Python blocks, run in order in one namespace: ASTA stays up
    in every evaluated episode and the random force falls in every one, as the page says."""
    import re

    monkeypatch.chdir(tmp_path)
    page = (ROOT / "docs" / "tutorials" / "gym.md").read_text()
    code = re.findall(r"```python\n(.*?)```", page, flags=re.S)
    assert len(code) >= 2
    namespace: dict = {}
    for block in code:
        exec(compile(block, "docs/tutorials/gym.md", "exec"), namespace)
    first = namespace["evaluate"](namespace["asta"])
    _, _, random_ends = namespace["evaluate"](namespace["random_force"])
    assert first[2] == ["ok"] * 5 and set(random_ends) == {"fell"}
    fresh = namespace["cpsmc"].policy("asta", namespace["env"])  # the page's own has run episodes already
    assert namespace["evaluate"](fresh) == first  # the policy's state starts afresh each episode
    assert 9.0 < first[0] <= 10.0  # "close to 10": one per second alive over 10 s, less its ISE


def _generated_commands() -> list[str]:
    from cpsmc.tools.docs import blocks, documents

    return sorted({b.cmd for doc in documents() for b in blocks(doc)})


@pytest.mark.parametrize("cmd", _generated_commands())
def test_generated_blocks_are_what_their_command_gives(tmp_path_factory, cmd):
    """Every ``cpsmc:generated`` block of README.md and docs/ (cpsmc.tools.docs) holds
    the table its command writes today, digit for digit. The command runs once per
    test run (tests/conftest.py shared_run), and the tests of its study read the same
    sweep; the docs tool's own way of running it is tested below."""
    import shlex

    from cpsmc.tools.docs import blocks, documents, drifted, table_lines

    mine = [b for doc in documents() for b in blocks(doc) if b.cmd == cmd]
    sweep = shared_run(tmp_path_factory, *shlex.split(cmd))
    stale = drifted(mine, {b: table_lines(sweep / b.file) for b in mine})
    assert not stale, (f"{', '.join(sorted({b.doc.name for b in stale}))}: the block of `cpsmc {cmd}` drifted; "
                       "regenerate with python -m cpsmc.docs")


def test_the_docs_command_runs_each_block_s_command_and_names_a_drifted_block(tmp_path):
    """``python -m cpsmc.docs --check DOC`` runs the block's command (the ``cpsmc``
    command, in its own process) and exits 1 naming the block that drifted."""
    import subprocess
    import sys

    doc = tmp_path / "page.md"
    doc.write_text('<!-- cpsmc:generated cmd="-m controller=fosmc,sta duration=0.2" file=table.md -->\n'
                   "| stale |\n<!-- cpsmc:end -->\n")
    check = subprocess.run([sys.executable, "-m", "cpsmc.docs", "--check", str(doc)], cwd=tmp_path,
                           capture_output=True, text=True, timeout=300)
    assert check.returncode == 1, check.stderr
    assert check.stderr.strip().splitlines()[-1] == "page.md: the block of `cpsmc -m controller=fosmc,sta duration=0.2` (table.md) drifted"


def test_a_rewrite_replaces_only_the_block(tmp_path):
    from cpsmc.tools.docs import blocks, rewrite

    doc = tmp_path / "page.md"
    doc.write_text('Text.\n<!-- cpsmc:generated cmd="-m x=1" file=t.md -->\n| old |\n<!-- cpsmc:end -->\nMore.\n')
    rewrite({blocks(doc)[0]: "| new |\n| rows |\n"})
    assert doc.read_text() == 'Text.\n<!-- cpsmc:generated cmd="-m x=1" file=t.md -->\n| new |\n| rows |\n' \
        "<!-- cpsmc:end -->\nMore.\n"


def test_the_docs_tool_finds_a_drifted_block(tmp_path):
    from cpsmc.tools.docs import Block, drifted

    block = Block(tmp_path / "x.md", "-m experiment=faults hal=sim", "faults.md", "| old |\n")
    assert drifted([block], {block: "| new |\n"}) == [block]
    assert drifted([block], {block: "| old |\n"}) == []
