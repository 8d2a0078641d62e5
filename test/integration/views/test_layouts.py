"""The shipped layouts (config/views/) against recorded bags: every topic, message path
(Foxglove) and series (PlotJuggler) they name must be in the bag.

The bag is recorded here, over DDS with the real nodes: a short AFOFTSMC therapy session, so
that it holds every topic the layouts use (the session mode included). Foxglove paths are
evaluated on the decoded messages (fields, ``[i]``, ``[:]``, ``{field==value}`` filters); a
JointState element picked by index must carry the name its label ends in, in the recorded run
and in the committed sample bags of all three laws. PlotJuggler's series are named as its ROS
parser names them (plotjuggler_plugins/ParserROS: ``<topic>/<name>/<field>`` for JointState,
``<topic>/<hardware_id>/<status>/<key>`` for DiagnosticArray, the flat keys of
rosx_introspection, PlotJuggler's own parser, otherwise), built from what rosx_introspection
decodes from the bag."""
from __future__ import annotations

import copy
import json
import re
import xml.etree.ElementTree as ET
from pathlib import Path

import msgpack
import pytest
import rosx_introspection
from mcap.reader import make_reader
from rosbags.typesys import Stores, get_typestore

from exo_afoftsmc.views import layouts
from helpers import domain_id_for, run_experiment

REPO = Path(__file__).resolve().parents[3]
VIEWS = REPO / "config" / "views"
SAMPLE = REPO / "bags" / "sample"
TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
JOINT_STATE = "sensor_msgs/msg/JointState"
DIAGNOSTICS = "diagnostic_msgs/msg/DiagnosticArray"
_TOKEN = re.compile(r"\.(\w+)|\[(-?\d+)\]|(\[:\])|\{([\w.]+)==(\"[^\"]*\"|'[^']*'|-?[\d.]+)\}")


def _mcap(bag: Path) -> Path:
    return next(bag.glob("*.mcap"))


def _decoded(bag: Path) -> dict[str, list]:
    """Every message of the bag, decoded, per topic."""
    out: dict[str, list] = {}
    with open(_mcap(bag), "rb") as fh:
        for schema, channel, message in make_reader(fh).iter_messages():
            out.setdefault(channel.topic, []).append(
                TYPESTORE.deserialize_cdr(message.data, schema.name))
    return out


@pytest.fixture(scope="module")
def session_bag(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("views")
    result = run_experiment(out, "afoftsmc", "session", domain_id_for(__name__),
                            "--duration", "1.5")
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    return out / "afoftsmc_session"


@pytest.fixture(scope="module")
def session_messages(session_bag) -> dict[str, list]:
    return _decoded(session_bag)


def _foxglove() -> dict:
    return json.loads((VIEWS / layouts.FOXGLOVE_FILE).read_text(encoding="utf-8"))


def _plotjuggler() -> str:
    return (VIEWS / layouts.PLOTJUGGLER_FILE).read_text(encoding="utf-8")


# ------------------------------------------------------------------ Foxglove message paths

def _split(path: str) -> tuple[str, list[tuple]]:
    match = re.match(r"(/[\w/]+)", path)
    assert match, f"{path!r} does not start with a topic"
    rest, tokens = path[match.end():], []
    while rest:
        token = _TOKEN.match(rest)
        if token is None:
            raise ValueError(f"{path!r}: cannot read {rest!r}")
        tokens.append(token.groups())
        rest = rest[token.end():]
    return match.group(1), tokens


def _field(value, dotted: str):
    for name in dotted.split("."):
        if not hasattr(value, name):
            raise KeyError(name)
        value = getattr(value, name)
    return value


def evaluate(path: str, message) -> list:
    """The values ``path`` (after its topic) selects in ``message``; KeyError on a field the
    message does not have."""
    _, tokens = _split(path)
    values = [message]
    for field, index, whole, key, literal in tokens:
        if field:
            values = [_field(v, field) for v in values]
        elif index is not None:
            i = int(index)
            values = [v[i] for v in values if -len(v) <= i < len(v)]
        elif whole:
            values = [item for v in values for item in v]
        else:
            want = literal.strip("\"'")
            values = [v for v in values if str(_field(v, key)) == want]
    return values


def _foxglove_paths(layout: dict) -> list[tuple[str, dict]]:
    """(panel id, path entry) of every message path in the layout's panels."""
    return [(pid, entry) for pid, cfg in layout["configById"].items()
            for entry in cfg.get("paths", [])]


def _jointstate_element(path: str) -> tuple[str, int] | None:
    match = re.fullmatch(r"/[\w/]+\.(position|velocity|effort)\[(\d+)\]", path)
    return (match.group(1), int(match.group(2))) if match else None


def foxglove_problems(layout: dict, messages: dict[str, list]) -> list[str]:
    """What the layout names that the bag does not have."""
    problems = []
    topics = [cfg["topicToRender"] for cfg in layout["configById"].values()
              if "topicToRender" in cfg]
    problems += [f"topic {t} is not in the bag" for t in topics if t not in messages]
    for pid, entry in _foxglove_paths(layout):
        path = entry["value"]
        topic, _ = _split(path)
        if topic not in messages:
            problems.append(f"{pid}: topic {topic} of {path} is not in the bag")
            continue
        try:
            hits = [evaluate(path, m) for m in messages[topic]]
        except KeyError as exc:
            problems.append(f"{pid}: {path}: the messages have no field {exc}")
            continue
        if not any(hits):
            problems.append(f"{pid}: {path} selects nothing in any message")
        element = _jointstate_element(path)
        if element is not None:
            _, i = element
            names = {tuple(m.name)[i] if i < len(m.name) else None for m in messages[topic]}
            if not all(hits) or any(not _labels(entry["label"], n) for n in names):
                problems.append(f"{pid}: {path} (label {entry['label']!r}) is {sorted(map(str, names))}")
    return problems


def _labels(label: str, name: str | None) -> bool:
    """A series label ``<signal>/<joint>`` ends in the name of the element it plots."""
    return name is not None and (label == name or label.endswith("/" + name))


# ------------------------------------------------------------------ PlotJuggler series

def plotjuggler_series(bag: Path) -> set[str]:
    """The numeric series PlotJuggler's ROS parser makes of the bag."""
    series: set[str] = set()
    parsers = {}
    with open(_mcap(bag), "rb") as fh:
        for schema, channel, message in make_reader(fh).iter_messages():
            topic = channel.topic
            if schema.name in (JOINT_STATE, DIAGNOSTICS):
                msg = TYPESTORE.deserialize_cdr(message.data, schema.name)
                series |= {f"{topic}/header/stamp/sec", f"{topic}/header/stamp/nanosec"}
            if schema.name == JOINT_STATE:
                for field in ("position", "velocity", "effort"):
                    n = min(len(msg.name), len(getattr(msg, field)))
                    series |= {f"{topic}/{name}/{field}" for name in msg.name[:n]}
            elif schema.name == DIAGNOSTICS:
                for status in msg.status:
                    prefix = "/".join(p for p in (topic, status.hardware_id, status.name) if p)
                    series.add(f"{prefix}/level")
                    series |= {f"{prefix}/{kv.key}" for kv in status.values if _number(kv.value)}
            else:
                if channel.id not in parsers:
                    parsers[channel.id] = rosx_introspection.Parser(topic, schema.name,
                                                                    schema.data.decode())
                flat = msgpack.unpackb(parsers[channel.id].parse_to_msgpack(message.data), raw=False)
                series |= {key for key, value in flat.items() if isinstance(value, (int, float))}
    return series


def _number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _curves(xml_text: str) -> list[str]:
    return [c.get("name") for c in ET.fromstring(xml_text).iter("curve")]


def plotjuggler_problems(xml_text: str, series: set[str]) -> list[str]:
    return [f"curve {name} is not a series of the bag" for name in _curves(xml_text)
            if name not in series]


# ------------------------------------------------------------------ tests

def test_layout_files_are_current():
    """The committed layouts are what ``python -m exo_afoftsmc.views.layouts`` writes."""
    for name, text in layouts.rendered().items():
        assert (VIEWS / name).read_text(encoding="utf-8") == text, \
            f"config/views/{name} is stale: run python -m exo_afoftsmc.views.layouts"


def test_the_layouts_show_the_papers_figures():
    titles = [t["title"] for t in _foxglove()["configById"]["Tab!exo_afoftsmc"]["tabs"]]
    assert titles == ["Fig 3 tracking", "Fig 4 control inputs", "Fig 5 tracking errors",
                      "Fig 6 sliding variables", "Adaptive gain P", "Session and loop"]
    tabs = [t.get("tab_name") for t in ET.fromstring(_plotjuggler()).iter("Tab")]
    assert tabs == titles
    values = {entry["value"] for _, entry in _foxglove_paths(_foxglove())}
    assert "/exo_controller/internals.position[18]" in values      # P/hip_flexion_r
    assert "/exo_controller/internals/P/knee_flexion_r/position" in _curves(_plotjuggler())


def test_foxglove_layout_resolves_in_a_recorded_run(session_messages):
    assert foxglove_problems(_foxglove(), session_messages) == []


def test_plotjuggler_layout_series_are_in_a_recorded_run(session_bag):
    series = plotjuggler_series(session_bag)
    assert "/joint_states/hip_flexion_r/position" in series      # the parser's own naming
    assert plotjuggler_problems(_plotjuggler(), series) == []


@pytest.mark.parametrize("law", ["afoftsmc", "csmc", "ftsmc"])
def test_foxglove_indices_name_the_same_signal_for_every_law(law):
    """In each law's sample bag, an index the layout uses is either the labelled element or
    past the end of the message (P: AFOFTSMC only); it never plots another signal."""
    messages = _decoded(SAMPLE / f"{law}_mismatch_offset")
    checked = 0
    for pid, entry in _foxglove_paths(_foxglove()):
        element = _jointstate_element(entry["value"])
        topic, _ = _split(entry["value"])
        if element is None:
            continue
        field, i = element
        for msg in messages[topic]:
            if i < len(msg.name):
                assert _labels(entry["label"], msg.name[i]), (pid, entry, list(msg.name))
                assert i < len(getattr(msg, field)), (pid, entry)
                checked += 1
            else:
                assert entry["label"] not in msg.name, (pid, entry)
    assert checked >= 3000 * 8


def test_a_layout_naming_a_missing_field_fails(session_bag, session_messages):
    layout = _foxglove()
    assert foxglove_problems(layout, session_messages) == []
    for old, new in ((".position[0]", ".positon[0]"),       # no such field
                     (".position[0]", ".position[1]"),      # the other joint
                     ("/joint_states.", "/joint_state."),   # no such topic
                     (".position[18]", ".position[40]"),    # past the end
                     ("status[0].message", "status[0].mesage")):
        bad = copy.deepcopy(layout)
        entry = next(e for _, e in _foxglove_paths(bad) if old in e["value"])
        entry["value"] = entry["value"].replace(old, new)
        assert foxglove_problems(bad, session_messages), (old, new)
    bad = copy.deepcopy(layout)
    bad["configById"]["DiagnosticSummary!loop"]["topicToRender"] = "/diagnostic"
    assert foxglove_problems(bad, session_messages)
    series = plotjuggler_series(session_bag)
    for old, new in (("/q_d/hip_flexion_r/position", "/q_d/hip_flexion_r/velocity"),
                     ("/compute_us_p99", "/compute_us_p98")):
        xml_text = _plotjuggler()
        assert old in xml_text
        assert plotjuggler_problems(xml_text.replace(old, new, 1), series), (old, new)
