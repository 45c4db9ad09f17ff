"""The model-mismatch axis of ``clutch-robustness --mismatch``: launches on which the
controller's model of the vehicle is wrong on purpose (its ``model_error.*`` parameters,
``clutch_controller.belief``).

- **Gear belief**: the plant in gear g = 1..5, the controller believing gear b = 1..5
  (``vehicle.gear`` g on both nodes, ``model_error.gear`` b; b = g is the reference row, run
  with ``model_error.gear`` 0). These run ``GEAR_DURATION`` s: at full engine torque gears
  3-5 need at least 2.5, 4.9 and 7.9 s to lock (``vehicle.minimum_lock_time`` to 90 rad/s);
  their lock-up targets (``t_lock_bound``, twice that) are 4.9, 9.8 and 15.8 s, so a fifth
  gear locking after 12 s would be inside its bound but counted as not locked here.
- **Mass and inertia beliefs** in first gear (the standard launch): ``model_error.mass``
  ±50 %, ``model_error.engine_inertia`` and ``model_error.clutch_inertia`` ±30 %, each alone
  and (with ``--corners``) combined with each of the 32 corners of the Monte-Carlo box; the
  reference is no model error, alone and over the corners. These run the Monte Carlo's
  duration.

Per controller and mismatch group: launches, how many keep the engine at or above the
controller's ``engine_speed_min`` (90 rad/s) up to lock-up, stalls, lock-ups that last to
the end, lock-ups within the gear's ``t_lock_bound``, the lowest engine speed, the latest
lock-up and the largest lurch; as Markdown (``report``) and as the body of
``robustness_mismatch.html`` (``html_body``: the tables, a map of the gear beliefs and every
first-gear launch per group, interactive). The cases come
from here; ``clutch_sim.robustness`` runs them (this module imports no simulator).
"""

from __future__ import annotations

import csv
import html
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from clutch_analysis import html_report
from clutch_analysis.metrics import LaunchMetrics

GEARS = (1, 2, 3, 4, 5)
GEAR_DURATION = 12.0  # s simulated per gear-belief launch
# (model_error.<name>, relative error of the believed value)
BELIEF_ERRORS: tuple[tuple[str, float], ...] = (
    ("mass", -0.5), ("mass", 0.5),
    ("engine_inertia", -0.3), ("engine_inertia", 0.3),
    ("clutch_inertia", -0.3), ("clutch_inertia", 0.3),
)
GEAR_TABLE, BELIEF_TABLE = "gear belief", "mass and inertia beliefs"


class BoxCorner(Protocol):
    """A case of the Monte-Carlo box (``robustness.Case``)."""

    index: int

    def plant_overrides(self) -> dict[str, Any]: ...

    def values(self) -> dict[str, float]: ...


class Outcome(Protocol):
    """A judged launch (``robustness.Outcome``)."""

    case: Any
    metrics: LaunchMetrics


@dataclass(frozen=True)
class MismatchCase:
    """One launch: the plant's gear, the gear the controller believes, the relative errors of
    its believed mass and inertias, and optionally a corner of the Monte-Carlo box."""

    index: int
    table: str                 # GEAR_TABLE or BELIEF_TABLE
    group: str                 # the row it is counted in
    gear: int                  # the plant's (and the configured vehicle's) gear
    believed_gear: int
    errors: tuple[tuple[str, float], ...] = ()
    corner: BoxCorner | None = None

    def plant_overrides(self) -> dict[str, Any]:
        """The vehicle's gear (shared with the controller) and the corner's rig errors."""
        return {**(self.corner.plant_overrides() if self.corner else {}),
                "vehicle.gear": self.gear}

    def controller_overrides(self) -> dict[str, Any]:
        """The controller's deliberate model errors (``model_error.*``)."""
        out: dict[str, Any] = {"model_error.gear":
                               0 if self.believed_gear == self.gear else self.believed_gear}
        out.update({f"model_error.{name}": error for name, error in self.errors})
        return out


def error_label(errors: Iterable[tuple[str, float]]) -> str:
    """``mass -50 %``; ``none`` for no error."""
    return ", ".join(f"{name} {error:+.0%}".replace("%", " %") for name, error in errors) \
        or "none"


def gear_cases(gears: Sequence[int] = GEARS, start: int = 0) -> list[MismatchCase]:
    """Every plant gear in ``gears`` against every believed gear of 1..5."""
    cases = []
    for gear in gears:
        for believed in GEARS:
            group = f"gear {gear}, believed {believed}" + \
                (" (reference)" if believed == gear else "")
            cases.append(MismatchCase(start + len(cases), GEAR_TABLE, group, gear, believed))
    return cases


def belief_cases(corners: Sequence[BoxCorner] = (), start: int = 0,
                 errors: Sequence[tuple[str, float]] = BELIEF_ERRORS) -> list[MismatchCase]:
    """First gear: no error and each of ``errors`` alone, then each with every corner."""
    cases = []
    for error in (None, *errors):
        chosen = (error,) if error else ()
        label = error_label(chosen)
        cases.append(MismatchCase(start + len(cases), BELIEF_TABLE, label, 1, 1, chosen))
        for corner in corners:
            cases.append(MismatchCase(start + len(cases), BELIEF_TABLE,
                                      f"{label} × box corners", 1, 1, chosen, corner))
    return cases


def case_count(gears: Sequence[int], corners: Sequence[BoxCorner]) -> int:
    """Launches per controller of ``run(runner, gears, corners, ...)``."""
    return len(gear_cases(gears)) + len(belief_cases(corners))


def group_summary(outcomes: Sequence[Outcome]) -> dict[str, Any]:
    """The figures of one controller over one group's launches (SI units)."""
    m = [o.metrics for o in outcomes]
    t_lock = [x.t_lock for x in m if x.t_lock is not None]
    lurch = [x.lurch for x in m if x.lurch is not None]
    bounds = {round(x.lurch_bound, 6) for x in m if x.lurch_bound}
    return {
        "launches": len(m),
        "engine_ok": sum(x.stall_margin >= 0.0 for x in m),
        "stalls": sum(bool(x.stalled) for x in m),
        "locked": sum(bool(x.locked) for x in m),
        "in_time": sum(x.t_lock is not None and x.t_lock_bound is not None
                       and x.t_lock <= x.t_lock_bound for x in m),
        "engine_min": min(x.engine_speed_min for x in m),
        "t_lock_max": max(t_lock) if t_lock else None,
        "lurch_max": max(lurch) if lurch else None,
        "lurch_bound": bounds.pop() if len(bounds) == 1 else None,
    }


def grouped(results: Mapping[str, Sequence[Outcome]], table: str
            ) -> dict[tuple[str, str], list[Outcome]]:
    """{(group, controller): outcomes} of one table, groups in case order."""
    out: dict[tuple[str, str], list[Outcome]] = {}
    groups = list(dict.fromkeys(o.case.group for outcomes in results.values()
                                for o in outcomes if o.case.table == table))
    for group in groups:
        for controller, outcomes in results.items():
            out[(group, controller)] = [o for o in outcomes
                                        if o.case.table == table and o.case.group == group]
    return out


COLUMNS = (
    ("group", "model error", "{}"),
    ("controller", "controller", "{}"),
    ("launches", "launches", "{}"),
    ("engine_ok", "engine ≥ 90 rad/s", "{}"),
    ("stalls", "stalls", "{}"),
    ("locked", "locked at the end", "{}"),
    ("engine_min", "engine min [rad/s]", "{:.2f}"),
    ("t_lock_max", "t_lock max [s]", "{:.3f}"),
    ("lurch_max", "lurch max [rad/s²]", "{:.2f}"),
    ("lurch_bound", "lurch bound [rad/s²]", "{:.2f}"),
    ("in_time", "locked ≤ t_lock bound", "{}"),
)


def row_cells(group: str, controller: str, row: Mapping[str, Any]) -> list[str]:
    """One (group, controller) ``group_summary`` as the text of the ``COLUMNS``."""
    named = {**row, "group": group, "controller": controller}
    return ["n/a" if named[key] is None else fmt.format(named[key]) for key, _, fmt in COLUMNS]


def markdown_table(rows: Mapping[tuple[str, str], Mapping[str, Any]]) -> str:
    """One row per (group, controller) of ``group_summary`` dicts."""
    lines = ["| " + " | ".join(title for _, title, _ in COLUMNS) + " |",
             "|" + "---|" * len(COLUMNS)]
    for (group, controller), row in rows.items():
        lines.append("| " + " | ".join(row_cells(group, controller, row)) + " |")
    return "\n".join(lines)


def summaries(results: Mapping[str, Sequence[Outcome]]
              ) -> dict[str, dict[tuple[str, str], dict[str, Any]]]:
    """{table title: {(group, controller): group_summary}} for the tables with cases."""
    out = {}
    for table in (GEAR_TABLE, BELIEF_TABLE):
        groups = grouped(results, table)
        if groups:
            out[table] = {key: group_summary(o) for key, o in groups.items() if o}
    return out


def tables(results: Mapping[str, Sequence[Outcome]]) -> dict[str, str]:
    """{table title: Markdown table} for the tables the results have cases of."""
    return {table: markdown_table(rows) for table, rows in summaries(results).items()}


CSV_FIELDS = ("t_lock", "t_lock_bound", "locked", "engine_speed_min", "stall_margin", "stalled",
              "lurch", "lurch_bound", "no_lurch", "dissipated_energy")


def write_csv(path: Path, results: Mapping[str, Sequence[Outcome]],
              box_names: Sequence[str]) -> None:
    """Every launch: controller, case, group, gears, model errors, the corner's errors
    (``box_names``, blank without a corner) and its metrics."""
    names = list(dict.fromkeys(name for name, _ in BELIEF_ERRORS))
    with path.open("w", newline="") as stream:
        out = csv.writer(stream)
        out.writerow(["controller", "case", "group", "gear", "believed_gear",
                      *(f"model_error.{n}" for n in names), *box_names, *CSV_FIELDS])
        for controller, outcomes in results.items():
            for o in outcomes:
                case, d = o.case, o.metrics.as_dict()
                errors = dict(case.errors)
                corner = case.corner.values() if case.corner else {}
                out.writerow([controller, case.index, case.group, case.gear, case.believed_gear,
                              *(f"{errors.get(n, 0.0):g}" for n in names),
                              *(f"{corner[n]:.6g}" if n in corner else "" for n in box_names),
                              *("" if d[f] is None else d[f] for f in CSV_FIELDS)])


def plot(path: Path, results: Mapping[str, Sequence[Outcome]], bound: float = 90.0) -> None:
    """Per controller: the engine minimum (rad/s) over plant gear x believed gear (marked where
    the clutch is not locked at the end), and every first-gear launch's engine minimum per
    model-error group (red: below ``bound``)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(results)
    fig, axes = plt.subplots(len(names), 2, figsize=(13, 4.6 * len(names)), squeeze=False)
    for i, name in enumerate(names):
        gear = [o for o in results[name] if o.case.table == GEAR_TABLE]
        ax = axes[i, 0]
        if gear:
            plant = sorted({o.case.gear for o in gear})
            grid = np.full((len(plant), len(GEARS)), np.nan)
            for o in gear:
                r, c = plant.index(o.case.gear), o.case.believed_gear - 1
                grid[r, c] = o.metrics.engine_speed_min
                ax.text(c, r, f"{grid[r, c]:.0f}" + ("" if o.metrics.locked else "\nno lock"),
                        ha="center", va="center", fontsize=9)
            image = ax.imshow(grid, cmap="RdYlGn", vmin=0.0, vmax=110.0, aspect="auto")
            ax.set_xticks(range(len(GEARS)), [str(g) for g in GEARS])
            ax.set_yticks(range(len(plant)), [str(g) for g in plant])
            fig.colorbar(image, ax=ax, label="engine min [rad/s]")
        ax.set(title=f"{name}: engine minimum, gear belief", xlabel="believed gear",
               ylabel="plant gear")
        ax = axes[i, 1]
        belief = [o for o in results[name] if o.case.table == BELIEF_TABLE]
        groups = list(dict.fromkeys(o.case.group for o in belief))
        for k, group in enumerate(groups):
            values = [o.metrics.engine_speed_min for o in belief if o.case.group == group]
            ax.scatter(values, np.full(len(values), k), s=12,
                       c=["k" if v >= bound else "r" for v in values])
        ax.axvline(bound, color="r", lw=1, ls="--")
        ax.set_yticks(range(len(groups)), groups, fontsize=7)
        ax.invert_yaxis()
        ax.set(title=f"{name}: engine minimum, mass and inertia beliefs (first gear)",
               xlabel="engine min [rad/s]")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def report(results: Mapping[str, Sequence[Outcome]], durations: Mapping[str, float],
           command: str) -> str:
    """The Markdown of ``robustness_mismatch.md``: one section per table."""
    lines = ["# clutch-robustness: model mismatch", "", f"    {command}", ""]
    for title, table in tables(results).items():
        lines += [f"## {title.capitalize()} ({durations[title]:g} s per launch)", "", table, ""]
    return "\n".join(lines)


def _gear_map(name: str, outcomes: Sequence[Outcome]):
    """A plotly heatmap of one controller's engine minimum (rad/s) over plant gear x believed
    gear ("no lock" where the clutch is not locked at the end)."""
    import plotly.graph_objects as go

    plant = sorted({o.case.gear for o in outcomes})
    grid = np.full((len(plant), len(GEARS)), np.nan)
    text = [["" for _ in GEARS] for _ in plant]
    for o in outcomes:
        r, c = plant.index(o.case.gear), o.case.believed_gear - 1
        grid[r, c] = o.metrics.engine_speed_min
        text[r][c] = f"{grid[r, c]:.1f}" + ("" if o.metrics.locked else " no lock")
    fig = go.Figure(go.Heatmap(
        z=grid, x=[str(g) for g in GEARS], y=[str(g) for g in plant], text=text,
        texttemplate="%{text}", colorscale="RdYlGn", zmin=0.0, zmax=110.0,
        colorbar={"title": {"text": "rad/s"}},
        hovertemplate="plant gear %{y}, believed %{x}: %{text}<extra></extra>"))
    fig.update_layout(title=f"{name}: engine minimum, gear belief", height=360,
                      xaxis_title="believed gear", yaxis_title="plant gear",
                      template="plotly_white", margin={"l": 60, "r": 20, "t": 50, "b": 45})
    return fig


def _belief_strip(results: Mapping[str, Sequence[Outcome]], bound: float):
    """Every first-gear launch's engine minimum (rad/s) per model-error group, per
    controller, with the bound dashed."""
    import plotly.graph_objects as go

    fig = go.Figure()
    values = []
    for k, (name, outcomes) in enumerate(results.items()):
        belief = [o for o in outcomes if o.case.table == BELIEF_TABLE]
        values += [o.metrics.engine_speed_min for o in belief]
        fig.add_trace(go.Scatter(
            x=[o.metrics.engine_speed_min for o in belief], y=[o.case.group for o in belief],
            mode="markers", name=name, text=[f"case {o.case.index}" for o in belief],
            hovertemplate="%{y}<br>%{text}: %{x:.2f} rad/s<extra>" + name + "</extra>",
            marker={"color": html_report.COLORS[k % len(html_report.COLORS)], "size": 6}))
    fig.add_vline(x=bound, line={"color": "#d62728", "dash": "dash", "width": 1})
    fig.update_layout(title="Engine minimum, mass and inertia beliefs (first gear)",
                      xaxis_title="engine min [rad/s]", template="plotly_white",
                      height=120 + 28 * len({o.case.group for v in results.values()
                                             for o in v if o.case.table == BELIEF_TABLE}),
                      margin={"l": 20, "r": 20, "t": 50, "b": 45},
                      legend={"orientation": "h", "y": -0.2})
    fig.update_yaxes(autorange="reversed", automargin=True)
    span = html_report.flat_range(values)
    if span is not None:  # the x axis carries the values here
        fig.update_xaxes(range=list(span), autorange=False)
    return fig


def html_body(results: Mapping[str, Sequence[Outcome]], durations: Mapping[str, float],
              command: str, figures: html_report.Figures, bound: float = 90.0) -> list[str]:
    """The body of ``robustness_mismatch.html``: per table its rows and its plots (every
    launch of every controller)."""
    body = [f"<p><code>{html.escape(command)}</code>; every launch in "
            "robustness_mismatch.csv beside this page.</p>"]
    for title, rows in summaries(results).items():
        body.append(f"<h2>{html.escape(title.capitalize())} ({durations[title]:g} s per "
                    "launch)</h2>")
        body.append(html_report.table([t for _, t, _ in COLUMNS],
                                      [row_cells(g, c, r) for (g, c), r in rows.items()]))
        if title == GEAR_TABLE:
            for name, outcomes in results.items():
                gear = [o for o in outcomes if o.case.table == GEAR_TABLE]
                body.append(figures.html(_gear_map(name, gear), f"plot-gear-{name}"))
        else:
            body.append(figures.html(_belief_strip(results, bound), "plot-beliefs"))
    return body


Runner = Callable[[Sequence[MismatchCase], float], Sequence[Outcome]]


def run(runner: Runner, gears: Sequence[int], corners: Sequence[BoxCorner],
        durations: Mapping[str, float]) -> list[Outcome]:
    """The gear cases and the belief cases through ``runner(cases, duration)``, one call
    per duration."""
    gear = gear_cases(gears)
    belief = belief_cases(corners, start=len(gear))
    return [*(runner(gear, durations[GEAR_TABLE]) if gear else ()),
            *runner(belief, durations[BELIEF_TABLE])]
