"""Numbers in the docs come from commands.

A block in README.md or docs/*.md between

    <!-- cpsmc:generated cmd="-m experiment=discretization" file=slopes.md -->
    | ... |
    <!-- cpsmc:end -->

holds the table rows (the lines starting with ``|``) of ``file`` as
``cpsmc <cmd>`` writes it into its sweep directory. ::

    python -m cpsmc.docs            # run each block's command, rewrite the blocks
    python -m cpsmc.docs --check    # run them, exit 1 naming every block that drifted

tests/test_docs.py runs the check, so a quoted number that drifts fails the
suite. (The Table 1 and Table 2 of docs/tutorials/reproduce.md are held the same way by
``python -m cpsmc.report DIR --readme``; docs/paper.md §6 by
``python -m cpsmc.identify --install``.)
"""

from __future__ import annotations

import argparse
import re
import shlex
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Optional
from cpsmc.common.resources import PACKAGE

ROOT = PACKAGE.parent
START = re.compile(r'<!-- cpsmc:generated cmd="(?P<cmd>[^"]+)" file=(?P<file>\S+) -->\n')
END = "<!-- cpsmc:end -->"


@dataclass(frozen=True)
class Block:
    """One generated block: where it is, the command and file it quotes, what it says now."""

    doc: Path
    cmd: str
    file: str
    text: str


def blocks(doc: Path) -> list[Block]:
    body = doc.read_text()
    out = []
    for match in START.finditer(body):
        end = body.find(END, match.end())
        if end < 0:
            raise ValueError(f"{doc}: a cpsmc:generated block without {END}")
        out.append(Block(doc, match["cmd"], match["file"], body[match.end():end]))
    return out


def documents(root: Path = ROOT) -> list[Path]:
    return [root / "README.md", *sorted((root / "docs").rglob("*.md"))]


def run_command(cmd: str, sweep_dir: Path, cwd: Path) -> None:
    """``cpsmc <cmd> hydra.sweep.dir=<sweep_dir>``, in ``cwd``; raises with its stderr's last line."""
    argv = [sys.executable, "-c", "from cpsmc.app.cli import console_main; console_main()", *shlex.split(cmd),
            f"hydra.sweep.dir={sweep_dir}"]
    proc = subprocess.run(argv, cwd=cwd, capture_output=True, text=True, timeout=900)
    if proc.returncode != 0:
        tail = (proc.stderr.strip().splitlines() or ["(no output)"])[-1]
        raise RuntimeError(f"cpsmc {cmd}: exit {proc.returncode}: {tail}")


def table_lines(path: Path) -> str:
    """The table rows of a generated file, as a block holds them."""
    return "".join(line + "\n" for line in path.read_text().splitlines() if line.startswith("|"))


def generate(all_blocks: list[Block], workdir: Path, progress: bool = True) -> dict[Block, str]:
    """What each block should hold: every distinct command runs once."""
    sweeps: dict[str, Path] = {}
    out = {}
    for block in all_blocks:
        if block.cmd not in sweeps:
            sweeps[block.cmd] = workdir / f"sweep{len(sweeps)}"
            if progress:
                print(f"docs: cpsmc {block.cmd}", file=sys.stderr)
            run_command(block.cmd, sweeps[block.cmd], workdir)
        out[block] = table_lines(sweeps[block.cmd] / block.file)
    return out


def drifted(all_blocks: list[Block], fresh: dict[Block, str]) -> list[Block]:
    return [b for b in all_blocks if b.text != fresh[b]]


def rewrite(fresh: dict[Block, str]) -> None:
    for doc in {b.doc for b in fresh}:
        body = doc.read_text()
        for block in [b for b in fresh if b.doc == doc]:
            head = f'<!-- cpsmc:generated cmd="{block.cmd}" file={block.file} -->\n'
            body = body.replace(head + block.text + END, head + fresh[block] + END, 1)
        doc.write_text(body)


def main(argv: Optional[list[str]] = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m cpsmc.docs", description=__doc__.split("\n\n")[0])
    ap.add_argument("--check", action="store_true", help="only check; exit 1 if a block drifted")
    ap.add_argument("docs", nargs="*", type=Path, help="documents (default: README.md and docs/**/*.md)")
    args = ap.parse_args(argv)
    for doc in args.docs:
        if not doc.is_file():
            print(f"error: {doc}: {'is a directory' if doc.is_dir() else 'not found'}; "
                  "give Markdown documents (default: README.md and docs/**/*.md)", file=sys.stderr)
            return 2
    all_blocks = [b for doc in (args.docs or documents()) for b in blocks(doc)]
    with tempfile.TemporaryDirectory() as tmp:
        fresh = generate(all_blocks, Path(tmp))
    stale = drifted(all_blocks, fresh)
    if args.check:
        for b in stale:
            print(f"{b.doc.name}: the block of `cpsmc {b.cmd}` ({b.file}) drifted", file=sys.stderr)
        return 1 if stale else 0
    rewrite(fresh)
    print(f"docs: {len(all_blocks)} blocks, {len(stale)} rewritten")
    return 0
