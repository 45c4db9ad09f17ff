"""clutch-tune on a tiny box: a bad start improved, a study continued, its parameter file
loaded by the project's loader and run by clutch-sim and clutch-rig unchanged, bad input
refused in one line."""

from __future__ import annotations

import re
import socket
import time

import numpy as np
import optuna
import pytest
from ros_helpers import get_param, run_rig

from clutch_msgs_config.config import default_param_files, node_params
from clutch_msgs_config.interface import CONTROLLER_NODE
from clutch_sim import tune
from clutch_sim.closed_loop import simulate
from clutch_sim.simulate import main as simulate_main

# slow slip plan and capacity rate: no launch of the box locks within 3 s
BAD_START = """\
clutch_controller:
  ros__parameters:
    slip_reference: {gamma: 0.7}
    clutch_rate_max: 35.0
"""
BOX = ["--runs", "4", "--duration", "3.5"]


@pytest.fixture(scope="module")
def tuned(tmp_path_factory):
    """One small study (6 trials in this process, then 2 more in two worker processes on
    the same storage): its folder, storage, and the first call's trial count."""
    folder = tmp_path_factory.mktemp("tune")
    bad = folder / "bad.yaml"
    bad.write_text(BAD_START)
    storage = folder / "study.journal"  # an optuna journal (SQLite: a .db name)
    common = [*BOX, "--storage", str(storage), "--out", str(folder / "out")]
    assert tune.main([*common, "--trials", "6", "--workers", "1", "--start-from",
                      str(bad)]) == 0
    first = len(optuna.load_study(study_name=tune.STUDY_NAME,
                                  storage=tune.study_storage(storage)).trials)
    assert tune.main([*common, "--trials", "2", "--workers", "2"]) == 0
    return folder, storage, first


def test_bad_start_is_improved_and_the_study_continues(tuned):
    folder, storage, first = tuned
    study = optuna.load_study(study_name=tune.STUDY_NAME, storage=tune.study_storage(storage))
    assert first == 6 and len(study.trials) == 8  # the second call went on from trial 6
    assert [t.number for t in study.trials] == list(range(8))
    start = study.trials[0]
    assert start.user_attrs["start"].endswith("bad.yaml")
    assert start.user_attrs["settings"]["clutch_rate_max"] == 35.0
    assert start.user_attrs["result"]["failures"] == 4  # the bad start breaks the lock-up bound
    best = tune.best_trial(study.trials)
    assert best.value < start.value
    assert best.user_attrs["result"]["failures"] < start.user_attrs["result"]["failures"]
    # judged on the held-out draw too, and both are in the file's header
    text = (folder / "out" / "tuned_params.yaml").read_text()
    assert "held-out box seed 1000" in text and "tuning box seed 0" in text
    page = (folder / "out" / "tune.html").read_text()
    assert "plot-objective" in page and "Best settings" in page
    assert not re.search(r"<script[^>]*\bsrc=", page)  # plotly inlined: the page works offline


def test_parameter_file_loads_and_runs_unchanged(tuned, procs, probe, tmp_path):
    folder, storage, _ = tuned
    params = folder / "out" / "tuned_params.yaml"
    study = optuna.load_study(study_name=tune.STUDY_NAME, storage=tune.study_storage(storage))
    settings = tune.best_trial(study.trials).user_attrs["settings"]
    loaded = node_params(CONTROLLER_NODE, [*default_param_files(), params])
    assert {name: loaded[name] for name in settings} == settings
    files = [*default_param_files(), params]
    assert simulate_main(["--params-file", str(params), "--duration", "3.0"]) == 0
    tuned_run, default_run = simulate("standard_launch", files=files), simulate("standard_launch")
    assert tuned_run.metrics.t_lock != default_run.metrics.t_lock  # the settings act
    # the node as `ros2 run clutch_controller clutch-controller --ros-args --params-file`
    # starts it (rcl parses the file) holds every tuned value
    procs.start("controller", "clutch_controller", "clutch-controller", "--ros-args",
                "--params-file", str(params))
    for name, value in settings.items():
        assert get_param(probe, CONTROLLER_NODE, name) == value, name
    procs.stop("controller")
    # a lockstep rig with the file (one process: the rig's own parameter file, --ros-args):
    # its trace is the offline run's with the same file
    result, report = run_rig(procs, tmp_path, "--params-file", str(params), "--duration",
                             "0.5", "--one-process")
    offline = simulate("standard_launch", files=files, duration=0.5)
    assert len(report.trace["time"]) == len(offline.trace["time"]), result.stdout
    for name in ("engine_speed", "clutch_speed", "clutch_torque"):
        np.testing.assert_allclose(report.trace[name], offline.trace[name], atol=1e-6,
                                   err_msg=name)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.parametrize("args, words", [
    (["--param", "slip_pid.wings"], "unknown setting 'slip_pid.wings'"),
    (["--param", "law"], "unknown setting 'law'"),
    (["--runs", "0"], "the box is empty"),
    (["--param", "slip_pid.p=0:1e9"], "within slip_pid.p's schema range"),
])
def test_bad_input_gets_one_line(args, words, capsys):
    assert tune.main(args) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and words in err, err


def test_absent_dask_scheduler_gets_one_line_within_seconds(capsys):
    started = time.monotonic()
    assert tune.main([*BOX, "--dask-scheduler", f"tcp://127.0.0.1:{_free_port()}"]) == 2
    assert time.monotonic() - started < tune.DASK_TIMEOUT + 5.0
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no Dask scheduler answers" in err, err


def test_help_states_objective_and_constraints(capsys):
    with pytest.raises(SystemExit):
        tune.main(["--help"])
    text = capsys.readouterr().out
    assert "constraints" in text and "minimise" in text and "held-out" in text
