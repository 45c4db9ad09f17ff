"""The Foxglove layout in the repository: current, and every topic and field it names exists."""

from __future__ import annotations

import json
import re

from clutch_foxglove import layout as gen
from clutch_msgs_config import interface as itf

LAYOUT = json.loads(gen.LAYOUT_FILE.read_text(encoding="utf-8"))
PATH = re.compile(r"^(/[^.\[]+)\.data(?:\[(\d+)\])?$")
LABELLED = {itf.STATE_TOPIC: itf.STATE_LABELS, itf.COMMAND_TOPIC: itf.COMMAND_LABELS,
            itf.CONTROLLER_STATUS_TOPIC: itf.CONTROLLER_STATUS_LABELS}


def _paths() -> list[str]:
    out = []
    for config in LAYOUT["configById"].values():
        out += [p["value"] for p in config.get("paths", [])]
        if "path" in config:
            out.append(config["path"])
    return out


def _leaves(node) -> list[str]:
    if isinstance(node, str):
        return [node]
    return _leaves(node["first"]) + _leaves(node["second"])


def test_layout_file_is_current():
    assert gen.layout_json() == gen.LAYOUT_FILE.read_text(encoding="utf-8"), (
        "regenerate: python -m clutch_foxglove.layout > clutch_foxglove/layouts/clutch_rig.json")


def test_every_topic_and_field_in_the_layout_exists_in_the_interface():
    addressed: dict[str, set[str]] = {}
    for path in _paths():
        match = PATH.match(path)
        assert match, f"unexpected message path {path}"
        topic, index = match.group(1), match.group(2)
        assert topic in itf.TOPIC_TYPES, f"{topic} is not in interface.py"
        if index is None:
            assert itf.TOPIC_TYPES[topic] in (itf.FLOAT64, itf.BOOL), path
        else:
            assert itf.TOPIC_TYPES[topic] == itf.FLOAT64_MULTI_ARRAY, path
            labels = LABELLED[topic]
            assert int(index) < len(labels), path
            addressed.setdefault(topic, set()).add(labels[int(index)])
    # the labelled fields the panels mean, looked up by label (consumers never assume order)
    assert addressed == {itf.STATE_TOPIC: {"slip_speed"},
                         itf.CONTROLLER_STATUS_TOPIC: {"slip_speed_ref"},
                         itf.COMMAND_TOPIC: {"engine_torque", "clutch_torque"}}
    diagnostics = [c for p, c in LAYOUT["configById"].items() if p.startswith("Diagnostic")]
    assert [c["topicToRender"] for c in diagnostics] == [itf.DIAGNOSTICS_TOPIC] * 2
    tables = [c for p, c in LAYOUT["configById"].items() if p.startswith(("Table", "RawMess"))]
    assert {c["topicPath"] for c in tables} == {f"{itf.DIAGNOSTICS_TOPIC}.status",
                                                itf.PARAMETER_EVENTS_TOPIC}


def test_layout_shows_speeds_torques_parameters_and_plate_temperature_when_published():
    paths = set(_paths())
    assert {f"{itf.SIGNAL_TOPICS[s]}.data" for s in
            ("engine_speed", "clutch_speed", "wheel_speed")} <= paths
    temperature = itf.SIGNAL_TOPICS.get("plate_temperature")
    assert (temperature is not None) == (f"{temperature}.data" in paths)
    assert any(p.startswith("Parameters!") for p in LAYOUT["configById"])


# Lichtblick's panel registry (packages/suite-base/src/panels/index.ts of
# lichtblick-suite/lichtblick, read 2026): the types it registers; Parameters is commented out
LICHTBLICK_TYPES = {"3D", "DiagnosticStatusPanel", "DiagnosticSummary", "Image", "Indicator",
                    "Gauge", "Teleop", "map", "Plot", "PieChart", "Publish", "CallService",
                    "RawMessages", "RosOut", "StateTransitions", "Table", "TopicGraph",
                    "SourceInfo", "GlobalVariableSliderPanel", "NodePlayground", "Tab",
                    "PlaybackPerformance"}


def _foxglove_types() -> set[str]:
    """The panel types of foxglove-sdk's layout classes (the Foxglove app's names), and Tab."""
    import foxglove.layouts as fl

    types = {"Tab"}
    for name in dir(fl):
        if name.endswith("Panel") and name not in ("BasePanel", "Panel"):
            types.add(json.loads(getattr(fl, name)().to_json())["panelType"])
    return types


def _panels_shown(node) -> list[str]:
    """Every panel id of the layout, through the Tab panels' tabs."""
    out = []
    for leaf in _leaves(node):
        out.append(leaf)
        if leaf.startswith("Tab!"):
            for tab in LAYOUT["configById"][leaf]["tabs"]:
                out += _panels_shown(tab["layout"])
    return out


def test_layout_tree_and_panel_configs_match():
    shown = _panels_shown(LAYOUT["layout"])
    assert sorted(shown) == sorted(LAYOUT["configById"])
    assert {p.split("!")[0] for p in _leaves(LAYOUT["layout"])} == {"Plot", "Indicator", "Tab"}


def test_every_panel_outside_a_tab_and_each_tabs_first_panel_exists_in_both_apps():
    both = LICHTBLICK_TYPES & _foxglove_types()
    for leaf in _leaves(LAYOUT["layout"]):
        assert leaf.split("!")[0] in both, leaf
        if leaf.startswith("Tab!"):
            first = LAYOUT["configById"][leaf]["tabs"][0]["layout"]
            assert LAYOUT["configById"][leaf]["activeTabIdx"] == 0
            assert first.split("!")[0] in both, (leaf, first)
    assert both >= gen.SHARED_PANEL_TYPES


def test_app_specific_panels_sit_in_a_tab_beside_a_shared_one():
    both = LICHTBLICK_TYPES & _foxglove_types()
    for leaf in _leaves(LAYOUT["layout"]):
        if not leaf.startswith("Tab!"):
            continue
        inside = [t["layout"] for t in LAYOUT["configById"][leaf]["tabs"]]
        assert any(p.split("!")[0] in both for p in inside), inside
    shown = _panels_shown(LAYOUT["layout"])
    # Lichtblick's Parameters panel is disabled, Foxglove's diagnostics summary is named
    # otherwise: both are there, each with a fallback of a shared type
    assert {"Parameters", "DiagnosticsSummary", "DiagnosticSummary"} <= {
        p.split("!")[0] for p in shown}
    assert any(p.startswith("Table!") for p in shown)
    assert "Parameters" not in LICHTBLICK_TYPES and "DiagnosticsSummary" not in LICHTBLICK_TYPES
