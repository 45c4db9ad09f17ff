"""``clutch-tune``: calibrate controller settings over the Monte-Carlo box with optuna.

    clutch-tune --runs 40 --trials 30                     # the default settings, local cores
    clutch-tune --param slip_pid.p --param slip_reference.gamma=2:20 --corners
    clutch-tune --storage runs/tune/study.db --trials 20  # a second call continues the study
    clutch-tune --start-from my.yaml                      # its values are the first trial
    clutch-tune --dask-scheduler tcp://scheduler:8786     # trials on a Dask cluster

The box: ``--runs`` standard launches drawn as ``clutch-robustness`` draws them
(``clutch_sim.robustness.draw_cases``: case k from the generator (seed, k), its own noise
seed), plus the box's 32 corners with ``--corners``; every trial runs the whole box through
the offline simulator (``robustness.run_cases``) and judges it with ``clutch_analysis``'s
launch metrics. The tuned settings are then judged on a held-out draw, seed + 1000 (the
corners are the same), beside the start point on both draws.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import threading
import time as wall
from collections.abc import Callable, Iterable, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

from clutch_analysis import progress
from clutch_msgs_config.config import (
    ConfigError,
    add_setting_arguments,
    default_param_files,
    dump_yaml,
    load_scenario,
)
from clutch_msgs_config.interface import CONTROLLER_NODE
from clutch_msgs_config.params import CONTROLLER, specs_by_name
from clutch_sim import robustness

HELD_OUT_OFFSET = 1000     # the held-out draw's seed is the tuning seed plus this
ENERGY_SCALE = 3000.0      # J: worst energy weighs 1 per this (the default's worst, ~3.4 kJ)
UNLOCKED_LURCH = 100.0     # lurch bounds a launch not locked by its end scores (about the
#                            worst stick-slip measured on the shipped scenarios, 292 rad/s²)
WINDOW = 10.0              # a setting's default range: schema range ∩ [default/10, default*10]
SIGNIFICANT = 6            # digits a tried value keeps (the parameter file's values)
DASK_TIMEOUT = 3.0         # s to reach a Dask scheduler
STUDY_NAME = "clutch-tune"
# optuna's constraint values of a trial (feasible when all are 0): judge's "constraints"
CONSTRAINTS = ("lock_overrun_s", "engine_shortfall_rad_s", "stalls")
# the settings tuned when no --param is given: the slip plan, both loops' gains, the capacity
# rate and the terminal phase of the disturbance-observer law
DEFAULT_SETTINGS = ("slip_reference.gamma", "slip_pid.p", "slip_pid.i", "engine_pid.p",
                    "clutch_rate_max", "observer.terminal_bandwidth")

OBJECTIVE_TEXT = f"""\
objective and constraints (per trial, over every launch of the box):
  constraints  every launch locks within its t_lock_bound ({robustness.LOCK_WITHIN:g} s in first
               gear), the engine stays at or above {robustness.ENGINE_SPEED_BOUND:g} rad/s, no
               stall.
               Given to optuna's TPE sampler as trial constraints, three values, 0 when met:
               the lock-up overrun sum [s] (a launch not locked counts as locked at the end
               of its run), the engine shortfall sum below {robustness.ENGINE_SPEED_BOUND:g} rad/s
               [rad/s], the number of stalls.
  objective    minimise  worst_lurch / C + worst_energy / {ENERGY_SCALE:g} J  (one number):
               worst_lurch the largest stick lurch of any launch (clutch_analysis.metrics
               worst_lurch, rad/s^2; a launch not locked scores {UNLOCKED_LURCH:g} C), C its
               bound (2.87 rad/s^2 in first gear), worst_energy the largest dissipated energy
               of any launch [J]. A lurch at its bound weighs as much as {ENERGY_SCALE:g} J.
  best trial   the fewest launches that break a constraint, then the lowest objective.
  judged       on the tuning draw (--seed S) and on a held-out draw (seed S+{HELD_OUT_OFFSET}),
               both reported, the start point beside the best.
search space: each --param NAME is a numeric clutch_controller setting of the parameter
  schema (clutch_msgs_config/params.py), searched log-uniformly over its schema range
  narrowed to [default/{WINDOW:g}, default*{WINDOW:g}] (NAME=LO:HI: that range, within the
  schema's; linear when LO is 0). Default: {", ".join(DEFAULT_SETTINGS)}.
The first trial of a new study is the start point: --start-from's values of the tuned
settings, else the configured ones (defaults and --params-file)."""


class TuneError(ValueError):
    """A problem with the command line or the study, reported in one line."""


@dataclass(frozen=True)
class SearchAxis:
    """One tuned setting: its name and search range (its unit, from the schema)."""

    name: str
    low: float
    high: float
    log: bool
    integer: bool
    unit: str

    def suggest(self, trial: Any) -> float | int:
        """The trial's value, rounded to ``SIGNIFICANT`` digits (what the file will hold)."""
        if self.integer:
            return int(trial.suggest_int(self.name, int(self.low), int(self.high), log=self.log))
        value = trial.suggest_float(self.name, self.low, self.high, log=self.log)
        return float(f"{value:.{SIGNIFICANT}g}")

    def holds(self, value: float) -> bool:
        return self.low <= value <= self.high


def _tunable_specs() -> dict[str, Any]:
    """The controller settings a study may tune: numeric, live (not read-only), bounded."""
    return {s.name: s for s in CONTROLLER
            if not s.read_only and not s.choices and type(s.default) in (int, float)
            and s.min is not None and s.max is not None}


def parse_axis(text: str) -> SearchAxis:
    """``NAME`` or ``NAME=LO:HI`` as a ``SearchAxis``; TuneError for anything else."""
    name, eq, window = text.partition("=")
    name = name.strip()
    specs = _tunable_specs()
    if name not in specs:
        known = specs_by_name(CONTROLLER)
        why = ("not numeric or read-only" if name in known else "no such clutch_controller "
               "setting")
        raise TuneError(f"unknown setting {name!r} for --param ({why}; tunable: numeric "
                        "clutch_controller settings, e.g. " + ", ".join(DEFAULT_SETTINGS[:3])
                        + "; docs/parameters.md lists them)")
    spec = specs[name]
    integer = type(spec.default) is int
    if eq:
        try:
            low, high = (float(v) for v in window.split(":"))
        except ValueError:
            raise TuneError(f"--param {text!r}: expected NAME=LO:HI") from None
        if not (spec.min <= low < high <= spec.max):
            raise TuneError(f"--param {text!r}: the range must lie within {name}'s schema "
                            f"range {spec.min:g}..{spec.max:g} with LO < HI")
    else:
        if spec.default <= 0:
            raise TuneError(f"--param {name}: its default is {spec.default:g}, give its "
                            f"range as {name}=LO:HI (schema {spec.min:g}..{spec.max:g})")
        low = max(spec.min, spec.default / WINDOW)
        high = min(spec.max, spec.default * WINDOW)
    return SearchAxis(name, low, high, log=low > 0, integer=integer, unit=spec.unit or "")


@dataclass(frozen=True)
class Box:
    """The launches a trial is judged on: ``runs`` Monte-Carlo draws of ``seed``, plus the
    32 corners with ``corners``, each ``duration`` s."""

    runs: int
    seed: int
    corners: bool
    duration: float = robustness.DURATION

    def cases(self) -> list[robustness.Case]:
        cases = robustness.draw_cases(self.runs, self.seed)
        return cases + (robustness.corner_cases(self.runs) if self.corners else [])

    @property
    def launches(self) -> int:
        return self.runs + (32 if self.corners else 0)

    def held_out(self) -> Box:
        return replace(self, seed=self.seed + HELD_OUT_OFFSET)

    def label(self) -> str:
        return f"seed {self.seed}: {self.runs} draws" + (" + 32 corners" if self.corners else "")


# one batch at a time per process: tasks of a multi-threaded Dask worker share the process's
# numba threads instead of entering its parallel kernel at once
_SIMULATING = threading.Lock()


def judge(outcomes: Sequence[robustness.Outcome], duration: float) -> dict[str, Any]:
    """Objective, constraint values and the figures behind them over one box (SI units)."""
    metrics = [o.metrics for o in outcomes]
    bound = next((m.lurch_bound for m in metrics if m.lurch_bound), None) or 1.0
    not_locked = [not o.locked_in_time for o in outcomes]
    low_engine = [m.engine_speed_min < robustness.ENGINE_SPEED_BOUND for m in metrics]
    stalls = [bool(m.stalled) for m in metrics]
    lurches = [(m.worst_lurch or 0.0) / (m.lurch_bound or bound) if m.locked else UNLOCKED_LURCH
               for m in metrics]
    energies = [m.dissipated_energy for m in metrics if m.dissipated_energy is not None]
    lock_overrun = sum(max(0.0, (m.t_lock if m.t_lock is not None else duration)
                           - (m.t_lock_bound or 0.0)) for m in metrics)
    engine_shortfall = sum(max(0.0, robustness.ENGINE_SPEED_BOUND - m.engine_speed_min)
                           for m in metrics)
    worst_energy = max(energies) if energies else math.inf
    locked = [m.worst_lurch for m in metrics if m.locked and m.worst_lurch is not None]
    return {
        "launches": len(metrics),
        "failures": sum(a or b or c for a, b, c in zip(not_locked, low_engine, stalls,
                                                        strict=True)),
        "not_locked": sum(not_locked), "below_engine_bound": sum(low_engine),
        "stalls": sum(stalls),
        "lurch_over_bound": sum(m.no_lurch is False for m in metrics),
        "constraints": [lock_overrun, engine_shortfall, float(sum(stalls))],
        "worst_lurch": max(locked) if locked else None, "lurch_bound": bound,
        "worst_energy": worst_energy,
        "engine_min": min(m.engine_speed_min for m in metrics),
        "t_lock_max": max((m.t_lock for m in metrics if m.t_lock is not None), default=None),
        "objective": max(lurches) + worst_energy / ENERGY_SCALE,
    }


def evaluate(settings: Mapping[str, Any], box: Box, files: Sequence[str],
             threads: int = 0) -> dict[str, Any]:
    """``judge`` of the box with the controller settings on top of the shipped parameter
    files and ``files`` (picklable: the task of a worker process or a Dask worker), on
    ``threads`` numba threads (0: as the process has them)."""
    with _SIMULATING:
        if threads:
            _limit_threads(threads)
        outcomes = robustness.run_cases(box.cases(), None, duration=box.duration,
                                        show_progress=False,
                                        extra_files=[Path(f) for f in files],
                                        sets={CONTROLLER_NODE: dict(settings)})
    return judge(outcomes, box.duration)


def _limit_threads(threads: int) -> None:
    """A worker process's numba threads (the cores shared among the workers)."""
    import numba

    numba.set_num_threads(max(1, min(threads, numba.config.NUMBA_NUM_THREADS)))


class Runner:
    """Where trials run: this process (one at a time), local worker processes, or a Dask
    cluster. ``submit`` returns a future, ``first_done`` waits for any of them."""

    def __init__(self, workers: int, dask_scheduler: str | None) -> None:
        self.client = None
        self.pool: ProcessPoolExecutor | None = None
        self.task_threads = 0  # numba threads of a Dask task (0: the worker's own)
        if dask_scheduler:
            self.client = connect_dask(dask_scheduler)
            threads = sum(self.client.nthreads().values())
            self.slots = workers or max(1, threads)
            self.task_threads = dask_task_threads(self.client)
            self.where = f"Dask {dask_scheduler} ({threads} worker threads)"
        else:
            cores = len(os.sched_getaffinity(0))
            self.slots = workers or cores
            if self.slots > 1:
                import multiprocessing

                # spawn: numba's OpenMP threads of this process must not be forked
                self.pool = ProcessPoolExecutor(
                    self.slots, mp_context=multiprocessing.get_context("spawn"),
                    initializer=_limit_threads, initargs=(max(1, cores // self.slots),))
            self.where = f"{self.slots} local process{'es' if self.slots > 1 else ''}"

    def submit(self, settings: Mapping[str, Any], box: Box, files: Sequence[str]) -> Any:
        if self.client is not None:
            return self.client.submit(evaluate, dict(settings), box, list(files),
                                      self.task_threads, pure=False)
        if self.pool is not None:
            return self.pool.submit(evaluate, dict(settings), box, list(files))
        future: Future = Future()
        try:
            future.set_result(evaluate(settings, box, files))
        except Exception as exc:  # handed to the caller as the future's error, as a pool does
            future.set_exception(exc)
        return future

    def first_done(self, futures: Iterable[Any]) -> set[Any]:
        futures = list(futures)
        if self.client is not None:
            from distributed import wait as dask_wait

            return set(dask_wait(futures, return_when="FIRST_COMPLETED").done)
        return set(wait(futures, return_when=FIRST_COMPLETED).done)

    def close(self) -> None:
        if self.pool is not None:
            self.pool.shutdown(cancel_futures=True)
        if self.client is not None:
            self.client.close()


def dask_task_threads(client: Any) -> int:
    """numba threads per Dask task: a host's cores over the worker threads on that host
    (the fewest over the hosts), so tasks running at once do not oversubscribe the cores."""
    cores = client.run(lambda: len(os.sched_getaffinity(0)))
    workers = client.scheduler_info(n_workers=-1)["workers"]
    threads_on: dict[str, int] = {}
    for info in workers.values():
        threads_on[info["host"]] = threads_on.get(info["host"], 0) + int(info["nthreads"])
    shares = [cores[a] // max(1, threads_on[workers[a]["host"]]) for a in cores if a in workers]
    return max(1, min(shares, default=1))


def connect_dask(address: str):
    """A client of the Dask scheduler at ``address``; TuneError within ``DASK_TIMEOUT`` s
    when none answers there."""
    from distributed import Client

    try:
        return Client(address, timeout=f"{DASK_TIMEOUT}s")
    except (OSError, TimeoutError, ValueError, TypeError) as exc:
        reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise TuneError(f"no Dask scheduler answers at {address!r} within {DASK_TIMEOUT:g} s "
                        f"({reason[:120]}); start one (`dask scheduler`) or leave "
                        "--dask-scheduler out to tune on the local cores") from None


def study_storage(storage: str | Path) -> Any:
    """optuna's storage in the file ``storage``: SQLite for a name ending .db/.sqlite, else
    an optuna journal file (records appended to one file)."""
    path = Path(storage)
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix in (".db", ".sqlite", ".sqlite3"):
        return f"sqlite:///{path.resolve()}"
    from optuna.storages import JournalStorage
    from optuna.storages.journal import JournalFileBackend

    return JournalStorage(JournalFileBackend(str(path)))


def open_study(storage: str | None, name: str, sampler_seed: int, study_attrs: dict):
    """A new study, or the one of that name in ``storage`` (an SQLite file for a name ending
    .db/.sqlite, else an optuna journal file), checked to be of the same box and space."""
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.create_study(storage=study_storage(storage) if storage else None,
                                study_name=name, load_if_exists=True, direction="minimize")
    earlier = len(study.trials)
    # reseeded by the trials so far: a continued study does not repeat its random start
    study.sampler = optuna.samplers.TPESampler(seed=sampler_seed + earlier,
                                               n_startup_trials=10)
    if earlier and study.user_attrs.get("setup") != study_attrs:
        raise TuneError(f"study {name!r} in {storage} was tuned on another box or search "
                        f"space ({study.user_attrs.get('setup')}); give the same --runs, "
                        "--seed, --corners, --param, --params-file, or another --study-name")
    study.set_user_attr("setup", study_attrs)
    return study


def configured_values(axes: Sequence[SearchAxis], files: Sequence[Path]) -> dict[str, Any]:
    """The tuned settings' values of the shipped files and ``files`` (the project's loader:
    ``Scenario.params``, the standard launch)."""
    values = load_scenario(robustness.SCENARIO).params(
        CONTROLLER_NODE, [*default_param_files(), *files])
    return {a.name: values[a.name] for a in axes}


def start_point(axes: Sequence[SearchAxis], files: Sequence[Path],
                start_from: Path | None) -> dict[str, Any] | None:
    """The first trial's values: ``start_from``'s (over the configured ones; TuneError when
    one is outside its search range), else the configured ones if all are in range."""
    values = configured_values(axes, [*files, *([start_from] if start_from else [])])
    outside = [f"{a.name} = {values[a.name]:g} (range {a.low:g}..{a.high:g})" for a in axes
               if not a.holds(values[a.name])]
    if start_from and outside:
        raise TuneError(f"--start-from {start_from}: outside the search range: "
                        + "; ".join(outside) + " (widen it with --param NAME=LO:HI)")
    return None if outside else values


def best_trial(trials: Sequence[Any]) -> Any:
    """The fewest launches that break a constraint, then the lowest objective."""
    done = [t for t in trials if t.value is not None and "result" in t.user_attrs]
    if not done:
        raise TuneError("no trial of the study finished")
    return min(done, key=lambda t: (t.user_attrs["result"]["failures"], t.value, t.number))


def run_trials(study: Any, axes: Sequence[SearchAxis], box: Box, files: Sequence[str],
               trials: int, runner: Runner, done: Callable[[int], Any] | None = None) -> float:
    """Ask optuna for ``trials`` trials, as many at once as the runner has slots, and tell
    it each result as it comes (``done(1)`` then). Returns the wall time [s]."""
    from optuna.trial import TrialState

    started = wall.perf_counter()
    pending: dict[Any, Any] = {}
    asked = 0
    try:
        while asked < trials or pending:
            while asked < trials and len(pending) < runner.slots:
                trial = study.ask()
                settings = {a.name: a.suggest(trial) for a in axes}
                trial.set_user_attr("settings", settings)
                pending[runner.submit(settings, box, files)] = trial
                asked += 1
            for future in runner.first_done(pending):
                trial = pending.pop(future)
                try:
                    result = future.result()
                except ConfigError as exc:  # settings the cross rules refuse: a failed trial
                    trial.set_user_attr("error", str(exc))
                    study.tell(trial, state=TrialState.FAIL)
                    continue
                trial.set_user_attr("result", result)  # one write: a storage commits each
                for key, value in zip(CONSTRAINTS, result["constraints"], strict=True):
                    trial.set_constraint(key, value)  # TPE ranks infeasible trials by these
                study.tell(trial, result["objective"])
                if done is not None:
                    done(1)
    finally:
        for trial in pending.values():  # interrupted: no trial left running in the storage
            study.tell(trial, state=TrialState.FAIL, skip_if_finished=True)
    return wall.perf_counter() - started


def parameter_text(settings: Mapping[str, Any], header: Sequence[str]) -> str:
    """A ROS 2 parameter file of the controller settings (the layout of the shipped files:
    ``clutch_controller: ros__parameters:`` with the dotted names nested)."""
    tree: dict[str, Any] = {}
    for name, value in settings.items():
        *groups, leaf = name.split(".")
        node = tree
        for group in groups:
            node = node.setdefault(group, {})
        node[leaf] = value
    return ("".join(f"# {line}\n" for line in header)
            + dump_yaml({CONTROLLER_NODE: {"ros__parameters": tree}}))


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="clutch-tune", description=__doc__.split("\n")[0],
                                     epilog=OBJECTIVE_TEXT,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--runs", type=int, default=40, help="Monte-Carlo launches of the box")
    parser.add_argument("--seed", type=int, default=0, help="seed of the box's draw (the "
                        f"held-out draw: seed + {HELD_OUT_OFFSET})")
    parser.add_argument("--corners", action="store_true", help="also the 32 corners of the box")
    parser.add_argument("--duration", type=float, default=robustness.DURATION,
                        help="seconds simulated per launch")
    parser.add_argument("--trials", type=int, default=30, help="trials of this call (a "
                        "continued study adds them to its earlier ones)")
    parser.add_argument("--param", action="append", metavar="NAME[=LO:HI]",
                        help="a controller setting to tune (repeatable; default: "
                        + ", ".join(DEFAULT_SETTINGS) + ")")
    add_setting_arguments(parser, sets=False, files_note="under every trial's settings")
    parser.add_argument("--start-from", metavar="PARAMS_FILE", help="a parameter file whose "
                        "values of the tuned settings are the first trial")
    parser.add_argument("--storage", metavar="FILE", help="keep the study in FILE (.db: "
                        "SQLite, else an optuna journal file); a second call continues it")
    parser.add_argument("--study-name", default=STUDY_NAME, help="the study's name in FILE")
    parser.add_argument("--sampler-seed", type=int, default=0, help="seed of the TPE sampler")
    parser.add_argument("--workers", type=int, default=0, help="trials at once (default: "
                        "the local cores, or the Dask cluster's worker threads)")
    parser.add_argument("--dask-scheduler", metavar="ADDRESS", help="run the trials on the "
                        "Dask cluster of this scheduler (as clutch-sweep --dask-scheduler)")
    parser.add_argument("--out", default="runs/tune", help="folder for tuned_params.yaml "
                        "and tune.html")
    return parser


def _fail(message: str) -> int:
    print(f"clutch-tune: {message}", file=sys.stderr)
    return 2


def check_options(options: argparse.Namespace) -> tuple[list[SearchAxis], Box]:
    """The search space and the box, TuneError (one line) for bad ones."""
    if options.runs < 0 or options.trials < 0 or options.workers < 0:
        raise TuneError("--runs, --trials and --workers take a number >= 0")
    if options.runs == 0 and not options.corners:
        raise TuneError("the box is empty: --runs 0 without --corners has no launch to tune on")
    if options.duration <= robustness.LOCK_WITHIN:
        raise TuneError(f"--duration must be above {robustness.LOCK_WITHIN:g} s (the lock-up "
                        "bound)")
    axes = [parse_axis(p) for p in options.param or DEFAULT_SETTINGS]
    names = [a.name for a in axes]
    if len(set(names)) != len(names):
        raise TuneError("--param names a setting twice")
    return axes, Box(options.runs, options.seed, options.corners, options.duration)


def main(args: list[str] | None = None) -> int:
    options = build_parser().parse_args(args)
    try:
        axes, box = check_options(options)
        runner = Runner(options.workers, options.dask_scheduler)
    except (TuneError, ConfigError) as exc:
        return _fail(str(exc))
    try:
        files = [str(Path(p)) for p in options.params_file]
        start = start_point(axes, [Path(f) for f in files],
                            Path(options.start_from) if options.start_from else None)
        setup = {"box": asdict(box), "space": [asdict(a) for a in axes], "files": files}
        study = open_study(options.storage, options.study_name, options.sampler_seed, setup)
        earlier = len(study.trials)
        if start is not None and (options.start_from or not earlier):
            study.enqueue_trial(start, user_attrs={"start": options.start_from or "configured"})
    except (TuneError, ConfigError) as exc:
        runner.close()
        return _fail(str(exc))
    from clutch_sim import tune_page

    out = Path(options.out)
    out.mkdir(parents=True, exist_ok=True)
    print(f"clutch-tune: {options.trials} trials on {box.label()} ({box.launches} launches "
          f"each), {len(axes)} settings, {runner.where}"
          + (f"; continuing {earlier} earlier trials" if earlier else ""), flush=True)
    try:
        with progress.bar(total=options.trials, desc="clutch-tune", unit="trial") as bar:
            elapsed = run_trials(study, axes, box, files, options.trials, runner, bar.update)
        best = best_trial(study.trials)
        first = min((t for t in study.trials if "start" in t.user_attrs and t.value is not None),
                    key=lambda t: t.number, default=None)
        held = box.held_out()
        judged = {"best": runner.submit(best.user_attrs["settings"], held, files)}
        if first is not None:
            judged["start"] = runner.submit(first.user_attrs["settings"], held, files)
        held_results = {k: f.result() for k, f in judged.items()}
    except (TuneError, ConfigError) as exc:
        return _fail(str(exc))
    finally:
        runner.close()
    report = tune_page.Report(axes, box, held, study.trials, best, first, held_results,
                              elapsed, options.trials * box.launches, runner.where,
                              "clutch-tune " + " ".join(args if args is not None
                                                        else sys.argv[1:]),
                              OBJECTIVE_TEXT)
    params = out / "tuned_params.yaml"
    params.write_text(parameter_text(best.user_attrs["settings"], report.header()),
                      encoding="utf-8")
    page = tune_page.write(out / "tune.html", report)
    print(report.text())
    print(f"written: {params}, {page}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
