"""The Monte Carlo of the default controller (clutch_sim.robustness, ``clutch-robustness``;
docs/robustness.md): its published set and corners, its worst corners and a set of draws not
tuned on meet every target; the draws are reproducible and inside the box; the command writes
its table, CSV, figure and self-contained page; the design's small-gain view of the
clutch-side observer; ``--set`` and ``--params-file`` give the experiment clutch-sim gives;
the model-mismatch axis (``--mismatch``, clutch_sim.mismatch) reports what the traces of its
cases show."""

from __future__ import annotations

import csv
import html
import itertools
import json
import re

import numpy as np
import pytest
from references import targets_met

from clutch_msgs_config.config import default_param_files, parse_sets
from clutch_msgs_config.vehicle import VehicleParams
from clutch_sim import closed_loop, mismatch, robustness, simulate

VEHICLE = VehicleParams()


# ------------------------------------------------------------------ the Monte-Carlo box
WORST = [robustness.Case(300 + k, te, tc, mu, 0.05, 0.5) for k, (te, tc, mu) in
         enumerate(itertools.product((-10.0, 10.0), (-10.0, 10.0), (-0.3, 0.3)))]


@pytest.mark.parametrize("case", WORST, ids=lambda c: (
    f"Te{c.engine_torque_error:+.0f}_Tc{c.clutch_torque_offset:+.0f}"
    f"_mu{c.friction_error:+.1f}"))
def test_worst_corners_lag_50ms_noise_05_lock_in_time_and_keep_the_engine_up(case):
    # every error at the box's edge together with the slowest actuators and the most noise
    [outcome] = robustness.run_cases([case], show_progress=False)
    assert targets_met(outcome.metrics, lurch=False), (case, outcome.metrics)


def test_worst_corners_lock_under_the_lurch_bound():
    # the largest lurch here is 2.45 of 2.87 rad/s^2 (the noise drawn moves it)
    outcomes = robustness.run_cases(WORST, show_progress=False)
    assert all(o.lurch_ok for o in outcomes), [o.metrics.lurch for o in outcomes]


def test_every_corner_of_the_box_locks_within_3s_and_keeps_the_engine_above_90():
    outcomes = robustness.run_cases(robustness.corner_cases(500), show_progress=False)
    failed = [(o.case, o.metrics) for o in outcomes if not targets_met(o.metrics, lurch=False)]
    assert not failed, failed


def test_the_published_monte_carlo_set_and_corners_meet_every_target():
    # docs/robustness.md's tables (seed 0, corners from 200): lock-up within 3 s, the engine
    # above 90 rad/s, no stall and the lurch under its bound in every one of the 232
    cases = robustness.draw_cases(200, seed=0) + robustness.corner_cases(200)
    outcomes = robustness.run_cases(cases, show_progress=False)
    failed = [(o.case, o.metrics.lurch) for o in outcomes if not targets_met(o.metrics)]
    assert not failed, failed


def test_a_monte_carlo_set_the_controller_was_not_tuned_on_meets_every_target():
    # the terminal phase was developed on seeds 0-5 and the corners; seeds 6-15 were only
    # run to check it (docs/robustness.md); these are 20 draws of seed 11
    outcomes = robustness.run_cases(robustness.draw_cases(20, seed=11), show_progress=False)
    assert all(targets_met(o.metrics) for o in outcomes), [o.metrics.lurch for o in outcomes]


def test_monte_carlo_cases_are_reproducible_and_independent_of_the_set_size():
    few, many = robustness.draw_cases(5, seed=3), robustness.draw_cases(50, seed=3)
    assert few == many[:5]
    assert robustness.draw_cases(5, seed=4) != few
    for case in many:
        for (name, lo, hi) in robustness.BOX:
            assert lo <= getattr(case, name) <= hi


def test_clutch_robustness_writes_its_table_csv_and_figure(tmp_path, capsys):
    out = tmp_path / "mc"
    assert robustness.main(["--runs", "3", "--out", str(out)]) == 0
    table = (out / "robustness.md").read_text()
    assert "| default | 3 |" in table and "| paper | 3 |" in table
    rows = (out / "robustness.csv").read_text().splitlines()
    assert len(rows) == 1 + 2 * 3
    assert (out / "robustness.png").stat().st_size > 20_000
    assert robustness.main(["--runs", "0"]) == 2
    assert robustness.main(["--controller", "nonsense"]) == 2
    assert "unknown controller" in capsys.readouterr().err


def _page_rows(text: str) -> list[list[str]]:
    """The cells of every table row of an HTML page (header rows out)."""
    return [[html.unescape(c) for c in re.findall(r"<td[^>]*>(.*?)</td>", row)]
            for row in re.findall(r"<tr[^>]*>(.*?)</tr>", text, re.S) if "<td" in row]


def _markdown_rows(text: str) -> list[list[str]]:
    return [[c.strip() for c in line.strip().strip("|").split("|")]
            for line in text.splitlines() if line.startswith("| ") and "---" not in line]


def _self_contained(text: str) -> None:
    assert text.count("plotly.js v") == 1                  # the library, inlined once
    assert not re.search(r"<script[^>]+src=", text)       # nothing fetched
    assert not re.search(r"<link[^>]+href=\"?https?:", text)


def test_clutch_robustness_writes_a_page_of_both_controllers(tmp_path):
    out = tmp_path / "mc"
    assert robustness.main(["--runs", "3", "--corners", "--out", str(out)]) == 0
    text = (out / "robustness.html").read_text(encoding="utf-8")
    _self_contained(text)
    rows = _page_rows(text)
    # the summary rows are the Markdown table's, both controllers, both sets of cases
    summary = [r for r in _markdown_rows((out / "robustness.md").read_text())
               if r[0] != "controller"]
    assert [r[0] for r in summary] == ["default", "paper", "default", "paper"]
    assert all(r in rows for r in summary), summary
    # every case of each controller, its t_lock as robustness.csv has it
    for set_tag, count in (("", 3), ("_corners", 32)):
        with (out / f"robustness{set_tag}.csv").open() as stream:
            cases = list(csv.DictReader(stream))
        for case in cases:
            t_lock = f"{float(case['t_lock']):.4g}" if case["t_lock"] else "n/a"
            assert any(r[0] == case["case"] and r[6] == t_lock for r in rows), case
        assert {c["controller"] for c in cases} == {"default", "paper"}
        assert len(cases) == 2 * count
    plots = re.findall(r'<div class="plot" data-plot="([^"]+)"', text)
    assert plots == [f"plot-{t}-{p}" for t in ("mc", "corners")
                     for p in ("t_lock", "engine", "lurch")]


def test_the_momentum_speed_keeps_the_rigid_model_where_the_disc_speed_does_not():
    # small-gain view of the clutch-side observer (clutch-robustness --design): the disc
    # speed departs from 1/(J_1 s) by 100x at the first mode, the momentum speed by < 5 %
    omega = np.linspace(1.0, 100.0, 2000)
    mismatch = robustness.model_mismatch(VEHICLE, omega)
    assert mismatch["momentum"].max() < 0.05
    assert mismatch["disc"].max() > 50.0
    assert "|Q Delta| max 0.00052" in robustness.design_summary()


# ------------------------------------------------------ --set and --params-file, as clutch-sim
NOMINAL = robustness.Case(0, 0.0, 0.0, 0.0, 0.0, 0.0)
JUDGED = ("t_lock", "engine_speed_min", "stalled", "lurch", "dissipated_energy")


def _clutch_sim_metrics(capsys, args: list[str]) -> dict:
    assert simulate.main(["--json", "--duration", str(robustness.DURATION), *args]) == 0
    return json.loads(capsys.readouterr().out)


@pytest.mark.parametrize("controller", ["default", "paper"])
def test_a_vehicle_set_gives_the_nominal_case_the_metrics_clutch_sim_gives(controller, capsys):
    # the same words, the same experiment: the vehicle's mass for the plant and the model
    item = "clutch_plant:vehicle.mass=1800"
    _, path = robustness.controller_file(controller)
    preset = ["--params-file", str(path)] if path else []
    sim = _clutch_sim_metrics(capsys, [*preset, "--set", item])
    nominal = _clutch_sim_metrics(capsys, preset)
    [outcome] = robustness.run_cases([NOMINAL], path, show_progress=False,
                                     sets=parse_sets([item]))
    got = outcome.metrics.as_dict()
    assert {k: got[k] for k in JUDGED} == {k: sim[k] for k in JUDGED}
    assert sim["dissipated_energy"] != nominal["dissipated_energy"]  # the set acts


def test_a_params_file_is_applied_after_the_controllers_file(tmp_path, capsys):
    params = tmp_path / "heavy.yaml"
    params.write_text("clutch_plant:\n  ros__parameters:\n    vehicle.mass: 1800.0\n"
                      "clutch_controller:\n  ros__parameters:\n    slip_pid.p: 6.0\n")
    sim = _clutch_sim_metrics(capsys, ["--params-file", str(params)])
    [outcome] = robustness.run_cases([NOMINAL], show_progress=False, extra_files=[params])
    got = outcome.metrics.as_dict()
    assert {k: got[k] for k in JUDGED} == {k: sim[k] for k in JUDGED}
    out = tmp_path / "mc"
    args = ["--runs", "1", "--controller", "default", "--out", str(out)]
    assert robustness.main(args) == 0
    plain = (out / "robustness.csv").read_text()
    assert robustness.main([*args, "--params-file", str(params)]) == 0
    assert (out / "robustness.csv").read_text() != plain


@pytest.mark.parametrize("sets", [
    ["clutch_controller:no_such_parameter=1"],
    ["clutch_plant:vehicle.mass=1800", "clutch_controller:vehicle.mass=1500"],
    ["clutch_plant:vehicle.gear=9"],
])
def test_a_bad_set_is_one_line_and_exit_code_2(sets, tmp_path, capsys):
    args = [a for item in sets for a in ("--set", item)]
    assert robustness.main([*args, "--runs", "1", "--out", str(tmp_path)]) == 2
    assert robustness.main([*args, "--mismatch", "--out", str(tmp_path)]) == 2
    captured = capsys.readouterr()
    lines = captured.err.splitlines()
    assert len(lines) == 2 and lines[0] == lines[1], lines
    assert lines[0].startswith("clutch-robustness: configuration error:")
    assert not captured.out and not any(tmp_path.iterdir())


# ---------------------------------------------------------------- the model-mismatch axis
def _engine_min_to_lock(trace: dict) -> float:
    """The engine's lowest speed up to the first sample from which the clutch stays stuck
    (the whole run if it never does), from the trace alone."""
    stuck = np.asarray(trace["clutch_stuck"]) > 0.5
    released = np.flatnonzero(~stuck)
    end = len(stuck) if not stuck[-1] else (released[-1] + 2 if len(released) else 1)
    return float(np.min(trace["engine_speed"][:end]))


def _row(table: str, group: str, controller: str) -> list[str]:
    [line] = [ln for ln in table.splitlines() if ln.startswith(f"| {group} | {controller} |")]
    return [c.strip() for c in line.strip("|").split("|")]


def test_the_mismatch_table_reports_what_the_traces_show(tmp_path, capsys):
    out = tmp_path / "mm"
    assert robustness.main(["--mismatch", "--gears", "2", "--gear-duration", "6",
                            "--out", str(out)]) == 0
    text = (out / "robustness_mismatch.md").read_text()
    assert text in capsys.readouterr().out
    rows = (out / "robustness_mismatch.csv").read_text().splitlines()
    # gear 2 against beliefs 1-5, and no error plus six errors in first gear, per controller
    assert len(rows) == 1 + 2 * (5 + 7)
    assert (out / "robustness_mismatch.png").stat().st_size > 20_000
    page = (out / "robustness_mismatch.html").read_text(encoding="utf-8")
    _self_contained(page)
    table_rows = [r for r in _markdown_rows(text) if r[0] != "model error"]
    assert {r[1] for r in table_rows} == {"default", "paper"} and len(table_rows) == 2 * (5 + 7)
    assert all(r in _page_rows(page) for r in table_rows)   # every row of both tables
    checked = [("gear 2, believed 1", {"vehicle.gear": 2}, {"model_error.gear": 1}, 6.0),
               ("mass +50 %", {}, {"model_error.mass": 0.5}, robustness.DURATION)]
    for controller in robustness.CONTROLLERS:
        _, path = robustness.controller_file(controller)
        files = [*default_param_files(), *([path] if path else [])]
        for group, plant, control, duration in checked:
            run = closed_loop.simulate("standard_launch", files=files, plant_overrides=plant,
                                       controller_overrides=control, duration=duration)
            engine = _engine_min_to_lock(run.trace)
            stalled = bool(np.any(run.trace["engine_stalled"] > 0.5))
            locked = bool(run.trace["clutch_stuck"][-1] > 0.5)
            cells = _row(text, group, controller)
            assert cells[2:6] == ["1", str(int(engine >= 90.0)), str(int(stalled)),
                                  str(int(locked))], (group, controller, cells)
            assert float(cells[6]) == pytest.approx(engine, abs=0.006), (group, controller)


def test_the_mismatch_groups_count_over_the_box_corners():
    corners = robustness.corner_cases()[:3]
    cases = mismatch.belief_cases(corners, errors=(("engine_inertia", -0.3),))
    assert [c.group for c in cases] == ["none"] + ["none × box corners"] * 3 + \
        ["engine_inertia -30 %"] + ["engine_inertia -30 % × box corners"] * 3
    assert cases[5].plant_overrides() == {**corners[0].plant_overrides(), "vehicle.gear": 1}
    assert cases[5].controller_overrides() == {"model_error.gear": 0,
                                               "model_error.engine_inertia": -0.3}
    outcomes = robustness.run_cases(cases, show_progress=False, batch=len(cases))
    table = mismatch.tables({"default": outcomes})[mismatch.BELIEF_TABLE]
    for group in ("none × box corners", "engine_inertia -30 % × box corners"):
        mine = [o.metrics for o in outcomes if o.case.group == group]
        cells = _row(table, group, "default")
        assert cells[2:6] == ["3", str(sum(m.engine_speed_min >= 90.0 for m in mine)),
                              str(sum(m.stalled for m in mine)),
                              str(sum(m.locked for m in mine))]
        assert cells[6] == f"{min(m.engine_speed_min for m in mine):.2f}"
        alone = robustness.run_cases([c for c in cases if c.group == group][1:2],
                                     show_progress=False)[0].metrics
        assert alone.as_dict() == mine[1].as_dict()  # a case is the same alone or in a batch
