"""``clutch-paper-figures``: regenerate the figures and numbers of docs/paper_reproduction.md.

Runs the paper's scenarios and the sensitivity sweeps offline with the paper's controller
(the ``paper`` preset, config/paper.yaml) and writes PNGs to ``docs/figures`` (or ``--out``)
and the figures' numbers as JSON beside them.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from clutch_analysis import progress
from clutch_analysis.report_plots import plot
from clutch_analysis.run_report import RunReport
from clutch_msgs_config.config import paper_files
from clutch_sim.closed_loop import simulate
from clutch_sim.sweep import parse_axis, sweep, write_outputs


def _as_report(name: str, run) -> RunReport:
    return RunReport(bag=Path(name), truncated=False, problems=[], counts={},
                     metrics=run.metrics, gains={}, changes=[], trace=run.trace)


def _two_plate_figure(out: Path) -> dict:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    trace = simulate("basic_two_plate").trace
    out.mkdir(parents=True, exist_ok=True)
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    top.plot(trace["time"], trace["driver_speed"], label="driver plate")
    top.plot(trace["time"], trace["driven_speed"], label="driven plate")
    top.set_ylabel("speed [rad/s]")
    top.legend()
    top.grid(True, alpha=0.3)
    bottom.plot(trace["time"], trace["driver_plate_torque"], label="K θ_1 (paper's torque)")
    bottom.plot(trace["time"], trace["coupling_torque"] * 1e4, label="coupling torque × 10⁴")
    bottom.set_ylabel("torque [N·m]")
    bottom.set_xlabel("time [s]")
    bottom.legend()
    bottom.grid(True, alpha=0.3)
    top.set_title("Basic two-plate model (paper III / VI.1), reconstructed")
    fig.tight_layout()
    fig.savefig(out / "speeds.png", dpi=100)
    plt.close(fig)
    return {"driver_speed_end": float(trace["driver_speed"][-1]),
            "driven_speed_end": float(trace["driven_speed"][-1]),
            "coupling_torque_end": float(trace["coupling_torque"][-1])}


def main(args: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="clutch-paper-figures", description=__doc__)
    parser.add_argument("--out", default="docs/figures")
    out = Path(parser.parse_args(args).out)
    numbers = {}
    scenarios = (("standard_launch", ["standard_launch"]),
                 ("gamma", ["gamma_2", "gamma_5", "gamma_8"]),
                 ("open_loop", ["open_loop_engage", "open_loop_stall"]))
    sweeps = (("gears", ["vehicle.gear=1,2,3,4,5"], {"duration": 12.0}),
              ("driveshaft_damping", ["vehicle.driveshaft_damping=5,20,50,100,200,500"], {}),
              ("damper_damping", ["vehicle.damper_damping=0.2,1,5,20,50"], {}),
              ("damping_open_loop", ["vehicle.driveshaft_damping=5,20,50,100,200,500"],
               {"scenario": "open_loop_engage"}),
              ("clutch_rate", ["clutch_rate_max=60,80,100,120,150,200,300,500,1000"], {}))
    with progress.bar(total=len(scenarios) + len(sweeps) + 1, desc="clutch-paper-figures",
                      unit="figure") as figures:
        for folder, names in scenarios:
            figures.set_postfix_str(folder)
            runs = {n: simulate(n, files=paper_files()) for n in names}
            numbers[folder] = {n: r.metrics.as_dict() for n, r in runs.items()}
            plot([_as_report(n, r) for n, r in runs.items()], out / folder)
            figures.update(1)
        for folder, specs, kw in sweeps:
            figures.set_postfix_str(folder)
            axes = [parse_axis(s) for s in specs]
            points, metrics = sweep(axes, files=paper_files(), **kw)
            write_outputs(axes, points, metrics, out / folder)
            numbers[folder] = [{**{a.name: p[a] for a in axes}, **m}
                               for p, m in zip(points, metrics, strict=True)]
            figures.update(1)
        numbers["basic_two_plate"] = _two_plate_figure(out / "basic_two_plate")
        figures.update(1)
    (out / "numbers.json").write_text(json.dumps(numbers, indent=1))
    print(f"figures and numbers in {out}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
