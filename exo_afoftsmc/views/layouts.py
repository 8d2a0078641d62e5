"""The ready-made views of a run, in one table, rendered as a Foxglove layout (JSON, what the
app's Layouts menu, "Import from file...", reads) and a PlotJuggler layout (XML, "Load
layout"). ``python -m exo_afoftsmc.views.layouts [DIR]`` writes both into ``config/views/``;
a test checks that the committed files are current and that every series they name is in a
recorded bag.

Tabs: Fig. 3 tracking (q and q_d), Fig. 4 control inputs (the torque command), Fig. 5 tracking
errors (e1), Fig. 6 sliding variables (s), the adaptive gain P (AFOFTSMC only), and the session
mode with the loop statistics of ``/diagnostics``. One plot per joint in each figure tab.

How each app finds a JointState element:

* PlotJuggler matches by name. Its ROS parser names element ``i`` of a JointState
  ``<topic>/<name[i]>/position`` (``velocity``, ``effort``), and a DiagnosticArray value
  ``<topic>/<hardware_id>/<status name>/<key>``.
* Foxglove message paths select array elements by index (``/topic.position[3]``). The indices
  are those the nodes publish: the joint topics in ``joint_names`` order, the controller's
  internals as q_d, dq_d, then the law's signals (``Afoftsmc.signal_groups``), then u_out.
  q_d, e1 and s have the same index for the three laws; P exists for AFOFTSMC only. Each
  series' label is ``<signal>/<joint>``, ending in the element's own name, so a wrong index
  shows (and the test catches it). On a robot whose ``/joint_states`` has other joints or
  another order, use PlotJuggler, or edit the ``/joint_states`` indices.
"""
from __future__ import annotations

import json
import sys
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

from exo_afoftsmc.base.leg import JOINT_NAMES
from exo_afoftsmc.control.sliding_mode import Afoftsmc
from exo_afoftsmc.ros.ros_io import (
    COMMAND_TOPIC, DIAGNOSTICS_TOPIC, INTERNALS_TOPIC, MODE_TOPIC, SESSION_STATUS, STATE_TOPIC,
)

FOXGLOVE_FILE = "exo_afoftsmc.foxglove.json"
PLOTJUGGLER_FILE = "exo_afoftsmc.plotjuggler.xml"
#: The safety filter's output, the internals' last group (exo_afoftsmc/control/safety.py).
OUTPUT_SIGNAL = "u_out"
#: The hardware_id of every status the nodes publish (ros_io.diagnostics).
HARDWARE_ID = "exo_afoftsmc"
#: The internals' element names in the order the controller publishes them for AFOFTSMC.
INTERNAL_NAMES = tuple(f"{group}/{joint}"
                       for group in ("q_d", "dq_d", *Afoftsmc.signal_groups, OUTPUT_SIGNAL)
                       for joint in JOINT_NAMES)
COLORS = ("#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b")


@dataclass(frozen=True)
class Trace:
    """Element ``name`` of the array ``field`` of the JointState ``topic``."""

    topic: str
    field: str
    name: str
    label: str

    @property
    def index(self) -> int:
        """Where the nodes publish ``name`` in the message."""
        names = INTERNAL_NAMES if self.topic == INTERNALS_TOPIC else JOINT_NAMES
        return list(names).index(self.name)


@dataclass(frozen=True)
class StatusValue:
    """Value ``key`` of the DiagnosticStatus ``status`` on ``topic``."""

    topic: str
    status: str
    key: str


@dataclass(frozen=True)
class Plot:
    title: str
    traces: tuple[Trace, ...]


@dataclass(frozen=True)
class Tab:
    title: str
    plots: tuple[Plot, ...]


def _internal(signal: str, joint: str) -> Trace:
    return Trace(INTERNALS_TOPIC, "position", f"{signal}/{joint}", f"{signal}/{joint}")


def _per_joint(title: str, unit: str, traces) -> Tab:
    return Tab(title, tuple(Plot(f"{joint} [{unit}]", tuple(traces(joint))) for joint in JOINT_NAMES))


#: The paper's figures (README "Figures"), one plot per joint.
FIGURE_TABS = (
    _per_joint("Fig 3 tracking", "rad", lambda j: (
        Trace(STATE_TOPIC, "position", j, f"q/{j}"), _internal("q_d", j))),
    _per_joint("Fig 4 control inputs", "N·m", lambda j: (
        Trace(COMMAND_TOPIC, "effort", j, f"command/{j}"),)),
    _per_joint("Fig 5 tracking errors", "rad", lambda j: (_internal("e1", j),)),
    _per_joint("Fig 6 sliding variables", "rad/s", lambda j: (_internal("s", j),)),
    _per_joint("Adaptive gain P", "1", lambda j: (_internal("P", j),)),
)
SESSION_TAB = "Session and loop"
CONTROLLER_STATUS = "exo_controller: loop"
PLANT_STATUS = "exo_plant_sim: loop"
#: The session's live factors, then the loop's timing (PlotJuggler plots them; Foxglove shows
#: the mode as state transitions and the statuses in its diagnostics panel).
SESSION_VALUES = tuple(StatusValue(MODE_TOPIC, SESSION_STATUS, key)
                       for key in ("cadence", "rom", "step_height"))
LOOP_VALUES = (StatusValue(DIAGNOSTICS_TOPIC, CONTROLLER_STATUS, "compute_us_p99"),
               StatusValue(DIAGNOSTICS_TOPIC, PLANT_STATUS, "latency_us_p99"))


def _slug(text: str) -> str:
    return "".join(c if c.isalnum() else "_" for c in text.lower()).strip("_")


# ------------------------------------------------------------------ Foxglove

def _mosaic(ids: Sequence[str]) -> Any:
    """Foxglove's panel tree: the panels stacked in a column, equal heights."""
    if len(ids) == 1:
        return ids[0]
    return {"first": ids[0], "second": _mosaic(ids[1:]), "direction": "column",
            "splitPercentage": round(100 / len(ids), 3)}


def _foxglove_plot(plot: Plot) -> dict[str, Any]:
    return {
        "title": plot.title,
        "paths": [{"value": f"{t.topic}.{t.field}[{t.index}]", "enabled": True,
                   "timestampMethod": "headerStamp", "label": t.label, "color": COLORS[i]}
                  for i, t in enumerate(plot.traces)],
        "showXAxisLabels": True, "showYAxisLabels": True, "showLegend": True,
        "legendDisplay": "floating", "showPlotValuesInLegend": False, "isSynced": True,
        "xAxisVal": "timestamp", "sidebarDimension": 240,
    }


def foxglove_layout() -> dict[str, Any]:
    """The layout as Foxglove exports it: panel configs by id, and a Tab panel at the root."""
    config: dict[str, Any] = {}
    tabs = []
    for tab in FIGURE_TABS:
        ids = []
        for plot in tab.plots:
            ids.append(f"Plot!{_slug(tab.title)}_{_slug(plot.title.split()[0])}")
            config[ids[-1]] = _foxglove_plot(plot)
        tabs.append({"title": tab.title, "layout": _mosaic(ids)})
    mode_id, diag_id = "StateTransitions!session_mode", "DiagnosticSummary!loop"
    config[mode_id] = {"paths": [{"value": f"{MODE_TOPIC}.status[0].message",
                                  "timestampMethod": "headerStamp", "label": "mode"}],
                       "isSynced": True}
    config[diag_id] = {"topicToRender": DIAGNOSTICS_TOPIC, "pinnedIds": [],
                       "hardwareIdFilter": HARDWARE_ID, "sortByLevel": True}
    tabs.append({"title": SESSION_TAB, "layout": {"first": mode_id, "second": diag_id,
                                                   "direction": "column", "splitPercentage": 30}})
    root = "Tab!exo_afoftsmc"
    config[root] = {"activeTabIdx": 0, "tabs": tabs}
    return {"configById": config, "globalVariables": {}, "userNodes": {},
            "playbackConfig": {"speed": 1}, "layout": root}


# ------------------------------------------------------------------ PlotJuggler

def plotjuggler_series(item: Trace | StatusValue) -> str:
    """The series name PlotJuggler's ROS parser gives this value."""
    if isinstance(item, Trace):
        return f"{item.topic}/{item.name}/{item.field}"
    return f"{item.topic}/{HARDWARE_ID}/{item.status}/{item.key}"


def _dock_area(parent: ET.Element, name: str, series: Sequence[str]) -> None:
    area = ET.SubElement(parent, "DockArea", name=name)
    plot = ET.SubElement(area, "plot", mode="TimeSeries", flip_x="false", flip_y="false",
                         style="Lines")
    ET.SubElement(plot, "range", left="0", right="1", top="1", bottom="-1")
    ET.SubElement(plot, "limitY")
    for i, name in enumerate(series):
        ET.SubElement(plot, "curve", name=name, color=COLORS[i])


def _pj_tab(widget: ET.Element, title: str, areas: Sequence[tuple[str, Sequence[str]]]) -> None:
    tab = ET.SubElement(widget, "Tab", tab_name=title, containers="1")
    split = ET.SubElement(ET.SubElement(tab, "Container"), "DockSplitter", orientation="-",
                          count=str(len(areas)), sizes=";".join([f"{1 / len(areas):.6f}"] * len(areas)))
    for name, series in areas:
        _dock_area(split, name, series)


def plotjuggler_layout() -> str:
    """The layout XML: one tab per figure, a plot per joint; the session and loop values."""
    root = ET.Element("root")
    widget = ET.SubElement(root, "tabbed_widget", name="Main Window", parent="main_window")
    for tab in FIGURE_TABS:
        _pj_tab(widget, tab.title, [(p.title, [plotjuggler_series(t) for t in p.traces])
                                    for p in tab.plots])
    _pj_tab(widget, SESSION_TAB, [
        ("session factors", [plotjuggler_series(v) for v in SESSION_VALUES]),
        ("loop p99 [us]", [plotjuggler_series(v) for v in LOOP_VALUES])])
    ET.SubElement(widget, "currentTabIndex", index="0")
    ET.SubElement(root, "use_relative_time_offset", enabled="1")
    ET.SubElement(root, "customMathEquations")
    ET.SubElement(root, "snippets")
    ET.indent(root, space=" ")
    return "<?xml version='1.0' encoding='UTF-8'?>\n" + ET.tostring(root, encoding="unicode") + "\n"


def rendered() -> dict[str, str]:
    """File name -> content of every layout."""
    return {FOXGLOVE_FILE: json.dumps(foxglove_layout(), indent=2, ensure_ascii=False) + "\n",
            PLOTJUGGLER_FILE: plotjuggler_layout()}


def main(argv: list[str] | None = None) -> None:
    """Writes the layouts into DIR (default: the tree's config/views/)."""
    args = sys.argv[1:] if argv is None else argv
    out = Path(args[0]) if args else Path(__file__).resolve().parents[2] / "config" / "views"
    out.mkdir(parents=True, exist_ok=True)
    for name, text in rendered().items():
        (out / name).write_text(text, encoding="utf-8")
        print(f"wrote {out / name}")


if __name__ == "__main__":
    main()
