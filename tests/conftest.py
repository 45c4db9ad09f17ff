"""Shared test helpers: node processes on their own ROS domain, a test-side rclpy node, and
a check that no test leaves a process behind.

Every test that talks DDS gets its own ``ROS_DOMAIN_ID`` and discovery on localhost only, so
parallel runs on one machine cannot cross-talk. Node processes are started the way
``ros2 run`` finds them (``<prefix>/lib/<pkg>/<exe>``) and always stopped with a deadline.

No leftovers: the test process is a child subreaper (Linux ``PR_SET_CHILD_SUBREAPER``), so a
process orphaned by a test (a rig's node whose rig was killed) stays its descendant instead
of going to init; after each test, passed or failed, the autouse ``no_leftover_processes``
gives the processes the test started ``LEFTOVER_GRACE`` s to end, then kills the rest by PID
and fails the test naming them. Processes of longer-lived fixtures (started before the test,
and whatever they start) are theirs, not the test's.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import gc
import os
import random
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
if not (os.environ.get("FASTDDS_DEFAULT_PROFILES_FILE")
        or os.environ.get("FASTRTPS_DEFAULT_PROFILES_FILE")):  # the rig's discovery timing
    os.environ["FASTDDS_DEFAULT_PROFILES_FILE"] = str(
        ROOT / "clutch_msgs_config" / "clutch_msgs_config" / "config" / "fastdds.xml")
os.environ.setdefault("PYTHONUNBUFFERED", "1")

_used_domains: set[int] = set()


def _domain_range() -> tuple[int, int]:
    """Domain ids the tests may use: ``CLUTCH_TEST_DOMAINS=lo:hi`` (inclusive) keeps
    parallel suites on one machine apart; default 1..200."""
    text = os.environ.get("CLUTCH_TEST_DOMAINS", "1:200")
    lo, _, hi = text.partition(":")
    return int(lo), int(hi or lo)


def fresh_domain() -> int:
    """A domain id not used before in this session (random start per process)."""
    lo, hi = _domain_range()
    rng = random.Random(os.getpid() ^ int(time.time()))
    if len(_used_domains) > hi - lo:
        _used_domains.clear()  # more tests than ids: reuse (earlier tests have ended)
    while True:
        domain = rng.randint(lo, hi)
        if domain not in _used_domains:
            _used_domains.add(domain)
            return domain


class Processes:
    """Node processes of one test; all are stopped (SIGINT, then SIGKILL) at teardown."""

    def __init__(self, domain: int, log_dir: Path) -> None:
        self.domain = domain
        self.log_dir = log_dir
        self.env = {**os.environ, "ROS_DOMAIN_ID": str(domain),
                    "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
        self.started: dict[str, subprocess.Popen] = {}

    def command(self, package: str, executable: str) -> list[str]:
        from launch_scripts.rig import find_executable

        return find_executable(package, executable)

    def start(self, name: str, package: str, executable: str, *args: str) -> subprocess.Popen:
        log = open(self.log_dir / f"{name}.log", "w")  # noqa: SIM115
        proc = subprocess.Popen([*self.command(package, executable), *args], env=self.env,
                                stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
        self.started[name] = proc
        return proc

    def run(self, args: list[str], timeout: float = 60.0) -> subprocess.CompletedProcess:
        return subprocess.run(args, env=self.env, capture_output=True, text=True,
                              timeout=timeout)

    def log(self, name: str) -> str:
        path = self.log_dir / f"{name}.log"
        return path.read_text(errors="replace") if path.exists() else ""

    def wait_for_log(self, name: str, words: str, timeout: float = 30.0) -> bool:
        """Wait until ``name``'s log has a line with ``words`` (True) or ``timeout`` s."""
        deadline = time.monotonic() + timeout
        while words not in self.log(name):
            if time.monotonic() > deadline:
                return False
            time.sleep(0.02)
        return True

    def stop(self, name: str, sig: int = signal.SIGINT, timeout: float = 10.0) -> int:
        proc = self.started[name]
        if proc.poll() is None:
            proc.send_signal(sig)
            try:
                proc.wait(timeout)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(5)
        return proc.returncode

    def stop_all(self) -> None:
        for name in list(self.started):
            self.stop(name, timeout=5.0)


@pytest.fixture
def procs(tmp_path):
    p = Processes(fresh_domain(), tmp_path)
    yield p
    p.stop_all()


class ProbeNode:
    """An rclpy node in the test process, on the test's domain, spun on demand."""

    def __init__(self, domain: int, name: str = "test_probe") -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor

        self.rclpy = rclpy
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain)
        self.node = rclpy.create_node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def spin_until(self, condition: Callable[[], bool], timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if condition():
                return True
            self.executor.spin_once(timeout_sec=0.02)
        return condition()

    def spin_for(self, seconds: float) -> None:
        self.spin_until(lambda: False, seconds)

    def call(self, srv_type, service: str, request, timeout: float = 10.0):
        client = self.node.create_client(srv_type, service)
        assert self.spin_until(client.service_is_ready, timeout), f"{service} not available"
        future = client.call_async(request)
        assert self.spin_until(future.done, timeout), f"{service} did not answer"
        return future.result()

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        self.rclpy.shutdown(context=self.context)


@pytest.fixture
def probe(procs):
    node = ProbeNode(procs.domain)
    yield node
    node.close()


class RigRun:
    """A finished ``clutch-rig`` run: the process's result and its recorded bag."""

    def __init__(self, result: subprocess.CompletedProcess, bag: Path, procs: Processes) -> None:
        self.result = result
        self.bag = bag
        self.procs = procs  # its domain and log folder (the rig itself has ended)


@pytest.fixture(scope="session")
def lockstep_run(tmp_path_factory) -> RigRun:
    """One default lockstep run of the rig (``clutch-rig`` with no options: standard_launch,
    its 3 s of plant time), recorded by the launcher, shared by every test that only reads
    it (the bag's files must not be changed: copy the bag first). Every simulated second of
    a lockstep run costs wall time (``clutch-rig --duration 3`` took 78 s, ``--duration
    0.3`` 22 s on 2 cores at load average 8-10), so one run carries the checks of
    test_bag, test_bag_edges and test_can_export."""
    base = tmp_path_factory.mktemp("lockstep_run")
    procs = Processes(fresh_domain(), base)
    result = procs.run([*procs.command("launch_scripts", "clutch-rig"), "--runs-dir",
                        str(base / "runs"), "--domain-id", str(procs.domain)], timeout=180)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    return RigRun(result, next((base / "runs").glob("*/bag")), procs)


def python() -> str:
    return sys.executable


PR_SET_CHILD_SUBREAPER = 36  # <linux/prctl.h>
# s a test's processes have to end by themselves after it (a stopping recorder drains for up
# to 2 s, then closes its bag); CLUTCH_LEFTOVER_GRACE sets another
LEFTOVER_GRACE = float(os.environ.get("CLUTCH_LEFTOVER_GRACE", "5.0"))
# helpers the test process keeps for itself once started (one per interpreter, ending with
# it): multiprocessing's resource tracker, started by the first process pool (Dask, sweeps)
INTERPRETER_HELPERS = ("multiprocessing.resource_tracker",)


def _become_subreaper() -> bool:
    """Orphans of this process's descendants come to it, not to init (Linux only)."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        return libc.prctl(PR_SET_CHILD_SUBREAPER, 1, 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


SUBREAPER = _become_subreaper()


def _process_table() -> dict[int, tuple[int, int, str]]:
    """PID -> (parent PID, start time in clock ticks, state letter) of every process."""
    table = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat") as stat:
                fields = stat.read().rsplit(")", 1)[1].split()
        except OSError:
            continue  # gone meanwhile
        table[int(entry)] = (int(fields[1]), int(fields[19]), fields[0])
    return table


def descendants(root: int | None = None) -> dict[tuple[int, int], tuple[int, str]]:
    """The processes below ``root`` (default: this one): (PID, start time) -> (parent, state).
    The start time tells a reused PID from the process that had it."""
    table = _process_table()
    children: dict[int, list[int]] = {}
    for pid, (ppid, _, _) in table.items():
        children.setdefault(ppid, []).append(pid)
    found, todo = {}, list(children.get(os.getpid() if root is None else root, []))
    while todo:
        pid = todo.pop()
        ppid, start, state = table[pid]
        found[(pid, start)] = (ppid, state)
        todo += children.get(pid, [])
    return found


def _command_line(pid: int) -> str:
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as cmdline:
            return cmdline.read().replace(b"\0", b" ").decode(errors="replace").strip()[:200]
    except OSError:
        return "?"


def _reap_orphans(zombies: set[int]) -> None:
    """Reap zombie children that no ``Popen`` owns (orphans handed to us as subreaper): a
    ``Popen`` whose process someone else reaped would report exit code 0."""
    owned = set()
    for thing in gc.get_objects():
        try:  # a dead weak proxy raises on any look at it
            if isinstance(thing, subprocess.Popen):
                owned.add(thing.pid)
        except ReferenceError:
            continue
    for pid in zombies - owned:
        with contextlib.suppress(ChildProcessError):
            os.waitpid(pid, os.WNOHANG)


def leftovers(before: set[tuple[int, int]]) -> dict[int, str]:
    """The running processes below this one started since ``before`` and not below a process
    of ``before``: PID -> command line. Zombies handed to us are reaped on the way."""
    now = descendants()
    pids_before = {pid for pid, _ in before}
    mine = {key[0]: key for key in now if key not in before}
    zombies = {pid for (pid, _), (ppid, state) in now.items()
               if state == "Z" and ppid == os.getpid()}
    if zombies:
        _reap_orphans(zombies)
    found = {}
    for pid, key in mine.items():
        ppid, state = now[key]
        if state in "ZX":
            continue
        while ppid in mine:  # up to the first ancestor that is not new
            ppid = now[mine[ppid]][0]
        if ppid not in pids_before:  # below this process directly, or below a new one
            command = _command_line(pid)
            if not any(keeper in command for keeper in INTERPRETER_HELPERS):
                found[pid] = command
    return found


def end_leftovers(before: set[tuple[int, int]], grace: float = LEFTOVER_GRACE) -> dict[int, str]:
    """Wait up to ``grace`` s for the processes a test left to end, then SIGKILL the rest by
    PID (and what they start meanwhile); the ones that had to be killed, PID -> command."""
    deadline = time.monotonic() + grace
    left = leftovers(before)
    while left and time.monotonic() < deadline:
        time.sleep(0.05)
        left = leftovers(before)
    killed: dict[int, str] = {}
    for _ in range(20):  # a killed process's children come to us: again until none
        if not left:
            break
        for pid, command in left.items():
            try:
                os.kill(pid, signal.SIGKILL)
                killed[pid] = command
            except ProcessLookupError:
                pass
        time.sleep(0.05)
        left = leftovers(before)
    for pid in killed:  # our own children: reaped here unless a Popen owns them
        _reap_orphans({pid})
    return killed


@pytest.fixture(autouse=True)
def no_leftover_processes():
    """Fail a test, passed or failed, that leaves a process running (killed by PID here)."""
    if not sys.platform.startswith("linux"):
        yield
        return
    before = set(descendants())
    yield
    killed = end_leftovers(before)
    if killed:
        names = "; ".join(f"{pid}: {command}" for pid, command in sorted(killed.items()))
        pytest.fail(f"the test left {len(killed)} process(es) running "
                    f"{LEFTOVER_GRACE:g} s after it ended, killed now: {names}", pytrace=False)
