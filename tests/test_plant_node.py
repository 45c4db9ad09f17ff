"""Plant node over DDS: the realistic plant's state fields and topics, live actuator faults,
and lockstep flow control against the recorder."""

from __future__ import annotations

import math

import pytest
from ros_helpers import StateListener, set_param

from clutch_msgs_config import interface as itf


@pytest.mark.ros
def test_engagement_heats_the_plates_on_the_state_and_their_own_topic(procs, probe):
    from std_msgs.msg import Float64
    from std_srvs.srv import Trigger

    temperatures: list[float] = []
    probe.node.create_subscription(Float64, itf.SIGNAL_TOPICS["plate_temperature"],
                                   lambda m: temperatures.append(m.data),
                                   itf.ros_qos(itf.SIGNAL_QOS))
    listener = StateListener(probe)
    # the plant holds time at 0 until the controller and this probe listen
    procs.start("plant", "clutch_plant", "plant_node", "--ros-args", "-p",
                "clutch.initial_temperature:=30.0", "-p", "wait_for_subscribers:=2")
    procs.start("controller", "clutch_controller", "controller_node")
    # a realtime run: a stall of the machine past the 0.1 s watchdog opens the clutch and
    # the engagement restarts (more slip, more heat). Such a run is restarted (~/reset) and
    # the first one without the plant's safe state is judged; 3 runs at most
    start = 0
    for _ in range(3):
        assert probe.spin_until(lambda s=start: len(listener.rows) > s
                                and listener.rows[-1]["clutch_stuck"] > 0.5, 30.0), \
            procs.log("plant") + procs.log("controller")
        probe.spin_for(0.2)
        rows = listener.rows[start:]
        if not any(r["commands_stale"] > 0.5 for r in rows):
            break
        n = len(listener.rows)
        answer = probe.call(Trigger, f"/{itf.PLANT_NODE}/{itf.PLANT_RESET_SERVICE}",
                            Trigger.Request())
        assert answer.success, answer.message
        assert probe.spin_until(lambda n=n: any(r["time"] < 0.01 for r in listener.rows[n:]),
                                10.0)
        start = next(i for i in range(n, len(listener.rows))
                     if listener.rows[i]["time"] < 0.01)
    else:
        pytest.fail("3 runs, each with the plant's safe state")
    first_stuck = next(i for i, r in enumerate(rows) if r["clutch_stuck"] > 0.5)
    before, after = rows[:first_stuck], rows[first_stuck:]
    assert all(math.isnan(r["slip_rate_at_lock"]) for r in before)
    assert all(r["slip_rate_at_lock"] < -1.0 for r in after)  # the slip was closing
    # the standard launch dissipates ~3.3 kJ into 3000 J/K: about 1.1 K above the start
    assert rows[0]["plate_temperature"] == pytest.approx(30.0, abs=0.01)
    assert after[-1]["plate_temperature"] == pytest.approx(31.1, abs=0.3)
    assert all(r["friction_coefficient"] == pytest.approx(0.35) for r in before)
    # the Float64 topic carries the same values (at signal_rate)
    assert temperatures and min(temperatures) >= 29.99
    assert max(temperatures) == pytest.approx(
        max(r["plate_temperature"] for r in listener.rows), abs=0.05)


@pytest.mark.ros
def test_live_actuator_faults_act_in_the_plant_kernel(procs, probe):
    from std_msgs.msg import Float64

    listener = StateListener(probe)
    procs.start("plant", "clutch_plant", "plant_node", "--ros-args", "-p",
                "command_timeout:=0.0")
    engine = probe.node.create_publisher(Float64, itf.ENGINE_TORQUE_CMD_TOPIC,
                                         itf.ros_qos(itf.CONTROL_QOS))

    def produced_settles_at(value: float) -> bool:
        return probe.spin_until(lambda: bool(listener.rows) and listener.rows[-1][
            "engine_torque"] == pytest.approx(value, abs=1e-9), 10.0)

    assert probe.spin_until(lambda: engine.get_subscription_count() > 0, 10.0)
    engine.publish(Float64(data=3.0))
    assert produced_settles_at(3.0), procs.log("plant")
    assert set_param(probe, "clutch_plant", "faults.actuator_offset.engine", 2.0).successful
    assert produced_settles_at(5.0)
    assert set_param(probe, "clutch_plant", "faults.engine_torque_error", 0.5).successful
    assert produced_settles_at(1.5 * 3.0 + 2.0)
    refused = set_param(probe, "clutch_plant", "faults.engine_torque_error", 5.0)
    assert not refused.successful and refused.reason


class RecorderStandIn:
    """The test plays controller and recorder: answers every state, reports progress."""

    def __init__(self, probe) -> None:
        from std_msgs.msg import Float64MultiArray, MultiArrayDimension

        self.probe = probe
        self.states: list[float] = []
        self.command = probe.node.create_publisher(Float64MultiArray, itf.COMMAND_TOPIC,
                                                   itf.ros_qos(itf.CONTROL_QOS))
        self.progress = probe.node.create_publisher(Float64MultiArray,
                                                    itf.RECORDER_PROGRESS_TOPIC,
                                                    itf.ros_qos(itf.PROGRESS_QOS))
        self.msg = Float64MultiArray()
        self.msg.layout.dim = [MultiArrayDimension(
            label=",".join(itf.RECORDER_PROGRESS_LABELS), size=4, stride=4)]
        probe.node.create_subscription(Float64MultiArray, itf.STATE_TOPIC, self._on,
                                       itf.ros_qos(itf.CONTROL_QOS))

    def _on(self, msg) -> None:
        from std_msgs.msg import Float64MultiArray

        seq = msg.data[0]
        self.states.append(seq)
        self.command.publish(Float64MultiArray(data=[seq, 0.0, 0.0]))

    def greet(self) -> None:
        """What a controller sends before its first state (seq -1: a safe command)."""
        from std_msgs.msg import Float64MultiArray

        if not self.states:
            self.command.publish(Float64MultiArray(data=[-1.0, 0.0, 0.0]))

    def report(self, seq: float) -> None:
        # this "recorder" records the state topic only, and has matched it
        mask = float(itf.topic_mask([itf.STATE_TOPIC]))
        self.msg.data = [float(seq), mask, mask, -1.0]  # no signal topics recorded
        self.progress.publish(self.msg)


def _lockstep_plant_waiting_for_recorder(procs, probe) -> RecorderStandIn:
    """A lockstep plant that waits for a recorder and leads it by at most 20 samples, greeted
    by the stand-in controller."""
    stand_in = RecorderStandIn(probe)
    procs.start("plant", "clutch_plant", "plant_node", "--ros-args", "-p",
                "time_mode:=lockstep", "-p", "wait_for_subscribers:=1", "-p",
                "wait_for_recorder:=true", "-p", "record_lead_max:=20")
    assert probe.spin_until(lambda: stand_in.command.get_subscription_count() > 0, 20.0)
    probe.node.create_timer(0.01, stand_in.greet)
    return stand_in


@pytest.mark.ros
def test_lockstep_plant_waits_for_the_recorder_and_never_leads_it_by_more_than_allowed(
        procs, probe):
    stand_in = _lockstep_plant_waiting_for_recorder(procs, probe)
    probe.spin_for(1.0)
    assert stand_in.states == [], "the plant must not start before the recorder reports"
    stand_in.report(-1)
    assert probe.spin_until(lambda: stand_in.states, 10.0), procs.log("plant")
    probe.spin_for(1.0)  # answered at once, but the recorder has written nothing yet
    assert max(stand_in.states) == 19  # state 19 leads "-1" by 20
    assert stand_in.states == sorted(set(stand_in.states)), "no re-send while waiting"
    stand_in.report(10)
    assert probe.spin_until(lambda: max(stand_in.states) >= 30, 10.0)
    probe.spin_for(0.5)
    assert max(stand_in.states) == 30
    assert stand_in.states == [float(k) for k in range(31)]


@pytest.mark.ros
def test_a_recorder_progress_report_with_impossible_values_is_refused_and_the_wait_goes_on(
        procs, probe):
    stand_in = _lockstep_plant_waiting_for_recorder(procs, probe)
    mask = float(itf.topic_mask([itf.STATE_TOPIC]))
    for data in ([-1.0, math.nan, mask, -1.0], [-1.0, mask, math.inf, -1.0],
                 [math.inf, mask, mask, -1.0], [-1.0, -mask, mask, -1.0]):
        stand_in.msg.data = data
        stand_in.progress.publish(stand_in.msg)
        probe.spin_for(0.3)
    assert procs.started["plant"].poll() is None, procs.log("plant")
    assert stand_in.states == [], "an impossible report must not start the plant"
    assert "refused a recorder progress report" in procs.log("plant")
    stand_in.report(-1)  # a real recorder's report: the run goes on as ever
    assert probe.spin_until(lambda: stand_in.states, 10.0), procs.log("plant")
    probe.spin_for(1.0)
    assert max(stand_in.states) == 19
