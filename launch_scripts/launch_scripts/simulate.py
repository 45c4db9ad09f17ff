"""``clutch-sim``: run a scenario offline (no ROS) and print its launch metrics.

Same plant and controller classes as the nodes, same parameter files and scenarios, so its
figures are what a lockstep run over ROS 2 gives for the same inputs.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from clutch_bag.metrics import format_metrics
from clutch_msgs_config.config import ConfigError, default_param_files, scenario_names
from launch_scripts.closed_loop import simulate
from launch_scripts.rig import _parse_sets


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="clutch-sim", description=__doc__.split("\n")[0])
    parser.add_argument("--scenario", default="standard_launch",
                        help=f"name ({', '.join(scenario_names())}) or YAML path")
    parser.add_argument("--duration", type=float, help="seconds of simulated time")
    parser.add_argument("--params-file", action="append", default=[])
    parser.add_argument("--set", action="append", default=[], metavar="NODE:NAME=VALUE",
                        help="e.g. clutch_controller:slip_pid.p=2.0 or clutch_plant:vehicle.gear=2")
    parser.add_argument("--json", action="store_true", help="print the metrics as JSON")
    parser.add_argument("--csv", help="write the trace to this CSV file")
    return parser


def main(args: list[str] | None = None) -> int:
    options = build_parser().parse_args(args)
    try:
        sets = _parse_sets(options.set)
        run = simulate(options.scenario,
                       files=[*default_param_files(), *map(Path, options.params_file)],
                       plant_overrides=sets["clutch_plant"],
                       controller_overrides=sets["clutch_controller"],
                       duration=options.duration)
    except ConfigError as exc:
        print(f"clutch-sim: configuration error: {exc}", file=sys.stderr)
        return 2
    if options.json:
        print(json.dumps(run.metrics.as_dict(), indent=2))
    else:
        print(format_metrics(run.metrics, f"{run.scenario.name} (offline)"))
    if options.csv:
        names = list(run.trace)
        rows = zip(*(run.trace[n] for n in names), strict=True)
        with open(options.csv, "w") as out:
            out.write(",".join(names) + "\n")
            out.writelines(",".join(f"{v:.9g}" for v in row) + "\n" for row in rows)
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
