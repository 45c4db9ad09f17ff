"""Real-time settings of a node's process and wake-up latency statistics (no ROS imports).

``apply_process_settings`` does what Linux offers where it is permitted, each step with a
graceful fallback: SCHED_FIFO for every thread of the process (``os.sched_setscheduler`` on
each task; threads started later inherit it), CPU affinity (``os.sched_setaffinity``),
``mlockall(MCL_CURRENT | MCL_FUTURE)`` through ctypes, a PM QoS request on
``/dev/cpu_dma_latency`` (the CPUs stay out of idle states slower to leave than that, as
cyclictest asks by default; on a VM with the haltpoll cpuidle driver it keeps a vCPU polling
instead of halting into the hypervisor), and the Python garbage collector frozen or
disabled. It returns one line per setting ("what is in force"), for the node's log
and /diagnostics; a refusal is reported there once, never raised.

``LatencyStats`` summarises wake-up latencies the way the ROS 2 real-time demos do (rttest,
pendulum_demo: min, mean, max, plus the 99th percentile and a histogram), from a bounded
ring of the latest samples and running totals over the whole run.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import gc
import math
import os
from collections.abc import Callable, Mapping
from typing import Any

from clutch_msgs_config.lifetime import watchdog_pid

MCL_CURRENT, MCL_FUTURE = 1, 2
CPU_DMA_LATENCY = "/dev/cpu_dma_latency"
_pm_qos_requests: list = []  # the request holds while its file stays open (process lifetime)
HISTOGRAM_EDGES_US = (10, 20, 50, 100, 200, 500, 1000, 2000, 5000, 10000)


def may_leave_idle() -> bool:
    """Whether this process may go back from SCHED_IDLE to normal priority: CAP_SYS_NICE
    (bit 23 of the effective capabilities), or an RLIMIT_NICE that allows its nice value."""
    import resource

    with contextlib.suppress(OSError, ValueError, IndexError, StopIteration):
        with open("/proc/self/status") as status:
            caps = next(line for line in status if line.startswith("CapEff:"))
        if int(caps.split()[1], 16) >> 23 & 1:
            return True
    with contextlib.suppress(OSError, ValueError):
        return resource.getrlimit(resource.RLIMIT_NICE)[0] >= 20 - os.getpriority(
            os.PRIO_PROCESS, 0)
    return False


def idle_while_unwanted() -> None:
    """Run this process at SCHED_IDLE (only on CPU time nothing else wants) until
    ``wanted_now``; not where it could not come back (``may_leave_idle``: an idle worker on a
    busy machine could then wait minutes for CPU)."""
    if hasattr(os, "SCHED_IDLE") and may_leave_idle():
        with contextlib.suppress(OSError):
            os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))


def wanted_now(pid: int) -> None:
    """Process ``pid`` back at normal priority, where permitted."""
    if hasattr(os, "SCHED_OTHER"):
        with contextlib.suppress(OSError):
            os.sched_setscheduler(pid, os.SCHED_OTHER, os.sched_param(0))


def thread_ids() -> list[int]:
    """Ids of this process's threads (Linux schedules each; [0]: this one, elsewhere)."""
    try:
        return [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:
        return [0]


def parse_cpus(text: str) -> set[int]:
    """'1' or '0,1' or '0-1' -> {CPU numbers}; ValueError for anything else."""
    cpus: set[int] = set()
    for part in (p.strip() for p in text.split(",") if p.strip()):
        first, dash, last = part.partition("-")
        lo, hi = int(first), int(last) if dash else int(first)
        if lo < 0 or hi < lo:
            raise ValueError(f"bad CPU range {part!r}")
        cpus.update(range(lo, hi + 1))
    return cpus


def set_fifo(priority: int) -> str:
    """SCHED_FIFO ``priority`` for every thread, or for none (a refusal is said). The stop
    watchdog process (``lifetime``), if one runs, gets one priority more: a node's own busy
    threads cannot hold back the end of a stop."""
    policy = os.SCHED_FIFO
    watchdog = watchdog_pid()
    try:
        for tid in thread_ids():
            os.sched_setscheduler(tid, policy, os.sched_param(priority))
        if watchdog is not None:
            above = min(priority + 1, os.sched_get_priority_max(policy))
            with contextlib.suppress(OSError):
                os.sched_setscheduler(watchdog, policy, os.sched_param(above))
    except (PermissionError, OSError) as exc:
        for tid in thread_ids():  # never leave a half-real-time process behind
            with contextlib.suppress(OSError):
                os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))
        return f"refused ({exc.strerror or exc}): normal scheduling"
    return f"SCHED_FIFO {priority} ({len(thread_ids())} threads)"


def _set_affinity(text: str) -> str:
    try:
        cpus = parse_cpus(text)
        allowed = os.sched_getaffinity(0)
        if not cpus or not cpus <= allowed:
            raise ValueError(f"CPUs {sorted(cpus)} not all available (allowed "
                             f"{sorted(allowed)})")
        for tid in thread_ids():
            os.sched_setaffinity(tid, cpus)
    except (ValueError, OSError) as exc:
        return f"refused ({exc}): any CPU"
    return f"CPUs {','.join(map(str, sorted(cpus)))}"


def _lock_memory() -> str:
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        if libc.mlockall(MCL_CURRENT | MCL_FUTURE) != 0:
            err = ctypes.get_errno()
            return f"refused ({os.strerror(err)}): memory may page"
    except (OSError, AttributeError) as exc:
        return f"refused ({exc}): memory may page"
    return "locked (mlockall current + future)"


def request_cpu_latency(microseconds: int, device: str = CPU_DMA_LATENCY) -> str:
    """Ask the kernel (PM QoS, ``device``) to keep CPU wake-up latency under ``microseconds``
    while this process runs; what is in force, in words."""
    try:
        request = open(device, "wb", buffering=0)  # noqa: SIM115 (held open on purpose)
        request.write(microseconds.to_bytes(4, "little", signed=True))
    except OSError as exc:
        return f"refused ({exc.strerror or exc}): CPU idle states as the system sets them"
    _pm_qos_requests.append(request)
    return f"{microseconds} us (PM QoS request on {device})"


def apply_process_settings(values: Mapping[str, Any],
                           log: Callable[[str], None] | None = None) -> dict[str, str]:
    """Apply the ``process.*`` parameters to this process; {setting: what is in force}.

    Each refusal is logged once through ``log`` (a warning) and the process runs on with the
    default for that setting."""
    status: dict[str, str] = {}
    priority = int(values.get("process.sched_priority", 0))
    status["sched"] = set_fifo(priority) if priority > 0 else "normal (SCHED_OTHER)"
    cpus = str(values.get("process.cpus", "")).strip()
    status["cpus"] = _set_affinity(cpus) if cpus else "any"
    status["memory"] = (_lock_memory() if values.get("process.lock_memory", False)
                        else "not locked")
    latency = int(values.get("process.cpu_dma_latency", -1))
    status["cpu_latency"] = (request_cpu_latency(latency) if latency >= 0
                             else "as the system sets it")
    mode = values.get("process.gc", "default")
    if mode in ("freeze", "disable"):
        gc.collect()
        gc.freeze()
        if mode == "disable":
            gc.disable()
    status["gc"] = {"default": "default", "freeze": "frozen after start-up",
                    "disable": "frozen, off in callbacks (collected by the 1 Hz timer)"}[mode]
    if log is not None:
        for name, text in status.items():
            if text.startswith("refused"):
                log(f"real time: {name} {text}")
    return status


class LatencyStats:
    """Wake-up latency (s in, µs out) of a periodic loop: running min/mean/max over the run,
    p99 over the latest ``window`` samples, and a histogram over the run."""

    def __init__(self, window: int = 10000) -> None:
        self.window = window
        self.ring = [0.0] * window
        self.count = 0
        self.total = 0.0
        self.minimum = math.inf
        self.maximum = 0.0
        self.bins = [0] * (len(HISTOGRAM_EDGES_US) + 1)

    def add(self, latency_s: float) -> None:
        us = max(latency_s, 0.0) * 1e6
        self.ring[self.count % self.window] = us
        self.count += 1
        self.total += us
        self.minimum = min(self.minimum, us)
        self.maximum = max(self.maximum, us)
        for i, edge in enumerate(HISTOGRAM_EDGES_US):
            if us < edge:
                self.bins[i] += 1
                return
        self.bins[-1] += 1

    def percentile(self, q: float) -> float:
        """The q-th percentile (0..100) of the latest samples, µs (nearest rank)."""
        n = min(self.count, self.window)
        if n == 0:
            return math.nan
        ordered = sorted(self.ring[:n])
        return ordered[min(n - 1, max(0, math.ceil(q / 100 * n) - 1))]

    def summary(self) -> dict[str, float]:
        if self.count == 0:
            return {"samples": 0}
        return {"samples": self.count, "min_us": self.minimum,
                "mean_us": self.total / self.count, "p99_us": self.percentile(99),
                "max_us": self.maximum}

    def histogram(self) -> list[tuple[str, int]]:
        """(bin label in µs, count) over the run, as rttest prints its latency histogram."""
        labels, lo = [], 0
        for edge in HISTOGRAM_EDGES_US:
            labels.append(f"{lo}-{edge}")
            lo = edge
        labels.append(f">={lo}")
        return list(zip(labels, self.bins, strict=True))

    def text(self) -> str:
        s = self.summary()
        if not s["samples"]:
            return "no samples"
        return (f"{s['samples']} wake-ups: min {s['min_us']:.0f} us, mean {s['mean_us']:.0f}"
                f" us, p99 {s['p99_us']:.0f} us, max {s['max_us']:.0f} us")


def collect_if_disabled() -> None:
    """With ``process.gc: disable``: collect the young generations now (a 1 Hz timer calls
    this, outside the control callbacks), so cycles cannot pile up."""
    if not gc.isenabled():
        gc.collect(1)
