"""Hostile state samples: one sample whose time jumps far ahead must not hang the controller
(the work per sample is bounded: a new engagement from the measured speeds), and states out
of order must not flood its log (one line per kind and interval, the rest counted on
/diagnostics). Offline through ``DecouplingController`` and over DDS to a controller node in
its own process, the test playing the plant."""

from __future__ import annotations

import re
import time

import numpy as np
import pytest
from ros_helpers import state_message

from clutch_controller.decoupling import MAX_SAMPLE_GAP, DecouplingController, Settings, X
from clutch_controller.pid import Gains
from clutch_msgs_config import interface as itf
from clutch_msgs_config.config import node_params
from clutch_msgs_config.vehicle import VehicleParams

SPEEDS = (95.0, 40.0, 40.0 / VehicleParams().ratio)   # rad/s: slipping, engine 5 below ref
ANSWER_WITHIN = 2.0   # s a controller may take to answer one state on a busy machine


def model(**overrides) -> DecouplingController:
    """The controller node's law on its default parameters, offline."""
    values = node_params("clutch_controller", overrides=overrides)
    return DecouplingController(VehicleParams.from_values(values), Settings.from_values(values),
                                Gains.from_values(values, "engine_pid"),
                                Gains.from_values(values, "slip_pid"))


@pytest.mark.parametrize("law", ["disturbance_observer", "decoupling"])
@pytest.mark.parametrize("jump", [1e6, 9.99e8])
def test_a_time_jump_takes_one_bounded_step_and_starts_a_new_engagement(law, jump):
    # the observer law took one observer step per 1.5 ms of a jump: 1e6 s cost 6.6 s, a
    # jump to 9.99e8 s (inside the accepted 1e9 s) hours
    ctl = model(law=law)
    for k in range(300):
        ctl.step(k * 1e-3, *SPEEDS)
    fresh = model(law=law)
    start = time.process_time()
    got = ctl.step(jump, 97.0, 45.0, 45.0 / 13.65)
    assert time.process_time() - start < 0.5
    want = fresh.step(jump, 97.0, 45.0, 45.0 / 13.65)
    assert ctl.jumps == 1 and ctl.rejected == 0 and ctl.ignored == 0
    np.testing.assert_array_equal(np.delete(ctl.state, X.jumps, axis=1),
                                  np.delete(fresh.state, X.jumps, axis=1))
    assert got.engine_torque[0] == want.engine_torque[0]
    assert got.clutch_torque[0] == want.clutch_torque[0]


def test_a_gap_up_to_max_sample_gap_is_integrated_as_before():
    # a late sample within the bound is one step of that length (sub-stepped), not a restart
    ctl = model()
    for k in range(300):
        ctl.step(k * 1e-3, *SPEEDS)
    ctl.step(0.299 + MAX_SAMPLE_GAP, *SPEEDS)
    assert ctl.jumps == 0 and ctl.state[0, X.prev_time] == pytest.approx(0.299 + MAX_SAMPLE_GAP)
    assert ctl.state[0, X.observers_started] == 1.0 and np.isfinite(ctl.last.engine_torque[0])


# ------------------------------------------------------------------ over DDS
class Plant:
    """The test plays the plant: states out, the controller's answers (by seq) in, and the
    controller's /diagnostics values."""

    def __init__(self, probe) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from std_msgs.msg import Float64MultiArray

        self.probe = probe
        self.answers: dict[float, tuple[float, float]] = {}
        self.diagnostics: dict[str, str] = {}
        qos = itf.ros_qos(itf.CONTROL_QOS)
        self.pub = probe.node.create_publisher(Float64MultiArray, itf.STATE_TOPIC, qos)
        probe.node.create_subscription(Float64MultiArray, itf.COMMAND_TOPIC, self._on, qos)
        probe.node.create_subscription(DiagnosticArray, itf.DIAGNOSTICS_TOPIC,
                                       self._on_diagnostics, 10)

    def _on(self, msg) -> None:
        self.answers[msg.data[0]] = (msg.data[1], msg.data[2])

    def _on_diagnostics(self, msg) -> None:
        for status in msg.status:
            if status.name.startswith(itf.CONTROLLER_NODE):
                self.diagnostics = {kv.key: kv.value for kv in status.values}

    def exchange(self, seq: int, t: float, speeds=SPEEDS, within: float = 30.0):
        """Send state ``seq`` at plant time ``t`` until it is answered (``within`` s)."""
        deadline = time.monotonic() + within
        while seq not in self.answers and time.monotonic() < deadline:
            self.pub.publish(state_message(seq, t, *speeds))
            self.probe.spin_until(lambda: seq in self.answers, 0.1)
        assert seq in self.answers, f"no answer to state {seq} within {within} s"
        return self.answers[seq]


@pytest.mark.ros
def test_one_state_far_ahead_in_time_does_not_hang_the_controller(procs, probe):
    # feedback_timeout 0 (documented: off): the controller stopped answering at 100 % CPU
    # after one state 9.99e8 s ahead; now it starts a new engagement there, and another when
    # the plant's own time comes back
    procs.start("controller", "clutch_controller", "controller_node", "--ros-args",
                "-p", "feedback_timeout:=0.0")
    plant = Plant(probe)
    ctl = model(feedback_timeout=0.0)
    for seq in range(50):
        plant.exchange(seq, seq * 1e-3)
        ctl.step(seq * 1e-3, *SPEEDS)
    plant.exchange(50, 9.99e8, within=ANSWER_WITHIN)
    ctl.reset()
    for seq in range(51, 80):
        got = plant.exchange(seq, seq * 1e-3, within=ANSWER_WITHIN)
        want = ctl.step(seq * 1e-3, *SPEEDS)
        assert got == pytest.approx((want.engine_torque[0], want.clutch_torque[0]), abs=1e-9)
    assert procs.started["controller"].poll() is None
    log = procs.log("controller")
    assert "new engagement from the measured slip (the plant's time jumped" in log, log


@pytest.mark.ros
def test_states_out_of_order_log_one_line_per_interval_and_count_the_rest(procs, probe):
    # each out-of-order state starts a new engagement ("plant restarted"); each was logged at
    # INFO, unthrottled (316 lines/s)
    procs.start("controller", "clutch_controller", "controller_node")
    plant = Plant(probe)
    for seq in range(100):
        plant.exchange(seq, seq * 1e-3)
    seq, sent, end = 100, 0, time.monotonic() + 1.5
    while time.monotonic() < end:   # ~300 states/s, every other one older than the last
        plant.pub.publish(state_message(seq, seq * 1e-3, *SPEEDS))
        plant.pub.publish(state_message(seq - 50, (seq - 50) * 1e-3, *SPEEDS))
        seq, sent = seq + 1, sent + 1
        probe.executor.spin_once(timeout_sec=0.0)
        time.sleep(0.006)
    plant.exchange(seq, seq * 1e-3, within=ANSWER_WITHIN)
    assert sent > 100
    lines = [line for line in procs.log("controller").splitlines()
             if "new engagement" in line]
    assert 1 <= len(lines) <= 2, lines   # 1.5 s: at most one line per 2 s interval, +1
    assert re.search(r"\(\d+ so far", lines[0]), lines[0]   # the line says how many

    def counted() -> bool:   # every restart is either logged or counted as not logged
        values = plant.diagnostics
        return (int(values.get("restarts", 0)) >= 20
                and int(values.get("log_lines_suppressed", 0))
                >= int(values["restarts"]) - len(lines))

    assert probe.spin_until(counted, 5.0), (sent, len(lines), {
        k: plant.diagnostics.get(k) for k in ("restarts", "log_lines_suppressed", "samples")})
    assert procs.started["controller"].poll() is None
