"""The Foxglove live view against load: the share of the plant's 1 kHz states a client gets,
and the drops the bridge counts, with 0, 1, 2 and 4 busy loops beside the rig.

    python benchmarks/bench_foxglove.py [--seconds 8] [--loads 0,1,2,4] [--domain-id 77]
                                        [--channels layout|state]

Starts the plant and the controller (realtime, 1 kHz) and ``clutch-foxglove`` on a free port.
For each load it starts that many busy loops (``while True: pass``, one process each, ended
by their PIDs), connects one Foxglove WebSocket client, subscribes to the channels the layout
shows (``--channels state``: the state alone), and counts the states that reach the client
over ``--seconds`` by their ``seq``: delivered share = received / (last seq - first seq + 1).
It also prints the bridge's CPU (user + system from /proc, % of one core) and the drops the
bridge reported on ``/diagnostics``-style status messages to the client. Prints the figures;
asserts nothing (they depend on the machine and what else runs on it).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import signal
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path

LIB = Path(sys.prefix) / "lib"
MESSAGE_DATA = 0x01      # binary opcode: subscription id u32, log time u64, CDR payload


def cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def state_seq(cdr: bytes) -> int:
    """``data[0]`` (the plant's seq) of a CDR-encoded std_msgs/Float64MultiArray."""
    at = 4                                        # encapsulation header
    (dims,) = struct.unpack_from("<I", cdr, at)
    at += 4
    for _ in range(dims):                         # label (string), size, stride
        (length,) = struct.unpack_from("<I", cdr, at)
        at = (at + 4 + length + 3) // 4 * 4 + 8
    at += 4 + 4                                   # data_offset, data length
    at = 4 + (at - 4 + 7) // 8 * 8                # float64 alignment (from the CDR body)
    return int(struct.unpack_from("<d", cdr, at)[0])


def layout_topics() -> set[str]:
    """The topics the shipped layout's panels read."""
    from clutch_foxglove import layout

    data = json.loads(layout.LAYOUT_FILE.read_text(encoding="utf-8"))
    paths = [p["value"] for c in data["configById"].values() for p in c.get("paths", [])]
    paths += [c["path"] for c in data["configById"].values() if "path" in c]
    return {p.split(".")[0] for p in paths} | {"/diagnostics"}


def measure(url: str, topics: set[str] | None, seconds: float) -> dict[str, float]:
    """One client for ``seconds``: states received, their seq span, drops the bridge said."""
    from websockets.sync.client import connect

    from clutch_msgs_config import interface as itf

    with connect(url, subprotocols=["foxglove.sdk.v1"], max_size=None, open_timeout=30,
                 close_timeout=2) as ws:
        channels: dict[str, int] = {}
        until = time.monotonic() + 30.0   # the state's channel, then 2 s for the rest
        while time.monotonic() < until:
            if itf.STATE_TOPIC in channels:
                until = min(until, time.monotonic() + 2.0)
            try:
                frame = ws.recv(timeout=0.5)
            except TimeoutError:
                continue
            if isinstance(frame, str) and json.loads(frame)["op"] == "advertise":
                channels.update({c["topic"]: c["id"] for c in json.loads(frame)["channels"]})
        wanted = [t for t in channels if topics is None or t in topics] or [itf.STATE_TOPIC]
        subs = {i: channels[t] for i, t in enumerate(wanted)}
        state_sub = next(i for i, t in enumerate(wanted) if t == itf.STATE_TOPIC)
        ws.send(json.dumps({"op": "subscribe", "subscriptions": [
            {"id": i, "channelId": c} for i, c in subs.items()]}))
        seqs: list[int] = []
        said: list[int] = []
        frames = 0
        start = time.monotonic()
        while time.monotonic() - start < seconds:
            frame = ws.recv(timeout=5)
            if isinstance(frame, bytes):
                frames += 1
                if frame[0] == MESSAGE_DATA and struct.unpack_from("<I", frame, 1)[0] == \
                        state_sub:
                    seqs.append(state_seq(frame[13:]))
                continue
            message = json.loads(frame)
            dropped = re.search(r"(\d+) of \d+ /clutch_rig/state samples lost",
                                message.get("message", ""))
            if message["op"] == "status" and dropped:
                said.append(int(dropped[1]))
        elapsed = time.monotonic() - start
        ws.send(json.dumps({"op": "unsubscribe", "subscriptionIds": list(subs)}))
    span = (max(seqs) - min(seqs) + 1) if seqs else 0
    return {"channels": len(subs), "frames_per_s": frames / elapsed, "states": len(seqs),
            "span": span, "share": len(seqs) / span if span else 0.0,
            "bridge_said": float(said[-1]) if said else float("nan")}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seconds", type=float, default=8.0)
    parser.add_argument("--loads", default="0,1,2,4")
    parser.add_argument("--domain-id", type=int, default=77)
    parser.add_argument("--channels", choices=("layout", "state"), default="layout")
    options = parser.parse_args()

    env = {**os.environ, "ROS_DOMAIN_ID": str(options.domain_id),
           "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
    logs = Path(tempfile.mkdtemp(prefix="bench-foxglove-"))
    names = {"plant": LIB / "clutch_plant" / "plant_node",
             "controller": LIB / "clutch_controller" / "controller_node",
             "bridge": LIB / "clutch_foxglove" / "foxglove_node"}
    procs: dict[str, subprocess.Popen] = {}
    for name, exe in names.items():
        extra = ["--ros-args", "-p", "port:=0"] if name == "bridge" else []
        procs[name] = subprocess.Popen([str(exe), *extra], env=env,
                                       stdout=open(logs / f"{name}.log", "w"),  # noqa: SIM115
                                       stderr=subprocess.STDOUT)
    loops: list[subprocess.Popen] = []
    rows = []
    try:
        deadline = time.monotonic() + 60
        url = None
        while url is None and time.monotonic() < deadline:
            found = re.search(r"serving (ws://[\d.]+:\d+)", (logs / "bridge.log").read_text())
            url = found.group(1) if found else None
            time.sleep(0.2)
        if url is None:
            print("bridge did not start:", (logs / "bridge.log").read_text(), file=sys.stderr)
            return 1
        time.sleep(3.0)  # the rig settles (numba kernels loaded, discovery done)
        topics = layout_topics() if options.channels == "layout" else {"/clutch_rig/state"}
        for load in (int(n) for n in options.loads.split(",")):
            while len(loops) < load:
                loops.append(subprocess.Popen([sys.executable, "-c", "while True: pass"]))
            while len(loops) > load:
                loops.pop().kill()
            time.sleep(1.0)
            cpu0, t0 = cpu_seconds(procs["bridge"].pid), time.monotonic()
            row = measure(url, topics, options.seconds)
            row["bridge_cpu"] = 100 * (cpu_seconds(procs["bridge"].pid) - cpu0) / (
                time.monotonic() - t0)
            row["load"] = load
            row["loadavg"] = os.getloadavg()[0]
            rows.append(row)
    finally:
        for loop in loops:
            loop.kill()
            loop.wait()
        for p in procs.values():
            p.send_signal(signal.SIGINT)
        for p in procs.values():
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
    print(f"delivered share of the 1 kHz state over {options.seconds:g} s per load, "
          f"{options.channels} channels, {os.cpu_count()} cores")
    print(f"{'busy loops':>10}{'loadavg':>9}{'channels':>9}{'frames/s':>10}{'states':>8}"
          f"{'seq span':>9}{'share':>8}{'bridge said':>12}{'bridge CPU %':>13}")
    for r in rows:
        print(f"{r['load']:>10}{r['loadavg']:>9.1f}{r['channels']:>9}{r['frames_per_s']:>10,.0f}"
              f"{r['states']:>8}{r['span']:>9}{r['share']:>8.1%}{r['bridge_said']:>12.0f}"
              f"{r['bridge_cpu']:>13.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
