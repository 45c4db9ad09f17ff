"""``clutch-robustness``: Monte-Carlo launches over the errors a real rig has, per controller.

    clutch-robustness                              # 200 launches, default and paper controllers
    clutch-robustness --runs 500 --seed 7 --out runs/robustness
    clutch-robustness --corners                    # also the 32 corners of the box
    clutch-robustness --controller mine=my_gains.yaml --controller paper
    clutch-robustness --set clutch_plant:vehicle.mass=1800 --params-file tuned.yaml
    clutch-robustness --mismatch --corners         # the model-mismatch axis (clutch_sim.mismatch)
    clutch-robustness --axis vehicle.gear=1,2,3,4,5 --runs 50   # clutch_sim.robustness_axes
    clutch-robustness --repeat 30 --pause 20       # repeated hill starts, per controller

Each launch is the standard launch (standing start in first gear) on a plant with errors
drawn uniformly and independently from the Monte-Carlo box (``BOX``): engine torque
error (``faults.actuator_offset.engine``) ±10 N·m, clutch torque offset
(``faults.actuator_offset.clutch``) ±10 N·m, friction error (``faults.friction_error``, actual
over believed μ minus 1) ±30 %, actuator lag (``faults.actuator_lag``, on both actuators)
0-50 ms, speed-sensor noise σ 0-0.5 rad/s on the engine and clutch speeds and σ/4 on the
wheel speed (the ratio of the suite's fault levels, 0.2 and 0.05; in first gear σ/4 on the
wheel is 3.4 σ referred to the clutch side). Case k draws from ``numpy.random.default_rng``
seeded with (seed, k) and seeds its sensor noise with k: the set is the same on every machine
and every run, and a case is the same alone or in a batch.

Every controller runs the same cases through the offline simulator (the plant kernel and
the controller kernel of the nodes). Per controller: the share of launches locked within
their ``t_lock_bound`` (``clutch_analysis.metrics``; first gear's is ``LOCK_WITHIN`` = 3 s), the
engine minimum, stalls, the lurch of ``clutch_analysis.metrics`` against
its bound, the dissipated energy and the peak plate temperature; one table (stdout,
``robustness.md``, ``robustness.csv`` with every case), one figure (``robustness.png``) and
``robustness.html`` (the tables, every case per controller and interactive plots; one page,
self-contained). The progress bar (on a terminal) counts launches, a batch's when it ends.

``--params-file`` and ``--set`` mean what they mean to ``clutch-sim``: the files come after
the defaults and each controller's own file, the ``--set`` values (``parse_sets``) on top of
each case's own parameters (a ``--set`` of a name the case sets replaces the case's value),
and the vehicle the plant is given is the controller's too. ``--mismatch`` runs the
model-mismatch axis of ``clutch_sim.mismatch`` instead of the Monte Carlo; ``--axis`` and
``--repeat`` the axes and the repeat-restart test of ``clutch_sim.robustness_axes``
(robustness_axes.md, .csv).
"""

from __future__ import annotations

import argparse
import csv
import html
import itertools
import sys
import time as wall
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from clutch_analysis import html_report, progress
from clutch_analysis.batch_metrics import batch_launch_metrics
from clutch_analysis.metrics import LaunchMetrics
from clutch_controller.decoupling import clutch_side_model
from clutch_msgs_config.config import (
    ConfigError,
    Scenario,
    add_setting_arguments,
    config_dir,
    default_param_files,
    load_scenario,
    parse_sets,
)
from clutch_msgs_config.interface import CONTROLLER_NODE, PLANT_NODE
from clutch_msgs_config.vehicle import FIRST_GEAR_LOCK_TIME, VehicleParams
from clutch_sim import mismatch, robustness_axes
from clutch_sim.closed_loop import simulate_batch
from clutch_sim.mismatch import GEAR_DURATION, GEARS

# (name, low, high): the Monte-Carlo box, uniform on each axis
BOX: tuple[tuple[str, float, float], ...] = (
    ("engine_torque_error", -10.0, 10.0),   # N*m
    ("clutch_torque_offset", -10.0, 10.0),  # N*m
    ("friction_error", -0.3, 0.3),          # 1
    ("actuator_lag", 0.0, 0.05),            # s
    ("speed_noise", 0.0, 0.5),              # rad/s (engine, clutch; wheel a quarter)
)
WHEEL_NOISE_SHARE = 0.25
LOCK_WITHIN = FIRST_GEAR_LOCK_TIME  # s: first gear's lock-up target (t_lock_bound there)
DURATION = 4.0          # s simulated per launch: a lock-up must last to the end to count
ENGINE_SPEED_BOUND = 90.0  # rad/s, the no-kill bound of the decoupling design
SCENARIO = "standard_launch"
CONTROLLERS = {"default": None, "paper": "paper.yaml"}  # name -> parameter file (None: none)
SIGNALS = ("time", "engine_speed", "clutch_speed", "wheel_speed", "clutch_torque",
           "wheel_torque", "clutch_stuck", "engine_stalled", "slip_rate_at_lock",
           "plate_temperature")


@dataclass(frozen=True)
class Case:
    """One launch's errors (units as in ``BOX``) and its sensor-noise seed."""

    index: int
    engine_torque_error: float
    clutch_torque_offset: float
    friction_error: float
    actuator_lag: float
    speed_noise: float

    def plant_overrides(self) -> dict[str, Any]:
        """The plant-node parameters that put these errors on the rig."""
        return {
            "faults.actuator_offset.engine": self.engine_torque_error,
            "faults.actuator_offset.clutch": self.clutch_torque_offset,
            "faults.friction_error": self.friction_error,
            "faults.actuator_lag": self.actuator_lag,
            "faults.noise.engine_speed": self.speed_noise,
            "faults.noise.clutch_speed": self.speed_noise,
            "faults.noise.wheel_speed": WHEEL_NOISE_SHARE * self.speed_noise,
            "faults.seed": self.index,
        }

    def controller_overrides(self) -> dict[str, Any]:
        """None: the box's errors are the rig's, the controller is as configured."""
        return {}

    def values(self) -> dict[str, float]:
        return {name: getattr(self, name) for name, _, _ in BOX}


def draw_cases(count: int, seed: int = 0) -> list[Case]:
    """``count`` cases drawn uniformly from ``BOX``; case k from the generator (seed, k)."""
    cases = []
    for k in range(count):
        rng = np.random.default_rng([seed, k])
        cases.append(Case(k, *(float(rng.uniform(lo, hi)) for _, lo, hi in BOX)))
    return cases


def corner_cases(start: int = 0) -> list[Case]:
    """The 2^5 corners of ``BOX`` (indices from ``start``)."""
    return [Case(start + k, *values) for k, values in enumerate(
        itertools.product(*((lo, hi) for _, lo, hi in BOX)))]


@dataclass(frozen=True)
class Outcome:
    case: Any  # a Case, or a mismatch.MismatchCase
    metrics: LaunchMetrics

    @property
    def locked_in_time(self) -> bool:
        """Locked within the gear's lock-up target (``LaunchMetrics.t_lock_bound``)."""
        return self.metrics.locked_in_time

    @property
    def lurch_ok(self) -> bool:
        return bool(self.metrics.no_lurch)


def controller_file(spec: str) -> tuple[str, Path | None]:
    """``name=path``, a preset name (``paper``: config/paper.yaml) or ``default``."""
    name, eq, path = spec.partition("=")
    if eq:
        return name, Path(path)
    if name == "default":
        return name, None
    preset = config_dir() / f"{name}.yaml"
    if not preset.is_file():
        raise ConfigError(f"unknown controller {name!r}: not a preset in {config_dir()} "
                          "(give name=path for a parameter file)")
    return name, preset


def _node_values(scenario: Scenario, files: Sequence[Path], case: Any,
                 sets: Mapping[str, Mapping[str, Any]]) -> tuple[dict, dict]:
    """Plant and controller parameter values of one case with the ``--set`` overrides on
    top of the case's own; the vehicle the plant is given is the controller's too (as in
    ``clutch_sim.closed_loop.simulate``)."""
    plant = {**case.plant_overrides(), **sets.get(PLANT_NODE, {})}
    shared = {k: v for k, v in plant.items() if k.startswith("vehicle.")}
    controller = {**shared, **case.controller_overrides(), **sets.get(CONTROLLER_NODE, {})}
    return (scenario.params(PLANT_NODE, files, plant),
            scenario.params(CONTROLLER_NODE, files, controller))


def run_cases(cases: Sequence[Any], params_file: Path | None = None, *,
              duration: float = DURATION, batch: int = 100, show_progress: bool = True,
              extra_files: Sequence[Path] = (),
              sets: Mapping[str, Mapping[str, Any]] | None = None,
              done: Callable[[int], Any] | None = None) -> list[Outcome]:
    """Launch every case (a ``Case`` or anything with ``plant_overrides()`` and
    ``controller_overrides()``) with the controller of the default parameter files plus
    ``params_file``, then ``extra_files`` (``--params-file``) and ``sets`` (``--set``, as
    ``parse_sets`` returns them); batches of ``batch`` rigs through the offline simulator.
    A case with a ``scenario`` attribute launches that scenario (default ``SCENARIO``).
    ``done(n)`` is called with each batch's number of launches when it is judged (a
    command's progress bar); without it, ``show_progress`` gives the call its own bar."""
    if done is None and show_progress:
        with progress.bar(total=len(cases), desc="launches", unit="launch") as own:
            return run_cases(cases, params_file, duration=duration, batch=batch,
                             extra_files=extra_files, sets=sets, done=own.update)
    scenarios: dict[str, Scenario] = {}
    files = [*default_param_files(), *([params_file] if params_file else []), *extra_files]
    outcomes: list[Outcome] = []
    chunks = [cases[i:i + batch] for i in range(0, len(cases), batch)]
    for chunk in chunks:
        values = []
        for case in chunk:
            name = getattr(case, "scenario", SCENARIO)
            scenario = scenarios.setdefault(name, load_scenario(name))
            values.append(_node_values(scenario, files, case, sets or {}))
        plant_values = [p for p, _ in values]
        controller_values = [c for _, c in values]
        trace = simulate_batch(plant_values, controller_values, duration, signals=SIGNALS)
        metrics = batch_launch_metrics(
            trace, [VehicleParams.from_values(v) for v in plant_values],
            [float(v["engine_speed_min"]) for v in controller_values])
        outcomes += [Outcome(case, m) for case, m in zip(chunk, metrics, strict=True)]
        if done is not None:
            done(len(chunk))
    return outcomes


def summary(outcomes: Sequence[Outcome]) -> dict[str, Any]:
    """The figures of one controller over its cases (SI units)."""
    m = [o.metrics for o in outcomes]
    lurch = np.array([x.lurch if x.lurch is not None else np.nan for x in m])
    engine = np.array([x.engine_speed_min for x in m])
    energy = np.array([x.dissipated_energy for x in m])
    plate = np.array([x.peak_plate_temperature for x in m])
    t_lock = np.array([x.t_lock if x.t_lock is not None else np.nan for x in m])
    return {
        "launches": len(m),
        "locked_within_3s": sum(o.locked_in_time for o in outcomes) / len(m),
        "t_lock_max": float(np.nanmax(t_lock)) if np.any(np.isfinite(t_lock)) else None,
        "engine_min": float(engine.min()),
        "below_90": int(np.sum(engine < ENGINE_SPEED_BOUND)),
        "stalls": sum(x.stalled for x in m),
        "lurch_median": float(np.nanmedian(lurch)) if np.any(np.isfinite(lurch)) else None,
        "lurch_max": float(np.nanmax(lurch)) if np.any(np.isfinite(lurch)) else None,
        "lurch_bound": next((x.lurch_bound for x in m if x.lurch_bound), None),
        "t_lock_bound": max((x.t_lock_bound for x in m if x.t_lock_bound), default=None),
        "lurch_ok": sum(o.lurch_ok for o in outcomes) / len(m),
        "energy_median": float(np.median(energy)),
        "energy_max": float(energy.max()),
        "plate_max": float(np.max(plate)),
    }


COLUMNS = (
    ("controller", "controller", "{}"),
    ("launches", "launches", "{}"),
    ("locked_within_3s", "locked ≤ 3 s", "{:.1%}"),
    ("t_lock_max", "t_lock max [s]", "{:.3f}"),
    ("engine_min", "engine min [rad/s]", "{:.2f}"),
    ("below_90", "below 90 rad/s", "{}"),
    ("stalls", "stalls", "{}"),
    ("lurch_median", "lurch median [rad/s²]", "{:.2f}"),
    ("lurch_max", "lurch max [rad/s²]", "{:.2f}"),
    ("lurch_ok", "lurch ≤ bound", "{:.1%}"),
    ("energy_median", "energy median [J]", "{:.0f}"),
    ("energy_max", "energy max [J]", "{:.0f}"),
    ("plate_max", "plate peak [°C]", "{:.1f}"),
)


def summary_cells(name: str, row: Mapping[str, Any]) -> list[str]:
    """One controller's ``summary`` as the text of the ``COLUMNS``."""
    cells = []
    for key, _, fmt in COLUMNS:
        value = name if key == "controller" else row[key]
        cells.append("n/a" if value is None else fmt.format(value))
    return cells


def bound_note(rows: Mapping[str, Mapping[str, Any]]) -> str:
    """The sentence naming the lurch bound of ``summary`` rows ("" without one)."""
    bound = next((r["lurch_bound"] for r in rows.values() if r["lurch_bound"]), None)
    note = (f"Lurch bound C = {bound:.3g} rad/s² (clutch_analysis.metrics: 0.063 m/s² · i "
            "/ r_w).") if bound else ""
    lock = max((r.get("t_lock_bound") or LOCK_WITHIN for r in rows.values()),
               default=LOCK_WITHIN)
    if lock != LOCK_WITHIN:  # another gear than first: "locked ≤ 3 s" is within its bound
        note += (f" \"locked ≤ 3 s\" counts lock-ups within the gear's t_lock_bound "
                 f"{lock:.2f} s (clutch_msgs_config.vehicle.lock_time_bound).")
    return note.strip()


def markdown_table(rows: Mapping[str, Mapping[str, Any]]) -> str:
    """One row per controller (``summary`` dicts)."""
    lines = ["| " + " | ".join(title for _, title, _ in COLUMNS) + " |",
             "|" + "---|" * len(COLUMNS)]
    for name, row in rows.items():
        lines.append("| " + " | ".join(summary_cells(name, row)) + " |")
    lines.append("")
    if bound_note(rows):
        lines.append(bound_note(rows))
    return "\n".join(lines)


def write_csv(path: Path, results: Mapping[str, Sequence[Outcome]]) -> None:
    names = [n for n, _, _ in BOX]
    fields = ("t_lock", "engine_speed_min", "stalled", "slip_rate_at_lock", "lurch",
              "no_lurch", "dissipated_energy", "peak_plate_temperature", "jerk_at_lock")
    with path.open("w", newline="") as stream:
        out = csv.writer(stream)
        out.writerow(["controller", "case", *names, *fields])
        for controller, outcomes in results.items():
            for o in outcomes:
                d = o.metrics.as_dict()
                out.writerow([controller, o.case.index, *(f"{getattr(o.case, n):.6g}"
                                                          for n in names),
                              *("" if d[f] is None else d[f] for f in fields)])


def plot(path: Path, results: Mapping[str, Sequence[Outcome]]) -> None:
    """One column per controller: lock-up time, engine minimum and lurch against the
    case's speed noise, clutch error and engine error."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(results)
    fig, axes = plt.subplots(3, len(names), figsize=(5.2 * len(names), 10.5), squeeze=False)
    for j, name in enumerate(names):
        outcomes = results[name]
        noise = np.array([o.case.speed_noise for o in outcomes])
        t_lock = np.array([o.metrics.t_lock if o.metrics.t_lock is not None else np.nan
                           for o in outcomes])
        unlocked = ~np.isfinite(t_lock)
        engine = np.array([o.metrics.engine_speed_min for o in outcomes])
        lurch = np.array([o.metrics.lurch if o.metrics.lurch is not None else np.nan
                          for o in outcomes])
        offset = np.array([o.case.clutch_torque_offset for o in outcomes])
        engine_err = np.array([o.case.engine_torque_error for o in outcomes])
        ax = axes[0, j]
        ax.scatter(offset[~unlocked], t_lock[~unlocked], s=10, c=engine_err[~unlocked],
                   cmap="coolwarm", vmin=-10, vmax=10)
        if unlocked.any():
            ax.scatter(offset[unlocked], np.full(unlocked.sum(), DURATION), marker="x",
                       color="k", s=14, label="not locked")
            ax.legend(loc="upper right", fontsize=8)
        ax.axhline(LOCK_WITHIN, color="r", lw=1, ls="--")
        ax.set(title=f"{name}: lock-up time", xlabel="clutch torque offset [N·m]",
               ylabel="t_lock [s] (colour: engine torque error)", ylim=(0, DURATION + 0.2))
        ax = axes[1, j]
        ax.scatter(engine_err, engine, s=10, c=offset, cmap="coolwarm", vmin=-10, vmax=10)
        ax.axhline(ENGINE_SPEED_BOUND, color="r", lw=1, ls="--")
        ax.set(title=f"{name}: engine minimum", xlabel="engine torque error [N·m]",
               ylabel="min engine speed [rad/s] (colour: clutch offset)")
        ax = axes[2, j]
        ax.scatter(noise, lurch, s=10, c=[o.case.actuator_lag * 1e3 for o in outcomes],
                   cmap="viridis", vmin=0, vmax=50)
        bound = next((o.metrics.lurch_bound for o in outcomes if o.metrics.lurch_bound), None)
        if bound:
            ax.axhline(bound, color="r", lw=1, ls="--")
        ax.set(title=f"{name}: lurch at lock-up", xlabel="speed noise σ [rad/s]",
               ylabel="lurch Δ [rad/s²] (colour: actuator lag, ms)", yscale="log")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


BOX_UNITS = {"engine_torque_error": "N·m", "clutch_torque_offset": "N·m",
             "friction_error": "", "actuator_lag": "s", "speed_noise": "rad/s"}
CASE_HEAD = ("case", *(f"{n} [{u}]" if u else n for n, u in BOX_UNITS.items()),
             "t_lock [s]", "engine min [rad/s]", "stalled", "lurch [rad/s²]", "lurch ≤ bound",
             "energy [J]", "plate peak [°C]")


def _case_rows(outcomes: Sequence[Outcome]) -> list[list[str]]:
    """Every case of one controller: its errors and its metrics, as text."""
    rows = []
    for o in outcomes:
        m = o.metrics
        rows.append([str(o.case.index), *(f"{getattr(o.case, n):.4g}" for n in BOX_UNITS),
                     html_report.cell(m.t_lock), html_report.cell(m.engine_speed_min),
                     html_report.cell(bool(m.stalled)), html_report.cell(m.lurch),
                     html_report.cell(o.lurch_ok), f"{m.dissipated_energy:.0f}",
                     f"{m.peak_plate_temperature:.1f}"])
    return rows


def _scatter(results: Mapping[str, Sequence[Outcome]], x_of, y_of, *, title: str,
             x_title: str, y_title: str, line: float | None, log: bool = False):
    """One plotly scatter of every controller's cases (hover: the case and its errors)."""
    import plotly.graph_objects as go

    fig = go.Figure()
    drawn = []
    for k, (name, outcomes) in enumerate(results.items()):
        y = np.array([np.nan if y_of(o) is None else y_of(o) for o in outcomes], dtype=float)
        drawn.append(y)
        text = [f"case {o.case.index}<br>" + "<br>".join(
            f"{n} {getattr(o.case, n):.3g}" for n in BOX_UNITS) for o in outcomes]
        fig.add_trace(go.Scatter(
            x=[x_of(o) for o in outcomes], y=y, mode="markers", name=name, text=text,
            hovertemplate="%{text}<br>x %{x:.4g}, y %{y:.4g}<extra>" + name + "</extra>",
            marker={"color": html_report.COLORS[k % len(html_report.COLORS)], "size": 6}))
    if line is not None:
        fig.add_hline(y=line, line={"color": "#d62728", "dash": "dash", "width": 1})
    fig.update_layout(title=title, xaxis_title=x_title, yaxis_title=y_title, height=400,
                      template="plotly_white", margin={"l": 60, "r": 20, "t": 50, "b": 45},
                      legend={"orientation": "h", "y": -0.2})
    if log:
        fig.update_yaxes(type="log")
    html_report.hold_flat_y(fig, np.concatenate(drawn), log=log)
    return fig


def html_section(title: str, results: Mapping[str, Sequence[Outcome]],
                 figures: html_report.Figures, tag: str) -> list[str]:
    """One set of cases on the page: the summary per controller, three plots of every
    case, and every case's row per controller (``tag`` keeps plot ids apart)."""
    rows = {name: summary(o) for name, o in results.items()}
    count = len(next(iter(results.values())))
    body = [f"<h2>{html.escape(title)} ({count} launches per controller)</h2>",
            html_report.table([t for _, t, _ in COLUMNS],
                              [summary_cells(n, r) for n, r in rows.items()])]
    if bound_note(rows):
        body.append(f"<p>{html.escape(bound_note(rows))}</p>")
    bound = next((r["lurch_bound"] for r in rows.values() if r["lurch_bound"]), None)
    plots = (
        ("t_lock", _scatter(results, lambda o: o.case.clutch_torque_offset,
                            lambda o: o.metrics.t_lock, title="Lock-up time",
                            x_title="clutch torque offset [N·m]", y_title="t_lock [s]",
                            line=LOCK_WITHIN)),
        ("engine", _scatter(results, lambda o: o.case.engine_torque_error,
                            lambda o: o.metrics.engine_speed_min, title="Engine minimum",
                            x_title="engine torque error [N·m]",
                            y_title="min engine speed [rad/s]", line=ENGINE_SPEED_BOUND)),
        ("lurch", _scatter(results, lambda o: o.case.speed_noise, lambda o: o.metrics.lurch,
                           title="Lurch at lock-up", x_title="speed noise σ [rad/s]",
                           y_title="lurch Δ [rad/s²]", line=bound, log=True)),
    )
    body.append("<p>Dashed red: the target (lock-up within 3 s, engine at or above 90 rad/s, "
                "lurch under its bound); a case not locked has no point on the first plot. "
                "Hover a point for its case.</p>")
    body += [figures.html(fig, f"plot-{tag}-{name}") for name, fig in plots]
    for name, outcomes in results.items():
        body.append(f"<details><summary>Every case of <b>{html.escape(name)}</b> "
                    f"({len(outcomes)})</summary>")
        body.append(html_report.table(CASE_HEAD, _case_rows(outcomes)))
        body.append("</details>")
    return body


def write_page(path: Path, heading: str, body: Sequence[str]) -> Path:
    """``robustness.html`` (or the mismatch page): self-contained, plotly inlined once."""
    path.write_text(html_report.page(heading, body), encoding="utf-8")
    return path


def model_mismatch(vehicle: VehicleParams, omega: np.ndarray) -> dict[str, np.ndarray]:
    """|P(jw)/P_n(jw) - 1| of two clutch-side speeds against the rigid model the observers
    use, P_n = 1/(J_1 s): the measured disc speed, and the momentum speed
    ((J_c + J_g) w_c + J_w/i^2 i w_w)/J_1 that the observer law measures."""
    a, b = clutch_side_model(vehicle)
    j1 = vehicle.reflected_inertia
    weight = (vehicle.clutch_inertia + vehicle.gearbox_inertia) / j1
    outputs = {"disc": np.array([1.0, 0.0, 0.0, 0.0, 0.0]),
               "momentum": np.array([weight, 0.0, 0.0, 0.0, (1.0 - weight) * vehicle.ratio])}
    out = {}
    for name, row in outputs.items():
        response = np.array([row @ np.linalg.solve(1j * w * np.eye(5) - a, b) for w in omega])
        out[name] = np.abs(response * j1 * 1j * omega - 1.0)
    return out


def design_summary(vehicle: VehicleParams | None = None, bandwidth: float = 5.0,
                   damping: float = 0.7) -> str:
    """The clutch side against the rigid model, and the small-gain margin |Q Delta| of an
    observer of the given bandwidth (rad/s) on each measurement (stable if below 1)."""
    vehicle = vehicle or VehicleParams()
    omega = np.logspace(-1, np.log10(400.0), 3000)
    mismatch = model_mismatch(vehicle, omega)
    q = bandwidth ** 2 / np.abs((1j * omega) ** 2 + 2 * damping * bandwidth * 1j * omega
                                + bandwidth ** 2)
    a, _ = clutch_side_model(vehicle)
    modes = sorted({round(abs(e.imag) / (2 * np.pi), 2) for e in np.linalg.eigvals(a)
                    if abs(e.imag) > 1e-9})
    lines = [f"slipping clutch side: modes {', '.join(f'{m:g}' for m in modes)} Hz"]
    for name, delta in mismatch.items():
        low = omega <= 100.0
        lines.append(f"  {name:<9} |P/P_n - 1| max {delta[low].max():.3g} up to 100 rad/s "
                     f"(at {omega[low][np.argmax(delta[low])]:.1f} rad/s); |Q Delta| max "
                     f"{np.max(q * delta):.3g} with w_o = {bandwidth:g} rad/s")
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="clutch-robustness",
                                     description=__doc__.split("\n")[0])
    parser.add_argument("--runs", type=int, default=200, help="Monte-Carlo launches")
    parser.add_argument("--seed", type=int, default=0, help="seed of the set of cases")
    parser.add_argument("--corners", action="store_true",
                        help="also run the 32 corners of the box (their own table; with "
                             "--mismatch: each mass and inertia error at every corner)")
    parser.add_argument("--controller", action="append", metavar="NAME[=FILE]",
                        help="a controller: default, a preset (paper) or name=parameter "
                             "file on top of the defaults (default: default and paper)")
    add_setting_arguments(parser, files_note="after each controller's own file",
                          sets_note="on top of each case's own values")
    parser.add_argument("--out", default="runs/robustness",
                        help="folder for robustness.md, .csv, .png and .html")
    parser.add_argument("--duration", type=float, default=DURATION,
                        help="seconds simulated per launch (with --mismatch: per first-gear "
                             "launch)")
    parser.add_argument("--mismatch", action="store_true",
                        help="instead of the Monte Carlo, the model-mismatch axis: gear "
                             "belief, mass and inertia beliefs (robustness_mismatch.md, "
                             ".csv, .png)")
    parser.add_argument("--gears", default=",".join(map(str, GEARS)), metavar="G,G,...",
                        help="with --mismatch: the plant gears of the gear-belief table")
    parser.add_argument("--gear-duration", type=float, default=GEAR_DURATION,
                        help="with --mismatch: seconds simulated per gear-belief launch")
    parser.add_argument("--axis", action="append", default=[], metavar="NAME=V1,V2,...",
                        help="instead of the Monte Carlo, the box at each value of a setting "
                             f"(repeatable; one table each): {', '.join(robustness_axes.AXES)}"
                             " (robustness_axes.md, .csv)")
    parser.add_argument("--repeat", type=int, default=1, metavar="N",
                        help="instead of the Monte Carlo (or beside --axis), N repeated "
                             "launches per controller, the plates keeping their heat")
    parser.add_argument("--pause", type=float, default=20.0, metavar="S",
                        help="with --repeat: seconds of cooling between launches")
    parser.add_argument("--repeat-scenario", default=robustness_axes.REPEAT_SCENARIO,
                        help="with --repeat: the scenario launched")
    parser.add_argument("--design", action="store_true",
                        help="print the clutch side against the observers' rigid model "
                             "(mismatch and small-gain margin) and stop")
    return parser


def _fail(message: str) -> int:
    print(f"clutch-robustness: {message}", file=sys.stderr)
    return 2


def check_settings(controllers: Mapping[str, Path | None], extra_files: Sequence[Path],
                   sets: Mapping[str, Mapping[str, Any]]) -> None:
    """Raise ConfigError, before anything runs, if the files or ``--set`` values do not
    make valid parameters for both nodes with every controller."""
    scenario = load_scenario(SCENARIO)
    nominal = Case(0, 0.0, 0.0, 0.0, 0.0, 0.0)
    for path in controllers.values():
        files = [*default_param_files(), *([path] if path else []), *extra_files]
        _node_values(scenario, files, nominal, sets)


def _mismatch_main(options: argparse.Namespace, controllers: Mapping[str, Path | None],
                   extra_files: Sequence[Path], sets: Mapping[str, Mapping[str, Any]],
                   command: str) -> int:
    try:
        gears = [int(g) for g in options.gears.split(",") if g.strip()]
    except ValueError:
        gears = [0]
    if any(g not in GEARS for g in gears) or options.gear_duration <= 0:
        return _fail(f"--gears takes gears of {GEARS[0]}-{GEARS[-1]} (comma separated) and "
                     "--gear-duration a positive number of seconds")
    durations = {mismatch.GEAR_TABLE: options.gear_duration,
                 mismatch.BELIEF_TABLE: options.duration}
    corners = corner_cases() if options.corners else []
    started = wall.perf_counter()
    results = {}
    launches = len(controllers) * mismatch.case_count(gears, corners)
    with progress.bar(total=launches, desc="clutch-robustness", unit="launch") as bar:
        for name, path in controllers.items():
            def runner(cases: Sequence[Any], duration: float, path: Path | None = path
                       ) -> list[Outcome]:
                return run_cases(cases, path, duration=duration, batch=len(cases),
                                 extra_files=extra_files, sets=sets, done=bar.update)
            results[name] = mismatch.run(runner, gears, corners, durations)
    text = mismatch.report(results, durations, command)
    print(text)
    out = Path(options.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "robustness_mismatch.md").write_text(text, encoding="utf-8")
    mismatch.write_csv(out / "robustness_mismatch.csv", results, [n for n, _, _ in BOX])
    mismatch.plot(out / "robustness_mismatch.png", results, ENGINE_SPEED_BOUND)
    write_page(out / "robustness_mismatch.html", "clutch-robustness: model mismatch",
               mismatch.html_body(results, durations, command, html_report.Figures()))
    print(f"written: {out}/robustness_mismatch.md, .csv, .png, .html "
          f"({wall.perf_counter() - started:.0f} s)")
    return 0


def _axes_main(options: argparse.Namespace, controllers: Mapping[str, Path | None],
               extra_files: Sequence[Path], sets: Mapping[str, Mapping[str, Any]],
               command: str) -> int:
    """``--axis`` tables and the ``--repeat`` test (``clutch_sim.robustness_axes``)."""
    if options.repeat < 1 or options.pause < 0:
        return _fail("--repeat must be at least 1 and --pause not negative")
    try:
        axes = [robustness_axes.parse_axis(text) for text in options.axis]
        if options.repeat > 1 and options.repeat_scenario not in \
                robustness_axes.launch_scenarios():
            raise ConfigError(f"--repeat-scenario {options.repeat_scenario!r} is not a "
                              "closed-loop launch scenario")
        files = {name: [*default_param_files(), *([path] if path else []), *extra_files]
                 for name, path in controllers.items()}
        nominal = Case(0, 0.0, 0.0, 0.0, 0.0, 0.0)
        for axis in axes:  # every value a valid setting with every controller
            for value, name in itertools.product(axis.values, files):
                case = robustness_axes.AxisCase(0, axis.name, value, nominal)
                _node_values(load_scenario(case.scenario), files[name], case, sets)
    except ConfigError as exc:
        return _fail(f"configuration error: {exc}")
    box = draw_cases(options.runs, options.seed)
    box += corner_cases(options.runs) if options.corners else []
    started = wall.perf_counter()
    report = ["# clutch-robustness: axes and repeated launches", "", f"    {command}", ""]
    results: dict[str, dict[str, dict[Any, Sequence[Outcome]]]] = {}
    launches = len(controllers) * len(box) * sum(len(a.values) for a in axes)
    with progress.bar(total=launches, desc="clutch-robustness", unit="launch") as bar:
        for axis in axes:
            results[axis.name] = {}
            for name, path in controllers.items():
                def runner(cases: Sequence[Any], duration: float, path: Path | None = path
                           ) -> list[Outcome]:
                    return run_cases(cases, path, duration=duration, extra_files=extra_files,
                                     sets=sets, done=bar.update)

                def vehicle_of(case: Any, name: str = name) -> VehicleParams:
                    plant, _ = _node_values(load_scenario(case.scenario), files[name], case,
                                            sets)
                    return VehicleParams.from_values(plant)
                results[axis.name][name] = robustness_axes.run_axis(
                    runner, axis, box, options.duration, vehicle_of)
    out = Path(options.out)
    out.mkdir(parents=True, exist_ok=True)
    if axes:
        report += robustness_axes.axes_report(results, len(box))
        robustness_axes.write_csv(out / "robustness_axes.csv", results, [n for n, _, _ in BOX])
    if options.repeat > 1:
        rows = robustness_axes.run_repeat(files, options.repeat, options.pause, sets,
                                          options.repeat_scenario)
        report += robustness_axes.repeat_report(rows, options.pause, options.repeat_scenario)
        robustness_axes.write_repeat_csv(out / "robustness_repeat.csv", rows)
    text = "\n".join(report)
    print(text)
    (out / "robustness_axes.md").write_text(text + "\n", encoding="utf-8")
    print(f"written: {out}/robustness_axes.md and the .csv "
          f"({wall.perf_counter() - started:.0f} s)")
    return 0


def main(args: list[str] | None = None) -> int:
    options = build_parser().parse_args(args)
    if options.design:
        print(design_summary())
        return 0
    if options.runs < 1 or options.duration <= LOCK_WITHIN:
        return _fail(f"--runs must be at least 1 and --duration above {LOCK_WITHIN} s")
    try:
        controllers = dict(controller_file(s) for s in (options.controller or CONTROLLERS))
        extra_files = [Path(p) for p in options.params_file]
        sets = parse_sets(options.set)
        check_settings(controllers, extra_files, sets)
    except ConfigError as exc:
        return _fail(f"configuration error: {exc}")
    command = "clutch-robustness " + " ".join(args if args is not None else sys.argv[1:])
    if options.mismatch:
        return _mismatch_main(options, controllers, extra_files, sets, command)
    if options.axis or options.repeat != 1:
        return _axes_main(options, controllers, extra_files, sets, command)
    sets_of_cases = {"Monte Carlo": draw_cases(options.runs, options.seed)}
    if options.corners:
        sets_of_cases["corners"] = corner_cases(options.runs)
    out = Path(options.out)
    out.mkdir(parents=True, exist_ok=True)
    heading = f"clutch-robustness: {options.runs} launches (seed {options.seed})"
    report = [f"# {heading}", ""]
    figures = html_report.Figures()
    page = [f"<p>Standard launch, {options.duration:g} s per launch; every case in "
            "robustness.csv beside this page.</p>"]
    started = wall.perf_counter()
    launches = len(controllers) * sum(len(cases) for cases in sets_of_cases.values())
    with progress.bar(total=launches, desc="clutch-robustness", unit="launch") as bar:
        for title, cases in sets_of_cases.items():
            try:
                results = {name: run_cases(cases, path, duration=options.duration,
                                           extra_files=extra_files, sets=sets,
                                           done=bar.update)
                           for name, path in controllers.items()}
            except ConfigError as exc:
                return _fail(f"configuration error: {exc}")
            table = markdown_table({name: summary(o) for name, o in results.items()})
            print(f"{title} ({len(cases)} launches per controller)\n{table}\n")
            report += [f"## {title} ({len(cases)} launches per controller)", "", table, ""]
            tag = "" if title == "Monte Carlo" else "_corners"
            write_csv(out / f"robustness{tag}.csv", results)
            plot(out / f"robustness{tag}.png", results)
            page += html_section(title, results, figures, tag.strip("_") or "mc")
    (out / "robustness.md").write_text("\n".join(report) + "\n", encoding="utf-8")
    write_page(out / "robustness.html", heading, page)
    print(f"written: {out}/robustness.md, .csv, .png, .html "
          f"({wall.perf_counter() - started:.0f} s)")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
