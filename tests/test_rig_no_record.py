"""``clutch-rig --no-record`` and ``rig.launch.py record:=false``: no recorder at all (no
process, no node), no bag, the plant does not wait for one, and the run ends with the
plant's own end-of-run line instead of a report."""

from __future__ import annotations

from pathlib import Path

import pytest

from launch_scripts.rig import plan_from_launch_arguments, plan_rig, rig_processes

RECORDER_NODE = "clutch_recorder"  # clutch_bag.recorder.RECORDER_NODE


def _descendants(root: int) -> dict[int, str]:
    """pid -> command line of every living process under ``root`` (from /proc)."""
    parents: dict[int, int] = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                stat = (entry / "stat").read_text()
            except OSError:
                continue
            parents[int(entry.name)] = int(stat.rpartition(")")[2].split()[1])
    found: dict[int, str] = {}
    frontier = [root]
    while frontier:
        parent = frontier.pop()
        for pid, ppid in parents.items():
            if ppid == parent and pid not in found:
                try:
                    found[pid] = (Path(f"/proc/{pid}/cmdline").read_bytes()
                                  .replace(b"\0", b" ").decode(errors="replace"))
                except OSError:
                    continue
                frontier.append(pid)
    return found


@pytest.mark.ros
@pytest.mark.parametrize("layout", [[], ["--one-process"]], ids=["two_processes", "one_process"])
def test_no_record_run_starts_no_recorder_and_keeps_no_bag(procs, probe, tmp_path, layout):
    runs = tmp_path / "runs"
    rig = procs.start("rig", "launch_scripts", "clutch-rig", "--no-record", "--duration", "1",
                      "--runs-dir", str(runs), "--domain-id", str(procs.domain), *layout)
    commands: set[str] = set()
    nodes: set[str] = set()
    while rig.poll() is None:  # the rig's processes and the graph, all along the run
        commands.update(_descendants(rig.pid).values())
        nodes.update(probe.node.get_node_names())
        probe.spin_for(0.05)
    out = procs.log("rig")
    assert rig.returncode == 0, out
    assert any("plant_node" in c or "one_process" in c for c in commands), commands
    assert not any("recorder" in c or "report_worker" in c for c in commands), commands
    assert "clutch_plant" in nodes and RECORDER_NODE not in nodes, nodes
    assert not runs.exists() or not any(runs.rglob("*.mcap"))
    # the plant started without a recorder and says how the run went
    assert "clutch-rig: plant: 1000 periods in" in out and "answered 1000" in out, out
    assert "no bag kept (--no-record), so no report" in out
    assert "launch metrics" not in out and "offline simulator" not in out


def test_record_false_starts_the_same_nodes_without_the_recorder():
    # rig.launch.py starts exactly rig_processes(plan), as clutch-rig does
    for one_process in ("false", "true"):
        plans = {record: plan_from_launch_arguments(
            scenario="", mode="lockstep", duration="1", record=record, one_process=one_process)
            for record in ("true", "false")}
        with_bag, without = (rig_processes(plans[r]) for r in ("true", "false"))
        assert not any(p.role == "recorder" for p in without)
        assert [p for p in with_bag if p.role != "recorder"] == list(without)
        plant = plans["false"].plant
        assert plant["wait_for_recorder"] is False
        assert plant["wait_for_subscribers"] == (1 if one_process == "false" else 0)
    # one process, recorded: the recorder is a node of the nodes' process, no process of its own
    one = plan_rig("standard_launch", one_process=True, record=True)
    assert one.in_process_recorder
    assert [p.executable for p in rig_processes(one)] == ["one_process_rig"]
    assert [p.executable for p in rig_processes(plan_rig("standard_launch"))] == [
        "recorder", "controller_node", "plant_node"]

