"""Shared test helpers: node processes on their own ROS domain, a test-side rclpy node.

Every test that talks DDS gets its own ``ROS_DOMAIN_ID`` and discovery on localhost only, so
parallel runs on one machine cannot cross-talk. Node processes are started the way
``ros2 run`` finds them (``<prefix>/lib/<pkg>/<exe>``) and always stopped with a deadline.
"""

from __future__ import annotations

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


def python() -> str:
    return sys.executable
