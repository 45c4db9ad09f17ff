"""The CAN path's cost: export/import rate of a long run (messages per second for
clutch-export to .mf4, .asc and .blf and clutch-import of each back into a bag), and the
bridge's latency and CPU per frame at 1 kHz.

    python benchmarks/bench_can.py [--minutes 10] [--samples 3000] [--json out.json]

Latency: the bridge node in this process on python-can's virtual bus, the benchmark playing
the bench (a sample's two frames every millisecond) and a stand-in controller node that
answers each state at once; bench frames -> /clutch_rig/state, /clutch_rig/command ->
RigCommand frame, and the whole round trip, median and 99th percentile; the bridge reader
thread's CPU per frame. Bench, controller and bridge share one interpreter here, so the
figures include their contention for the GIL (separate processes would only lower them).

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


def bridge_latency(samples: int = 3000, domain: int = 231) -> dict[str, float]:
    """Bench -> state topic, command topic -> frame and round trip (medians and 99th
    percentiles, s) and the bridge reader's CPU per frame (s) over ``samples`` at 1 kHz."""
    import threading
    import uuid

    import can
    import rclpy
    from rclpy.experimental import EventsExecutor
    from rclpy.parameter import Parameter
    from std_msgs.msg import Float64MultiArray, MultiArrayDimension

    from clutch_can.bridge_node import BridgeNode
    from clutch_can.codec import BenchSample, RigCodec
    from clutch_msgs_config import interface as itf

    channel = f"bench-{uuid.uuid4().hex[:8]}"
    bench, codec = can.Bus(interface="virtual", channel=channel), RigCodec()
    contexts = [rclpy.Context(), rclpy.Context()]
    for context in contexts:
        rclpy.init(context=context, domain_id=domain)
    bridge = BridgeNode(context=contexts[0], parameter_overrides=[
        Parameter("can.interface", value="virtual"), Parameter("can.channel", value=channel),
        Parameter("command_timeout", value=0.0)])
    controller = rclpy.create_node("latency_controller", context=contexts[1])
    heard: dict[int, float] = {}
    command = Float64MultiArray()
    command.layout.dim = [MultiArrayDimension(label=",".join(itf.COMMAND_LABELS),
                                              size=len(itf.COMMAND_LABELS),
                                              stride=len(itf.COMMAND_LABELS))]
    publisher = controller.create_publisher(Float64MultiArray, itf.COMMAND_TOPIC,
                                            itf.ros_qos(itf.PUBLISH_QOS))

    def answer(state: Float64MultiArray) -> None:
        seq = state.data[itf.STATE_INDEX["seq"]]
        heard[int(seq)] = time.perf_counter()
        values = [0.0] * len(itf.COMMAND_LABELS)
        values[0], values[1], values[2] = seq, 10.0, 5.0  # seq, engine and clutch torque
        command.data = values
        publisher.publish(command)

    controller.create_subscription(Float64MultiArray, itf.STATE_TOPIC, answer,
                                   itf.ros_qos(itf.CONTROL_QOS))
    stop = threading.Event()

    def spin(node, context) -> None:
        executor = EventsExecutor(context=context)
        executor.add_node(node)
        while not stop.is_set():
            executor.spin_once(timeout_sec=0.01)
        executor.shutdown()

    threads = [threading.Thread(target=spin, args=pair, daemon=True)
               for pair in ((bridge, contexts[0]), (controller, contexts[1]))]
    for thread in threads:
        thread.start()
    try:
        deadline = time.monotonic() + 20.0
        while (bridge.state_pub.get_subscription_count() == 0
               or publisher.get_subscription_count() == 0) and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(0.5)
        up, down, trip, unanswered = [], [], [], 0
        cpu_before = bridge.reader_cpu
        tick = time.perf_counter()
        for k in range(samples):
            sent = time.perf_counter()
            for frame in codec.encode_bench_sample(
                    BenchSample(k, 100.0, 40.0, 3.0, 30.0, 400.0, False, False, False)):
                bench.send(frame)
            answered = None
            while (left := sent + 0.05 - time.perf_counter()) > 0:
                frame = bench.recv(timeout=left)
                if frame is not None and frame.arbitration_id == 0x100 and \
                        codec.decode_command(frame).sample_echo == k % 65536:
                    answered = time.perf_counter()
                    break
            if answered is None or k not in heard:
                unanswered += 1
            else:
                up.append(heard[k] - sent)
                down.append(answered - heard[k])
                trip.append(answered - sent)
            tick += 0.001
            time.sleep(max(0.0, tick - time.perf_counter()))
        cpu, frames = (a - b for a, b in zip(bridge.reader_cpu, cpu_before, strict=True))
    finally:
        stop.set()
        for thread in threads:
            thread.join(2.0)
        bridge.close()
        bridge.destroy_node()
        controller.destroy_node()
        for context in contexts:
            context.shutdown()
        bench.shutdown()
    out = {"samples": samples, "unanswered": unanswered,
           "reader_cpu_per_frame": cpu / max(frames, 1)}
    for name, values in (("bench_to_state", up), ("command_to_frame", down),
                         ("round_trip", trip)):
        out[f"{name}_median"] = float(np.median(values)) if values else float("nan")
        out[f"{name}_p99"] = float(np.percentile(values, 99)) if values else float("nan")
    for name in ("bench_to_state", "command_to_frame", "round_trip"):
        print(f"bridge {name.replace('_', ' ')}: median {out[name + '_median'] * 1e3:.2f} ms, "
              f"p99 {out[name + '_p99'] * 1e3:.2f} ms", flush=True)
    print(f"bridge reader CPU {out['reader_cpu_per_frame'] * 1e6:.0f} us per frame; "
          f"{unanswered} of {samples} samples unanswered within 50 ms", flush=True)
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=10.0, help="plant time of the run")
    parser.add_argument("--samples", type=int, default=3000, help="bridge latency samples")
    parser.add_argument("--json", help="write the figures here")
    options = parser.parse_args(argv)
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores", flush=True)
    figures: dict[str, float] = {}
    if options.samples > 0:
        figures["bridge"] = bridge_latency(options.samples)
    with tempfile.TemporaryDirectory(prefix="bench_can_") as tmp:
        figures.update(measure(options.minutes, Path(tmp)))
    if options.json:
        Path(options.json).write_text(json.dumps(figures, indent=2))
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    raise SystemExit(main())
