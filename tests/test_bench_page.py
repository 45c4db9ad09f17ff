"""benchmarks/bench.py's page: docs/benchmarks.md written from the figures of a run (here from
saved figures, ``--from-json``: the page without measuring anything)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

BENCH = Path(__file__).resolve().parents[1] / "benchmarks" / "bench.py"

FIGURES = {
    "load": {"start": 0.4, "end": 1.7}, "quick": False,
    "machine": {"date": "2030-01-02 03:04 UTC", "commit": "abc1234", "nproc": "8",
                "cpu_model": "Test CPU 3000", "python": "3.11.9", "system": "Linux 6.1"},
    "offline": {"one_run_x": 1500.0, "one_run_old_x": 50.0, "sweep_rate": 3000.0,
                "sweep_old_rate": 1000.0},
    "lockstep": {"two_processes_x": 2.0, "two_processes_no_recorder_x": 2.5,
                 "one_process_x": 8.0, "one_process_no_recorder_x": 20.0},
    "make_run_s": 4.5,
    "commands": {"two_processes": 1.8, "two_processes_no_record": 2.4, "one_process": 7.2,
                 "one_process_no_record": 18.0, "offline": 1200.0, "sweep": 2100.0,
                 "sweep_simulation_only": 2800.0},
    "realtime": {"quiet": {"periods": 10000, "answered": 10000, "late_periods": 10,
                           "p99_us": 100, "max_us": 900, "recorded_states": 10001},
                 "loaded": {"periods": 10000, "answered": 9990, "late_periods": 50,
                            "p99_us": 300, "max_us": 2000, "recorded_states": 9999,
                            "param_sets": 9, "param_sets_failed": 1}},
    "recorder_ceiling": {"recorder": 30000.0, "bare": 40000.0},
    "report": {"read_rate": float("nan"), "raw_rate": 300000.0, "peak_ratio": 2.5,
               "above_interpreter_ratio": 2.0, "minutes": 10.0},
    "can": {"minutes": 10.0, "export.mf4": 110000.0, "export.asc": 6000.0,
            "export.blf": 13000.0, "import.mf4": 150000.0, "import.asc": 9700.0,
            "import.blf": 13500.0,
            "bridge": {"bench_to_state_median": 0.00041, "bench_to_state_p99": 0.00064,
                       "command_to_frame_median": 0.00029, "command_to_frame_p99": 0.00046,
                       "round_trip_median": 0.0007, "round_trip_p99": 0.0011,
                       "reader_cpu_per_frame": 0.0001}},
    "tune": {"launches_per_trial": 40, "trials": 12, "cores": 2, "in_process": 45.0,
             "local_processes": 60.0, "dask_local_cluster": 30.0},
}


def _page(tmp_path: Path, figures: dict) -> str:
    saved = tmp_path / "figures.json"
    saved.write_text(json.dumps(figures))
    page = tmp_path / "benchmarks.md"
    out = subprocess.run([sys.executable, str(BENCH), "--from-json", str(saved), "--page",
                          str(page)], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert f"page: {page}" in out.stdout
    return page.read_text()


def test_the_page_holds_the_table_and_the_machine_it_ran_on(tmp_path):
    text = _page(tmp_path, FIGURES)
    assert text.startswith("# Benchmarks\n")
    assert "written by `make bench`" in text
    for line in ("- measured 2030-01-02 03:04 UTC, commit abc1234",
                 "- 8 CPUs (nproc), Test CPU 3000", "- Python 3.11.9, Linux 6.1",
                 "- load average 0.4 at the start, 1.7 at the end"):
        assert line in text, line
    rows = [line for line in text.splitlines() if line.startswith("| ")]
    assert rows[0] == "| what | figure | baseline (same run) | ratio |"
    assert "| offline closed loop, one run, one core | 1,500x real time | per-period loop 50x " \
           "| 30x |" in rows
    assert "| lockstep, one process (recorded) | 8.00x real time | two processes 2.00x " \
           "| 4.0x |" in rows
    assert "| make run (3 s launch, one process, report, offline) | 4.5 s wall | 3 s simulated " \
        "| 1.50x |" in rows
    # each command end to end beside the piece of it measured above
    assert "| command end to end: clutch-rig --no-record | 2.40x real time | two processes, " \
        "no recorder 2.50x real time | 96% of it |" in rows
    assert "| command end to end: clutch-rig --one-process (recorded) | 7.20x real time | " \
        "one process, recorded 8.00x real time | 90% of it |" in rows
    assert "| command end to end: clutch-sweep 1,000 x 3 s | 2,100.00 sim s / wall s | its " \
        "simulation alone 2,800.00 sim s / wall s | 75% of it |" in rows
    assert "| recorder under load (real time) | 2 states lost of 10001 | quiet: 0 lost |  |" \
        in rows
    assert "| clutch-tune, 12 trials x 40 launches: local processes / local Dask cluster | " \
        "60.0 / 30.0 launches/s | in process 45.0 | 1.33x / 0.67x |" in rows
    assert any(r.startswith("| real time 1 kHz, loaded | 99.90 % answered, 0.50 % late")
               and r.endswith("| quiet | p99 3.0x |") for r in rows)
    report = next(r for r in rows if r.startswith("| report, 10 min run"))
    assert "nan msg/s" in report  # a row that failed says so instead of a number
    assert "| clutch-export, 10 min run (.mf4 / .asc / .blf) | 110,000 / 6,000 / 13,000 msg/s " \
        "|  |  |" in rows
    assert any(r.startswith("| CAN bridge at 1 kHz") and "0.41 / 0.64 ms, 0.29 / 0.46 ms" in r
               and "reader CPU 100 µs/frame" in r for r in rows)
    assert len(rows) == 1 + 16 + 6


def test_a_quick_run_is_marked_not_final(tmp_path):
    assert "with `--quick`" in _page(tmp_path, {**FIGURES, "quick": True})
    assert "with `--quick`" not in _page(tmp_path, FIGURES)


def test_the_machine_is_this_one():
    sys.path.insert(0, str(BENCH.parent))
    try:
        import bench
    finally:
        sys.path.remove(str(BENCH.parent))
    host = bench.machine()
    assert host["nproc"] == str(len(os.sched_getaffinity(0)))
    assert host["python"] == ".".join(map(str, sys.version_info[:3]))
    assert host["date"].endswith(" UTC")
