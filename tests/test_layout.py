"""foxglove/cpsmc.json: up to date with cpsmc.io.layout, well formed, and every
message path it shows exists in the schemas of a real run.mcap of each kind."""

import json
from pathlib import Path

import pytest
from mcap.reader import make_reader

from cpsmc.io import layout
from tests.conftest import cli_in_process

ROOT = Path(__file__).resolve().parent.parent

KIND_RUNS = {
    "ode": ["controller=asta", "scenario=disturbance", "duration=0.5"],
    "pymunk": ["controller=asta", "plant=pymunk", "duration=0.2"],
    "can": ["controller=asta", "hal=can", "duration=0.3"],
}


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    """A real run.mcap of each kind, from the command line: {kind: {topic: schema}}."""
    out = {}
    for kind, overrides in KIND_RUNS.items():
        run_dir = tmp_path_factory.mktemp(kind)
        proc = cli_in_process(*overrides, f"hydra.run.dir={run_dir}", cwd=run_dir)
        assert proc.returncode == 0, proc.stderr
        with open(run_dir / "run.mcap", "rb") as f:
            summary = make_reader(f).get_summary()
        out[kind] = {ch.topic: json.loads(summary.schemas[ch.schema_id].data)
                     for ch in summary.channels.values()}
    return out


def resolve(path: str, topics: dict) -> str | None:
    """None if ``path`` ("/topic.field.sub") names a channel and declared
    fields of its schema, else what is missing."""
    topic, _, fields = path.partition(".")
    if topic not in topics:
        return f"no channel {topic}"
    schema = topics[topic]
    for field in filter(None, fields.split(".")):
        props = schema.get("properties") or {}
        if field not in props:
            return f"{topic} has no field {field!r} (has {sorted(props)})"
        schema = props[field]
    return None


def test_committed_layout_is_the_generated_one():
    assert layout.LAYOUT_FILE.read_text() == layout.render(), "run: python -m cpsmc.layout"
    assert layout.main(["--check"]) == 0


def test_layout_is_well_formed():
    data = json.loads(layout.LAYOUT_FILE.read_text())
    configs = data["configById"]
    tab = configs[data["layout"]]
    referenced = {data["layout"]}

    def leaves(node):
        if isinstance(node, str):
            yield node
        else:
            assert node["direction"] in ("row", "column") and 0 < node["splitPercentage"] < 100
            yield from leaves(node["first"])
            yield from leaves(node["second"])

    for t in tab["tabs"]:
        for pid in leaves(t["layout"]):
            assert pid in configs, pid
            assert pid.split("!")[0] in ("Plot", "StateTransitions", "RawMessages", "Table"), pid
            referenced.add(pid)
    assert referenced == set(configs), "every configured panel is placed, every placed panel configured"
    assert [t["title"] for t in tab["tabs"]] == [t.title for t in layout.TABS]


def test_every_path_exists_in_the_logs_of_its_kinds(logs):
    problems = []
    for tab in layout.TABS:
        for kind in tab.kinds:
            for panel in tab.panels():
                for path in panel.paths():
                    missing = resolve(path, logs[kind])
                    if missing:
                        problems.append(f"{tab.title} / {panel.title} on a {kind} log: {missing}")
    assert not problems, "\n".join(problems)


def test_every_channel_of_every_kind_is_shown(logs):
    shown = {p.partition(".")[0] for tab in layout.TABS for panel in tab.panels() for p in panel.paths()}
    for kind, topics in logs.items():
        assert set(topics) <= shown, f"{kind}: not in the layout: {sorted(set(topics) - shown)}"


def test_the_check_fails_on_a_path_the_logs_lack(logs):
    # The checker itself can fail: a misspelt field and an absent channel.
    assert resolve("/cartpole/state.thetaa", logs["ode"])
    assert resolve("/can/frames", logs["ode"])
    assert resolve("/run/metrics.loop", logs["can"]) is None
