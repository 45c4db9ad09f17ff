"""Where a lockstep period's time goes, piece by piece, measured.

    python benchmarks/bench_lockstep.py [--quick] [--domain 79]

1. Pieces, in this process, microseconds per call (best of 5 rounds): the plant kernel step
   and the sample it publishes, the controller step, filling the labelled state, rclpy's
   serialization, one publish of each message type of a period with no reader, the state
   with a reliable reader in another process, the state packed and published as bytes (what
   the nodes do, ``clutch_msgs_config.serialized``) against filled and published as a
   message, and one subscription callback of each executor (the message taken and handed
   to Python).
2. The handshake floor: a two-process ping-pong of a state-sized and a command-sized
   Float64MultiArray over DDS (reliable keep_last 1000, the rig's QoS, and best effort for
   the cost of the acknowledgements), EventsExecutor on both sides: the round trip and the
   CPU of one side per round trip.
3. The rig itself (the standard launch in lockstep, start-up excluded): wall time per period
   and each process's CPU per period, two processes and one, with and without the recorder,
   and without the 100 Hz signal topics, to see what those cost. Each case is the best of
   ``--repeats`` runs.
Figures on a machine shared with other jobs vary by 2x between runs; compare rows of one run.
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
import time
from array import array
from pathlib import Path

LIB = Path(sys.prefix) / "lib"
STATE_VALUES = tuple(float(k) + 0.5 for k in range(17))


def _env(domain: int) -> dict[str, str]:
    from clutch_msgs_config.config import dds_environment

    return {**dds_environment(dict(os.environ)), "ROS_DOMAIN_ID": str(domain),
            "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}


def per_call(call, n: int, rounds: int = 5) -> float:
    """Microseconds per ``call()``, the best of ``rounds`` rounds of ``n`` calls."""
    best = float("inf")
    for _ in range(rounds):
        start = time.perf_counter()
        for _ in range(n):
            call()
        best = min(best, (time.perf_counter() - start) / n)
    return best * 1e6


# ---------------------------------------------------------------- 1. pieces
def _multi_array(labels: tuple[str, ...], values: tuple[float, ...]):
    from std_msgs.msg import Float64MultiArray, MultiArrayDimension

    msg = Float64MultiArray()
    msg.layout.dim = [MultiArrayDimension(label=",".join(labels), size=len(labels),
                                          stride=len(labels))]
    msg.data = array("d", values)
    return msg


def pieces(domain: int, n: int) -> list[tuple[str, float]]:
    """(what, us per call) of every piece of a period, in this process."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.experimental import EventsExecutor
    from rclpy.serialization import serialize_message
    from rosgraph_msgs.msg import Clock
    from std_msgs.msg import Bool, Float64, Float64MultiArray

    from clutch_controller.decoupling import DecouplingController, Settings
    from clutch_controller.pid import Gains
    from clutch_msgs_config import interface as itf
    from clutch_msgs_config.config import node_params
    from clutch_msgs_config.serialized import PackedMultiArray
    from clutch_msgs_config.vehicle import VehicleParams
    from clutch_plant.driveline import Driveline

    rows = []
    plant = Driveline.from_values(node_params("clutch_plant"))
    plant.step(0.0, 0.0)
    rows.append(("plant kernel step (4 RK4 substeps, Driveline.step)",
                 per_call(lambda: plant.step(20.0, 10.0), n)))
    rows.append(("plant sample (Driveline.sample)", per_call(plant.sample, n)))
    values = node_params("clutch_controller")
    controller = DecouplingController(
        VehicleParams.from_values(values), Settings.from_values(values),
        Gains.from_values(values, "engine_pid"), Gains.from_values(values, "slip_pid"))
    clock = [0.0]

    def control() -> None:
        clock[0] += 1e-3
        controller.step(clock[0], 100.0, 50.0, 0.0)

    control()
    rows.append(("controller step (DecouplingController.step)", per_call(control, n)))
    state = _multi_array(itf.STATE_LABELS, STATE_VALUES)
    command = _multi_array(itf.COMMAND_LABELS, (1.0, 2.0, 3.0))
    status = _multi_array(itf.CONTROLLER_STATUS_LABELS, STATE_VALUES[:11])
    rows.append(("fill the state's data (array('d', 17 floats))",
                 per_call(lambda: setattr(state, "data", array("d", STATE_VALUES)), n)))
    rows.append(("serialize the state (rclpy.serialization)",
                 per_call(lambda: serialize_message(state), n)))

    os.environ["ROS_DOMAIN_ID"] = str(domain)
    rclpy.init()
    node = rclpy.create_node("bench_lockstep")
    qos = itf.ros_qos(itf.PUBLISH_QOS)
    try:
        for label, msg_type, msg in (("state (17)", Float64MultiArray, state),
                                     ("command (3)", Float64MultiArray, command),
                                     ("controller status (11)", Float64MultiArray, status),
                                     ("/clock", Clock, Clock()),
                                     ("a Float64 signal", Float64, Float64(data=1.0)),
                                     ("a Bool flag", Bool, Bool(data=True))):
            pub = node.create_publisher(msg_type, f"/bench/{msg_type.__name__}_{len(rows)}",
                                        qos)
            rows.append((f"publish {label}, no reader",
                         per_call(lambda pub=pub, msg=msg: pub.publish(msg), n)))
            node.destroy_publisher(pub)
        raw = serialize_message(state)
        pub = node.create_publisher(Float64MultiArray, "/bench/raw", qos)
        rows.append(("publish the state as serialized bytes, no reader",
                     per_call(lambda: pub.publish(raw), n)))
        packer = PackedMultiArray(itf.STATE_LABELS)
        rows.append(("pack the state's bytes (PackedMultiArray.pack)",
                     per_call(lambda: packer.pack(STATE_VALUES), n)))
        rows.append(("pack + publish the state as bytes (the plant's way), no reader",
                     per_call(lambda: pub.publish(packer.pack(STATE_VALUES)), n)))
        rows.append(("fill + publish the state as a message (before), no reader",
                     per_call(lambda: pub.publish(packer.fill(STATE_VALUES)), n)))
        reader = subprocess.Popen([sys.executable, __file__, "--sink", "/bench/raw"],
                                  env=_env(domain), stdout=subprocess.DEVNULL,
                                  stderr=subprocess.DEVNULL)
        try:
            deadline = time.monotonic() + 30
            while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
                time.sleep(0.05)
            time.sleep(0.5)
            # paced a little so the reader keeps up (its acknowledgements are part of it)
            rows.append(("publish the state, reliable reader in another process",
                         per_call(lambda: pub.publish(state), max(n // 10, 200))))
        finally:
            reader.kill()
            reader.wait(timeout=10)
        for label, executor_type in (("EventsExecutor", EventsExecutor),
                                     ("SingleThreadedExecutor", SingleThreadedExecutor)):
            rows.append((f"take + callback, {label} (local publisher)",
                         _callback_cost(node, executor_type, state, n)))
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return rows


def _callback_cost(node, executor_type, msg, n: int) -> float:
    """us per message for the executor to take a state and call a Python callback (the
    publish of each message measured apart and subtracted)."""
    from std_msgs.msg import Float64MultiArray

    from clutch_msgs_config import interface as itf

    got = [0]
    topic = f"/bench/callback_{executor_type.__name__}"
    pub = node.create_publisher(Float64MultiArray, topic, itf.ros_qos(itf.PUBLISH_QOS))
    sub = node.create_subscription(Float64MultiArray, topic,
                                   lambda _m: got.__setitem__(0, got[0] + 1),
                                   itf.ros_qos(itf.CONTROL_QOS))
    executor = executor_type()
    executor.add_node(node)
    try:
        batch = 50  # within the subscription's depth of 100
        best = float("inf")
        for _ in range(5):
            total = 0.0
            for _ in range(max(n // batch // 4, 10)):
                for _ in range(batch):
                    pub.publish(msg)
                start, wanted = time.perf_counter(), got[0] + batch
                while got[0] < wanted:
                    executor.spin_once(timeout_sec=0.1)
                total += time.perf_counter() - start
            best = min(best, total / (max(n // batch // 4, 10) * batch))
        return best * 1e6
    finally:
        executor.remove_node(node)
        executor.shutdown()
        node.destroy_subscription(sub)
        node.destroy_publisher(pub)


def sink(topic: str) -> None:
    """A reliable reader that takes and drops (the other process of a piece)."""
    import rclpy
    from rclpy.experimental import EventsExecutor
    from std_msgs.msg import Float64MultiArray

    from clutch_msgs_config import interface as itf

    rclpy.init()
    node = rclpy.create_node("bench_sink")
    node.create_subscription(Float64MultiArray, topic, lambda _m: None,
                             itf.ros_qos(itf.PUBLISH_QOS))
    executor = EventsExecutor()
    executor.add_node(node)
    executor.spin()  # until the parent kills it


# ---------------------------------------------------------------- 2. handshake floor
def ping_pong(role: str, count: int, reliable: bool) -> None:
    """One side of the ping-pong: 'ping' sends a state-sized message and waits for the
    command-sized answer of 'pong', ``count`` times; prints its figures."""
    import rclpy
    from rclpy.experimental import EventsExecutor
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import Float64MultiArray

    from clutch_msgs_config import interface as itf

    rclpy.init()
    node = rclpy.create_node(f"bench_{role}")
    reliability = ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT
    pub_qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000, reliability=reliability)
    sub_qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=reliability)
    out_topic, in_topic = ("/bench/ping", "/bench/pong") if role == "ping" else (
        "/bench/pong", "/bench/ping")
    pub = node.create_publisher(Float64MultiArray, out_topic, pub_qos)
    if role == "ping":
        msg = _multi_array(itf.STATE_LABELS, STATE_VALUES)
    else:
        msg = _multi_array(itf.COMMAND_LABELS, (1.0, 2.0, 3.0))
    warmup = 200
    seen = [0]
    marks: dict[str, float] = {}

    def on_message(m) -> None:
        if role == "pong":
            pub.publish(msg)
            return
        seen[0] += 1
        if seen[0] == warmup:
            marks["wall"], marks["cpu"] = time.perf_counter(), time.process_time()
        if seen[0] < warmup + count:
            pub.publish(msg)
        else:
            marks["wall_end"], marks["cpu_end"] = time.perf_counter(), time.process_time()

    node.create_subscription(Float64MultiArray, in_topic, on_message, sub_qos)
    executor = EventsExecutor()
    executor.add_node(node)
    deadline = time.monotonic() + 120
    if role == "ping":
        while (pub.get_subscription_count() == 0 or node.count_publishers(in_topic) == 0) \
                and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        time.sleep(0.5)
        pub.publish(msg)
    while "wall_end" not in marks and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)
    if role == "ping" and "wall_end" in marks:
        print(f"{(marks['wall_end'] - marks['wall']) / count * 1e6:.1f} "
              f"{(marks['cpu_end'] - marks['cpu']) / count * 1e6:.1f}", flush=True)
    sys.stdout.flush()
    os._exit(0)


def handshake(domain: int, count: int, reliable: bool) -> tuple[float, float]:
    """(round trip us, ping side's CPU us per round trip)."""
    env = _env(domain)
    flag = [] if reliable else ["--best-effort"]
    pong = subprocess.Popen([sys.executable, __file__, "--pong", *flag], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        out = subprocess.run([sys.executable, __file__, "--ping", str(count), *flag], env=env,
                             capture_output=True, text=True, timeout=180)
        wall, cpu = out.stdout.split()
        return float(wall), float(cpu)
    finally:
        pong.kill()
        pong.wait(timeout=10)


# ---------------------------------------------------------------- 3. the rig
def _cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def rig_run(domain: int, seconds: float, *, one_process: bool, record: bool,
            signals: bool = True, recorder_process: bool = False) -> dict[str, float]:
    """One lockstep run of the standard launch: wall us per period and each process's CPU
    us per period, from the plant's start to its stop time. One process, recorded: the
    recorder a node of that process (``one_process_rig --record``, what ``clutch-rig
    --one-process`` runs), or with ``recorder_process`` a process of its own."""
    from launch_scripts.rig import (
        find_executable,
        plan_rig,
        recorder_priority,
        write_params_file,
    )

    plan = plan_rig("standard_launch", duration=seconds, record=record,
                    one_process=one_process,
                    sets=() if signals else ("clutch_plant:publish_signals=false",))
    nodes = plan.node_parameters()
    env = _env(domain)
    with tempfile.TemporaryDirectory(prefix="bench-lockstep-") as work:
        params = write_params_file(Path(work) / "params.yaml", nodes)
        ros_args = ["--ros-args", "--params-file", str(params)]
        procs: dict[str, subprocess.Popen] = {}

        def start(name: str, command: list[str]) -> None:
            with open(Path(work) / f"{name}.log", "w") as log:
                procs[name] = subprocess.Popen(command, env=env, stdout=log,
                                               stderr=subprocess.STDOUT)

        try:
            in_process = record and one_process and not recorder_process
            if record and not in_process:
                start("recorder", [*find_executable("clutch_bag", "recorder"), "-o",
                                   str(Path(work) / "bag"), *recorder_priority("lockstep"),
                                   "--ros-args", "-p", "use_sim_time:=true"])
            if one_process:
                bag = ["--record", str(Path(work) / "bag")] if in_process else []
                start("plant", [*find_executable("launch_scripts", "one_process_rig"), *bag,
                                *ros_args])
            else:
                start("controller", [*find_executable("clutch_controller", "controller_node"),
                                     *ros_args])
                start("plant", [*find_executable("clutch_plant", "plant_node"), *ros_args])
            log = Path(work) / "plant.log"
            deadline = time.monotonic() + 120
            while "simulation started" not in log.read_text():
                if time.monotonic() > deadline or procs["plant"].poll() is not None:
                    raise RuntimeError(f"the plant did not start: {log.read_text()[-500:]}")
                time.sleep(0.002)
            others = {n: p for n, p in procs.items() if n != "plant"}
            before = {n: _cpu_seconds(p.pid) for n, p in others.items()}
            procs["plant"].wait(timeout=300)
            after = {n: _cpu_seconds(p.pid) for n, p in others.items()}
        finally:
            for proc in procs.values():
                if proc.poll() is None:
                    proc.send_signal(2)
            for proc in procs.values():
                try:
                    proc.wait(timeout=20)
                except subprocess.TimeoutExpired:
                    proc.kill()
        text = log.read_text()
    found = re.search(r"(\d+) periods in ([\d.]+) s wall \([\d.]+x real time, (\d+) us CPU",
                      text)
    if not found:
        raise RuntimeError(f"no run summary in the plant's log: {text[-500:]}")
    periods, wall = int(found.group(1)), float(found.group(2))
    out = {"wall_us": wall / periods * 1e6, "plant_us": float(found.group(3))}
    out.update({f"{n}_us": (after[n] - before[n]) / periods * 1e6 for n in others})
    return out


RIG_CASES = {
    "two processes, recorded": {"one_process": False, "record": True},
    "two processes": {"one_process": False, "record": False},
    "two processes, no signal topics": {"one_process": False, "record": False,
                                        "signals": False},
    "one process, recorded (recorder in the process)": {"one_process": True,
                                                        "record": True},
    "one process, recorder process": {"one_process": True, "record": True,
                                      "recorder_process": True},
    "one process": {"one_process": True, "record": False},
    "one process, no signal topics": {"one_process": True, "record": False,
                                      "signals": False},
}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="fewer calls, shorter runs")
    parser.add_argument("--domain", type=int, default=79, help="ROS_DOMAIN_ID to use")
    parser.add_argument("--repeats", type=int, default=2, help="runs per rig case (best)")
    parser.add_argument("--sink", help=argparse.SUPPRESS)
    parser.add_argument("--ping", type=int, help=argparse.SUPPRESS)
    parser.add_argument("--pong", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--best-effort", action="store_true", help=argparse.SUPPRESS)
    options = parser.parse_args()
    if options.sink:
        sink(options.sink)
        return 0
    if options.ping or options.pong:
        ping_pong("ping" if options.ping else "pong", options.ping or 0,
                  not options.best_effort)
        return 0
    n = 2000 if options.quick else 20000
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores (figures under "
          "other jobs' load are not final)\n\n1. pieces, in one process          us per call")
    for what, us in pieces(options.domain, n):
        print(f"  {what:62s} {us:7.2f}", flush=True)
    count = 2000 if options.quick else 10000
    print("\n2. handshake floor: two-process ping-pong, EventsExecutor   round trip   CPU "
          "of one side")
    for label, reliable in (("reliable keep_last 1000 (the rig's QoS)", True),
                            ("best effort", False)):
        wall, cpu = handshake(options.domain, count, reliable)
        print(f"  {label:56s} {wall:7.1f} us {cpu:7.1f} us", flush=True)
    seconds = 3.0 if options.quick else 5.0
    print(f"\n3. the rig, lockstep standard launch ({seconds:g} s), best of "
          f"{options.repeats}: us per period\n  {'case':44s} {'wall':>7s} {'x real':>7s}"
          f" {'plant CPU':>10s} {'controller':>10s} {'recorder':>9s}")
    for name, case in RIG_CASES.items():
        runs = []
        for _ in range(options.repeats):
            try:
                runs.append(rig_run(options.domain, seconds, **case))
            except (RuntimeError, subprocess.TimeoutExpired) as exc:
                print(f"  {name}: a run failed: {str(exc).splitlines()[0]}", flush=True)
        if not runs:
            continue
        best = min(runs, key=lambda r: r["wall_us"])
        cells = [f"{best.get(k, float('nan')):10.0f}" for k in ("plant_us", "controller_us")]
        recorder = f"{best['recorder_us']:9.0f}" if "recorder_us" in best else f"{'-':>9s}"
        print(f"  {name:44s} {best['wall_us']:7.0f} {1e3 / best['wall_us']:7.2f} "
              f"{' '.join(cells)} {recorder}", flush=True)
    print("  (one process: the controller's CPU is in the plant's column)")
    print(f"\nload average {os.getloadavg()[0]:.2f} at the end")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
