"""Commands as a user types them, end to end, beside the piece of them ``make bench`` measures.

``sweep_command``: ``clutch-sweep --param vehicle.mass=1000:1600:N --duration 3`` through its
console script (parameters, compiled simulation, metrics of every run, table, CSV, plots, HTML
page), timed by difference: a long sweep minus a short one cancels the start-up (imports,
numba's cache, matplotlib and plotly set-up), leaving what each further run costs. Beside it,
in the same minute, the simulation alone of the same runs in this process (``simulate_chunk``
in batches of 250, as the sweep batches them).

    python benchmarks/bench_commands.py [--quick]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

LIB = Path(sys.prefix) / "lib"
SWEEP_DURATION = 3.0  # s simulated per launch
SWEEP_BATCH = 250     # runs per compiled batch, the sweep's default


def _sweep_wall(runs: int, out: Path) -> float:
    """Wall seconds of one ``clutch-sweep`` of ``runs`` standard launches over the mass."""
    command = [str(LIB / "clutch_sim" / "clutch-sweep"), "--param",
               f"vehicle.mass=1000:1600:{runs}", "--duration", f"{SWEEP_DURATION:g}",
               "--out", str(out)]
    start = time.perf_counter()
    done = subprocess.run(command, capture_output=True, text=True, timeout=1800)
    wall = time.perf_counter() - start
    if done.returncode or f"{runs} runs in" not in done.stdout:
        raise RuntimeError(done.stdout[-1000:] + done.stderr[-1000:])
    return wall


def _simulation_wall(runs: int) -> float:
    """Wall seconds of the compiled simulation alone of the same ``runs`` launches."""
    from clutch_msgs_config.config import node_params
    from clutch_sim.sweep import simulate_chunk

    masses = [1000.0 + 600.0 * k / max(runs - 1, 1) for k in range(runs)]
    plants = [node_params("clutch_plant", None, {"vehicle.mass": m}) for m in masses]
    controllers = [node_params("clutch_controller", None, {"vehicle.mass": m})
                   for m in masses]
    simulate_chunk(plants[:4], controllers[:4], 0.1, None)  # compile (or load) outside
    start = time.perf_counter()
    for k in range(0, runs, SWEEP_BATCH):
        simulate_chunk(plants[k:k + SWEEP_BATCH], controllers[k:k + SWEEP_BATCH],
                       SWEEP_DURATION, None)
    return time.perf_counter() - start


def sweep_command(quick: bool = False) -> dict[str, float]:
    """``clutch-sweep`` end to end in simulated s per wall s (``end_to_end``: long sweep
    minus short sweep, metrics and outputs included) and the simulation alone of the same
    runs measured in the same minute (``simulation_only``), their ratio (``share``, 1 = the
    command costs nothing beyond its simulation), the runs of the long and the short sweep
    and the load average at start and end (``load_start``, ``load_end``)."""
    long_runs, short_runs = (300, 50) if quick else (1000, 100)
    load_start = os.getloadavg()[0]
    with tempfile.TemporaryDirectory(prefix="bench-sweep-") as work:
        _sweep_wall(10, Path(work) / "warm")  # numba's cache and the imports, once
        short = _sweep_wall(short_runs, Path(work) / "short")
        long = _sweep_wall(long_runs, Path(work) / "long")
    simulation = _simulation_wall(long_runs - short_runs)
    extra = (long_runs - short_runs) * SWEEP_DURATION
    end_to_end = extra / (long - short) if long > short else float("nan")
    simulation_only = extra / simulation
    return {"end_to_end": end_to_end, "simulation_only": simulation_only,
            "share": end_to_end / simulation_only, "long_runs": long_runs,
            "short_runs": short_runs, "load_start": load_start,
            "load_end": os.getloadavg()[0]}


def main(args: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="300 minus 50 runs, not 1000 - 100")
    options = parser.parse_args(args)
    figures = sweep_command(options.quick)
    print(json.dumps(figures, indent=1))
    print(f"clutch-sweep end to end {figures['end_to_end']:.0f} sim-s/s, simulation alone "
          f"{figures['simulation_only']:.0f} sim-s/s ({figures['share']:.0%}), load average "
          f"{figures['load_start']:.2f}..{figures['load_end']:.2f} on {os.cpu_count()} cores")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
