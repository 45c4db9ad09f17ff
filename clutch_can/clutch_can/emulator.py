"""The rig emulator: the simulated plant behind the rig's DBC on a python-can bus (no ROS).

The bench side of ``clutch_rig.dbc``: the driveline kernel (``clutch_plant.driveline``, the
plant node's model, with the node's sensor faults ``clutch_plant.faults``) answers
``RigCommand`` frames with ``RigTorques`` + ``RigSpeeds`` every control period and
``RigThermal`` every 10th sample, all E2E-protected by ``clutch_can.codec``.

Time modes (the plant's ``time_mode``):
- ``lockstep``: the bench sends sample k (``SampleIndex`` k mod 65536) and waits; a run
  ``RigCommand`` (mode 1) whose ``Command_SampleEcho`` is k makes it step one control period
  with that command and send sample k + 1. Any other echo is counted (``out_of_step``) and
  ignored; a safe or reset frame is held (``safe_requests``) but never steps the bench; an
  unanswered sample is sent again after ``lockstep_timeout`` (``resent``; the sensors measure
  a sample once, so a re-sent sample carries the same values). The run's time is the sample
  index x the control period: nothing here reads a wall clock for it.
- ``realtime``: the bench steps once per control period of the steady clock (late periods
  caught up, at most ``MAX_CATCH_UP`` at once, counted), each with the latest valid command.

The plant node's bench safety rules: before the first command and in the safe state the
engine is held by the idle governor and the clutch capacity falls to 0 at
``safe_clutch_ramp``; commands older than ``command_timeout`` (realtime) put the bench in that
safe state with the engine at ``idle_speed`` and ``CommandsStale`` set (``stale_events``);
``Command_Mode`` 0 (safe) does the same on request; 2 (reset) clears a latched stall (the
bench restarts a stalled engine at ``idle_speed``), then safe. Torques beyond the actuators'
limits are clamped and counted (``clamped``), as the plant node does. A command frame the
codec refuses (``FrameError``: CRC, counter, range, length, ...) is counted by its kind
(``refused``, ``refused_<kind>``) and never applied: the last valid command stays.
A sample the DBC cannot carry (a value beyond a signal's range) is not sent and counted
(``unsendable``): a bench never clips a measurement silently.
"""

from __future__ import annotations

import math
import threading
import time as wall
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import can

from clutch_can.codec import BenchSample, Command, FrameError, RigCodec, Thermal
from clutch_msgs_config.vehicle import VehicleParams
from clutch_plant.driveline import STATUS, Driveline, X
from clutch_plant.faults import FaultInjector, FaultSettings

THERMAL_EVERY = 10   # samples between RigThermal frames (its 10 ms cycle at 1 kHz)
INDEX_WRAP = 65536   # SampleIndex / Command_SampleEcho are 16-bit
MAX_CATCH_UP = 50    # realtime: periods stepped at once before the bench resynchronises
HOLD_POLL = 0.001    # s between looks at the hold while an answer waits for the recorder
MODE_SAFE, MODE_RUN, MODE_RESET = 0, 1, 2
COMMAND_ID = 256     # RigCommand's frame id (clutch_rig.dbc)


@dataclass(frozen=True)
class BenchSettings:
    """The plant-node values the bench's loop and safety rules use (SI units)."""

    lockstep: bool
    period: float            # s, one control period
    stop_time: float         # s of bench time after which it steps no more (0: never)
    lockstep_timeout: float  # s (wall) before an unanswered sample is sent again
    command_timeout: float   # s (wall) after which commands are stale (realtime; 0: never)
    safe_clutch_ramp: float  # N*m/s, capacity fall rate in the safe state
    idle_speed: float        # rad/s, governor target in the safe state
    idle_gain: float         # N*m*s/rad
    initial_engine_speed: float  # rad/s, governor target before the first command

    @classmethod
    def from_values(cls, values: Mapping[str, Any], lockstep: bool | None = None
                    ) -> BenchSettings:
        return cls(lockstep=(values["time_mode"] == "lockstep") if lockstep is None
                   else lockstep,
                   period=1.0 / float(values["control_rate"]),
                   stop_time=float(values["stop_time"]),
                   lockstep_timeout=float(values["lockstep_timeout"]),
                   command_timeout=float(values["command_timeout"]),
                   safe_clutch_ramp=float(values["safe_clutch_ramp"]),
                   idle_speed=float(values["idle_speed"]),
                   idle_gain=float(values["idle_gain"]),
                   initial_engine_speed=float(values["initial_engine_speed"]))


class RigEmulator:
    """The simulated bench on ``bus``: one rig of ``Driveline.from_values(values)``.

    ``values`` are the plant node's validated parameter values; ``lockstep`` overrides their
    ``time_mode``. ``run()`` is the bench's loop (``start()`` runs it in a thread); the
    single steps (``begin``, ``on_frame``, ``resend``, ``tick``) are public for tests.
    ``clock`` is the steady clock (s) of the timeouts and the realtime loop. ``hold(k)``
    (lockstep) is asked before the bench steps to sample k: True holds the answer back (a
    recorder catching up, ``recorder_waits``) until a later ``release()`` finds it False.
    """

    def __init__(self, values: Mapping[str, Any], bus: can.BusABC, *,
                 codec: RigCodec | None = None, lockstep: bool | None = None,
                 clock: Callable[[], float] = wall.monotonic,
                 log: Callable[[str], None] | None = None,
                 hold: Callable[[int], bool] | None = None) -> None:
        if values["model"] != "driveline":
            raise ValueError(f"model {values['model']!r}: the rig emulator runs the driveline "
                             "model only")
        self.values = dict(values)
        self.settings = BenchSettings.from_values(values, lockstep)
        self.vehicle = VehicleParams.from_values(values)
        self.driveline = Driveline.from_values(values)
        self.driveline.step(0.0, 0.0)  # compile (or load) the kernel before the first sample
        self.driveline = Driveline.from_values(values)
        self.faults = FaultInjector(FaultSettings.from_values(values), self.settings.period)
        self.bus = bus
        self.codec = codec if codec is not None else RigCodec()
        self.clock = clock
        self.log = log or (lambda text: None)
        self.hold = hold
        self.held: Command | None = None  # lockstep: an answer waiting for ``hold`` to clear
        self.counters: dict[str, int] = {
            "steps": 0, "answered": 0, "out_of_step": 0, "resent": 0, "refused": 0,
            "clamped": 0, "stale_events": 0, "late_periods": 0, "dropped": 0,
            "unsendable": 0, "ignored_frames": 0, "safe_requests": 0, "resets": 0,
            "recorder_waits": 0}
        self.index = 0  # the bench's sample counter (unwrapped)
        # the held command (N*m) and its quality; an engine not commanded stays governed
        self.engine_cmd = 0.0
        self.clutch_cmd = 0.0
        self.mode = MODE_SAFE
        self.commanded = False
        self.stale = False
        self.applied_clutch = 0.0
        self.hold_speed = self.settings.initial_engine_speed
        self.last_command_time = self.clock()
        self.last_sent = -math.inf
        self.finished = threading.Event()  # stop_time reached: the last sample is out
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._measured: tuple[int, BenchSample | None] = (-1, None)
        self._started: float | None = None  # realtime: steady time of sample 0
        self.error: BaseException | None = None

    # ------------------------------------------------------------------ properties
    @property
    def time(self) -> float:
        """Bench time, s: the sample index x the control period."""
        return self.index * self.settings.period

    # ------------------------------------------------------------------ commands
    def _count_refused(self, kind: str) -> None:
        self.counters["refused"] += 1
        key = f"refused_{kind}"
        self.counters[key] = self.counters.get(key, 0) + 1

    def decode(self, msg: can.Message) -> Command | None:
        """The command a frame carries, or None (refused and counted, or not a command)."""
        if msg.is_error_frame:
            self._count_refused("error_frame")
            return None
        if msg.arbitration_id != COMMAND_ID or msg.is_extended_id:
            self.counters["ignored_frames"] += 1  # another node's frame: not ours to judge
            return None
        try:
            return self.codec.decode_command(msg)
        except FrameError as exc:
            self._count_refused(exc.kind)
            self.log(f"refused a command frame: {exc}")
            return None

    def _clamp(self, value: float, low: float, high: float) -> float:
        held = min(max(value, low), high)
        if held != value:
            self.counters["clamped"] += 1
        return held

    def accept(self, cmd: Command) -> None:
        """Hold a valid command (mode and torques) from now on."""
        v = self.vehicle
        if cmd.mode == MODE_RESET:
            self.counters["resets"] += 1
            self._clear_stall()
        self.mode = MODE_RUN if cmd.mode == MODE_RUN else MODE_SAFE
        if self.mode == MODE_RUN:
            self.engine_cmd = self._clamp(float(cmd.engine_torque), v.engine_torque_min,
                                          v.engine_torque_max)
            self.clutch_cmd = self._clamp(float(cmd.clutch_torque), 0.0, v.clutch_torque_max)
        else:
            self.counters["safe_requests"] += 1
            self.hold_speed = self.settings.idle_speed
        self.commanded = True
        self.last_command_time = self.clock()
        if self.stale:
            self.stale = False
            self.log("fresh commands: leaving the safe state")

    def _clear_stall(self) -> None:
        """A reset: the bench restarts a stalled engine at idle speed, clutch open."""
        d = self.driveline
        if d.stalled[0]:
            d.status[0, STATUS.engine_stalled] = 0.0
            d.x[0, X.engine_speed] = max(float(d.engine_speed[0]), self.settings.idle_speed)

    def _governor(self, target: float) -> float:
        """Engine torque (N*m) of the idle governor holding ``target`` rad/s."""
        v = self.vehicle
        speed = float(self.driveline.engine_speed[0])
        engine = v.engine_damping * speed + self.settings.idle_gain * (target - speed)
        return min(max(engine, v.engine_torque_min), v.engine_torque_max)

    def effective(self) -> tuple[float, float]:
        """The torques (N*m) the kernel gets this period: the held command, or the safe
        state's (stale commands, safe mode, nothing commanded yet)."""
        s = self.settings
        age = self.clock() - self.last_command_time
        stale = (not s.lockstep and s.command_timeout > 0 and self.commanded
                 and age > s.command_timeout)
        if stale and not self.stale:
            self.counters["stale_events"] += 1
            self.log(f"commands stale for more than {s.command_timeout} s: opening the clutch, "
                     "engine to idle")
            self.mode = MODE_SAFE
            self.hold_speed = s.idle_speed
        self.stale = stale
        if not self.commanded or self.stale or self.mode != MODE_RUN:
            clutch = max(0.0, self.applied_clutch - s.safe_clutch_ramp * s.period)
            return self._governor(self.hold_speed), clutch
        return self.engine_cmd, self.clutch_cmd

    # ------------------------------------------------------------------ stepping
    def _step(self) -> None:
        engine, clutch = self.effective()
        self.applied_clutch = clutch
        self.driveline.step(engine, clutch)
        self.index += 1
        self.counters["steps"] += 1

    def at_stop(self) -> bool:
        """The bench has reached its stop_time (it steps no more)."""
        stop = self.settings.stop_time
        return stop > 0 and self.time >= stop - 1e-9

    def measured(self) -> BenchSample | None:
        """The current sample as the bench's sensors report it (None: dropped); measured
        once per sample, so a re-sent sample repeats it."""
        if self._measured[0] == self.index:
            return self._measured[1]
        s = self.driveline.sample()
        engine, clutch, wheel = s.engine_speed, s.clutch_speed, s.wheel_speed
        sample: BenchSample | None = None
        kept = True
        if self.faults.settings.active:
            got = self.faults.measure(engine, clutch, wheel, allow_drop=not self.settings.lockstep)
            if got is None:
                self.counters["dropped"] += 1
                kept = False
            else:
                engine, clutch, wheel = (float(v) for v in got[0][:, 0])
        if kept:
            sample = BenchSample(
                sample_index=self.index % INDEX_WRAP, engine_speed=engine,
                clutch_speed=clutch, wheel_speed=wheel, clutch_torque=s.clutch_torque,
                wheel_torque=s.wheel_torque, clutch_stuck=bool(s.clutch_stuck),
                engine_stalled=bool(s.engine_stalled), commands_stale=self.stale)
        self._measured = (self.index, sample)
        return sample

    def frames(self) -> list[can.Message]:
        """The frames of the current sample (RigTorques, RigSpeeds[, RigThermal]); [] when
        the sensors dropped it or the DBC cannot carry it (counted)."""
        sample = self.measured()
        if sample is None:
            return []
        try:
            out = list(self.codec.encode_bench_sample(sample))
            if self.index % THERMAL_EVERY == 0:
                d = self.driveline
                out.append(self.codec.encode_thermal(Thermal(
                    plate_temperature=float(d.plate_temperature[0]),
                    engine_torque=float(d.engine_torque[0]),
                    clutch_capacity=float(d.clutch_capacity[0]))))
        except FrameError as exc:
            self.counters["unsendable"] += 1
            self.log(f"sample {self.index} not sent: {exc}")
            return []
        return out

    def send_sample(self) -> None:
        """Send the current sample's frames."""
        for msg in self.frames():
            self.bus.send(msg)
        self.last_sent = self.clock()

    def begin(self) -> None:
        """Start the bench: sample 0 goes out (realtime: the clock starts)."""
        self._started = self.clock()
        self.last_command_time = self._started
        self.send_sample()

    def on_frame(self, msg: can.Message) -> bool:
        """A received frame; True when the bench stepped (lockstep)."""
        cmd = self.decode(msg)
        if cmd is None:
            return False
        if not self.settings.lockstep:
            self.accept(cmd)
            return False
        if cmd.mode != MODE_RUN:  # safe / reset: held, never a step (whatever it echoes)
            self.accept(cmd)
            return False
        if self.at_stop():
            return False
        if cmd.sample_echo != self.index % INDEX_WRAP:
            self.counters["out_of_step"] += 1
            return False
        self.counters["answered"] += 1
        if self.held is not None:
            return False  # a re-sent answer while the recorder catches up
        if self.hold is not None and self.hold(self.index + 1):
            self.held = cmd
            self.counters["recorder_waits"] += 1
            return False
        self._answer(cmd)
        return True

    def _answer(self, cmd: Command) -> None:
        self.accept(cmd)
        self._step()
        self.send_sample()
        if self.at_stop():
            self.finished.set()

    def release(self) -> bool:
        """Lockstep: step with a held answer once ``hold`` lets it go; True if it did."""
        if self.held is None or (self.hold is not None and self.hold(self.index + 1)):
            return False
        cmd, self.held = self.held, None
        self._answer(cmd)
        return True

    def resend(self) -> bool:
        """Lockstep: send the current sample again if it waited ``lockstep_timeout``."""
        if (self.at_stop() or self.held is not None
                or self.clock() - self.last_sent < self.settings.lockstep_timeout):
            return False
        self.counters["resent"] += 1
        self.send_sample()
        return True

    def next_deadline(self) -> float:
        """Realtime: the steady time (s) the next period is due."""
        return self._started + (self.index + 1) * self.settings.period

    def tick(self) -> int:
        """Realtime: step the periods that are due (each sends its sample); how many."""
        if self.at_stop():
            self.finished.set()
            return 0
        due = int((self.clock() - self._started) / self.settings.period) - self.index
        if due <= 0:
            return 0
        if due > 1:
            self.counters["late_periods"] += due - 1
        if due > MAX_CATCH_UP:  # a long stall of the machine: resynchronise the clock
            self._started = self.clock() - self.index * self.settings.period
            due = 1
        for _ in range(due):
            self._step()
            self.send_sample()
            if self.at_stop():
                self.finished.set()
                break
        return due

    # ------------------------------------------------------------------ the loop
    def run(self) -> None:
        """The bench's loop until ``stop()`` (lockstep also ends a while after its stop
        time only by ``stop()``: the bridge decides when the run is over)."""
        try:
            self.begin()
            while not self._stop.is_set():
                if self.settings.lockstep:
                    if self.held is not None and self.release():
                        continue
                    wait = max(0.0, self.last_sent + self.settings.lockstep_timeout
                               - self.clock())
                    limit = HOLD_POLL if self.held is not None else 0.05
                    msg = self.bus.recv(timeout=min(wait, limit))
                    if msg is not None:
                        self.on_frame(msg)
                    else:
                        self.resend()
                else:
                    wait = 0.05 if self.at_stop() else self.next_deadline() - self.clock()
                    msg = self.bus.recv(timeout=max(0.0, min(wait, 0.05)))
                    if msg is not None:
                        self.on_frame(msg)
                    self.tick()
        except BaseException as exc:  # the thread's owner reports it (one line)
            self.error = exc
            self.finished.set()

    def start(self) -> threading.Thread:
        """Run the bench's loop in a daemon thread."""
        self._thread = threading.Thread(target=self.run, name="rig-emulator", daemon=True)
        self._thread.start()
        return self._thread

    def stop(self, timeout: float = 2.0) -> None:
        """End the loop (and wait for its thread)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)

    def summary(self) -> str:
        """One line: bench time and the counters that are not zero."""
        counts = ", ".join(f"{k} {v}" for k, v in self.counters.items() if v)
        return f"bench at t = {self.time:.3f} s (sample {self.index}); {counts}"
