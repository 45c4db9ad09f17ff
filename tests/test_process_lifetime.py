"""Every process a launcher starts ends with it (clutch_msgs_config.lifetime, clutch-rig), a
node ends within 1 s of SIGINT under load at real-time priority, and the suite's
``no_leftover_processes`` fixture catches a leaked process. Real processes throughout; each
is ended by PID in a ``finally``."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
from conftest import ROOT, descendants

from clutch_bag.bag import read_bag
from clutch_msgs_config import interface as itf
from clutch_msgs_config.lifetime import PARENT_ENV


def _alive(pid: int) -> bool:
    """Running (a zombie has ended: only its exit status is left)."""
    try:
        with open(f"/proc/{pid}/stat") as stat:
            return stat.read().rsplit(")", 1)[1].split()[0] not in "ZX"
    except OSError:
        return False


def _wait_gone(pids, timeout: float) -> dict[int, float]:
    """Seconds each of ``pids`` took to end (missing: still running after ``timeout``)."""
    start, ended = time.monotonic(), {}
    while len(ended) < len(pids) and time.monotonic() - start < timeout:
        for pid in pids:
            if pid not in ended and not _alive(pid):
                ended[pid] = time.monotonic() - start
        time.sleep(0.005)
    return ended


def _kill(pids) -> None:
    for pid in pids:
        if _alive(pid):
            os.kill(pid, signal.SIGKILL)


def _fifo_permitted() -> bool:
    probe = subprocess.run([sys.executable, "-c", "import os; os.sched_setscheduler(0, "
                            "os.SCHED_FIFO, os.sched_param(80))"], capture_output=True)
    return probe.returncode == 0


def _wait_for(condition, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < deadline, what
        time.sleep(0.05)


def _name(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")[1].decode()
    except (OSError, IndexError):
        return "?"


@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_killed_rig_leaves_no_process_and_a_readable_bag(procs, tmp_path, mode):
    """kill -9 of clutch-rig mid-run: its plant, controller, recorder and report worker end
    within a few seconds, and the bag is closed (metadata.yaml written) and reads."""
    if mode == "realtime" and not _fifo_permitted():
        pytest.skip("SCHED_FIFO not permitted here: the lockstep case is the test")
    runs = tmp_path / "runs"
    rig = subprocess.Popen([*procs.command("launch_scripts", "clutch-rig"), "--runs-dir",
                            str(runs), "--domain-id", str(procs.domain), "--mode", mode,
                            "--duration", "60"], env=procs.env, stdout=subprocess.DEVNULL,
                           stderr=subprocess.DEVNULL)
    children: list[int] = []
    try:
        def running() -> bool:
            logs = list(runs.glob("*/plant.log"))
            return bool(logs) and "simulation started" in logs[0].read_text(errors="replace")

        _wait_for(running, 90, "the rig's plant did not start")
        time.sleep(0.5)  # samples in the bag
        children = [pid for pid, _ in descendants(rig.pid)]
        names = {_name(pid).rsplit("/", 1)[-1] for pid in children}
        assert {"plant_node", "controller_node", "recorder", "-m"} <= names, names
        if mode == "realtime":
            plant = next(p for p in children if _name(p).endswith("plant_node"))
            assert os.sched_getscheduler(plant) == os.SCHED_FIFO
        rig.kill()
        rig.wait()
        ended = _wait_gone(children, 10.0)
        left = {pid: _name(pid) for pid in children if pid not in ended}
        assert not left, f"still running 10 s after the rig's SIGKILL: {left}"
        print({_name(p).rsplit("/", 1)[-1]: round(t, 2) for p, t in ended.items()})
        bag_dir = next(runs.glob("*/bag"))
        assert (bag_dir / "metadata.yaml").is_file(), "the recorder did not close its bag"
        bag = read_bag(bag_dir, topics=[itf.STATE_TOPIC])
        assert not bag.truncated and bag.counts.get(itf.STATE_TOPIC, 0) > 0, bag.problems
    finally:
        if rig.poll() is None:
            rig.kill()
            rig.wait()
        _kill(children)


def _hogs(fifo: bool, seconds: float) -> list[subprocess.Popen]:
    """One busy loop per CPU for ``seconds``: at SCHED_FIFO 80 (the nodes' priority) spinning
    90 % of each 10 ms, as orphaned real-time nodes did, or at normal priority all the time."""
    code = textwrap.dedent(f"""
        import os, sys, time
        os.sched_setaffinity(0, {{int(sys.argv[1])}})
        if {fifo}:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(80))
        end = time.monotonic() + {seconds}
        while time.monotonic() < end:
            spin = time.monotonic() + 0.009
            while time.monotonic() < spin:
                pass
            if {fifo}:
                time.sleep(0.001)
    """)
    return [subprocess.Popen([sys.executable, "-c", code, str(cpu)])
            for cpu in sorted(os.sched_getaffinity(0))]


def test_node_ends_within_1s_of_sigint_under_load(procs):
    """A realtime plant (SCHED_FIFO 80 where permitted) whose controller died (kill -9: its
    reader never acknowledges), with a busy loop on every CPU: SIGINT ends it within 1 s."""
    fifo = _fifo_permitted()
    rt = ["-p", "process.sched_priority:=80"] if fifo else []
    plant = procs.start("plant", "clutch_plant", "plant_node", "--ros-args", "-p",
                        "wait_for_subscribers:=1", *rt)
    controller = procs.start("controller", "clutch_controller", "controller_node",
                             "--ros-args", *rt)
    hogs: list[subprocess.Popen] = []
    try:
        assert procs.wait_for_log("plant", "simulation started", 90), procs.log("plant")
        time.sleep(0.5)
        controller.kill()
        controller.wait()
        hogs = _hogs(fifo, 8.0)
        time.sleep(0.5)
        os.kill(plant.pid, signal.SIGINT)
        sent = time.monotonic()
        plant.wait(10)
        took = time.monotonic() - sent
        print(f"SIGINT -> exit {took:.3f} s (FIFO {fifo}, code {plant.returncode})")
        assert took <= 1.0, f"{took:.2f} s\n{procs.log('plant')[-2000:]}"
    finally:
        _kill([h.pid for h in hogs])
        for hog in hogs:
            hog.wait()


def test_node_ends_when_its_parent_is_killed(procs):
    """ros2 launch's way: a node started by a plain Python parent (no launcher help) ends
    within 1 s of that parent's SIGKILL."""
    parent_code = textwrap.dedent("""
        import subprocess, sys, time
        node = subprocess.Popen(sys.argv[1:])
        print(node.pid, flush=True)
        time.sleep(300)
    """)
    parent = subprocess.Popen([sys.executable, "-c", parent_code,
                               *procs.command("clutch_plant", "plant_node"), "--ros-args",
                               "-p", "wait_for_subscribers:=1"],
                              env=procs.env, stdout=subprocess.PIPE, text=True)
    node = 0
    try:
        node = int(parent.stdout.readline())
        _wait_for(lambda: len(os.listdir(f"/proc/{node}/task")) > 5, 60,
                  "the node did not start")
        parent.kill()
        parent.wait()
        ended = _wait_gone([node], 5.0)
        print(f"node ended {ended.get(node)} s after its parent's SIGKILL")
        assert node in ended and ended[node] <= 1.0, ended
    finally:
        parent.kill()
        parent.wait()
        _kill([node] if node else [])


def test_node_whose_launcher_is_already_gone_ends_at_once(procs):
    """The race: the launcher named in the environment went before the node's first line."""
    gone = subprocess.Popen(["true"])
    gone.wait()
    env = {**procs.env, PARENT_ENV: str(gone.pid)}
    node = subprocess.Popen(procs.command("clutch_controller", "controller_node"), env=env,
                            stderr=subprocess.PIPE, text=True)
    try:
        _, err = node.communicate(timeout=60)
        assert node.returncode == 128 + signal.SIGTERM, err
        assert "is gone" in err
    finally:
        if node.poll() is None:
            node.kill()
            node.wait()


def test_leftover_fixture_kills_and_names_a_leaked_process(tmp_path):
    """A test that leaks a ``sleep 60`` (directly, and orphaned through a shell) fails, passed
    or failed itself, the sleeps are killed, and a clean test still passes."""
    pids = tmp_path / "pids"
    (tmp_path / "test_leaks.py").write_text(textwrap.dedent(f"""
        import subprocess

        def test_clean():
            subprocess.run(["true"], check=True)

        def test_leaks_a_child():
            proc = subprocess.Popen(["sleep", "60"])
            open({str(pids)!r}, "a").write(f"{{proc.pid}}\\n")

        def test_fails_and_orphans_a_grandchild():
            subprocess.run(["sh", "-c", "sleep 60 & echo $! >> {pids}"], check=True)
            assert False
    """))
    run = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "conftest",
                          "-p", "no:cacheprovider", str(tmp_path / "test_leaks.py")],
                         cwd=tmp_path, capture_output=True, text=True, timeout=120,
                         env={**os.environ, "PYTHONPATH": str(ROOT / "tests"),
                              "CLUTCH_LEFTOVER_GRACE": "0.5"})
    leaked = [int(p) for p in pids.read_text().split()] if pids.exists() else []
    try:
        assert len(leaked) == 2, run.stdout + run.stderr
        assert run.returncode != 0, run.stdout
        # a leak is an error at the leaking test's teardown, whatever the test's own result
        assert "1 failed" in run.stdout and "2 errors" in run.stdout, run.stdout
        assert "ERROR test_leaks.py::test_clean" not in run.stdout, run.stdout
        for pid in leaked:
            assert f"{pid}: sleep 60" in run.stdout, run.stdout
            assert not _alive(pid), f"sleep {pid} still running"
    finally:
        _kill(leaked)
