"""A process's lifetime bound to its launcher's, and a bound on how long a stop may take
(no ROS imports).

``die_with_parent()``, first thing in every node and worker main, asks Linux
(``prctl(PR_SET_PDEATHSIG)``) to send this process ``PARENT_DEATH_SIGNAL`` when its parent
goes, however the parent goes (SIGKILL, a crashed terminal, a test runner's timeout). The race
of a parent gone before the call is handled: a launcher names itself in ``PARENT_ENV``
(``child_environment``), and a process whose parent is no longer that one ends at once. A
launcher also sets the signal in the child between fork and exec (``child_preexec``), so a
child is covered before its first import. Elsewhere than Linux the call does nothing and says
so.

The signal is SIGTERM: every node handles it exactly as Ctrl-C (the recorder drains its queue
and closes its bag), a process with no handler (the report worker) just ends, and unlike
SIGINT it is not ignored by a job a shell put in the background (``cmd &`` in a script
starts it with SIGINT ignored).

The stop bound: once SIGINT or SIGTERM has arrived, a watchdog process (``stop-watchdog`` in
ps, a child that ends with the node) gives the node ``stop_within`` s to end by itself, then
SIGKILLs it, saying so on stderr. It learns of the signal from the interpreter's wake-up
file descriptor (``signal.set_wakeup_fd``), which the C-level signal handler writes whatever
Python handler the node installs, so nothing has to run in the node. Real-time settings put
the watchdog one SCHED_FIFO priority above the node's threads (``realtime.set_fifo``), so
the node's own busy threads cannot hold it back.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import os
import signal
import sys
import time
from collections.abc import Callable, Mapping

PARENT_DEATH_SIGNAL = signal.SIGTERM
PARENT_ENV = "CLUTCH_PARENT_PID"  # the launcher's PID, set in a child's environment
STOP_WITHIN = 0.8  # s a node has, after SIGINT/SIGTERM, to end by itself (exit: within 1 s)
PR_SET_PDEATHSIG = 1  # <linux/prctl.h>
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)

_watchdog: dict[str, object] = {}  # the one stop watchdog of this process, once started


def _libc():
    return ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)


def set_parent_death_signal(sig: int = PARENT_DEATH_SIGNAL) -> bool:
    """``prctl(PR_SET_PDEATHSIG, sig)`` for this process: True if Linux took it."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        return _libc().prctl(PR_SET_PDEATHSIG, int(sig), 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def child_environment(env: Mapping[str, str]) -> dict[str, str]:
    """``env`` naming this process as the parent its children must outlive not."""
    return {**env, PARENT_ENV: str(os.getpid())}


def child_preexec(sig: int = PARENT_DEATH_SIGNAL) -> Callable[[], None]:
    """A ``subprocess.Popen(preexec_fn=...)`` that sets the parent-death signal in the child
    before it execs (the setting survives exec) and ends the child if the launcher is already
    gone. Made in the launcher (it records the launcher's PID)."""
    parent = os.getpid()

    def preexec() -> None:
        set_parent_death_signal(sig)
        if os.getppid() != parent:
            os._exit(128 + int(sig))

    return preexec


def expected_parent() -> int:
    """The PID of the process this one must not outlive: the launcher's own word
    (``PARENT_ENV``) if it gave it, else the current parent."""
    text = os.environ.get(PARENT_ENV, "")
    return int(text) if text.isdigit() else os.getppid()


def die_with_parent(sig: int = PARENT_DEATH_SIGNAL, *, stop_within: float | None = STOP_WITHIN,
                    enabled: bool = True) -> str:
    """Bind this process's life to its parent's and (``stop_within`` s, None: no bound) bound
    its stop; what is in force, in words. Call it first in ``main``, from the main thread;
    ``enabled=False`` (a main called in-process, e.g. by a test) does nothing."""
    if not enabled:
        return "not bound (called in-process)"
    parent = expected_parent()
    os.environ.pop(PARENT_ENV, None)  # for this process only, not for what it starts
    if signal.getsignal(sig) == signal.SIG_IGN:  # an inherited "ignore" would defeat it
        signal.signal(sig, signal.SIG_DFL)
    bound = set_parent_death_signal(sig)
    if os.getppid() != parent:  # the parent went before the call: end as it would have
        print(f"{_name()}: the process that started it ({parent}) is gone; ending",
              file=sys.stderr, flush=True)
        os._exit(128 + int(sig))
    words = (f"ends with its parent ({parent}, {signal.Signals(sig).name})" if bound
             else f"parent-death signal not available on {sys.platform}: outlives its parent")
    if stop_within is not None:
        words += f"; stops within {start_stop_watchdog(stop_within):g} s of SIGINT/SIGTERM"
    return words


def start_stop_watchdog(stop_within: float) -> float:
    """Start (once per process) the watchdog that ends this process ``stop_within`` s after
    its first SIGINT/SIGTERM; the bound in force (s). The watchdog is a forked copy of this
    process (before any ROS import: one thread, pages shared) that waits on the wake-up pipe
    and sends SIGKILL: a separate process, so a main thread holding the interpreter lock
    in a long C call (rclpy's ``wait_for_all_acked`` does) cannot hold it back."""
    if "pid" in _watchdog:
        return float(_watchdog["stop_within"])
    read_end, write_end = os.pipe()
    node = os.getpid()
    pid = os.fork()
    if pid == 0:  # the watchdog: only os calls from here, never back into the node's code
        try:
            os.close(write_end)
            _watch(read_end, node, stop_within)
        finally:
            os._exit(0)
    os.close(read_end)
    os.set_blocking(write_end, False)
    signal.set_wakeup_fd(write_end, warn_on_full_buffer=False)
    _watchdog.update(pid=pid, stop_within=stop_within)
    return stop_within


def watchdog_pid() -> int | None:
    """The PID of this process's stop watchdog, if one runs (realtime.set_fifo raises it)."""
    pid = _watchdog.get("pid")
    return pid if isinstance(pid, int) else None


def _watch(read_end: int, node: int, stop_within: float) -> None:
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):  # a group's signal: the
        signal.signal(sig, signal.SIG_IGN)                     # node's, not the watchdog's
    set_parent_death_signal(signal.SIGKILL)  # the node gone: nothing left to watch
    if os.getppid() != node:
        return
    with contextlib.suppress(OSError, AttributeError):
        _libc().prctl(15, b"stop-watchdog", 0, 0, 0)  # PR_SET_NAME: its name in ps
    while True:
        try:
            received = os.read(read_end, 64)
        except InterruptedError:
            continue
        if not received:
            return  # the node closed the pipe: it has ended
        stops = [s for s in received if s in STOP_SIGNALS]
        if stops:
            break
    time.sleep(stop_within)
    if os.getppid() == node:
        with contextlib.suppress(OSError):
            os.write(2, (f"{_name()}: still running {stop_within:g} s after "
                         f"{signal.Signals(stops[0]).name}: ending it (SIGKILL)\n").encode())
        with contextlib.suppress(ProcessLookupError):
            os.kill(node, signal.SIGKILL)


def _name() -> str:
    return os.path.basename(sys.argv[0]) if sys.argv and sys.argv[0] else "process"


def exit_now(code: int) -> None:
    """End a process whose work is done and files closed: flush the standard streams and
    ``os._exit``, skipping the interpreter's teardown (with numba, matplotlib or the DDS
    libraries loaded it takes 0.3-0.5 s, which every rig run paid at its end)."""
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(OSError, ValueError, AttributeError):  # a closed reader
            stream.flush()
    os._exit(code)
