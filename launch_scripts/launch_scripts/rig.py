"""Rig launcher: plant, controller and recorder as separate processes, then the report.

What ``ros2 launch launch_scripts rig.launch.py`` does on a ROS 2 install, for machines
without the ROS CLI: ``clutch-rig --scenario standard_launch [--mode lockstep|realtime]``
resolves the scenario's parameters (checked before anything starts; ``plan_rig``, which the
launch file calls too), writes them to the run folder as ONE node-specific ROS 2 parameter
file, starts each node the way ``ros2 run`` finds it
(``<prefix>/lib/<package>/<executable>``), waits for the plant to reach the scenario's
duration, stops the others with SIGINT, and prints the report of the recorded bag beside the
offline simulator's figures for the same scenario. Ctrl-C stops everything cleanly.

``--no-record`` starts no recorder: nothing is written but the logs (in a temporary folder,
removed at the end), the plant does not wait for a recorder, and no report is made (there is
no bag to judge); the rig prints the plant's own end-of-run line (periods, wall time, speed,
answers) instead. ``--one-process`` runs the recorder as a third node in the nodes' process,
on their executor (``launch_scripts.one_process``).

Discovery stays on this host (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``) unless the
environment says otherwise; ``--domain-id`` isolates parallel rigs.

``clutch-rig --can virtual`` runs the same launch with CAN between plant and ROS: the
``clutch-can-bench`` process (``clutch_can.can_bench``: the CAN bridge node and the rig
emulator on python-can's virtual bus, the emulator simulating the plant's parameters) takes
the plant node's place; the run is recorded and reported like any other.

Every process the rig starts ends with it, however the rig ends: SIGTERM and SIGHUP stop the
rig as Ctrl-C does; each child is started with the parent-death signal set
(``lifetime.child_preexec``: SIGTERM when the rig goes, even by SIGKILL) and in one process
group of its own (``kill -TERM -- -PGID`` ends them all; Ctrl-C in the terminal reaches the
rig only, which stops them in order).
"""

from __future__ import annotations

import argparse
import contextlib
import os
import shlex
import shutil
import signal
import subprocess
import sys
import tempfile
import time as wall
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from clutch_msgs_config.config import (
    ConfigError,
    Scenario,
    add_setting_arguments,
    dds_environment,
    default_param_files,
    is_vehicle,
    load_scenario,
    node_params,
    parse_sets,
)
from clutch_msgs_config.console import quiet_on_closed_stdout
from clutch_msgs_config.interface import CONTROLLER_NODE, PLANT_NODE
from clutch_msgs_config.lifetime import (
    child_environment,
    child_preexec,
    set_parent_death_signal,
)
from clutch_msgs_config.realtime import idle_while_unwanted, wanted_now

EXIT_CONFIG = 2
EXIT_RUN_FAILED = 1
RECORDER_FIFO = 70  # realtime: the recorder's SCHED_FIFO priority (clutch-record --priority)
# lockstep: the recorder keeps the nodes' priority. The plant waits for it (flow control:
# nothing is lost at any priority); above the nodes (its default, nice -10) it took the CPU
# from the state/command ping-pong that bounds a run, below them (nice +10) a busy machine
# starved it and the plant waited for it (docs/recording.md)
RECORDER_LOCKSTEP_PRIORITY = "none"
CAN_INTERFACES = ("virtual",)  # clutch-rig --can: the emulated bench on python-can's virtual bus
CAN_BRIDGE_NODE = "clutch_can_bridge"  # clutch_can.bridge_node.BRIDGE_NODE
CAN_CHANNEL = "clutch_rig"  # the virtual bus of the can-bench process
EXIT_RECORDING_STOPPED = 3  # clutch_bag.recorder.EXIT_RECORDING_STOPPED
REALTIME_PROCESS = {"process.sched_priority": 80, "process.lock_memory": True,
                    "process.gc": "freeze", "process.cpu_dma_latency": 0}


def find_executable(package: str, executable: str) -> list[str]:
    """The command ``ros2 run package executable`` would start."""
    prefixes = [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    prefixes.append(sys.prefix)
    for prefix in prefixes:
        candidate = Path(prefix) / "lib" / package / executable
        if candidate.is_file() and os.access(candidate, os.X_OK):
            return [str(candidate)]
    module = {"plant_node": "clutch_plant.plant_node",
              "controller_node": "clutch_controller.controller_node",
              "recorder": "clutch_bag.recorder", "player": "clutch_bag.player",
              "report": "clutch_analysis.report",
              "one_process_rig": "launch_scripts.one_process",
              "foxglove_node": "clutch_foxglove.bridge",
              "clutch-can-bench": "clutch_can.can_bench"}[executable]
    return [sys.executable, "-m", module]


def rig_environment(domain_id: int | None = None) -> dict[str, str]:
    """Environment for the rig's processes: this host only, own domain if given."""
    env = dds_environment(dict(os.environ))
    if domain_id is not None:
        env["ROS_DOMAIN_ID"] = str(domain_id)
    env.setdefault("PYTHONUNBUFFERED", "1")
    return env


def write_params_file(path: Path, nodes: Mapping[str, Mapping[str, Any]]) -> Path:
    """A ROS 2 parameter file with every node's resolved values (nested by dots)."""
    doc = {}
    for node, values in nodes.items():
        tree: dict[str, Any] = {}
        for name, value in values.items():
            parts = name.split(".")
            branch = tree
            for part in parts[:-1]:
                branch = branch.setdefault(part, {})
            branch[parts[-1]] = value
        doc[node] = {"ros__parameters": tree}
    path.write_text(yaml.dump(doc, Dumper=_PlainDumper, sort_keys=False))
    return path


class _PlainDumper(yaml.SafeDumper):
    """No YAML aliases: rcl's parameter-file parser refuses them."""

    def ignore_aliases(self, data) -> bool:
        return True


@dataclass(frozen=True)
class RigPlan:
    """One run's resolved parameters per node. Precedence, lowest first: the shipped parameter
    files, extra parameter files (in order), the scenario, then the run's own arguments
    (``--set`` / ``set:=``, the mode, the duration), for either node alike."""

    scenario: Scenario
    mode: str
    duration: float  # s of simulated time; 0: until stopped
    record: bool
    files: tuple[Path, ...]
    sets: dict[str, dict[str, Any]]
    plant: dict[str, Any]
    controller: dict[str, Any]
    one_process: bool = False  # plant and controller in one process, one executor
    foxglove: bool = False     # also serve the run live to Foxglove
    foxglove_port: int = 8765
    can: str = ""              # "virtual": the plant behind CAN (clutch-can-bench)
    bridge: dict[str, Any] | None = None  # the CAN bridge node's values (with ``can``)

    @property
    def sim_time(self) -> bool:
        """Lockstep runs on the plant's /clock: the other nodes use sim time."""
        return self.mode == "lockstep"

    @property
    def in_process_recorder(self) -> bool:
        """The recorder runs as a node in the nodes' process (one process, recorded)."""
        return self.record and self.one_process

    def node_parameters(self) -> dict[str, dict[str, Any]]:
        """Node name -> every parameter it starts with (a node-specific section each)."""
        nodes = {PLANT_NODE: dict(self.plant),
                 CONTROLLER_NODE: {**self.controller, "use_sim_time": self.sim_time}}
        if self.bridge is not None:
            nodes[CAN_BRIDGE_NODE] = dict(self.bridge)
        return nodes

    def describe(self) -> str:
        length = f"{self.duration:g} s" if self.duration > 0 else "until stopped"
        where = ", one process" if self.one_process else (
            f", plant on CAN ({self.can})" if self.can else "")
        return f"{self.scenario.name}, {self.mode}{where}, {length}"


@dataclass(frozen=True)
class RigProcess:
    """One process of a rig run: ``role`` names its log (``<role>.log``) and what it is;
    ``node`` is the node name to give it (None: the process names its own nodes)."""

    role: str
    package: str
    executable: str
    node: str | None = None


def recorder_priority(mode: str) -> list[str]:
    """The recorder's ``--priority`` argument in a rig of ``mode``: in real time below the
    nodes' SCHED_FIFO 80 and above the rest; in lockstep the nodes' own."""
    if mode == "realtime":
        return ["--priority", f"fifo:{RECORDER_FIFO}"]
    return ["--priority", RECORDER_LOCKSTEP_PRIORITY]


def rig_processes(plan: RigPlan) -> tuple[RigProcess, ...]:
    """The processes ``plan`` starts, in start order (``clutch-rig`` and ``rig.launch.py``
    alike): the recorder only for a recorded run whose nodes are not in one process (there
    it is a node of that process), the live view, then the controller and the plant."""
    processes = []
    if plan.record and not plan.one_process:
        processes.append(RigProcess("recorder", "clutch_bag", "recorder"))
    if plan.foxglove:
        processes.append(RigProcess("foxglove", "clutch_foxglove", "foxglove_node"))
    if plan.one_process:  # no node name: it would rename every node of the process
        return (*processes, RigProcess("plant", "launch_scripts", "one_process_rig"))
    processes.append(RigProcess("controller", "clutch_controller", "controller_node",
                                CONTROLLER_NODE))
    if plan.can:  # the process holds the bridge node (and reads the plant's values)
        return (*processes, RigProcess("plant", "clutch_can", "clutch-can-bench"))
    return (*processes, RigProcess("plant", "clutch_plant", "plant_node", PLANT_NODE))


def plan_rig(scenario: str | Path = "standard_launch", *, mode: str = "lockstep",
             duration: float | None = None, params_files: Sequence[str | Path] = (),
             sets: Sequence[str] = (), record: bool = True, one_process: bool = False,
             foxglove: bool = False, foxglove_port: int = 8765, can: str = "") -> RigPlan:
    """Resolve and check a run's parameters before anything starts (ConfigError: why not).

    ``duration`` is simulated seconds (None: the scenario's, 0: no end); ``sets`` are
    ``[NODE:]NAME=VALUE`` items read by ``config.parse_sets`` (``vehicle.*`` one value for both
    nodes: docs/offline.md, "One name, one meaning"); the launch arguments win over every
    file. With ``record``
    the plant waits for the recorder (every topic matched) and, in lockstep, stays at most
    ``record_lead_max`` samples ahead of what the recorder has written. ``can``
    ("virtual") puts the plant behind CAN: the ``clutch_can_bridge`` node's values (the
    plant's vehicle, control period, watchdog and process settings) join the plan.
    """
    if mode not in ("lockstep", "realtime"):
        raise ConfigError(f"mode {mode!r}: expected lockstep or realtime")
    if can and can not in CAN_INTERFACES:
        raise ConfigError(f"--can {can}: expected {' or '.join(CAN_INTERFACES)} (a real bench: "
                          "run the clutch_can_bridge node, docs/can.md)")
    if can and one_process:
        raise ConfigError("--can and --one-process exclude each other (the bench's process "
                          "holds the bridge and the emulator)")
    if not 0 <= foxglove_port <= 65535:
        raise ConfigError(f"foxglove port {foxglove_port}: expected 0..65535")
    files = (*default_param_files(), *map(Path, params_files))
    loaded = load_scenario(scenario)
    by_node = parse_sets(sets)
    # real time: both nodes' threads SCHED_FIFO (where permitted), memory locked, the garbage
    # collector frozen after start-up; --set / set:= still win
    process = REALTIME_PROCESS if mode == "realtime" else {}
    if duration is None:
        duration = loaded.duration
    if not 0 <= duration <= 1e6:
        raise ConfigError(f"duration {duration}: expected seconds in [0, 1e6] (0: no end)")
    resolved = loaded.resolve(files, {
        PLANT_NODE: {
            **process, **by_node[PLANT_NODE], "time_mode": mode, "stop_time": duration,
            # the state's readers: the controller (over DDS unless in the plant's process)
            # and the recorder
            "wait_for_subscribers": int(not one_process) + int(record),
            "wait_for_recorder": record},
        CONTROLLER_NODE: {**process, **by_node[CONTROLLER_NODE]}})
    plant, controller = resolved[PLANT_NODE], resolved[CONTROLLER_NODE]
    if loaded.open_loop is not None:  # the controller node answers with fixed torques
        controller.update({"open_loop.enabled": True,
                           "open_loop.engine_torque": loaded.open_loop["engine_torque"],
                           "open_loop.clutch_torque": loaded.open_loop["clutch_torque"]})
    if can and plant["model"] != "driveline":
        raise ConfigError("--can: the rig emulator runs the driveline model, not "
                          f"{plant['model']!r}")
    bridge = can_bridge_values(plant, mode) if can else None
    return RigPlan(scenario=loaded, mode=mode, duration=float(duration), record=record,
                   files=files, sets=by_node, plant=plant, controller=controller,
                   one_process=one_process, foxglove=foxglove, foxglove_port=foxglove_port,
                   can=can, bridge=bridge)


def can_bridge_values(plant: Mapping[str, Any], mode: str) -> dict[str, Any]:
    """The CAN bridge node's values for an emulated bench simulating ``plant``: the same
    vehicle, the plant's control period as the bench period and its command watchdog, the
    plant's process settings, /clock in lockstep (validated: ConfigError)."""
    values = {k: v for k, v in plant.items() if is_vehicle(k) or k.startswith("process.")}
    values.update({"can.interface": "virtual", "can.channel": CAN_CHANNEL,
                   "bench_period": 1.0 / float(plant["control_rate"]),
                   "command_timeout": plant["command_timeout"],
                   "publish_clock": mode == "lockstep"})
    return dict(node_params(CAN_BRIDGE_NODE, [], values))


def _flag(name: str, text: str) -> bool:
    flag = text.strip().lower()
    if flag not in ("true", "false"):
        raise ConfigError(f"{name}:={text}: expected true or false")
    return flag == "true"


def plan_from_launch_arguments(*, scenario: str, mode: str, duration: str, record: str,
                               params_file: str = "", sets: str = "",
                               one_process: str = "false", foxglove: str = "false",
                               foxglove_port: str = "8765", can: str = "") -> RigPlan:
    """``plan_rig`` from the strings ``ros2 launch`` gives (``rig.launch.py``'s arguments):
    ``duration`` '' (the scenario's) or seconds, ``record``, ``one_process`` and ``foxglove``
    true|false, ``foxglove_port`` a port number, ``params_file`` one path or several
    separated by commas, ``sets`` (the ``set`` argument) [NODE:]NAME=VALUE items separated by
    spaces, ``can`` '' (the plant node) or virtual (as ``clutch-rig --can``)."""
    text = duration.strip()
    try:
        seconds = float(text) if text else None
    except ValueError:
        raise ConfigError(f"duration:={duration}: expected seconds (0: no end)") from None
    try:
        port = int(foxglove_port.strip())
    except ValueError:
        raise ConfigError(f"foxglove_port:={foxglove_port}: expected a port number") from None
    files = [f.strip() for f in params_file.split(",") if f.strip()]
    for path in files:
        if not Path(path).is_file():
            raise ConfigError(f"params_file:={path}: no such file")
    return plan_rig(scenario.strip() or "standard_launch", mode=mode.strip(), duration=seconds,
                    params_files=files, sets=shlex.split(sets),
                    record=_flag("record", record), one_process=_flag("one_process", one_process),
                    foxglove=_flag("foxglove", foxglove), foxglove_port=port,
                    can=can.strip())


def write_launch_parameters(plan: RigPlan, directory: str | Path | None = None) -> Path:
    """The plan as one node-specific ROS 2 parameter file (what rig.launch.py passes to both
    nodes; node-specific sections, so nothing else can outrank the resolved values)."""
    handle, name = tempfile.mkstemp(prefix="clutch_rig_params_", suffix=".yaml",
                                    dir=directory)
    os.close(handle)
    return write_params_file(Path(name), plan.node_parameters())


def start_child(command: Sequence[str], *, group: int = 0, **popen: Any) -> subprocess.Popen:
    """``Popen`` for a process of the rig: it gets SIGTERM when this process goes (set before
    its exec), knows this process as its launcher (``lifetime.PARENT_ENV``) and joins process
    group ``group`` (0: a new one; a group whose members have all ended: a new one)."""
    popen["env"] = child_environment(popen.get("env") or os.environ)
    try:
        return subprocess.Popen(list(command), preexec_fn=child_preexec(), process_group=group,
                                **popen)
    except (OSError, subprocess.SubprocessError):
        if not group:
            raise
        return subprocess.Popen(list(command), preexec_fn=child_preexec(), process_group=0,
                                **popen)


class Rig:
    """The processes of one run; ``stop()`` ends them in order, SIGINT first."""

    def __init__(self, env: dict[str, str], log_dir: Path) -> None:
        self.env = env
        self.log_dir = log_dir
        self.processes: dict[str, subprocess.Popen] = {}
        self.group = 0  # the process group of the rig's children (0: not made yet)

    def start(self, name: str, command: Sequence[str], *,
              console_stderr: bool = False) -> subprocess.Popen:
        """Start ``command`` logging to ``<name>.log``; with ``console_stderr`` its stderr
        (its one-line fatal errors) stays on ours and its ROS log goes to the file."""
        log = open(self.log_dir / f"{name}.log", "w")  # noqa: SIM115 - lives with the process
        env = {**self.env, "RCUTILS_LOGGING_USE_STDOUT": "1"} if console_stderr else self.env
        process = start_child(list(command), group=self.group, env=env, stdout=log,
                              stderr=None if console_stderr else subprocess.STDOUT)
        self.group = self.group or process.pid
        self.processes[name] = process
        return process

    def stop(self, *names: str, timeout: float = 10.0) -> None:
        """SIGINT to all of ``names`` at once (default: every process), then wait for each
        (SIGTERM, then SIGKILL, after ``timeout``)."""
        running = [p for p in (self.processes.get(n) for n in names or list(self.processes))
                   if p is not None and p.poll() is None]
        for process in running:
            process.send_signal(signal.SIGINT)
        for process in running:
            try:
                process.wait(timeout)
            except subprocess.TimeoutExpired:
                process.terminate()
                try:
                    process.wait(3)
                except subprocess.TimeoutExpired:
                    process.kill()
                    process.wait()

    def tail(self, name: str, lines: int = 5) -> str:
        path = self.log_dir / f"{name}.log"
        text = path.read_text(errors="replace").strip().splitlines() if path.exists() else []
        return "\n".join(text[-lines:])


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="clutch-rig", description=__doc__.split("\n")[0])
    parser.add_argument("--scenario", default="standard_launch",
                        help="scenario name or YAML path (default standard_launch)")
    parser.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep",
                        help="lockstep: deterministic, faster than real time (default); "
                        "realtime: the plant steps on the wall clock")
    parser.add_argument("--duration", type=float, help="seconds of simulated time")
    add_setting_arguments(parser)
    parser.add_argument("--runs-dir", default="runs", help="where run folders go")
    parser.add_argument("--no-record", action="store_true",
                        help="start no recorder: no bag, no report (the plant's end-of-run "
                        "line instead)")
    parser.add_argument("--domain-id", type=int, help="ROS_DOMAIN_ID for this rig")
    parser.add_argument("--one-process", action="store_true",
                        help="plant, controller and recorder in one process on one executor "
                        "(faster lockstep)")
    parser.add_argument("--foxglove", action="store_true",
                        help="also serve the run live to Foxglove (clutch-foxglove)")
    parser.add_argument("--foxglove-port", type=int, default=8765,
                        help="port of the Foxglove WebSocket server (default 8765)")
    parser.add_argument("--can", choices=CAN_INTERFACES, default="",
                        help="the plant behind CAN: virtual runs the rig emulator and the CAN "
                        "bridge on python-can's virtual bus (clutch-can-bench) in the plant "
                        "node's place (docs/can.md)")
    parser.add_argument("--timeout", type=float, default=120.0,
                        help="wall seconds to wait for the plant before giving up")
    return parser


class _ReportProcess:
    """``clutch-report`` of the run's bag in its own process (``clutch_analysis.report_worker``),
    started with the rig: it loads the report and its libraries (most of a short run's report
    time) at SCHED_IDLE, on CPU time the rig leaves idle, and reports once ``make()`` says the
    bag is closed. Left without ``make()`` it exits without a report."""

    def __init__(self, bag_dir: Path, out_dir: Path) -> None:
        self.process = start_child(  # its own group: Ctrl-C stops the rig, not the report
            [sys.executable, "-m", "clutch_analysis.report_worker", str(bag_dir), "-o",
             str(out_dir)], stdin=subprocess.PIPE, text=True)

    def make(self) -> int:
        """Make the report now (its lines on our stdout); its exit code."""
        sys.stdout.flush()
        with contextlib.suppress(BrokenPipeError):
            self.process.stdin.write("go\n")
        self.process.stdin.close()
        return self.process.wait()

    def __enter__(self) -> _ReportProcess:
        return self

    def __exit__(self, *exc_info) -> None:
        if self.process.poll() is None:
            with contextlib.suppress(BrokenPipeError):
                self.process.stdin.close()  # end of input: no report
            try:
                self.process.wait(10)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()


def _offline_worker_setup(inherited: Sequence[int]) -> None:
    """The offline worker ends with the rig, leaves Ctrl-C to it, closes the ``inherited``
    descriptors that are not its own (the report worker's input: its end is the rig's) and
    runs at SCHED_IDLE, on CPU time the rig's start-up and run leave free (it is wanted only
    after the bag's report; ``_Offline.result`` asks for normal priority then)."""
    idle_while_unwanted()
    set_parent_death_signal()
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    for sig in (signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, signal.SIG_DFL)
    for fd in inherited:
        with contextlib.suppress(OSError):
            os.close(fd)


class _Offline:
    """The offline simulator's report of the plan's scenario, computed in a child process
    from the rig's start (it needs no bag: a one-process rig's start-up leaves a core idle),
    printed after the bag's report."""

    def __init__(self, plan: RigPlan, inherited: Sequence[int] = ()) -> None:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        self.pool = ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("fork"),
                                        initializer=_offline_worker_setup,
                                        initargs=(tuple(inherited),))
        self.future = self.pool.submit(offline_report, plan.scenario, list(plan.files),
                                       plan.sets, plan.duration)

    def result(self) -> str:
        if not self.future.done():
            for pid in list(getattr(self.pool, "_processes", None) or {}):
                wanted_now(pid)
        try:
            return self.future.result()
        except Exception as exc:  # the bag's report stands; say why the comparison is missing
            return f"\noffline simulator: not available ({exc})"

    def cancel(self) -> None:
        self.pool.shutdown(wait=False, cancel_futures=True)

    def __enter__(self) -> _Offline:
        return self

    def __exit__(self, *exc_info) -> None:
        self.cancel()


def offline_report(scenario: Scenario, files: list[Path], sets: dict[str, dict[str, Any]],
                   duration: float) -> str:
    """The offline simulator's launch metrics for a rig run, as the rig prints them."""
    from clutch_analysis.metrics import format_metrics
    from clutch_sim.closed_loop import simulate

    offline = simulate(scenario, files=files, plant_overrides=sets[PLANT_NODE],
                       controller_overrides=sets[CONTROLLER_NODE], duration=duration)
    return format_metrics(offline.metrics, "\noffline simulator, same scenario (no ROS)")


@quiet_on_closed_stdout
def main(args: list[str] | None = None) -> int:
    options = build_parser().parse_args(args)
    try:
        if options.duration is not None and options.duration <= 0:
            raise ConfigError("--duration must be positive (an open-ended rig: ros2 launch "
                              "... duration:=0, or the nodes by hand)")
        plan = plan_rig(options.scenario, mode=options.mode, duration=options.duration,
                        params_files=options.params_file, sets=options.set,
                        record=not options.no_record,
                        one_process=options.one_process, foxglove=options.foxglove,
                        foxglove_port=options.foxglove_port, can=options.can)
    except ConfigError as exc:
        print(f"clutch-rig: configuration error: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    scenario = plan.scenario
    stamp = wall.strftime("%Y%m%d-%H%M%S")
    can = f"_can-{plan.can}" if plan.can else ""
    run_dir = Path(options.runs_dir) / f"{stamp}_{scenario.name}_{options.mode}{can}"
    if options.no_record:
        run_dir = Path(tempfile.mkdtemp(prefix="clutch-rig-"))
    run_dir.mkdir(parents=True, exist_ok=True)
    params_file = write_params_file(run_dir / "params.yaml", plan.node_parameters())
    if not plan.record:  # no bag: no report to make (the temporary folder holds the logs)
        try:
            return _run(options, plan, run_dir, params_file, None)
        finally:
            shutil.rmtree(run_dir, ignore_errors=True)
    with _ReportProcess(run_dir / "bag", run_dir) as report, \
            _Offline(plan, [report.process.stdin.fileno()]) as offline:
        return _run(options, plan, run_dir, params_file, report, offline)


def _interrupt(signum: int, _frame) -> None:
    raise KeyboardInterrupt(signal.Signals(signum).name)


def _run(options: argparse.Namespace, plan: RigPlan, run_dir: Path, params_file: Path,
         report: _ReportProcess | None, offline: _Offline | None = None) -> int:
    """The rig's processes, then the bag's report and the offline comparison (computed
    meanwhile by ``offline``; no report, ``report`` None: the plant's end-of-run line)."""
    duration = plan.duration
    bag_dir = run_dir / "bag"
    env = rig_environment(options.domain_id)
    rig = Rig(env, run_dir)
    sim = ["-p", "use_sim_time:=true"] if plan.sim_time else []  # the recorder's
    ros_args = ["--ros-args", "--params-file", str(params_file)]
    print(f"clutch-rig: {plan.describe()} -> {run_dir if plan.record else 'no bag'}",
          flush=True)
    interrupted = False
    # SIGTERM (a test runner's timeout, kill) and SIGHUP (the terminal closed) stop the rig
    # in order as Ctrl-C does
    previous = {sig: signal.signal(sig, _interrupt)
                for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)}
    started = wall.monotonic()
    recorder_process: subprocess.Popen | None = None
    try:
        for process in rig_processes(plan):
            command = find_executable(process.package, process.executable)
            if process.role == "recorder":
                command += ["-o", str(bag_dir), *recorder_priority(plan.mode)]
                recorder_process = rig.start("recorder", [*command, "--ros-args", *sim]
                                             if sim else command, console_stderr=True)
            elif process.role == "foxglove":
                rig.start("foxglove", [*command, "--ros-args", "-p",
                                       f"port:={plan.foxglove_port}", *sim])
                print(f"clutch-rig: live in Foxglove at ws://127.0.0.1:{plan.foxglove_port}",
                      flush=True)
            elif plan.in_process_recorder and process.role == "plant":
                # its log is plant.log (every node's lines); the recorder's fatal line on ours
                plant_process = rig.start("plant", [*command, "--record", str(bag_dir),
                                                    *ros_args], console_stderr=True)
            else:  # plant.log of a one-process rig or a CAN bench: each of its nodes' lines
                last = rig.start(process.role, [*command, *ros_args])
                if process.role == "plant":
                    plant_process = last
        deadline = wall.monotonic() + options.timeout + duration
        while plant_process.poll() is None:
            if recorder_process is not None and recorder_process.poll() is not None:
                # e.g. disk full: end the engagement
                rig.stop("controller")      # the plant's watchdog opens the clutch
                wall.sleep(0.5)
                rig.stop("plant")
                print(_recorder_stopped(recorder_process.returncode, run_dir, "recorder.log",
                                        "controller, then plant stopped"), file=sys.stderr)
                return EXIT_RUN_FAILED
            if wall.monotonic() > deadline:
                print(f"clutch-rig: the plant did not finish within "
                      f"{options.timeout + duration} s; stopping\n{rig.tail('plant')}",
                      file=sys.stderr)
                rig.stop()
                return EXIT_RUN_FAILED
            wall.sleep(0.05)
    except KeyboardInterrupt:
        interrupted = True
        print("clutch-rig: interrupted, stopping the rig", file=sys.stderr)
    finally:
        # the plant ends when the recorder has written its last state; the recorder drains
        # what is still queued before it closes the bag
        rig.stop("plant")
        rig.stop("controller", "recorder")
        rig.stop()  # the live view, if any
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    elapsed = wall.monotonic() - started
    for name, process in rig.processes.items():
        if process.returncode not in (0, -signal.SIGINT) and not interrupted:
            if (name == "plant" and plan.in_process_recorder
                    and process.returncode == EXIT_RECORDING_STOPPED):
                print(_recorder_stopped(process.returncode, run_dir, "plant.log",
                                        "the nodes' process ended with it"),
                      file=sys.stderr)
            else:
                print(f"clutch-rig: {name} exited with {process.returncode}:\n"
                      f"{rig.tail(name)}", file=sys.stderr)
            if name != "foxglove":  # no live view is no reason to drop the run
                return EXIT_RUN_FAILED
    print(f"clutch-rig: run finished in {elapsed:.1f} s wall", flush=True)
    if report is None:
        print(f"clutch-rig: plant: {plant_summary(run_dir / 'plant.log')}\n"
              "clutch-rig: no bag kept (--no-record), so no report", flush=True)
        return 0 if not interrupted else EXIT_RUN_FAILED
    code = report.make()
    if code == 0 and offline is not None:
        print(offline.result())
    return code


def plant_summary(log: Path) -> str:
    """The plant's end-of-run line from its log ('3000 periods in 1.2 s wall (2.5x real
    time, ...); answered ...'), or why there is none."""
    text = log.read_text(errors="replace") if log.exists() else ""
    lines = [line.partition(" reached: ")[2] for line in text.splitlines()
             if "stop_time" in line and " reached: " in line]
    return lines[-1] if lines else f"no end-of-run line in {log.name} (stopped early)"


def _recorder_stopped(code: int, run_dir: Path, log: str, ended: str) -> str:
    """What the rig says when the recorder stopped during the run (exit ``code``; ``ended``:
    how the engagement ended)."""
    why = ("its line above says why" if code == EXIT_RECORDING_STOPPED
           else f"killed by signal {-code}" if code < 0 else f"exit code {code}")
    return (f"clutch-rig: the recorder stopped ({why}; its log: {run_dir / log}); the "
            f"engagement was ended: {ended}"
            + ("" if code == EXIT_RECORDING_STOPPED else
               f"; the bag has no clean end: run clutch-bag-reindex {run_dir / 'bag'}"))


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
