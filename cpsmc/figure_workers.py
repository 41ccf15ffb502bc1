"""Processes that draw a sweep's figures beside it.

A sweep's report draws one figure per scenario (about 0.3 s each here) after
importing matplotlib and loading the compiled log reader (about 0.6 s): over
a second of ``-m experiment=table1``, on one core while the other idles. The
sweep callback starts these workers when the sweep starts, so they import
while the jobs run, and the report hands them the figures to draw side by
side (:func:`cpsmc.report.write_figures`); whatever a worker does not draw
(it failed, died, or took longer than ``TIMEOUT_S``) the report draws
itself. A worker draws with the very function the report would
(:func:`cpsmc.report.draw_figure`): the PNGs are the same bytes (tested).

Protocol (one JSON object per line): the sweep writes a task
(``draw_figure``'s keyword arguments) to a worker's stdin and reads
``{"path": ..., "ok": true}`` (or ``"ok": false, "error": ...``) from its
stdout. A worker exits when its stdin closes, so it never outlives the
sweep. ``CPSMC_FIGURE_WORKERS=0`` draws in the sweep's process.
"""

from __future__ import annotations

import json
import logging
import os
import selectors
import signal
import subprocess
import sys
import threading
import time

ENV = "CPSMC_FIGURE_WORKERS"
TIMEOUT_S = 120.0  # for all of a report's figures; then the report draws what is left


def wanted() -> int:
    """How many workers to start: up to 2, and none on one core (they would
    take it from the jobs) or with ``CPSMC_FIGURE_WORKERS=0``."""
    setting = os.environ.get(ENV)
    if setting is not None:
        try:
            return max(0, int(setting))
        except ValueError:
            return 0
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    return 0 if cores < 2 else 2


class _Worker:
    """One worker: ``send`` a task line, ``answers`` (a file to select and
    read lines from), ``alive``, ``close`` (end of tasks), ``wait``, ``kill``."""

    def __init__(self):
        if hasattr(os, "fork") and threading.active_count() == 1:
            self._fork()
        else:  # another thread could hold a lock the child would need: a fresh interpreter
            self._spawn()

    def _spawn(self) -> None:
        self.proc = subprocess.Popen([sys.executable, "-m", "cpsmc.figure_workers"], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, bufsize=1)
        self.pid, self.tasks, self.answers = self.proc.pid, self.proc.stdin, self.proc.stdout

    def _fork(self) -> None:
        """A child of the sweep's process: it has imported everything but matplotlib."""
        task_read, task_write = os.pipe()
        answer_read, answer_write = os.pipe()
        pid = os.fork()
        if pid == 0:  # the child: serve, and never return into the sweep's code
            code = 1
            try:
                os.close(task_write)
                os.close(answer_read)
                signal.signal(signal.SIGINT, signal.SIG_IGN)  # the sweep stops and closes us
                signal.signal(signal.SIGTERM, signal.SIG_DFL)
                logging.disable(logging.CRITICAL)  # the sweep's log handlers are not ours to write
                with open(task_read) as tasks, open(answer_write, "w") as answers:
                    code = serve(tasks, answers)
            finally:
                os._exit(code)
        os.close(task_read)
        os.close(answer_write)
        self.proc = None
        self.pid, self.tasks, self.answers = pid, open(task_write, "w"), open(answer_read)

    def send(self, task: dict) -> bool:
        try:
            self.tasks.write(json.dumps(task) + "\n")
            self.tasks.flush()
            return True
        except OSError:  # gone
            return False

    def alive(self) -> bool:
        if self.proc is not None:
            return self.proc.poll() is None
        try:
            return os.waitpid(self.pid, os.WNOHANG) == (0, 0)
        except ChildProcessError:
            return False

    def close(self) -> None:
        try:
            self.tasks.close()
        except OSError:
            pass

    def wait(self, timeout: float) -> None:
        """Wait for the exit, killing it after ``timeout`` s."""
        deadline = time.monotonic() + timeout
        while self.alive() and time.monotonic() < deadline:
            time.sleep(0.01)
        if self.alive():
            self.kill()
        if self.proc is not None:
            self.proc.wait()
        else:
            try:
                os.waitpid(self.pid, 0)
            except ChildProcessError:
                pass
        self.answers.close()

    def kill(self) -> None:
        try:
            os.kill(self.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


class FigureWorkers:
    """``n`` worker processes: forked from the sweep's process where it can
    fork safely (one thread), else ``python -m cpsmc.figure_workers``."""

    def __init__(self, n: int):
        self.workers = [_Worker() for _ in range(n)]

    def draw(self, tasks: list[dict], timeout_s: float = TIMEOUT_S) -> set[str]:
        """Hand out ``tasks`` (one at a time to each idle worker); the paths drawn."""
        pending = list(tasks)
        drawn: set[str] = set()
        selector = selectors.DefaultSelector()
        busy: dict = {}

        def give(worker) -> None:
            if pending and worker.send(pending[0]):
                busy[worker] = pending.pop(0)
                selector.register(worker.answers, selectors.EVENT_READ, worker)

        for worker in self.workers:
            if worker.alive():
                give(worker)
        deadline = time.monotonic() + timeout_s
        while busy and time.monotonic() < deadline:
            for key, _ in selector.select(timeout=max(0.0, deadline - time.monotonic())):
                worker = key.data
                selector.unregister(worker.answers)
                task = busy.pop(worker)
                line = worker.answers.readline()
                try:
                    answer = json.loads(line) if line else {}
                except ValueError:
                    answer = {}
                if answer.get("ok") and answer.get("path") == task["path"]:
                    drawn.add(task["path"])
                if line:  # alive: the next one
                    give(worker)
        selector.close()
        for worker in busy:  # too slow: the report draws its figure, nobody else
            worker.kill()
        return drawn

    def close(self) -> None:
        for worker in self.workers:
            worker.close()
        for worker in self.workers:
            worker.wait(timeout=5)


def start() -> FigureWorkers | None:
    """Workers for a sweep (:func:`wanted` of them), or None."""
    n = wanted()
    if n == 0:
        return None
    try:
        return FigureWorkers(n)
    except OSError:  # no processes to spare: the report draws
        return None


def _warm_up() -> None:
    """Import what drawing needs and load the compiled log reader."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot  # noqa: F401
    import numpy as np

    from cpsmc.mcapread import _gather

    empty = np.frombuffer(b"", dtype=np.uint8)  # read-only, as a chunk's bytes are
    _gather(empty, 0, np.empty(2, dtype=np.uint8), 0, 0, 0, 1)


def serve(tasks, answers) -> int:
    """Draw each task line of ``tasks``; one answer line each to ``answers``."""
    _warm_up()
    from cpsmc.report import draw_figure

    for line in tasks:
        task = json.loads(line)
        try:
            draw_figure(**task)
            answer = {"path": task["path"], "ok": True}
        except Exception as exc:  # the sweep draws it itself
            answer = {"path": task["path"], "ok": False, "error": f"{type(exc).__name__}: {exc}"}
        answers.write(json.dumps(answer) + "\n")
        answers.flush()
    return 0


def main() -> int:
    return serve(sys.stdin, sys.stdout)


if __name__ == "__main__":
    sys.exit(main())
