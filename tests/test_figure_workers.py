"""Figures drawn beside a sweep (cpsmc.figure_workers) are the ones the
report draws itself, and whatever a worker does not draw the report does."""

import os
import subprocess
import sys
import time
from pathlib import Path

from cpsmc import figure_workers
from cpsmc.report import FIGURE_JOB_KEYS, PANELS, collect, write_figures

ROOT = Path(__file__).resolve().parent.parent
RUN = [sys.executable, str(ROOT / "experiments" / "run.py")]


def _sweep(tmp_path, name, workers, *overrides):
    sweep = tmp_path / name
    overrides = overrides or ("controller=fosmc,asta", "scenario=nominal,disturbance")
    proc = subprocess.run([*RUN, "-m", *overrides, "duration=0.3",
                           f"sweep.store={tmp_path / (name + '-store')}", f"hydra.sweep.dir={sweep}"],
                          cwd=tmp_path, capture_output=True, text=True, timeout=300,
                          env={**os.environ, figure_workers.ENV: workers})
    assert proc.returncode == 0, proc.stderr
    assert not list(sweep.glob(".*.early")), "a figure drawn early was left behind"
    return sweep


def test_a_figure_drawn_early_is_adopted_only_if_the_report_shows_the_same_jobs(tmp_path):
    """Each figure starts drawing when its last job ends; a sweep run into a
    directory that holds an earlier sweep's jobs shows them too: that figure
    is drawn again with all of them (the same bytes as drawn in-process)."""
    for name, workers in (("beside", "2"), ("alone", "0")):
        _sweep(tmp_path, name, workers, "controller=fosmc", "scenario=nominal,disturbance")
        sweep = _sweep(tmp_path, name, workers, "controller=sta,asta", "scenario=nominal")
        assert len(list(sweep.glob("*/metrics.json"))) == 4
    for name in ("fig_nominal.png", "fig_disturbance.png"):
        assert (tmp_path / "beside" / name).read_bytes() == (tmp_path / "alone" / name).read_bytes(), name


def test_workers_draw_the_bytes_the_report_draws_and_the_report_draws_what_they_do_not(tmp_path, monkeypatch):
    beside, alone = _sweep(tmp_path, "beside", "2"), _sweep(tmp_path, "alone", "0")
    figures = sorted(p.name for p in alone.glob("fig_*.png"))
    assert figures == ["fig_disturbance.png", "fig_nominal.png"]
    for name in figures:
        assert (beside / name).read_bytes() == (alone / name).read_bytes(), name

    jobs = collect(alone)
    members = [{k: j.get(k) for k in FIGURE_JOB_KEYS} for j in jobs if j["scenario"] == "nominal"]
    good = {"path": str(tmp_path / "good.png"), "panels": [list(p) for p in PANELS], "counterpart": "Figs. 3-9",
            "scenario": "nominal", "surface": "preset", "members": members}
    bad = {**good, "path": str(tmp_path / "bad.png"), "panels": [["state.theta"]]}  # no label: draw_figure fails
    for server in (figure_workers.FigureServer(2), _spawned(2)):
        try:
            # A failed figure is said so and the others are drawn.
            assert server.draw([bad, good]) == {good["path"]}
            assert Path(good["path"]).read_bytes() == (alone / "fig_nominal.png").read_bytes()
        finally:
            server.close()
    workers = figure_workers.FigureServer(1)
    try:
        workers.kill()  # gone: nothing drawn, the report draws all of them
        assert workers.draw([good]) == set()
        out = tmp_path / "report"
        out.mkdir()
        monkeypatch.setattr("cpsmc.report._figure_store", lambda jobs: None)  # drawn, not copied from the store
        written = write_figures(out, jobs, workers=workers)
        assert sorted(p.name for p in written) == figures
        for name in figures:
            assert (out / name).read_bytes() == (alone / name).read_bytes(), name
    finally:
        workers.close()


def _spawned(parallel):
    """A server started as ``python -m cpsmc.figure_workers`` (as where the sweep cannot fork)."""
    import threading

    hold = threading.Event()
    thread = threading.Thread(target=hold.wait)  # a second thread: forking is not safe
    thread.start()
    try:
        server = figure_workers.FigureServer(parallel)
        assert server.proc is not None
        return server
    finally:
        hold.set()
        thread.join()


def test_a_server_that_takes_too_long_is_killed_with_its_children(tmp_path):
    server = figure_workers.FigureServer(1)
    try:
        slow = {"path": str(tmp_path / "x.png"), "panels": [], "counterpart": "", "scenario": "s",
                "surface": "preset", "members": []}
        # Too short for the warm-up and the figure: nothing counted as drawn, the server killed.
        assert server.draw([slow], timeout_s=0.01) == set()
        deadline = time.monotonic() + 10
        while server.alive() and time.monotonic() < deadline:
            time.sleep(0.01)
        assert not server.alive()
    finally:
        server.close()


def test_none_on_one_core_or_when_turned_off(monkeypatch):
    monkeypatch.setenv(figure_workers.ENV, "0")
    assert figure_workers.start() is None
    monkeypatch.delenv(figure_workers.ENV)
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0})
    assert figure_workers.wanted() == 0
