"""Drawing a sweep's figures beside it.

A sweep's report draws one figure per scenario (about 0.3 s each here) after
importing matplotlib (about 0.4 s): over a second of ``-m experiment=table1``,
on one core while the other idles. The sweep callback starts one figure
server when the sweep starts; it imports matplotlib while the jobs run (on
the core they leave idle). A figure starts drawing as soon as the last of its
jobs ends (the callback's ``on_job_end``), into a hidden file; the report
(:func:`cpsmc.report.write_figures`) adopts it if the jobs it finds for that
figure are those very ones (a sweep directory may hold an earlier sweep's
jobs too), and hands the server whatever else is to draw. The server forks
one child per figure, up to ``parallel`` at a time, each starting warm. Whatever is not drawn (a
figure failed, the server died or took longer than ``TIMEOUT_S``) the report
draws itself. A child draws with the very function the report would
(:func:`cpsmc.report.draw_figure`): the PNGs are the same bytes (tested).

The server is forked from the sweep's process where that is safe (one
thread; it has imported everything but matplotlib), else started as
``python -m cpsmc.figure_workers``. Protocol, one JSON object per line: the
sweep writes tasks (``draw_figure``'s keyword arguments) to the server and
reads one ``{"path": ..., "ok": true}`` (or ``"ok": false, "error": ...``)
per task, in any order. The server exits when its input closes, so it never
outlives the sweep. ``CPSMC_FIGURE_WORKERS=N`` draws N figures at a time
(default: 2 on two cores or more), ``0`` draws in the sweep's process.
"""

from __future__ import annotations

import io
import json
import logging
import os
import selectors
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

ENV = "CPSMC_FIGURE_WORKERS"
TIMEOUT_S = 120.0  # for all of a report's figures; then the report draws what is left


def wanted() -> int:
    """How many figures to draw at a time: 2, none on one core (the server
    would take it from the jobs) or with ``CPSMC_FIGURE_WORKERS=0``."""
    setting = os.environ.get(ENV)
    if setting is not None:
        try:
            return max(0, int(setting))
        except ValueError:
            return 0
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    return 0 if cores < 2 else 2


class FigureServer:
    """One warm process that draws up to ``parallel`` figures at a time."""

    def __init__(self, parallel: int):
        self.parallel = parallel
        self.early: dict[str, tuple[dict, str]] = {}  # path -> (task, the file it is drawn into)
        self.answered: dict[str, bool] = {}  # path -> drawn
        self._pending = b""
        if hasattr(os, "fork") and threading.active_count() == 1:
            self._fork()
        else:  # another thread could hold a lock the child would need: a fresh interpreter
            self.proc = subprocess.Popen([sys.executable, "-m", "cpsmc.figure_workers", str(parallel)],
                                         stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                         stderr=subprocess.DEVNULL, start_new_session=True)
            self.pid, self.answers_fd = self.proc.pid, self.proc.stdout.fileno()
            self.tasks = io.TextIOWrapper(self.proc.stdin)  # closing it ends the server's input

    def _fork(self) -> None:
        task_read, task_write = os.pipe()
        answer_read, answer_write = os.pipe()
        pid = os.fork()
        if pid == 0:  # the server: serve, and never return into the sweep's code
            code = 1
            try:
                os.setsid()  # its own group: a kill takes its drawing children too
                os.close(task_write)
                os.close(answer_read)
                signal.signal(signal.SIGINT, signal.SIG_IGN)  # the sweep stops and closes us
                signal.signal(signal.SIGTERM, signal.SIG_DFL)
                logging.disable(logging.CRITICAL)  # the sweep's log handlers are not ours to write
                with open(task_read) as tasks:
                    code = serve(tasks, answer_write, self.parallel)
            finally:
                os._exit(code)
        os.close(task_read)
        os.close(answer_write)
        self.proc = None
        self.pid, self.tasks, self.answers_fd = pid, open(task_write, "w"), answer_read

    def _send(self, tasks: list[dict]) -> bool:
        try:
            for task in tasks:
                self.tasks.write(json.dumps(task) + "\n")
            self.tasks.flush()
            return True
        except (OSError, ValueError):  # gone (or closed): the report draws them
            return False

    def submit_early(self, task: dict) -> None:
        """Start drawing ``task`` now (its jobs are done, the sweep is not),
        into a hidden file beside its path; :meth:`draw` adopts it when the
        report asks for this very figure, else it is deleted."""
        final = Path(task["path"])
        if str(final) in self.early:
            return
        temp = str(final.with_name(f".{final.name}.early"))
        if self._send([{**task, "path": temp}]):
            self.early[str(final)] = (task, temp)

    def draw(self, tasks: list[dict], timeout_s: float = TIMEOUT_S) -> set[str]:
        """Have ``tasks`` drawn (those drawn early as asked: adopted); the paths that were."""
        adopt = {}  # early file -> its path
        new = []
        for task in tasks:
            early = self.early.get(task["path"])
            if early is not None and early[0] == task:
                adopt[early[1]] = task["path"]
            else:
                new.append(task)
        if new and not self._send(new):
            new = []
        waited = set(adopt) | {task["path"] for task in new}
        if not self._read_answers(waited, time.monotonic() + timeout_s):
            self.kill()  # too slow or dead: the report draws the rest, nobody else
        drawn = {path for path in waited if self.answered.get(path)}
        for temp, path in adopt.items():
            drawn.discard(temp)
            if self.answered.get(temp):
                os.replace(temp, path)
                drawn.add(path)
        return drawn

    def _read_answers(self, paths: set[str], deadline: float) -> bool:
        """Read answers until every one of ``paths`` has one (True), the
        server dies or ``deadline`` passes (False)."""
        with selectors.DefaultSelector() as selector:
            selector.register(self.answers_fd, selectors.EVENT_READ)
            while not paths <= self.answered.keys():
                if not selector.select(timeout=max(0.0, deadline - time.monotonic())):
                    return False
                chunk = os.read(self.answers_fd, 1 << 16)  # raw: every whole line that came, none held back
                if not chunk:  # the server died
                    return False
                *lines, self._pending = (self._pending + chunk).split(b"\n")
                for line in lines:
                    try:
                        answer = json.loads(line)
                    except ValueError:
                        continue
                    self.answered[str(answer.get("path"))] = bool(answer.get("ok"))
        return True

    def alive(self) -> bool:
        if self.proc is not None:
            return self.proc.poll() is None
        try:
            return os.waitpid(self.pid, os.WNOHANG) == (0, 0)
        except ChildProcessError:
            return False

    def kill(self) -> None:
        """The server and the children drawing for it (its process group)."""
        for kill in (os.killpg, os.kill):  # the group, and the server even before it made its group
            try:
                kill(self.pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass

    def close(self, timeout_s: float = 5.0) -> None:
        """End of tasks: wait for the server's exit (killed after ``timeout_s``)."""
        try:
            self.tasks.close()
        except OSError:
            pass
        deadline = time.monotonic() + timeout_s
        while self.alive() and time.monotonic() < deadline:
            time.sleep(0.01)
        if self.alive():
            self.kill()
        if self.proc is not None:
            self.proc.wait()
            self.proc.stdout.close()
        else:
            try:
                os.waitpid(self.pid, 0)
            except ChildProcessError:
                pass
            os.close(self.answers_fd)
        for _, temp in self.early.values():  # drawn early for a figure the report drew otherwise
            Path(temp).unlink(missing_ok=True)


def start() -> FigureServer | None:
    """A figure server for a sweep (:func:`wanted` figures at a time), or None."""
    parallel = wanted()
    if parallel == 0 or os.name != "posix":  # pipes in a selector, process groups: POSIX only
        return None
    try:
        return FigureServer(parallel)
    except OSError:  # no process to spare: the report draws
        return None


def _warm_up() -> None:
    """Import what drawing needs, load the compiled log reader, and draw one
    throwaway figure with the report's labels: fonts, glyphs and renderer are
    loaded once, here, not in every child (a first figure costs about 0.1 s
    more than the next)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from cpsmc.mcapread import _gather
    from cpsmc.report import FIG10_PANELS, PANELS

    empty = np.frombuffer(b"", dtype=np.uint8)  # read-only, as a chunk's bytes are
    _gather(empty, 0, np.empty(2, dtype=np.uint8), 0, 0, 0, 1)
    labels = [label for _, label in PANELS + FIG10_PANELS]
    fig, axes = plt.subplots(2, 1, sharex=True)
    for ax, label in zip(axes, labels):
        ax.plot([0.0, 1.0], [0.0, 1.0], lw=0.8, label=" ".join(labels))
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle("Scenario: counterpart of the paper's Figs. 3-9 " + " ".join(labels))
    fig.savefig(io.BytesIO(), format="png", dpi=90)
    plt.close(fig)


def _draw(task: dict) -> bytes:
    from cpsmc.report import draw_figure

    try:
        draw_figure(**task)
        answer = {"path": task["path"], "ok": True}
    except Exception as exc:  # the sweep draws it itself
        answer = {"path": task["path"], "ok": False, "error": f"{type(exc).__name__}: {exc}"}
    return (json.dumps(answer) + "\n").encode()


def serve(tasks, answers: int, parallel: int) -> int:
    """Draw each task line of ``tasks``, up to ``parallel`` at a time in forked
    children (one after another without fork); one answer line each to the
    file descriptor ``answers`` (a line is one write, whole on a pipe)."""
    _warm_up()
    import cpsmc.report  # noqa: F401  (imported once, here, for every child)

    running: set[int] = set()
    for line in tasks:
        task = json.loads(line)
        if not hasattr(os, "fork"):
            os.write(answers, _draw(task))
            continue
        while len(running) >= parallel:
            running.discard(os.wait()[0])
        pid = os.fork()
        if pid == 0:
            code = 1
            try:
                os.write(answers, _draw(task))
                code = 0
            finally:
                os._exit(code)
        running.add(pid)
    while running:
        running.discard(os.wait()[0])
    return 0


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    return serve(sys.stdin, sys.stdout.fileno(), int(argv[0]) if argv else 2)


if __name__ == "__main__":
    sys.exit(main())
