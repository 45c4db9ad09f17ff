"""``clutch-sim``: run a scenario offline (no ROS) and print its launch metrics.

Same plant and controller classes as the nodes, same parameter files and scenarios, so its
figures are what a lockstep run over ROS 2 gives for the same inputs. Every plant parameter
acts as in the node; one that only governs a node's meeting with a live controller over DDS
(``closed_loop.NODE_ONLY``) is accepted with a note on stderr that it changes nothing here.
``--repeat N --pause S`` runs a repeat-restart test (the plates keep their heat).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from clutch_analysis.metrics import format_metrics
from clutch_msgs_config.config import (
    ConfigError,
    add_setting_arguments,
    default_param_files,
    parse_sets,
    scenario_names,
)
from clutch_msgs_config.console import quiet_on_closed_stdout
from clutch_sim.closed_loop import node_only_notes, repeated_launches, simulate

REPEAT_COLUMNS = ("launch", "plate_temperature_start", "plate_temperature_peak", "mu_at_lock",
                  "t_lock", "engine_speed_min", "stalled", "dissipated_energy")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="clutch-sim", description=__doc__.split("\n")[0])
    parser.add_argument("--scenario", default="standard_launch",
                        help=f"name ({', '.join(scenario_names())}) or YAML path")
    parser.add_argument("--duration", type=float, help="seconds of simulated time")
    add_setting_arguments(parser)
    parser.add_argument("--json", action="store_true", help="print the metrics as JSON")
    parser.add_argument("--csv", help="write the trace to this CSV file")
    parser.add_argument("--repeat", type=int, default=1, metavar="N",
                        help="repeat-restart test: N launches, the plates keeping their heat")
    parser.add_argument("--pause", type=float, default=20.0, metavar="S",
                        help="seconds of cooling (clutch open) between repeated launches")
    return parser


def _cell(value) -> str:
    if value is None:
        return "n/a"
    return f"{value:.4g}" if isinstance(value, float) else str(value)


@quiet_on_closed_stdout
def main(args: list[str] | None = None) -> int:
    options = build_parser().parse_args(args)
    if options.repeat < 1 or options.pause < 0:
        print("clutch-sim: --repeat must be at least 1 and --pause not negative",
              file=sys.stderr)
        return 2
    try:
        sets = parse_sets(options.set)
        if options.repeat > 1:
            rows = repeated_launches(
                options.scenario, options.repeat, options.pause,
                files=[*default_param_files(), *map(Path, options.params_file)],
                plant_overrides=sets["clutch_plant"],
                controller_overrides=sets["clutch_controller"], duration=options.duration)
            if options.json:
                print(json.dumps(rows, indent=2))
            else:
                widths = [max(len(c), 8) for c in REPEAT_COLUMNS]
                print("  ".join(f"{c:>{w}}" for c, w in zip(REPEAT_COLUMNS, widths,
                                                           strict=True)))
                for row in rows:
                    print("  ".join(f"{_cell(row[c]):>{w}}" for c, w in zip(
                        REPEAT_COLUMNS, widths, strict=True)))
            return 0
        run = simulate(options.scenario,
                       files=[*default_param_files(), *map(Path, options.params_file)],
                       plant_overrides=sets["clutch_plant"],
                       controller_overrides=sets["clutch_controller"],
                       duration=options.duration)
    except ConfigError as exc:
        print(f"clutch-sim: configuration error: {exc}", file=sys.stderr)
        return 2
    for note in node_only_notes(run.plant_values):
        print(f"clutch-sim: note: {note}", file=sys.stderr)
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
