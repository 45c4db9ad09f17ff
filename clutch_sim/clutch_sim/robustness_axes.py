"""The axes of ``clutch-robustness --axis`` and its repeated-launch mode ``--repeat``.

    clutch-robustness --axis faults.sensor_delay=0,0.01,0.02,0.03 --axis vehicle.gear=1,2,3,4,5
    clutch-robustness --axis vehicle.mass=900,1200,2000 --axis vehicle.road_grade=-0.05,0,0.12
    clutch-robustness --axis scenario=standard_launch,realistic,hill_start --runs 50
    clutch-robustness --repeat 30 --pause 20            # 30 hill starts, 20 s apart

An axis is one setting varied over a list of values, every value combined with the whole
Monte-Carlo box: the same ``--runs`` draws (and with ``--corners`` the 32 corners) of
``clutch_sim.robustness``, each launched once per value. ``AXES`` names the axes: the speed
sensors' pure delay (``faults.sensor_delay``, s, plant side: the controller does not know
it), the engaged gear (``vehicle.gear``), the vehicle mass (``vehicle.mass``, kg) and the
road grade angle (``vehicle.road_grade``, rad; 12 % is 0.12 rad), these three the configured
vehicle of both nodes, and the ``scenario`` (a closed-loop launch scenario such as
``realistic`` or ``hill_start``, the box's errors on top of the scenario's own: a box lag
replaces the scenario's actuator lag). Each axis is its own table, the other settings at
their defaults (``--set`` puts one under all of them).

A launch meets every target when it locks within its gear's ``t_lock_bound``
(``clutch_analysis.metrics``: max(3 s, 2 t_min)), the engine stays at or above 90 rad/s up to
lock-up, it does not stall and every stick's lurch is under its bound. A value's launches run
``max(--duration, t_lock_bound + LOCK_MARGIN)`` s so that a lock-up inside the bound can
last to the end. Per value and controller: launches, how many meet every target, how many
lock within the bound, the bound, the latest lock-up, the lowest engine speed, stalls, the
worst lurch of any stick with its bound, the dissipated energy (median and largest) and
the peak plate temperature.

``--repeat N --pause S`` is the repeat-restart test of ``clutch-sim --repeat``
(``closed_loop.repeated_launches``: the plates keep their heat, cooling S s between
launches) per controller on ``--repeat-scenario`` (``hill_start``): lock-up time, energy and
plate temperature per launch. The cases are built here; ``clutch_sim.robustness`` runs them
(this module imports no simulator for the axes).
"""

from __future__ import annotations

import csv
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from clutch_analysis.metrics import LaunchMetrics
from clutch_msgs_config.config import ConfigError, load_scenario, scenario_names
from clutch_msgs_config.vehicle import VehicleParams, lock_time_bound
from clutch_sim.closed_loop import repeated_launches

LOCK_MARGIN = 1.0  # s simulated past a value's t_lock_bound (a lock-up must last to the end)
ENGINE_SPEED_BOUND = 90.0  # rad/s, the no-kill target
REPEAT_SCENARIO = "hill_start"
# axis name -> (value type, unit, what it is)
AXES: dict[str, tuple[type, str, str]] = {
    "faults.sensor_delay": (float, "s", "pure delay of the measured speeds"),
    "vehicle.gear": (int, "", "engaged gear"),
    "vehicle.mass": (float, "kg", "vehicle mass"),
    "vehicle.road_grade": (float, "rad", "road grade angle (uphill > 0)"),
    "scenario": (str, "", "closed-loop launch scenario"),
}


def launch_scenarios() -> list[str]:
    """The shipped scenarios that are closed-loop launches of the driveline."""
    names = []
    for name in scenario_names():
        scenario = load_scenario(name)
        if scenario.open_loop is None and scenario.plant.get("model") != "basic_two_plate":
            names.append(name)
    return names


@dataclass(frozen=True)
class Axis:
    name: str
    values: tuple[Any, ...]


def parse_axis(text: str) -> Axis:
    """``NAME=V1,V2,...`` as an Axis; ConfigError (one line) for an unknown name, a value
    that is not of the axis's type, a repeated or missing value or an unknown scenario.
    Ranges are the parameters' own (``check`` by the caller: ``Scenario.params``)."""
    name, eq, raw = text.partition("=")
    name = name.strip()
    if name not in AXES:
        raise ConfigError(f"--axis {text!r}: unknown axis {name!r}; known: {', '.join(AXES)}")
    kind = AXES[name][0]
    items = [item.strip() for item in raw.split(",")] if eq else []
    if not items or any(not item for item in items):
        raise ConfigError(f"--axis {text!r}: give NAME=V1,V2,... with no empty value")
    try:
        values = tuple(kind(item) for item in items)
    except ValueError:
        raise ConfigError(f"--axis {text!r}: {name} takes {kind.__name__} values") from None
    if kind is float and not all(np.isfinite(values)):
        raise ConfigError(f"--axis {text!r}: {name} takes finite numbers")
    if len(set(values)) != len(values):
        raise ConfigError(f"--axis {text!r}: a value is given twice")
    if name == "scenario":
        known = launch_scenarios()
        unknown = [v for v in values if v not in known]
        if unknown:
            raise ConfigError(f"--axis {text!r}: {unknown[0]!r} is not a closed-loop launch "
                              f"scenario; known: {', '.join(known)}")
    return Axis(name, values)


@dataclass(frozen=True)
class AxisCase:
    """One box case (``robustness.Case``) at one value of one axis."""

    index: int
    axis: str
    value: Any
    box: Any  # robustness.Case
    base_scenario: str = "standard_launch"

    @property
    def scenario(self) -> str:
        """The scenario the case launches (``robustness.run_cases`` reads it)."""
        return self.value if self.axis == "scenario" else self.base_scenario

    def plant_overrides(self) -> dict[str, Any]:
        own = {} if self.axis == "scenario" else {self.axis: self.value}
        return {**self.box.plant_overrides(), **own}

    def controller_overrides(self) -> dict[str, Any]:
        return self.box.controller_overrides()

    def values(self) -> dict[str, float]:
        return self.box.values()


def axis_cases(axis: Axis, value: Any, box: Sequence[Any],
               base_scenario: str = "standard_launch") -> list[AxisCase]:
    """Every box case at ``value`` of ``axis`` (indices those of the box)."""
    return [AxisCase(case.index, axis.name, value, case, base_scenario) for case in box]


def value_duration(vehicle: VehicleParams, base: float,
                   engine_speed_min: float = ENGINE_SPEED_BOUND) -> float:
    """Seconds to simulate a value whose vehicle is ``vehicle``: ``base``, or longer when its
    gear's lock-up bound needs it (``LOCK_MARGIN`` past the bound)."""
    bound = lock_time_bound(vehicle, engine_speed_min)
    return base if bound is None else max(base, bound + LOCK_MARGIN)


def meets_targets(m: LaunchMetrics) -> bool:
    """Locked within ``t_lock_bound``, engine >= 90 rad/s, no stall, every stick's lurch
    under its bound."""
    return (m.locked_in_time and m.engine_speed_min >= ENGINE_SPEED_BOUND and not m.stalled
            and m.no_lurch is True)


def _max(values: Sequence[float | None]) -> float | None:
    known = [v for v in values if v is not None]
    return max(known) if known else None


def value_summary(metrics: Sequence[LaunchMetrics]) -> dict[str, Any]:
    """The figures of one controller at one axis value (SI units)."""
    energy = np.array([m.dissipated_energy for m in metrics], dtype=float)
    plate = [m.peak_plate_temperature for m in metrics]
    return {
        "launches": len(metrics),
        "meet_all": sum(meets_targets(m) for m in metrics),
        "in_time": sum(m.locked_in_time for m in metrics),
        "t_lock_bound": _max([m.t_lock_bound for m in metrics]),
        "t_lock_max": _max([m.t_lock for m in metrics]),
        "engine_min": float(min(m.engine_speed_min for m in metrics)),
        "stalls": sum(bool(m.stalled) for m in metrics),
        "worst_lurch": _max([m.worst_lurch for m in metrics]),
        "lurch_bound": _max([m.lurch_bound for m in metrics]),
        "energy_median": float(np.median(energy)),
        "energy_max": float(np.max(energy)),
        "plate_max": _max(plate),
    }


COLUMNS = (
    ("value", "value", "{}"),
    ("controller", "controller", "{}"),
    ("launches", "launches", "{}"),
    ("meet_all", "meet every target", "{}"),
    ("in_time", "locked ≤ bound", "{}"),
    ("t_lock_bound", "t_lock bound [s]", "{:.2f}"),
    ("t_lock_max", "t_lock max [s]", "{:.3f}"),
    ("engine_min", "engine min [rad/s]", "{:.2f}"),
    ("stalls", "stalls", "{}"),
    ("worst_lurch", "worst lurch [rad/s²]", "{:.2f}"),
    ("lurch_bound", "lurch bound [rad/s²]", "{:.2f}"),
    ("energy_median", "energy median [J]", "{:.0f}"),
    ("energy_max", "energy max [J]", "{:.0f}"),
    ("plate_max", "plate peak [°C]", "{:.1f}"),
)


def _table(columns: Sequence[tuple[str, str, str]], rows: Sequence[Mapping[str, Any]]
           ) -> list[str]:
    """Markdown lines of ``rows`` under ``columns`` ((key, title, format); None: n/a)."""
    lines = ["| " + " | ".join(title for _, title, _ in columns) + " |",
             "|" + "---|" * len(columns)]
    lines += ["| " + " | ".join("n/a" if row[k] is None else fmt.format(row[k])
                                for k, _, fmt in columns) + " |" for row in rows]
    return lines


def markdown_table(rows: Sequence[tuple[Any, str, Mapping[str, Any]]]) -> str:
    """(value, controller, ``value_summary``) rows as one Markdown table."""
    return "\n".join(_table(COLUMNS, [{**row, "value": value, "controller": controller}
                                      for value, controller, row in rows]))


Runner = Callable[[Sequence[AxisCase], float], Sequence[Any]]  # -> robustness.Outcome


def run_axis(runner: Runner, axis: Axis, box: Sequence[Any], base_duration: float,
             vehicle_of: Callable[[AxisCase], VehicleParams]) -> dict[Any, Sequence[Any]]:
    """{value: outcomes} of one controller (``runner``) over the box at every value; each
    value's duration from the vehicle of its first case (``vehicle_of``)."""
    out = {}
    for value in axis.values:
        cases = axis_cases(axis, value, box)
        out[value] = runner(cases, value_duration(vehicle_of(cases[0]), base_duration))
    return out


CSV_FIELDS = ("t_lock", "t_lock_bound", "engine_speed_min", "stalled", "stick_events",
              "worst_lurch", "lurch_bound", "no_lurch", "dissipated_energy",
              "peak_plate_temperature")


def write_csv(path: Path, results: Mapping[str, Mapping[str, Mapping[Any, Sequence[Any]]]],
              box_names: Sequence[str]) -> None:
    """Every launch: axis, value, controller, case, its box errors, its metrics and whether
    it meets every target. ``results``: {axis: {controller: {value: outcomes}}}."""
    with path.open("w", newline="") as stream:
        out = csv.writer(stream)
        out.writerow(["axis", "value", "controller", "case", *box_names, *CSV_FIELDS,
                      "meets_targets"])
        for axis, per_controller in results.items():
            for controller, per_value in per_controller.items():
                for value, outcomes in per_value.items():
                    for o in outcomes:
                        d, errors = o.metrics.as_dict(), o.case.values()
                        out.writerow([axis, value, controller, o.case.index,
                                      *(f"{errors[n]:.6g}" for n in box_names),
                                      *("" if d[f] is None else d[f] for f in CSV_FIELDS),
                                      meets_targets(o.metrics)])


def axes_report(results: Mapping[str, Mapping[str, Mapping[Any, Sequence[Any]]]],
                cases_per_value: int) -> list[str]:
    """Markdown lines: one table per axis, a row per (value, controller)."""
    lines = []
    for axis, per_controller in results.items():
        _, unit, what = AXES[axis]
        lines += [f"## {axis} ({what}{', ' + unit if unit else ''}; {cases_per_value} "
                  "launches per value and controller)", ""]
        values = list(next(iter(per_controller.values())))
        rows = [(value, controller, value_summary([o.metrics for o in per_value[value]]))
                for value in values for controller, per_value in per_controller.items()]
        lines += [markdown_table(rows), ""]
    return lines


REPEAT_COLUMNS = (
    ("launch", "launch", "{}"),
    ("t_lock", "t_lock [s]", "{:.3f}"),
    ("t_lock_bound", "bound [s]", "{:.2f}"),
    ("engine_speed_min", "engine min [rad/s]", "{:.2f}"),
    ("stick_events", "sticks", "{}"),
    ("worst_lurch", "worst lurch [rad/s²]", "{:.2f}"),
    ("dissipated_energy", "energy [J]", "{:.0f}"),
    ("plate_temperature_start", "plate start [°C]", "{:.1f}"),
    ("plate_temperature_peak", "plate peak [°C]", "{:.1f}"),
    ("mu_at_lock", "μ at lock", "{:.4f}"),
)


def run_repeat(controllers: Mapping[str, Sequence[Path]], repeats: int, pause: float,
               sets: Mapping[str, Mapping[str, Any]], scenario: str = REPEAT_SCENARIO
               ) -> dict[str, list[dict[str, Any]]]:
    """{controller: one dict per launch} of ``repeated_launches`` with each controller's
    parameter files (the defaults, its own, ``--params-file``) and the ``--set`` values."""
    return {name: repeated_launches(scenario, repeats, pause, files=list(files),
                                    plant_overrides=sets.get("clutch_plant", {}),
                                    controller_overrides=sets.get("clutch_controller", {}))
            for name, files in controllers.items()}


def repeat_report(rows: Mapping[str, Sequence[Mapping[str, Any]]], pause: float,
                  scenario: str) -> list[str]:
    """Markdown lines: per controller a table of its launches, with how many meet every
    target (``meets_targets`` of each launch's metrics)."""
    fields = set(LaunchMetrics.__dataclass_fields__)
    lines = []
    for name, launches in rows.items():
        met = sum(meets_targets(LaunchMetrics(**{k: v for k, v in r.items() if k in fields}))
                  for r in launches)
        lines += [f"## Repeated launches: {name}, {len(launches)} × {scenario}, {pause:g} s "
                  f"apart ({met} of {len(launches)} meet every target)", "",
                  *_table(REPEAT_COLUMNS, launches), ""]
    return lines


def write_repeat_csv(path: Path, rows: Mapping[str, Sequence[Mapping[str, Any]]]) -> None:
    """Every repeated launch of every controller, every figure."""
    keys = list(next(iter(rows.values()))[0])
    with path.open("w", newline="") as stream:
        out = csv.writer(stream)
        out.writerow(["controller", *keys])
        for name, launches in rows.items():
            for r in launches:
                out.writerow([name, *("" if r[k] is None else r[k] for k in keys)])
