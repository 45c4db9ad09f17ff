"""clutch-tune throughput: launches judged per second by a study's trials, in this process,
on local worker processes (``--workers``, one per core) and on a local Dask cluster
(``distributed.LocalCluster``, one single-threaded worker process per core, reached by its
address as ``--dask-scheduler`` reaches a cluster).

Each mode first runs one trial per slot untimed (the workers load the compiled simulator),
then times ``trials`` trials of the default search space over a box of ``runs`` Monte-Carlo
launches (``clutch_sim.tune.run_trials``: optuna's TPE asks, the runner evaluates, optuna is
told). Launches per second = trials * runs / wall time. Run: ``python benchmarks/bench_tune.py``
(``--quick`` for the short version); ``tune_throughput`` is the row of ``make bench``.
"""

from __future__ import annotations

import os
import sys
import time

from clutch_sim import tune


def _rate(runner: tune.Runner, box: tune.Box, trials: int) -> float:
    """Launches per second of ``trials`` timed trials after one untimed trial per slot."""
    axes = [tune.parse_axis(name) for name in tune.DEFAULT_SETTINGS]
    study = tune.open_study(None, "bench", 0, {})
    tune.run_trials(study, axes, box, [], runner.slots, runner)
    started = time.perf_counter()
    tune.run_trials(study, axes, box, [], trials, runner)
    return trials * box.launches / (time.perf_counter() - started)


def tune_throughput(quick: bool) -> dict:
    """{mode: launches per second} for the three places trials run, with the box and the
    trial count measured."""
    from distributed import LocalCluster

    box = tune.Box(runs=20 if quick else 40, seed=0, corners=False)
    trials = 4 if quick else 12
    cores = len(os.sched_getaffinity(0))
    figures: dict = {"launches_per_trial": box.launches, "trials": trials, "cores": cores}
    for mode, workers in (("in_process", 1), ("local_processes", cores)):
        runner = tune.Runner(workers, None)
        try:
            figures[mode] = _rate(runner, box, trials)
        finally:
            runner.close()
    with LocalCluster(n_workers=cores, threads_per_worker=1, processes=True,
                      host="127.0.0.1", dashboard_address=None) as cluster:
        runner = tune.Runner(0, cluster.scheduler_address)
        try:
            figures["dask_local_cluster"] = _rate(runner, box, trials)
        finally:
            runner.close()
    return figures


if __name__ == "__main__":
    result = tune_throughput("--quick" in sys.argv[1:])
    for key, value in result.items():
        print(f"{key:>20}: {value:.1f}" if isinstance(value, float) else f"{key:>20}: {value}")
