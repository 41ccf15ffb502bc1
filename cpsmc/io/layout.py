"""The Foxglove layout of cpsmc's run logs: ``foxglove/cpsmc.json``.

Open a run's ``run.mcap`` in Foxglove (or Lichtblick), then Layouts → Import
layout → ``foxglove/cpsmc.json``. Three tabs:

=================  =========  ==================================================
tab                logs       panels
=================  =========  ==================================================
Run                every run  θ and y; u with u_eq and u_sw; σ and the adaptive
                              gain α (ASTA); the external force and the
                              scenario events; the run's metrics
Rigid-body cart    pymunk     motor voltages and currents, wheel slip, the
                              axles' saturation
CAN link           hal=can    the raw frames on /can/frames, frames by message,
                              the estimate with the IMU's gyro, the loop's
                              statistics (deadlines, jitter, latency)
=================  =========  ==================================================

The file is written by ``python -m cpsmc.layout`` from :data:`TABS` (the
one definition; a test holds the committed file to it and checks every
message path against the schemas of real logs of each kind). The format is
the one Foxglove's "Export layout" writes (``configById`` + a mosaic
``layout``), which its "Import layout" and Lichtblick's read.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

from cpsmc.common.errors import refuse_output
from cpsmc.common.resources import PACKAGE

LAYOUT_FILE = PACKAGE.parent / "foxglove" / "cpsmc.json"  # in the repository


def default_out() -> Path:
    """The repository's file in a checkout; ``cpsmc.json`` here for an installed package."""
    return LAYOUT_FILE if (LAYOUT_FILE.parent.parent / "pyproject.toml").exists() else Path("cpsmc.json")


@dataclasses.dataclass(frozen=True)
class _Series:
    """A panel of message paths over time: (path, legend label) pairs."""

    title: str
    series: tuple[tuple[str, str], ...]

    def paths(self) -> list[str]:
        return [p for p, _ in self.series]


class Plot(_Series):
    """A time plot."""

    kind = "Plot"

    def config(self) -> dict:
        return {"paths": [{"value": path, "enabled": True, "timestampMethod": "receiveTime", "label": label}
                          for path, label in self.series],
                "showXAxisLabels": True, "showYAxisLabels": True, "showLegend": True,
                "legendDisplay": "floating", "isSynced": True, "xAxisVal": "timestamp",
                "foxglovePanelTitle": self.title}


class States(_Series):
    """A state-transitions panel: discrete values over time."""

    kind = "StateTransitions"

    def config(self) -> dict:
        return {"paths": [{"value": path, "timestampMethod": "receiveTime", "label": label}
                          for path, label in self.series],
                "isSynced": True, "foxglovePanelTitle": self.title}


@dataclasses.dataclass(frozen=True)
class _Topic:
    """A panel of one topic (or a field of it)."""

    title: str
    topic_path: str

    def paths(self) -> list[str]:
        return [self.topic_path]


class Raw(_Topic):
    """The raw messages."""

    kind = "RawMessages"

    def config(self) -> dict:
        return {"topicPath": self.topic_path, "diffEnabled": False, "diffMethod": "custom",
                "diffTopicPath": "", "showFullMessageForDiff": False, "expansion": "all",
                "foxglovePanelTitle": self.title}


class Table(_Topic):
    """One message as a table."""

    kind = "Table"

    def config(self) -> dict:
        return {"topicPath": self.topic_path, "foxglovePanelTitle": self.title}


@dataclasses.dataclass(frozen=True)
class Tab:
    """A tab: a title, the kinds of log it is for, and its panels as a grid
    of rows (each row a tuple of panels side by side)."""

    title: str
    kinds: tuple[str, ...]
    rows: tuple[tuple, ...]

    def panels(self) -> list:
        return [panel for row in self.rows for panel in row]


S, C, E = "/cartpole/state", "/controller/control", "/estimate/state"
#: The layout, tab by tab. Kinds: ``ode`` and ``pymunk`` (hal=sim runs on
#: either plant), ``can`` (hal=can, the estimate and the frames).
TABS = (
    Tab("Run", ("ode", "pymunk", "can"), (
        (Plot("Angle θ (rad) and position y (m)", ((f"{S}.theta", "θ"), (f"{S}.y", "y"))),
         Plot("Force u (N); u_eq, u_sw (m/s²)", ((f"{C}.u", "u"), (f"{C}.u_avg", "u (period mean)"),
                                                 (f"{C}.u_eq", "u_eq"), (f"{C}.u_sw", "u_sw")))),
        (Plot("Sliding variable σ (m/s) and adaptive gain α", ((f"{C}.sigma", "σ"), (f"{C}.alpha", "α (ASTA)"))),
         Plot("External force on the cart (N)", ((f"{S}.f_ext", "f_ext"),))),
        (States("Scenario events", (("/scenario/events.kind", "event"),)),
         Table("Metrics (metrics.json)", "/run/metrics")),
    )),
    Tab("Rigid-body cart", ("pymunk",), (
        (Plot("Motor voltage (V)", (("/drivetrain/motors.V_front", "front"), ("/drivetrain/motors.V_rear", "rear"))),
         Plot("Motor current (A)", (("/drivetrain/motors.i_front", "front"), ("/drivetrain/motors.i_rear", "rear")))),
        (Plot("Wheel slip (m/s)", (("/drivetrain/motors.slip_front", "front"),
                                   ("/drivetrain/motors.slip_rear", "rear"))),
         States("Axles clamped", (("/drivetrain/motors.saturated", "saturated"),))),
    )),
    Tab("CAN link", ("can",), (
        (Raw("CAN frames", "/can/frames"),
         States("Frames by message", (("/can/frames.name", "message"), ("/can/frames.direction", "direction")))),
        (Plot("Estimate θ (rad) and gyro (rad/s)", ((f"{E}.theta", "θ estimate"), (f"{E}.gyro", "gyro"),
                                                    (f"{E}.dtheta", "θ̇ estimate"))),
         Table("Loop statistics", "/run/metrics.loop")),
    )),
)


def _split(items: list, direction: str):
    """A mosaic tree of ``items`` (panel ids or subtrees) side by side, equal shares."""
    if len(items) == 1:
        return items[0]
    first = items[0]
    rest = _split(items[1:], direction)
    return {"first": first, "second": rest, "direction": direction,
            "splitPercentage": round(100.0 / len(items), 3)}


def build() -> dict:
    """The layout as Foxglove's export format."""
    config_by_id: dict[str, dict] = {}
    tabs = []
    for t, tab in enumerate(TABS):
        rows = []
        for r, row in enumerate(tab.rows):
            ids = []
            for p, panel in enumerate(row):
                pid = f"{panel.kind}!cpsmc{t}{r}{p}"
                config_by_id[pid] = panel.config()
                ids.append(pid)
            rows.append(_split(ids, "row"))
        tabs.append({"title": tab.title, "layout": _split(rows, "column")})
    config_by_id["Tab!cpsmc"] = {"activeTabIdx": 0, "tabs": tabs}
    return {"configById": config_by_id, "globalVariables": {}, "userNodes": {},
            "playbackConfig": {"speed": 1.0}, "layout": "Tab!cpsmc"}


def render() -> str:
    return json.dumps(build(), indent=2, ensure_ascii=False) + "\n"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m cpsmc.layout", description="Write foxglove/cpsmc.json.")
    parser.add_argument("--out", type=Path, default=None,
                        help="where to write it (default: foxglove/cpsmc.json in a checkout, else ./cpsmc.json)")
    parser.add_argument("--check", action="store_true", help="only say whether the file is up to date")
    args = parser.parse_args(argv)
    args.out = args.out or default_out()
    text = render()
    if args.check:
        current = args.out.read_text() if args.out.exists() else ""
        if current != text:
            print(f"{args.out}: out of date; run python -m cpsmc.layout", file=sys.stderr)
            return 1
        print(f"{args.out}: up to date")
        return 0
    refuse_output("--out", args.out, "file")
    args.out.write_text(text)
    print(f"wrote {args.out}")
    return 0
