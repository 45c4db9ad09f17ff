"""``clutch-robustness --axis`` and ``--repeat`` (``clutch_sim.robustness_axes``) on small
batches: one table row per value and controller, each value over the same box draws, a
high gear simulated long enough for its own lock-up bound, repeated launches that keep the
plates' heat, and one clear line with exit 2 for a bad axis."""

from __future__ import annotations

import csv

import pytest

from clutch_sim import robustness, robustness_axes


def _rows(path, axis):
    with path.open() as stream:
        return [r for r in csv.DictReader(stream) if r["axis"] == axis]


def test_each_axis_value_runs_the_same_box_with_its_own_lock_up_bound(tmp_path, capsys):
    out = tmp_path / "axes"
    assert robustness.main(["--axis", "vehicle.gear=1,4", "--axis", "faults.sensor_delay=0.03",
                            "--runs", "2", "--controller", "default", "--out", str(out)]) == 0
    text = (out / "robustness_axes.md").read_text()
    assert "## vehicle.gear" in text and "## faults.sensor_delay" in text
    gear = _rows(out / "robustness_axes.csv", "vehicle.gear")
    assert [(r["value"], r["case"]) for r in gear] == [("1", "0"), ("1", "1"), ("4", "0"),
                                                       ("4", "1")]
    box = [{k: r[k] for k, _, _ in robustness.BOX} for r in gear]
    assert box[:2] == box[2:]  # the same draws at every value
    fourth = [r for r in gear if r["value"] == "4"]
    # fourth gear's bound is twice its floor (about 9.8 s): it locks after the Monte Carlo's
    # 4 s, inside its bound, and counts as in time
    assert all(4.0 < float(r["t_lock"]) <= float(r["t_lock_bound"]) for r in fourth)
    assert all(float(r["t_lock_bound"]) == 3.0 for r in gear if r["value"] == "1")
    delayed = _rows(out / "robustness_axes.csv", "faults.sensor_delay")
    assert len(delayed) == 2
    assert capsys.readouterr().out.count("| 4 | default | 2 |") == 1


def test_repeated_launches_keep_the_plates_heat_for_each_controller(tmp_path):
    out = tmp_path / "repeat"
    assert robustness.main(["--repeat", "2", "--pause", "5", "--out", str(out)]) == 0
    with (out / "robustness_repeat.csv").open() as stream:
        rows = list(csv.DictReader(stream))
    assert [(r["controller"], r["launch"]) for r in rows] == [
        ("default", "1"), ("default", "2"), ("paper", "1"), ("paper", "2")]
    for first, second in (rows[:2], rows[2:]):
        assert float(second["plate_temperature_start"]) > float(first["plate_temperature_start"])
    assert "Repeated launches: paper, 2 × hill_start" in (out / "robustness_axes.md").read_text()


@pytest.mark.parametrize("axis, says", [
    ("vehicle.gera=1", "unknown axis"),
    ("vehicle.gear=one", "takes int values"),
    ("vehicle.gear=6", "does not exist"),
    ("faults.sensor_delay=-0.01", "below its minimum"),
    ("vehicle.mass=1000,,1200", "no empty value"),
    ("scenario=open_loop_stall", "not a closed-loop launch scenario"),
    ("vehicle.mass=900,900", "given twice"),
])
def test_a_bad_axis_is_one_line_and_exit_2(axis, says, tmp_path, capsys):
    assert robustness.main(["--axis", axis, "--runs", "1", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and says in err[0], err


def test_a_bad_repeat_is_one_line_and_exit_2(tmp_path, capsys):
    for args in (["--repeat", "0"], ["--repeat", "2", "--repeat-scenario", "judder"]):
        assert robustness.main([*args, "--out", str(tmp_path)]) == 2
        assert len(capsys.readouterr().err.strip().splitlines()) == 1


def test_a_case_of_an_axis_carries_its_setting_over_the_box_case():
    box = robustness.draw_cases(1, seed=3)[0]
    case = robustness_axes.AxisCase(0, "faults.sensor_delay", 0.02, box)
    assert case.plant_overrides() == {**box.plant_overrides(), "faults.sensor_delay": 0.02}
    scenario = robustness_axes.AxisCase(0, "scenario", "hill_start", box)
    assert scenario.scenario == "hill_start" and scenario.plant_overrides() == \
        box.plant_overrides()
