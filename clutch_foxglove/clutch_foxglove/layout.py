"""The Foxglove layout of the rig (live view and bags), generated from the interface contract.

    python -m clutch_foxglove.layout > clutch_foxglove/layouts/clutch_rig.json

Panels: engine/clutch/wheel speed, slip against its reference, both torque commands with the
transmitted clutch torque, plate temperature (when the interface has its topic), stuck and
stalled indicators, the nodes' parameters and /diagnostics (the bridge's own status says what
the live view lost). It works in Foxglove and in Lichtblick: its top-level panels are of types
both apps have (``SHARED_PANEL_TYPES``); the app-specific ones sit in tabs beside those.
Fields of the labelled Float64MultiArray topics are addressed by index in message paths; the
indices come from the labels in ``clutch_msgs_config.interface`` here, so a test can keep the
file current.

The file is in the layout format Foxglove exports and imports (``configById`` + ``layout``);
each panel's configuration is built with foxglove-sdk's layout classes, which carry the
app's own key names.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from clutch_msgs_config import interface as itf

LAYOUT_FILE = Path(__file__).resolve().parents[1] / "layouts" / "clutch_rig.json"
LIVE_WINDOW = 10.0  # s of data a live plot follows
TAB = "Tab"         # the Tab panel: {"activeTabIdx", "tabs": [{"title", "layout"}]} in both apps
LICHTBLICK_DIAGNOSTICS = "DiagnosticSummary"   # Lichtblick's type of the diagnostics summary
# panel types both apps register (Lichtblick: packages/suite-base/src/panels/index.ts;
# Foxglove: foxglove-sdk's layout classes, and Tab): the layout's top-level panels use these
SHARED_PANEL_TYPES = frozenset({"Plot", "Indicator", "Table", "RawMessages", TAB})


@dataclass(frozen=True)
class Series:
    """One plotted value: a topic and (for labelled arrays) the label of its field."""

    topic: str
    field: str | None     # label in a labelled Float64MultiArray; None: a Float64's data
    label: str

    def path(self) -> str:
        if self.field is None:
            return f"{self.topic}.data"
        return f"{self.topic}.data[{labels_of_topic(self.topic).index(self.field)}]"


def labels_of_topic(topic: str) -> tuple[str, ...]:
    """The labels of a labelled Float64MultiArray topic of the interface."""
    return {itf.STATE_TOPIC: itf.STATE_LABELS, itf.COMMAND_TOPIC: itf.COMMAND_LABELS,
            itf.CONTROLLER_STATUS_TOPIC: itf.CONTROLLER_STATUS_LABELS}[topic]


def plate_temperature_topic() -> str | None:
    """The plate temperature's own topic, once the interface has it."""
    return itf.SIGNAL_TOPICS.get("plate_temperature")


def plots() -> dict[str, tuple[str, str, list[Series]]]:
    """Panel name -> (title, y-axis label, series)."""
    signal = itf.SIGNAL_TOPICS
    out = {
        "speeds": ("Engine, clutch and wheel speed", "rad/s", [
            Series(signal["engine_speed"], None, "engine ω_e"),
            Series(signal["clutch_speed"], None, "clutch ω_c"),
            Series(signal["wheel_speed"], None, "wheel ω_w")]),
        "slip": ("Slip speed and its reference", "rad/s", [
            Series(itf.STATE_TOPIC, "slip_speed", "slip ω_sl"),
            Series(itf.CONTROLLER_STATUS_TOPIC, "slip_speed_ref", "reference ω_sl,ref")]),
        "torques": ("Torque commands and transmitted clutch torque", "N·m", [
            Series(itf.COMMAND_TOPIC, "engine_torque", "engine T_e command"),
            Series(itf.COMMAND_TOPIC, "clutch_torque", "clutch T_cap command"),
            Series(signal["clutch_torque"], None, "clutch T_cl transmitted")]),
    }
    temperature = plate_temperature_topic()
    if temperature is not None:
        out["temperature"] = ("Clutch plate temperature", "°C", [
            Series(temperature, None, "plate T")])
    return out


def indicators() -> dict[str, tuple[str, str, str, str]]:
    """Panel name -> (title, Bool topic, label when true, label when false)."""
    return {
        "stuck": ("Clutch", itf.FLAG_TOPICS["clutch_stuck"], "stuck", "slipping"),
        "stalled": ("Engine", itf.FLAG_TOPICS["engine_stalled"], "STALLED",
                              "running"),
    }


def _config(model) -> dict[str, Any]:
    return json.loads(model.to_json())


def panel_id(panel_class, name: str) -> str:
    """``<panel type>!<name>``, the panel type as foxglove-sdk's panel class states it."""
    return f"{_config(panel_class())['panelType']}!{name}"


def tabs(items: list[tuple[str, str]]) -> dict[str, Any]:
    """A Tab panel's configuration: (title, panel id) per tab, the first one shown."""
    return {"activeTabIdx": 0, "tabs": [{"title": t, "layout": p} for t, p in items]}


def layout() -> dict[str, Any]:
    """The layout as a dict (Foxglove's import format)."""
    import foxglove.layouts as fl

    config: dict[str, Any] = {}
    plot_ids = []
    for name, (title, unit, series) in plots().items():
        plot_ids.append(panel_id(fl.PlotPanel, name))
        config[plot_ids[-1]] = {**_config(fl.PlotConfig(
            paths=[fl.PlotSeries(value=s.path(), label=s.label, enabled=True,
                                 timestamp_method="receiveTime") for s in series],
            show_legend=True, legend_display="top", show_x_axis_labels=True,
            show_y_axis_labels=True, is_synced=True, x_axis_val="timestamp",
            y_axis_label=unit, following_view_width=LIVE_WINDOW)),
            "foxglove.panelTitle": title}
    flag_ids = []
    for name, (title, topic, true_label, false_label) in indicators().items():
        flag_ids.append(panel_id(fl.IndicatorPanel, name))
        config[flag_ids[-1]] = {**_config(fl.IndicatorConfig(
            path=f"{topic}.data", style="background",
            rules=[fl.IndicatorRule(operator="=", raw_value="true",
                                    color="#d62728" if name == "stalled" else "#2ca02c",
                                    label=true_label)],
            fallback_color="#7f7f7f", fallback_label=false_label)),
            "foxglove.panelTitle": title}
    # Parameters and the diagnostics summaries differ between the apps (Lichtblick disables
    # its Parameters panel and names its summary DiagnosticSummary, Foxglove DiagnosticsSummary):
    # each sits in a Tab panel beside a tab of panels both apps have (SHARED_PANEL_TYPES)
    parameters, changes = panel_id(fl.ParametersPanel, "rig"), panel_id(
        fl.RawMessagesPanel, "parameter_events")
    config[parameters] = {"foxglove.panelTitle": "Parameters (set live; Foxglove)"}
    config[changes] = {**_config(fl.RawMessagesConfig(topic_path=itf.PARAMETER_EVENTS_TOPIC)),
                       "foxglove.panelTitle": "Parameter changes"}
    table = panel_id(fl.TablePanel, "diagnostics")
    config[table] = {**_config(fl.TableConfig(topic_path=f"{itf.DIAGNOSTICS_TOPIC}.status")),
                     "foxglove.panelTitle": "Diagnostics (live view drops: clutch_foxglove)"}
    summary = panel_id(fl.DiagnosticsSummaryPanel, "rig")
    config[summary] = {**_config(fl.DiagnosticsSummaryConfig(
        topic_to_render=itf.DIAGNOSTICS_TOPIC, min_level=0, sort_by_level=True,
        pinned_ids=[], hardware_id_filter="")), "foxglove.panelTitle": "Diagnostics"}
    lichtblick_summary = f"{LICHTBLICK_DIAGNOSTICS}!rig"
    config[lichtblick_summary] = {"topicToRender": itf.DIAGNOSTICS_TOPIC, "minLevel": 0,
                                  "sortByLevel": True, "pinnedIds": [],
                                  "hardwareIdFilter": "",
                                  "foxglove.panelTitle": "Diagnostics"}
    parameter_tabs, diagnostic_tabs = f"{TAB}!parameters", f"{TAB}!diagnostics"
    config[parameter_tabs] = tabs([("Parameter changes", changes),
                                   ("Parameters (Foxglove: set live)", parameters)])
    config[diagnostic_tabs] = tabs([("Diagnostics", table),
                                    ("Summary (Foxglove)", summary),
                                    ("Summary (Lichtblick)", lichtblick_summary)])

    def column(panels: list[str]) -> Any:
        """Panels stacked top to bottom, equal heights."""
        if len(panels) == 1:
            return panels[0]
        return {"direction": "column", "first": panels[0], "second": column(panels[1:]),
                "splitPercentage": 100.0 / len(panels)}

    flags = {"direction": "row", "first": flag_ids[0], "second": flag_ids[1]}
    side = {"direction": "column", "first": flags,
            "second": {"direction": "column", "first": parameter_tabs,
                       "second": diagnostic_tabs, "splitPercentage": 55.0},
            "splitPercentage": 12.0}
    return {
        "configById": config,
        "globalVariables": {},
        "userNodes": {},
        "playbackConfig": {"speed": 1.0},
        "layout": {"direction": "row", "first": column(plot_ids), "second": side,
                   "splitPercentage": 62.0},
    }


def layout_json() -> str:
    return json.dumps(layout(), indent=2, ensure_ascii=False) + "\n"


if __name__ == "__main__":  # pragma: no cover
    print(layout_json(), end="")
