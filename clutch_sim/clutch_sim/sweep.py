"""``clutch-sweep``: launch metrics over a list, range or grid of model/controller parameters.

    clutch-sweep --param vehicle.gear=1,2,3,4,5 --duration 8
    clutch-sweep --param vehicle.driveshaft_damping=10:200:8 --param slip_reference.gamma=2,5,8
    clutch-sweep --param vehicle.mass=1000:1600:61 --dask          # local processes
    clutch-sweep ... --dask-scheduler tcp://scheduler:8786         # a Dask cluster

A value list is ``a,b,c``; a range ``start:stop:count`` (inclusive, evenly spaced). Several
``--param`` make a grid (every combination) or, with ``--zip``, run side by side. A name
means what it means in ``clutch-sim --set`` (``config.parse_sets``; docs/offline.md, "One
name, one meaning"): ``vehicle.*`` is the vehicle of both nodes however it is written, another
name goes to the node it carries (``clutch_controller:slip_pid.p``) or, without one, to every
node that has it. ``--params-file`` (repeatable) adds parameter files over the shipped ones;
the axes win over them. Every value is checked against the parameter's range before anything
runs: the files and the scenario are read and checked once (``Scenario.resolver``), each
point then checks its own values with the same rules and refusals.

Runs go in batches through the compiled simulator (``simulate_batch``: each batch one compiled
call, its runs spread over numba's threads); the next batch simulates while the last one is
judged (``batch_launch_metrics``: the ``launch_metrics`` of every run of the batch in one call,
the searches along each run compiled). With ``--dask`` the batches become Dask tasks. Output:
a table on stdout, ``sweep.csv``, one PNG per metric and ``sweep.html`` (the table and interactive
plots, self-contained).
"""

from __future__ import annotations

import argparse
import csv
import itertools
import sys
import time as wall
from collections.abc import Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from clutch_analysis import progress
from clutch_analysis.batch_metrics import batch_launch_metrics
from clutch_msgs_config.config import (
    ConfigError,
    RunResolver,
    Scenario,
    Setting,
    add_setting_arguments,
    collect_settings,
    default_param_files,
    load_scenario,
    place_setting,
)
from clutch_msgs_config.console import quiet_on_closed_stdout
from clutch_msgs_config.interface import CONTROLLER_NODE, PLANT_NODE
from clutch_msgs_config.params import SCHEMAS
from clutch_msgs_config.vehicle import VehicleParams
from clutch_sim.closed_loop import NODE_ONLY, simulate_batch

METRIC_SIGNALS = ("time", "engine_speed", "clutch_speed", "wheel_speed", "clutch_torque",
                  "wheel_torque", "clutch_stuck", "engine_stalled", "slip_rate_at_lock",
                  "plate_temperature")  # what launch_metrics reads: a sweep judges as clutch-sim
PLOTTED = ("t_lock", "engine_speed_min", "dissipated_energy", "lurch", "peak_jerk",
           "judder_amplitude")


class SweepError(ValueError):
    """A sweep that cannot run; the message says which parameter and why."""


@dataclass(frozen=True)
class Axis:
    node: str | None   # the node the axis was written with (None: not named)
    name: str
    values: tuple[Any, ...]

    @property
    def nodes(self) -> tuple[str, ...]:
        """The nodes whose runs the axis changes (``vehicle.*``: both)."""
        return (PLANT_NODE, CONTROLLER_NODE) if self.name.startswith("vehicle.") else \
            place_setting(self.node, self.name)

    @property
    def label(self) -> str:
        return f"--param {self.node}:{self.name}" if self.node else f"--param {self.name}"


MAX_AXIS_VALUES = 1_000_000  # values of one --param axis (each is at least one launch)


def _convert(name: str, text: str) -> Any:
    kinds = {s.name: s.kind for specs in SCHEMAS.values() for s in specs}
    kind = kinds.get(name)
    if kind is None:
        raise SweepError(f"unknown parameter {name!r}")
    try:
        if kind is bool:
            return text.strip().lower() in ("1", "true", "yes")
        if kind is int:
            return int(float(text))
        if kind is float:
            return float(text)
        return text.strip()
    except (ValueError, OverflowError):
        raise SweepError(f"{name}: {text!r} is not {'an' if kind is int else 'a'} "
                         f"{kind.__name__}") from None


def parse_axis(spec: str) -> Axis:
    """``[node:]name=a,b,c`` or ``[node:]name=start:stop:count``."""
    left, eq, right = spec.partition("=")
    if not eq or not right.strip():
        raise SweepError(f"--param {spec!r}: expected NAME=LIST or NAME=START:STOP:COUNT")
    node, colon, name = left.partition(":")
    node = node.strip() if colon else None
    name = (name if colon else left).strip()
    try:
        place_setting(node, name)  # the placement clutch-sim --set gives it
    except ConfigError as exc:
        raise SweepError(f"--param {spec!r}: {exc}") from None
    parts = right.split(":")
    if len(parts) == 3 and "," not in right:
        start, stop, count = (_convert(name, parts[0]), _convert(name, parts[1]), parts[2])
        try:
            n = int(count)
        except ValueError:
            raise SweepError(f"{name}: count {count!r} is not a whole number") from None
        if n < 1:
            raise SweepError(f"{name}: empty range ({n} values)")
        if n > MAX_AXIS_VALUES:
            raise SweepError(f"{name}: {n} values; an axis takes at most {MAX_AXIS_VALUES}")
        values = tuple(np.linspace(float(start), float(stop), n).tolist())
        if isinstance(start, int):
            values = tuple(sorted({int(round(v)) for v in values}))
    else:
        values = tuple(_convert(name, v) for v in right.split(",") if v.strip())
    if not values:
        raise SweepError(f"{name}: empty list of values")
    return Axis(node, name, values)


def expand(axes: Sequence[Axis], *, zipped: bool = False) -> list[dict[Axis, Any]]:
    """One dict {axis: value} per run."""
    if zipped:
        lengths = {len(a.values) for a in axes}
        if len(lengths) > 1:
            raise SweepError("--zip needs the same number of values on every --param")
        return [dict(zip(axes, combo, strict=True))
                for combo in zip(*(a.values for a in axes), strict=True)]
    return [dict(zip(axes, combo, strict=True))
            for combo in itertools.product(*(a.values for a in axes))]


def _run_values(resolver: RunResolver, point: Mapping[Axis, Any]):
    """Both nodes' values of one point: the axes are the run's own settings, as
    ``clutch-sim --set`` items are (``config.collect_settings``, ``Scenario.resolve``); the
    files and the scenario were read and checked once (``Scenario.resolver``)."""
    try:
        sets = collect_settings(Setting(a.node, a.name, v, f"{a.label}={v}")
                                for a, v in point.items())
        values = resolver.resolve_collected(sets)
    except ConfigError as exc:
        label = ", ".join(f"{a.name}={v}" for a, v in point.items())
        raise SweepError(f"{label}: {exc}") from None
    return values[PLANT_NODE], values[CONTROLLER_NODE]


def simulate_chunk(plant_values: list[dict], controller_values: list[dict], duration: float,
                   open_loop: Mapping[str, float] | None) -> dict[str, np.ndarray]:
    """The traces ``launch_metrics`` reads of one batch (one compiled, threaded call)."""
    return simulate_batch(plant_values, None if open_loop else controller_values, duration,
                          open_loop=open_loop, signals=METRIC_SIGNALS)


def chunk_metrics(plant_values: list[dict], controller_values: list[dict],
                  traces: Mapping[str, np.ndarray]) -> list[dict[str, Any]]:
    """``launch_metrics`` of every run of a simulated batch, as clutch-sim judges a run (one
    ``batch_launch_metrics`` call: the same numbers)."""
    metrics = batch_launch_metrics(traces, [VehicleParams.from_values(pv) for pv in plant_values],
                                   [float(cv["engine_speed_min"]) for cv in controller_values])
    return [m.as_dict() for m in metrics]


def run_chunk(plant_values: list[dict], controller_values: list[dict], duration: float,
              open_loop: Mapping[str, float] | None) -> list[dict[str, Any]]:
    """Simulate one batch and return the metrics of each run (picklable for Dask)."""
    return chunk_metrics(plant_values, controller_values,
                         simulate_chunk(plant_values, controller_values, duration, open_loop))


def run_chunks(jobs: Sequence[tuple[list[dict], list[dict]]], duration: float,
               open_loop: Mapping[str, float] | None, done=None) -> list[list[dict[str, Any]]]:
    """``run_chunk`` of every job, pipelined: the compiled simulation (threads, without the
    GIL) of the next batch runs while this thread judges the previous one. ``done(n)`` is
    called after each batch with its number of runs."""
    results: list[list[dict[str, Any]]] = []
    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="clutch-sweep") as pool:
        pending = pool.submit(simulate_chunk, *jobs[0], duration, open_loop) if jobs else None
        for k, (plants, controllers) in enumerate(jobs):
            traces = pending.result()
            pending = (pool.submit(simulate_chunk, *jobs[k + 1], duration, open_loop)
                       if k + 1 < len(jobs) else None)
            results.append(chunk_metrics(plants, controllers, traces))
            if done is not None:
                done(len(plants))
    return results


def _group_key(pv: Mapping[str, Any], cv: Mapping[str, Any]) -> tuple:
    """Runs of one batch must share what the batch cannot vary: the control rate and the
    integration step (everything else, the anti-windup strategies and the control law too,
    is a per-rig column)."""
    return (pv["control_rate"], pv["integration_step"])


def sweep(axes: Sequence[Axis], *, scenario: str | Scenario = "standard_launch",
          duration: float | None = None, zipped: bool = False, batch: int = 250,
          files=None, dask: bool = False, dask_scheduler: str | None = None
          ) -> tuple[list[dict[Axis, Any]], list[dict[str, Any]]]:
    """Run every point; returns the points and their metrics, in the same order."""
    scenario = load_scenario(scenario) if isinstance(scenario, str) else scenario
    if scenario.model != "driveline":
        raise SweepError(f"scenario {scenario.name}: the sweep runs the driveline model only")
    files = files if files is not None else default_param_files()
    duration = duration if duration is not None else scenario.duration
    points = expand(axes, zipped=zipped)
    resolver = scenario.resolver(files)  # a refusal is raised by each point, with its label
    values = [_run_values(resolver, p) for p in points]
    groups: dict[tuple, list[int]] = {}
    for i, (pv, cv) in enumerate(values):
        groups.setdefault(_group_key(pv, cv), []).append(i)
    chunks = [idx[k:k + batch] for idx in groups.values() for k in range(0, len(idx), batch)]
    jobs = [([values[i][0] for i in c], [values[i][1] for i in c]) for c in chunks]
    with progress.bar(total=len(points), desc="clutch-sweep", unit="run") as runs_done:
        if dask or dask_scheduler:
            import dask as dask_module

            tasks = [dask_module.delayed(run_chunk)(p, c, duration, scenario.open_loop)
                     for p, c in jobs]
            if dask_scheduler:
                from distributed import Client, as_completed

                with Client(dask_scheduler) as client:
                    futures = client.compute(tasks)
                    for future in as_completed(futures):
                        runs_done.update(len(future.result()))
                    results = [f.result() for f in futures]
            else:
                with progress.dask_tasks(runs_done, "run_chunk"):
                    results = dask_module.compute(*tasks, scheduler="processes")
        else:
            results = run_chunks(jobs, duration, scenario.open_loop, runs_done.update)
    metrics: list[dict[str, Any]] = [{} for _ in points]
    for chunk, result in zip(chunks, results, strict=True):
        for i, m in zip(chunk, result, strict=True):
            metrics[i] = m
    return points, metrics


def write_outputs(axes: Sequence[Axis], points, metrics, out_dir: Path) -> list[Path]:
    out_dir.mkdir(parents=True, exist_ok=True)
    keys = list(metrics[0])
    with open(out_dir / "sweep.csv", "w", newline="") as stream:
        writer = csv.writer(stream)
        writer.writerow([a.name for a in axes] + keys)
        for point, m in zip(points, metrics, strict=True):
            writer.writerow([point[a] for a in axes] + [m[k] for k in keys])
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from clutch_analysis.html_report import flat_range

    figures = []
    x_axis = axes[0]
    others = axes[1:]
    for key in PLOTTED:
        fig, ax = plt.subplots(figsize=(7, 4))
        series: dict[tuple, list[tuple[Any, Any]]] = {}
        for point, m in zip(points, metrics, strict=True):
            tag = tuple((a.name, point[a]) for a in others)
            series.setdefault(tag, []).append((point[x_axis], m[key]))
        for tag, rows in series.items():
            xs = [r[0] for r in rows]
            ys = [np.nan if r[1] is None else r[1] for r in rows]
            label = ", ".join(f"{n}={v:g}" if isinstance(v, float) else f"{n}={v}"
                              for n, v in tag) or None
            ax.plot(xs, ys, "o-", label=label, ms=4)
        span = flat_range([np.nan if m[key] is None else m[key] for m in metrics])
        if span is not None:  # a round-off spread: its value on a readable range
            ax.set_ylim(*span)
        ax.set_xlabel(x_axis.name)
        ax.set_ylabel(key)
        ax.grid(True, alpha=0.3)
        if others:
            ax.legend(fontsize=8)
        ax.set_title(f"{key} vs {x_axis.name}")
        fig.tight_layout()
        path = out_dir / f"{key}.png"
        fig.savefig(path, dpi=100)
        plt.close(fig)
        figures.append(path)
    return figures


def _cell(value: Any) -> str:
    if value is None:
        return "n/a"
    return f"{value:.4g}" if isinstance(value, float) else str(value)


def format_table(axes: Sequence[Axis], points, metrics) -> str:
    cols = ["t_lock", "engine_speed_min", "stalled", "lurch", "dissipated_energy"]
    head = [a.name for a in axes] + cols
    lines = ["  ".join(f"{h:>16}" for h in head)]
    for point, m in zip(points, metrics, strict=True):
        cells = [point[a] for a in axes] + [m[c] for c in cols]
        lines.append("  ".join(f"{_cell(v):>16}" for v in cells))
    return "\n".join(lines)


@quiet_on_closed_stdout
def main(args: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="clutch-sweep", description=__doc__.split("\n")[0])
    parser.add_argument("--param", action="append", required=True,
                        metavar="[NODE:]NAME=VALUES",
                        help="an axis; a name means what it means in clutch-sim --set: vehicle.* "
                        "is one value for both nodes however written (docs/offline.md, \"One "
                        "name, one meaning\")")
    add_setting_arguments(parser, sets=False, files_note="the axes win over them")
    parser.add_argument("--scenario", default="standard_launch")
    parser.add_argument("--duration", type=float)
    parser.add_argument("--zip", action="store_true", help="pair the value lists, no grid")
    parser.add_argument("--batch", type=int, default=250, help="runs per vectorised batch")
    parser.add_argument("--out", default="runs/sweep", help="folder for sweep.csv and plots")
    parser.add_argument("--dask", action="store_true", help="batches as Dask tasks, local "
                        "processes")
    parser.add_argument("--dask-scheduler", help="address of a Dask distributed scheduler")
    options = parser.parse_args(args)
    try:
        axes = [parse_axis(p) for p in options.param]
        for axis in axes:
            if PLANT_NODE in axis.nodes and axis.name in NODE_ONLY:
                print(f"clutch-sweep: note: {PLANT_NODE}:{axis.name} does not change an "
                      f"offline run: {NODE_ONLY[axis.name]}", file=sys.stderr)
        start = wall.perf_counter()
        points, metrics = sweep(axes, scenario=options.scenario, duration=options.duration,
                                zipped=options.zip, batch=max(1, options.batch),
                                files=[*default_param_files(), *map(Path, options.params_file)],
                                dask=options.dask, dask_scheduler=options.dask_scheduler)
        elapsed = wall.perf_counter() - start
    except (SweepError, ConfigError) as exc:
        print(f"clutch-sweep: {exc}", file=sys.stderr)
        return 2
    print(format_table(axes, points, metrics))
    from clutch_analysis import html_report
    from clutch_analysis.forked import InChild

    try:
        Path(options.out).mkdir(parents=True, exist_ok=True)
        drawn = InChild(write_outputs, axes, points, metrics, Path(options.out))  # beside
        page = html_report.write_sweep([a.name for a in axes],  # the page
                                       [{a.name: p[a] for a in axes} for p in points],
                                       metrics, Path(options.out) / "sweep.html",
                                       plotted=PLOTTED)
        figures = drawn.result()
    except OSError as exc:
        print(f"clutch-sweep: outputs not written: {exc.filename or options.out}: "
              f"{exc.strerror or exc}; the table above is complete", file=sys.stderr)
        return 1
    print(f"\n{len(points)} runs in {elapsed:.1f} s; {Path(options.out) / 'sweep.csv'}, "
          f"{len(figures)} plots, {page}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
