"""The plant's vehicle on /clutch_rig/vehicle and the controller's check of it, over DDS with
the nodes in their own processes: a plant in another gear (or with another mass) than the
controller's model is reported on /diagnostics naming the parameter and both values; with
``vehicle_mismatch`` adopt the controller plans with the plant's vehicle from the first
sample (the run is the offline one of that vehicle), with refuse the clutch stays open;
agreeing vehicles report no mismatch, and messages that are no vehicle are refused, counted
and logged while the node lives. The message format itself is checked offline."""

from __future__ import annotations

import json

import numpy as np
import pytest
from ros_helpers import StateListener

from clutch_msgs_config import interface as itf
from clutch_msgs_config.config import node_params

CONTROLLER_STATUS = f"{itf.CONTROLLER_NODE}: decoupling"


def _controller_statuses(listener: StateListener) -> list:
    return [s for msg in listener.diagnostics for s in msg.status if s.name == CONTROLLER_STATUS]


def _value(status, key: str) -> str:
    return next(kv.value for kv in status.values if kv.key == key)


def _start(procs, plant: list[str], controller: list[str], stop_time: float) -> None:
    """A lockstep plant (waiting for the controller and the probe) and a controller."""
    procs.start("plant", "clutch_plant", "plant_node", "--ros-args", "-p",
                "time_mode:=lockstep", "-p", f"stop_time:={stop_time}", "-p",
                "wait_for_subscribers:=2", *plant)
    procs.start("controller", "clutch_controller", "controller_node", "--ros-args", "-p",
                "use_sim_time:=true", *controller)


def _run_to_end(procs, probe, listener: StateListener, stop_time: float) -> None:
    assert probe.spin_until(lambda: listener.rows and listener.rows[-1]["time"]
                            >= stop_time - 1e-9, 60.0), procs.log("plant") + procs.log(
        "controller")
    probe.spin_for(1.2)  # the controller's next /diagnostics


def test_the_vehicle_message_reads_back_and_refuses_what_is_not_one():
    values = node_params("clutch_plant", overrides={"vehicle.gear": 2})
    text = itf.vehicle_message("clutch_plant", values)
    node, vehicle = itf.read_vehicle_message(text)
    doc = json.loads(text)
    assert node == "clutch_plant" and doc["gear"] == 2
    assert doc["ratio"] == pytest.approx(2.1 * 3.9)
    assert vehicle == itf.vehicle_values(values) and set(vehicle) == set(itf.VEHICLE_NAMES)
    assert doc["identity"] != itf.vehicle_identity(node_params("clutch_plant"))

    def changed(**edit):
        bad = json.loads(text)
        bad["vehicle"].update(edit)
        return json.dumps(bad)

    for bad, words in [
        ("{not json", "not JSON"),
        (text.replace('"vehicle.gear": 2', '"vehicle.gear": NaN'), "not a number"),
        (changed(**{"vehicle.mass": "heavy"}), "vehicle.mass"),
        (changed(**{"vehicle.warp_drive": 1.0}), "unknown names ['vehicle.warp_drive']"),
        (changed(**{"vehicle.gear": 9}), "does not exist"),
        (text.replace('"vehicle.mass": 1200.0', '"vehicle.mass": 1e999'), "not finite"),
        (changed(**{"vehicle.mass": 1800.0}), "not the one of its values"),
        ("[" * 5000 + "]" * 5000, "nested too deeply"),
        (json.dumps([1.0]), "not an object"),
        ("x" * (itf.VEHICLE_MESSAGE_MAX + 1), "at most"),
        (json.dumps({"node": 3, "identity": "", "vehicle": {}}), "short texts"),
    ]:
        with pytest.raises(ValueError) as error:
            itf.read_vehicle_message(bad)
        assert words in str(error.value), (bad[:80], str(error.value))


@pytest.mark.ros
def test_a_plant_in_second_gear_is_reported_and_adopted_from_the_first_sample(procs, probe):
    from diagnostic_msgs.msg import DiagnosticStatus
    from std_msgs.msg import Float64MultiArray

    stop_time = 3.0  # the clutch sticks at 2.256 s
    listener = StateListener(probe)
    status_rows: list = []
    probe.node.create_subscription(Float64MultiArray, itf.CONTROLLER_STATUS_TOPIC,
                                   lambda m: status_rows.append(list(m.data)),
                                   itf.ros_qos(itf.CONTROL_QOS))
    _start(procs, ["-p", "vehicle.gear:=2"], [], stop_time)
    _run_to_end(procs, probe, listener, stop_time)
    statuses = _controller_statuses(listener)
    assert statuses, procs.log("controller")
    words = "vehicle.gear 2 (plant) vs 1 (controller)"
    running = [s for s in statuses if "feedback stale" not in s.message]  # before the end
    assert running and all(words in s.message and s.level == DiagnosticStatus.WARN
                           for s in running), [s.message for s in statuses]
    last = statuses[-1]
    assert "vehicle.gear 2 vs 1" in _value(last, "vehicle")
    assert int(_value(last, "vehicle_mismatches")) == 1
    log = procs.log("controller")
    assert log.count("vehicle.gear 2 (plant) vs 1 (controller)") == 1, log
    # the probe may lose samples when it falls behind (the plant waits for the controller
    # only): each one heard is compared at its seq
    engine = np.array([r["engine_speed"] for r in listener.rows])
    seq = np.array([r["seq"] for r in listener.rows], dtype=int)
    assert len(engine) > stop_time * 500 and seq[-1] == round(stop_time * 1000)
    assert engine.min() >= 90.0
    assert not any(r["engine_stalled"] > 0.5 for r in listener.rows)
    assert listener.rows[-1]["clutch_stuck"] > 0.5
    locked = itf.CONTROLLER_STATUS_LABELS.index("locked")
    assert status_rows and status_rows[-1][locked] > 0.5
    # planned with the plant's vehicle from sample 0: the offline run of gear 2 on both
    from clutch_sim.closed_loop import simulate_batch

    plant = node_params("clutch_plant", overrides={"vehicle.gear": 2, "stop_time": stop_time})
    controller = node_params("clutch_controller", overrides={"vehicle.gear": 2})
    offline = simulate_batch([plant], [controller], stop_time)
    np.testing.assert_allclose(engine, offline["engine_speed"][0][seq], atol=1e-6)


@pytest.mark.ros
def test_with_refuse_a_heavier_plant_keeps_the_clutch_open(procs, probe):
    from diagnostic_msgs.msg import DiagnosticStatus

    stop_time = 1.5
    listener = StateListener(probe)
    _start(procs, ["-p", "vehicle.mass:=1800.0"], ["-p", "vehicle_mismatch:=refuse"],
           stop_time)
    _run_to_end(procs, probe, listener, stop_time)
    assert max(r["clutch_capacity"] for r in listener.rows) == 0.0
    assert min(r["engine_speed"] for r in listener.rows) > 95.0
    last = _controller_statuses(listener)[-1]
    assert last.level == DiagnosticStatus.ERROR, last
    assert "vehicle.mass 1800.0 (plant) vs 1200.0 (controller)" in last.message
    assert "refusing to engage" in last.message


@pytest.mark.ros
def test_agreeing_vehicles_report_nothing_and_bad_vehicle_messages_are_refused(procs, probe):
    from std_msgs.msg import String

    stop_time = 0.5
    listener = StateListener(probe)
    _start(procs, [], [], stop_time)
    _run_to_end(procs, probe, listener, stop_time)
    last = _controller_statuses(listener)[-1]
    identity = itf.vehicle_identity(node_params("clutch_plant"))
    assert _value(last, "vehicle") == f"agrees with {itf.PLANT_NODE} ({identity})"
    assert int(_value(last, "vehicle_mismatches")) == 0
    assert "differs" not in procs.log("controller")
    # messages that are no vehicle, as anyone on the graph could publish them
    good = json.loads(itf.vehicle_message("clutch_plant", node_params("clutch_plant")))
    wrong_type = {**good, "vehicle": {**good["vehicle"], "vehicle.gear": "2"}}
    bad = ["{", json.dumps(wrong_type), '{"vehicle": {"vehicle.gear": NaN}}',
           json.dumps({**good, "vehicle": {**good["vehicle"], "vehicle.flux": 1.0}}),
           "9" * 100_000, json.dumps([good])]
    pub = probe.node.create_publisher(String, itf.VEHICLE_TOPIC, itf.ros_qos(itf.VEHICLE_QOS))
    assert probe.spin_until(lambda: pub.get_subscription_count() > 0, 10.0)
    for text in bad:
        pub.publish(String(data=text))
        probe.spin_for(0.15)
    n = len(listener.diagnostics)
    assert probe.spin_until(lambda: any(
        s.name == CONTROLLER_STATUS and int(_value(s, "refused_vehicle_messages")) == len(bad)
        for msg in listener.diagnostics[n:] for s in msg.status), 10.0), procs.log("controller")
    assert procs.started["controller"].poll() is None
    log = procs.log("controller")
    assert log.count(f"refused a message on {itf.VEHICLE_TOPIC}") == 1, log  # one per 2 s
    assert "Traceback" not in log
    last = _controller_statuses(listener)[-1]
    assert _value(last, "vehicle").startswith("agrees"), _value(last, "vehicle")
