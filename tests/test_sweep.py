"""Paper reproduction and sweeps: claims pinned by direction and size, kernel equivalence."""

from __future__ import annotations

import itertools
import json

import numpy as np
import pytest

from clutch_msgs_config.config import load_scenario, node_params, preset_file
from clutch_sim.closed_loop import simulate, simulate_batch
from clutch_sim.simulate import main as clutch_sim
from clutch_sim.sweep import SweepError, main, parse_axis, sweep


def test_lock_up_time_grows_from_gear_1_to_5():
    # paper conclusion 7: a higher gear reflects a larger J_w / i^2 to the clutch, so the
    # same clutch torque closes the slip more slowly
    _, metrics = sweep([parse_axis("vehicle.gear=1,2,3,4,5")], duration=12.0)
    t_lock = [m["t_lock"] for m in metrics]
    assert all(t is not None for t in t_lock)
    assert all(a < b for a, b in itertools.pairwise(t_lock)), t_lock
    assert t_lock[-1] > 4 * t_lock[0]
    assert not any(m["stalled"] for m in metrics)


def test_gamma_sets_the_engagement_time():
    # paper VI.4.1: gamma 2, 5, 8; larger gamma, faster lock-up. The paper's "larger gamma,
    # larger lurch" is not what this plant does at the instant of lock-up: the slip rate of
    # its last slipping step is set by the controller's lock-up clamp ramp (+0.5 N m per
    # period on the 0.01 kg m^2 disc), not by gamma (docs/paper_reproduction.md)
    runs = {g: simulate(f"gamma_{g}").metrics for g in (2, 5, 8)}
    assert runs[2].t_lock > runs[5].t_lock > runs[8].t_lock
    assert 1.2 <= runs[5].t_lock <= 1.8
    assert all(m.engine_speed_min >= 90.0 for m in runs.values())


def test_open_loop_karnopp_engagement_and_stall():
    # paper VI.2: with a fixed clutch torque the engagement is slow; a larger one kills it
    slow, stall = simulate("open_loop_engage").metrics, simulate("open_loop_stall").metrics
    assert slow.locked and not slow.stalled and slow.t_lock > 1.5
    assert stall.stalled


def test_more_driveshaft_damping_smooths_the_open_loop_engagement():
    _, metrics = sweep([parse_axis("vehicle.driveshaft_damping=5,50,500")],
                       scenario="open_loop_engage")
    amps = [m["judder_amplitude"] for m in metrics]
    assert amps[0] > amps[1] > amps[2]


def test_basic_two_plate_model_reaches_the_papers_speeds():
    # paper VI.1: driver plate ~32.5 rad/s, driven ~17 rad/s, steady after ~10 s
    trace = simulate("basic_two_plate").trace
    driver, driven, time = trace["driver_speed"], trace["driven_speed"], trace["time"]
    assert driver[-1] == pytest.approx(32.5, abs=0.3)
    assert driven[-1] == pytest.approx(17.0, abs=1.0)
    at_10 = int(np.searchsorted(time, 10.0))
    assert driver[at_10] > 0.98 * driver[-1] and driven[at_10] > 0.98 * driven[-1]
    # the plotted plate torque K*theta grows (almost) linearly and is "very high"
    torque = trace["driver_plate_torque"]
    assert torque[-1] > 5e5 and np.all(np.diff(torque) > 0)


def test_batch_equals_single_runs_on_a_sample_of_scenarios():
    plant, controller = [], []
    singles = []
    for name, extra in (("standard_launch", {}), ("gamma_8", {}),
                        ("standard_launch", {"vehicle.mass": 1500.0}),
                        ("standard_launch", {"vehicle.gear": 2})):
        scenario = load_scenario(name)
        plant.append(scenario.params("clutch_plant", None, extra))
        controller.append(scenario.params("clutch_controller", None, extra))
        singles.append(simulate(scenario, plant_overrides=extra, duration=3.0))
    batch = simulate_batch(plant, controller, 3.0)
    for r, single in enumerate(singles):
        for name in ("engine_speed", "clutch_speed", "wheel_speed", "clutch_torque"):
            # same kernel and controller, run over a batch instead of one: identical up to
            # the order of floating-point operations in numpy's vector loops
            np.testing.assert_allclose(batch[name][r], single.trace[name], rtol=0, atol=1e-9)


# the compiled kernel against its source run as plain Python (NUMBA_DISABLE_JIT=1), fault
# free and with sensor faults: test_closed_loop.py's
# test_interpreted_source_equals_compiled_with_and_without_sensor_faults


def test_dask_gives_the_same_metrics():
    axes = [parse_axis("slip_reference.gamma=3,6")]
    _, local = sweep(axes, duration=2.0)
    _, distributed = sweep(axes, duration=2.0, dask=True, batch=1)
    assert [m["t_lock"] for m in local] == [m["t_lock"] for m in distributed]


def test_dask_cluster_scheduler_gives_the_same_metrics():
    """--dask-scheduler ADDRESS: the batches go to a Dask distributed scheduler (here a local
    cluster on loopback, as a user's cluster would be reached)."""
    from distributed import LocalCluster

    axes = [parse_axis("slip_reference.gamma=3,6")]
    _, local = sweep(axes, duration=2.0)
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                      host="127.0.0.1", dashboard_address=None) as cluster:
        _, remote = sweep(axes, duration=2.0, dask_scheduler=cluster.scheduler_address,
                          batch=1)
    assert [m["t_lock"] for m in local] == [m["t_lock"] for m in remote]


@pytest.mark.parametrize("spec, words", [
    ("vehicle.wings=1,2", "unknown parameter"),
    ("clutch_plant:slip_pid.p=1,2", "clutch_plant has no parameter"),
    ("vehicle.mass=1000:1500:0", "empty range"),
    ("vehicle.mass=", "expected NAME"),
    ("vehicle.mass=fast", "not a float"),
    ("vehicle.gear=1e309", "not an int"),            # int(float('inf')): OverflowError
    ("vehicle.mass=1000:1500:100000000000", "at most"),   # 10^11 values asked of numpy
])
def test_bad_axis_is_refused(spec, words):
    with pytest.raises(SweepError, match=words):
        parse_axis(spec)


def test_value_out_of_its_range_is_refused_before_running():
    with pytest.raises(SweepError, match=r"vehicle\.gear"):
        sweep([parse_axis("vehicle.gear=1,9")])
    with pytest.raises(SweepError, match="below its minimum"):
        sweep([parse_axis("slip_pid.p=-1,1")])


def test_cli_writes_csv_and_plots(tmp_path, capsys):
    assert main(["--param", "slip_reference.gamma=4:6:3", "--duration", "2.5",
                 "--out", str(tmp_path)]) == 0
    text = (tmp_path / "sweep.csv").read_text().splitlines()
    assert text[0].startswith("slip_reference.gamma,") and len(text) == 4
    assert (tmp_path / "t_lock.png").stat().st_size > 5000
    assert main(["--param", "nope=1"]) == 2
    assert "unknown parameter" in capsys.readouterr().err


def test_an_output_folder_that_cannot_be_made_is_one_line(tmp_path, capsys):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    assert main(["--param", "slip_reference.gamma=4,6", "--duration", "0.5",
                 "--out", str(blocker / "sweep")]) == 1
    captured = capsys.readouterr()
    assert "outputs not written" in captured.err and "Traceback" not in captured.err
    assert len(captured.err.strip().splitlines()) == 1
    assert "slip_reference.gamma" in captured.out  # the table was printed


def test_params_file_is_swept_as_clutch_sim_runs_it(tmp_path, capsys):
    # --params-file goes over the shipped files (here the paper's controller), the axes over it
    paper = str(preset_file("paper"))
    assert main(["--params-file", paper, "--param", "slip_reference.gamma=3", "--duration",
                 "2.5", "--out", str(tmp_path)]) == 0
    capsys.readouterr()
    row = (tmp_path / "sweep.csv").read_text().splitlines()
    header, values = row[0].split(","), row[1].split(",")
    assert clutch_sim(["--params-file", paper, "--set", "slip_reference.gamma=3", "--duration",
                       "2.5", "--json"]) == 0
    want = json.loads(capsys.readouterr().out)
    got = dict(zip(header, values, strict=True))
    assert got["t_lock"] == str(want["t_lock"])
    assert got["dissipated_energy"] == str(want["dissipated_energy"])
    default = simulate(controller_overrides={"slip_reference.gamma": 3.0}, duration=2.5)
    assert default.metrics.dissipated_energy != want["dissipated_energy"], "the file acts"


def test_node_params_unaffected_by_sweeps():
    assert node_params("clutch_plant")["vehicle.mass"] == 1200.0
