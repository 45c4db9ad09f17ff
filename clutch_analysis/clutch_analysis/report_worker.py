"""``clutch-report`` started ahead of its bag: ``python -m clutch_analysis.report_worker BAG
[clutch-report options]`` loads the report and its libraries (Python modules, numpy, the bag
readers, the compiled metrics, matplotlib, plotly: most of a short run's report time) in a
thread at SCHED_IDLE, which runs only on CPU time nothing else wants, then waits for a line on
standard input: 'go'
makes the report exactly as ``clutch-report`` would (its output, its exit code), anything
else or the input's end exits 0 without one. clutch-rig starts its report this way beside the
run. The main thread imports nothing heavy, so the process takes no CPU from the rig's
start-up; only the loading thread is idle (Linux schedules threads): the report itself runs
at normal priority, which an unprivileged process could not get back once it left it.
"""

from __future__ import annotations

import contextlib
import os
import sys
import threading

from clutch_msgs_config.console import quiet_on_closed_stdout
from clutch_msgs_config.lifetime import die_with_parent, exit_now


def _load(loaded: dict) -> None:
    if hasattr(os, "SCHED_IDLE"):
        with contextlib.suppress(OSError):
            os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
    with contextlib.suppress(Exception):  # the main thread imports again and reports it
        from clutch_analysis import report

        report.preload()
        loaded["report"] = report


@quiet_on_closed_stdout
def main(args: list[str] | None = None) -> int:
    die_with_parent(enabled=args is None)
    args = sys.argv[1:] if args is None else args
    loaded: dict = {}
    loader = threading.Thread(target=_load, args=(loaded,), name="clutch-report-load",
                              daemon=True)
    loader.start()
    if sys.stdin.readline().strip() != "go":
        return 0
    if loader.is_alive():  # not done yet: at normal priority where permitted
        with contextlib.suppress(OSError, AttributeError):
            os.sched_setscheduler(loader.native_id, os.SCHED_OTHER, os.sched_param(0))
        loader.join()  # pyplot is not for two threads at once
    if "report" not in loaded:
        from clutch_analysis import report  # the import error, if any, as clutch-report says it
    else:
        report = loaded["report"]
    return report.main(args)


if __name__ == "__main__":  # pragma: no cover
    exit_now(main())  # the report is written: no teardown of numba, matplotlib and plotly
