"""Export/import rate of a long run: messages per second for clutch-export to .mf4, .asc and
.blf and clutch-import of each back into a bag.

    python benchmarks/bench_can.py [--minutes 10] [--json out.json]

The run is an offline closed-loop simulation (``clutch_sim.closed_loop.simulate``, the
standard launch held on for ``--minutes`` of plant time at 1 kHz) written as a rig bag with
the project's writer: /clutch_rig/state, /clutch_rig/command and /clutch_rig/controller_status,
one message each per sample. Export counts the bag messages it exports (.mf4: all three
topics; .asc/.blf: states and commands, 3.1 frames per sample), import the bag messages it
writes (states and commands). Times are wall time of the export/import functions in this
process (imports of the libraries excluded), on this machine under its present load.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def offline_bag(path: Path, minutes: float) -> int:
    """Write a ``minutes`` long offline run as a bag at ``path``; its message count."""
    from clutch_bag.bag import BagWriter, qos_dict, typestore
    from clutch_msgs_config import interface as itf
    from clutch_msgs_config.config import node_params
    from clutch_msgs_config.serialized import MultiArrayCodec
    from clutch_sim.closed_loop import simulate

    run = simulate(duration=minutes * 60.0)
    trace = run.trace
    n = len(trace["time"])
    trace = {**trace, "seq": np.arange(n, dtype=float)}
    store = typestore()

    def codec(labels):
        t = store.types
        dim = t["std_msgs/msg/MultiArrayDimension"](label=",".join(labels), size=len(labels),
                                                    stride=len(labels))
        msg = t["std_msgs/msg/Float64MultiArray"](
            layout=t["std_msgs/msg/MultiArrayLayout"](dim=[dim], data_offset=0),
            data=np.zeros(len(labels)))
        return MultiArrayCodec.of_sample(bytes(store.serialize_cdr(msg, itf.FLOAT64_MULTI_ARRAY)),
                                         len(labels))

    def table(labels, rename=None):
        rename = rename or {}
        return np.column_stack([np.asarray(trace.get(rename.get(x, x), np.full(n, np.nan)),
                                           float) for x in labels])

    topics = {
        itf.STATE_TOPIC: (itf.STATE_LABELS, table(itf.STATE_LABELS)),
        itf.COMMAND_TOPIC: (itf.COMMAND_LABELS, table(itf.COMMAND_LABELS, {
            "engine_torque": "engine_torque_cmd", "clutch_torque": "clutch_torque_cmd"})),
        itf.CONTROLLER_STATUS_TOPIC: (itf.CONTROLLER_STATUS_LABELS,
                                      table(itf.CONTROLLER_STATUS_LABELS)),
    }
    log_ns = np.round(trace["time"] * 1e9).astype(np.int64)
    with BagWriter(path) as bag:
        bag.add_parameters("clutch_plant", node_params("clutch_plant"))
        bag.add_parameters("clutch_controller", node_params("clutch_controller"))
        packs = {}
        for topic, (labels, rows) in topics.items():
            bag.add_topic(topic, itf.FLOAT64_MULTI_ARRAY, [qos_dict(depth=1000)])
            packs[topic] = (codec(labels), rows)
        for k in range(n):
            for topic, (c, rows) in packs.items():
                bag.write(topic, int(log_ns[k]), c.pack(rows[k].tolist()))
    return n * len(topics)


def measure(minutes: float, folder: Path) -> dict[str, float]:
    import clutch_can.export as export
    import clutch_can.importer as importer
    from clutch_can.codec import RigCodec

    bag = folder / "long_run"
    t = time.perf_counter()
    messages = offline_bag(bag, minutes)
    print(f"bag: {messages:,} messages, {minutes:g} min at 1 kHz, written in "
          f"{time.perf_counter() - t:.1f} s", flush=True)
    RigCodec()   # load the DBC and libraries outside the timing
    out: dict[str, float] = {"minutes": minutes, "bag_messages": messages}
    for suffix in (".mf4", ".asc", ".blf"):
        target = folder / f"long_run{suffix}"
        t = time.perf_counter()
        run = export.read_run(bag)
        if suffix == ".mf4":
            n = export.write_atomically(target, lambda p, r=run: export.write_mf4(r, p))
        else:
            n = export.write_atomically(
                target, lambda p, r=run, s=suffix: export.write_can(r, p, s)).messages
        seconds = time.perf_counter() - t
        out[f"export{suffix}"] = n / seconds
        print(f"export {suffix}: {n:,} messages in {seconds:.1f} s = {n / seconds:,.0f} "
              f"messages/s ({target.stat().st_size / 1e6:.1f} MB)", flush=True)
        t = time.perf_counter()
        imported, counts = importer.run_import(argparse.Namespace(
            log=str(target), dbc=str(RigCodec().dbc.path), output=str(folder / f"in{suffix}"),
            map=None, params=None))
        seconds = time.perf_counter() - t
        n = sum(counts.values())
        out[f"import{suffix}"] = n / seconds
        print(f"import {suffix}: {n:,} messages ({imported.frames:,} "
              f"{'samples' if suffix == '.mf4' else 'frames'}) in {seconds:.1f} s = "
              f"{n / seconds:,.0f} messages/s", flush=True)
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=10.0, help="plant time of the run")
    parser.add_argument("--json", help="write the figures here")
    options = parser.parse_args(argv)
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores", flush=True)
    with tempfile.TemporaryDirectory(prefix="bench_can_") as tmp:
        figures = measure(options.minutes, Path(tmp))
    if options.json:
        Path(options.json).write_text(json.dumps(figures, indent=2))
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    raise SystemExit(main())
