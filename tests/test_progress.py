"""Progress bars: shown on a terminal, absent when the output is piped; they count runs
(launches), not batches."""

from __future__ import annotations

import fcntl
import os
import pty
import re
import select
import struct
import subprocess
import sys
import termios
import time

SWEEP = [sys.executable, "-m", "clutch_sim.sweep", "--param", "vehicle.gear=1,2",
         "--duration", "1"]


def _run_on_a_terminal(args: list[str], timeout: float = 120.0) -> tuple[int, str]:
    """Run with stdout and stderr on a pseudo-terminal; returns the exit code and the text."""
    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 30, 120, 0, 0))  # 120 columns
    proc = subprocess.Popen(args, stdout=slave, stderr=slave, stdin=subprocess.DEVNULL,
                            close_fds=True)
    os.close(slave)
    chunks, deadline = [], time.monotonic() + timeout
    while time.monotonic() < deadline:
        ready, _, _ = select.select([master], [], [], 0.2)
        if ready:
            try:
                data = os.read(master, 65536)
            except OSError:  # the child closed the terminal
                break
            if not data:
                break
            chunks.append(data)
        elif proc.poll() is not None:
            break
    os.close(master)
    return proc.wait(10), b"".join(chunks).decode(errors="replace")


def test_sweep_shows_a_bar_on_a_terminal(tmp_path):
    code, text = _run_on_a_terminal([*SWEEP, "--out", str(tmp_path)])
    assert code == 0, text
    assert "clutch-sweep: 100%" in text and "2/2 [" in text   # drawn, then cleared


def test_sweep_prints_no_bar_when_piped(tmp_path):
    result = subprocess.run([*SWEEP, "--out", str(tmp_path)], capture_output=True, text=True,
                            timeout=120)
    assert result.returncode == 0, result.stderr
    assert "clutch-sweep:" not in result.stderr and "\r" not in result.stderr
    assert "2 runs in" in result.stdout


def test_robustness_bar_counts_launches(tmp_path):
    # 3 Monte-Carlo launches for each of the two controllers: one bar of 6 launches
    code, text = _run_on_a_terminal([sys.executable, "-m", "clutch_sim.robustness", "--runs",
                                     "3", "--out", str(tmp_path)])
    assert code == 0, text
    # tqdm redraws at most every 0.1 s and clears the bar at its end, so the last count
    # shown depends on timing: the total is the launches and each step a batch's launches
    assert "clutch-robustness:" in text and "launch" in text, text
    counts = [int(n) for n in re.findall(r"\| (\d)/6 \[", text)]
    assert 3 in counts and set(counts) <= {0, 3, 6}, counts
