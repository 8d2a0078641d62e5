"""The sample bags (bags/sample/) through PlotJuggler's own message parser, rosx_introspection
(the Python build on PyPI inside mcap-bag-parser, in the `test` extra): every message of every
topic is parsed from the bag's own ros2msg schema and gives the values rosbags decodes.

What this does not show: PlotJuggler's GUI itself, Foxglove, or `ros2 bag` (no rosbag2 here).
The parser leaves out an array longer than its size limit (PlotJuggler's "maximum array size"):
the one such array in our bags, the 3,100 points of the latched JointTrajectory, is checked to
be the only thing missing; the sampled reference /exo_reference/joint_reference is there for
plots."""
from __future__ import annotations

import math
from pathlib import Path

import msgpack
import numpy as np
import pytest
import rosx_introspection
from mcap.reader import make_reader
from rosbags.typesys import Stores, get_typestore

SAMPLE = Path(__file__).resolve().parents[3] / "bags" / "sample"
BAGS = sorted(p.parent.name for p in SAMPLE.glob("*/*.mcap"))
TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
#: Arrays rosx_introspection leaves out (over its size limit), per message type.
LEFT_OUT = {"trajectory_msgs/msg/JointTrajectory": "/points["}


def _flatten(value, key=""):
    """rosbags' decoded message as rosx_introspection's flat keys: /field/sub[i]/leaf."""
    msgtype = getattr(value, "__msgtype__", None)
    if msgtype is not None:                       # its fields, not its constants
        for name, _ in TYPESTORE.fielddefs[msgtype][1]:
            yield from _flatten(getattr(value, name), f"{key}/{name}")
    elif isinstance(value, (list, tuple, np.ndarray)):
        for i, item in enumerate(value):
            yield from _flatten(item, f"{key}[{i}]")
    else:
        yield key, value.item() if isinstance(value, np.generic) else value


def _same(a, b) -> bool:
    return a == b or (isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b))


def test_there_are_sample_bags():
    assert BAGS == ["afoftsmc_mismatch_offset", "csmc_mismatch_offset", "ftsmc_mismatch_offset"]


@pytest.mark.parametrize("bag", BAGS)
def test_plotjuggler_parser_decodes_every_message_as_rosbags_does(bag):
    parsers, counts = {}, {}
    with open(next((SAMPLE / bag).glob("*.mcap")), "rb") as fh:
        for schema, channel, message in make_reader(fh).iter_messages():
            if channel.id not in parsers:
                parsers[channel.id] = rosx_introspection.Parser("", schema.name,
                                                                schema.data.decode())
            got = msgpack.unpackb(parsers[channel.id].parse_to_msgpack(message.data), raw=False)
            want = dict(_flatten(TYPESTORE.deserialize_cdr(message.data, schema.name)))
            left_out = LEFT_OUT.get(schema.name)
            missing = set(want) - set(got)
            assert all(left_out and k.startswith(left_out) for k in missing), \
                f"{channel.topic}: rosx_introspection lacks {sorted(missing)[:5]}"
            assert set(got) <= set(want), f"{channel.topic}: extra keys {sorted(set(got) - set(want))[:5]}"
            bad = [k for k in got if not _same(got[k], want[k])]
            assert not bad, f"{channel.topic}: {bad[0]} = {got[bad[0]]!r}, rosbags {want[bad[0]]!r}"
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
    assert counts["/joint_states"] == 3000 and counts["/exo_controller/effort_command"] == 3000
    assert counts["/exo_controller/internals"] == 3000 and counts["/exo_reference/joint_trajectory"] == 1
    assert {"/clock", "/diagnostics", "/effort_controller/commands",
            "/exo_reference/joint_reference"} <= set(counts)
