"""The controller kernels' arrays and enumerations (no ROS imports; docs/controllers.md).

One row per rig, all float64: parameters ``C``, state ``X``, command ``U`` and the batch
step's measured speeds ``M``. Each is a namedtuple of slot indices numbered from an ordered
name list (``clutch_msgs_config.schema.kernel_layout``); numba freezes it, so ``c[C.mass]``
compiles to a constant index. Enumerations (law, reference shape, phase, no-kill reason) are
stored in their slots as floats.
"""

from __future__ import annotations

from numba import njit

from clutch_controller.pid import N_GAINS, N_PID_STATE
from clutch_controller.settings import Settings
from clutch_msgs_config.interface import COMMAND_FIELDS, CONTROLLER_STATUS_FIELDS, NO_KILL_REASONS
from clutch_msgs_config.schema import Block, kernel_layout, layout_size

# a choice's slot holds its index among the schema's choices
CONTROL_LAWS: tuple[str, ...] = Settings.SPECS["law"].choices
LAW_DECOUPLING, LAW_DISTURBANCE_OBSERVER = (
    CONTROL_LAWS.index(name) for name in ("decoupling", "disturbance_observer"))
REFERENCE_SHAPES: tuple[str, ...] = Settings.SPECS["slip_reference_shape"].choices
SHAPE_EXPONENTIAL, SHAPE_SMOOTH = (REFERENCE_SHAPES.index(name) for name in ("exponential",
                                                                             "smooth"))

# the engagement's phase (X.phase; the transitions are in phases.py)
PHASES = ("new", "waiting", "slipping", "terminal", "locked")
NEW, WAITING, SLIPPING, TERMINAL, LOCKED = range(len(PHASES))

# why the engine runs below engine_speed_min while engaging (U.no_kill_limit; the texts are
# the interface's, the codes go out on the controller status)
NO_KILL_NONE, NO_KILL_ENGINE_LIMIT, NO_KILL_CLUTCH_OPEN, NO_KILL_RECOVERING, NO_KILL_OFF = \
    range(len(NO_KILL_REASONS))

# the controller's model of the rig, from its vehicle (``ratio`` and ``reflected_inertia``
# are VehicleParams properties)
MODEL_FIELDS = ("engine_inertia", "reflected_inertia", "engine_damping", "ratio",
                "engine_torque_max", "engine_torque_min", "clutch_torque_max", "mass",
                "wheel_radius", "rolling_resistance", "road_grade", "rolling_speed_band",
                "air_density", "drag_area", "friction_ratio")
SETTING_FIELDS: tuple[str, ...] = tuple(Settings.SPECS)
# commands the controller remembers for its sensor-delay prediction (at 1 kHz: 80 ms, above
# the longest observer.sensor_delay the schema allows)
N_HISTORY = 80

C = kernel_layout("ControlParams", (
    *MODEL_FIELDS,
    *SETTING_FIELDS,                 # the settings, enumerations as their index
    Block("engine_gains", N_GAINS),  # pid gain block of the engine-speed loop
    Block("slip_gains", N_GAINS),    # pid gain block of the slip loop
    "clutch_side_weight",            # 1, (J_c + J_g) / J_1: the disc's share of the clutch side
    "mode_period",                   # s, period of the slipping driveline's first mode
))

X = kernel_layout("ControlState", (
    "rejected",                 # count of samples refused (non-finite or impossible)
    "ignored",                  # count of samples ignored (time did not advance)
    "jumps",                    # count of engagements restarted by a jump in time
    Block("engine_pid", N_PID_STATE),  # pid state block of the engine-speed loop
    Block("slip_pid", N_PID_STATE),    # pid state block of the slip loop
    # the engagement, from here to the end (a reset zeroes it)
    "phase",                    # index into PHASES
    "prev_time",                # s, time of the last accepted sample
    "slip_ref",                 # rad/s, slip reference
    "reference_rate",           # 1, speed of the reference's clock (governor)
    "ref_clock",                # s, the smooth reference's clock
    "slip_start",               # rad/s, slip the reference starts from
    "lock_timer",               # s the slip has stayed inside the lock band
    "capacity",                 # N*m, last clutch capacity command
    "engine_ref",               # rad/s, engine speed reference (observer law)
    "engine_rate",              # rad/s^2, engine acceleration the no-kill guard uses
    "stall_guard",              # flag: the no-kill guard acted in the last step
    "no_kill_limit",            # code: why the engine is below engine_speed_min (NO_KILL_*)
    "prev_engine_speed",        # rad/s, measured at the last sample
    "prev_clutch_speed",        # rad/s, measured disc speed at the last sample
    "prev_driveline_speed",     # rad/s, measured driveline momentum speed at the last sample
    "observers_started",        # flag: the observer law has taken a sample (its observers)
    "obs_engine_speed",         # rad/s, estimated engine speed
    "obs_engine_disturbance",   # N*m, estimated engine-side torque error d_e
    "obs_engine_drift",         # N*m/s, estimated rate of d_e (ramp model)
    "obs_driveline_speed",      # rad/s, estimated momentum speed of the whole driveline
    "obs_driveline_disturbance",  # N*m, estimated torque error S of the whole driveline
    "obs_engine_input",         # N*m, produced engine torque as the observers model it
    "obs_clutch_input",         # N*m, applied clutch capacity as the observers model it
    "clutch_filter_1",          # N*m, first low-pass stage of the clutch command
    "clutch_filter_2",          # N*m, second stage: the command sent
    "lock_slip",                # rad/s, low-passed disc slip
    "lock_slip_rate",           # rad/s^2, low-passed rate of lock_slip
    "terminal_time",            # s since the terminal phase began
    "terminal_gamma",           # 1/s, the terminal reference's decay rate (0: not begun)
    "hold_start",               # N*m, clutch torque when the terminal phase began
    "hold_rate",                # N*m/s, its rate then
    "hold_load",                # N*m, T_L - d_c then
    "hold_torque",              # N*m, clutch torque the terminal phase holds
    "hold_accel",               # rad/s^2, clutch-side acceleration it gives (the drive-away)
    "slip_observer_started",    # flag: the slip observer runs in this terminal phase
    "slip_estimate",            # rad/s, slip observer: the disc's slip
    "slip_rate_error",          # rad/s^2, its estimate of the slip rate the plan misses
    "planned_slip_rate",        # rad/s^2, the planned slip rate through the engine's lag
    "terminal_engine_error",    # N*m, d_e low-passed (the terminal phase's engine torque)
    "engine_step",              # N*m, the engine torque's step at lock-up, fading
    "guard_speed",              # rad/s, no-kill supervisor: low-passed measured engine speed
    "guard_rate",               # rad/s^2, its low-passed rate
    "guard_error",              # rad/s, guard level minus the predicted speed (last sample)
    "guard_active",             # flag: the supervisor holds the clutch under its ceiling
    "guard_ceiling",            # N*m, its ceiling on the clutch capacity
    "guard_demand",             # N*m, the law's clutch capacity before the ceiling
    "guard_engine_floor",       # N*m, its floor under the engine torque (fades on release)
    "guard_applied",            # N*m, the clutch capacity applied, as the believed lag has it
    # the delay-aware observers: the commands sent, newest at history_head (a ring)
    Block("history_dt", N_HISTORY),      # s each command was held
    Block("history_engine", N_HISTORY),  # N*m, engine torque commands
    Block("history_clutch", N_HISTORY),  # N*m, clutch capacity commands
    "history_head",             # index of the newest entry
    "history_count",            # entries held (at most N_HISTORY)
    "history_start_engine",     # N*m, engine command before the engagement's first entry
    "history_start_clutch",     # N*m, clutch command before it
    "ahead_engine",             # rad/s, engine speed change over the believed sensor delay
    "ahead_side",               # rad/s, clutch side's change over it
    "prev_ahead_slip",          # rad/s, ahead_engine - ahead_side at the last sample
    "late_slip",                # rad/s, measured disc slip low-passed, not carried forward
    "friction_released",        # 0..1, share of the friction compensation let go (stuck)
))

# the command row: the command's torques and the controller-status signals the step computes
# (their units and meanings are the interface's), then whether the no-kill guard acted (flag)
U = kernel_layout("ControlCommand", (
    *(f.label for f in COMMAND_FIELDS if f.label != "seq"),
    *(f.label for f in CONTROLLER_STATUS_FIELDS if f.source == "command"),
    "stall_guard",
))

M = kernel_layout("MeasuredSpeeds", ("engine_speed", "clutch_speed", "wheel_speed"))  # rad/s

# the PID blocks' offsets as plain ints: numba types a global int as a literal, so pid_step
# is compiled for each loop's offsets (a namedtuple field is a plain int64 to it)
ENGINE_GAINS, SLIP_GAINS = C.engine_gains, C.slip_gains
ENGINE_PID, SLIP_PID = X.engine_pid, X.slip_pid

N_CONTROL_PARAMS = layout_size(C)
N_CONTROL_STATE = layout_size(X)
N_CONTROL_OUT = layout_size(U)
N_MEASURED = layout_size(M)

# a part of the control step called once per step: numba inlines it into its caller (LLVM
# would leave a large one a call, after which every slot of the rows must be read again)
step_part = njit(cache=True, error_model="numpy", _nrt=False, inline="always")

# the modules whose values every compiled controller function bakes in (its numba cache stamp;
# each module adds the modules whose functions it calls)
# (params.py: the parameter schema numbers the settings' slots of C)
KERNEL_BASE = ("clutch_controller.layout", "clutch_controller.pid", "clutch_controller.settings",
               "clutch_msgs_config.interface", "clutch_msgs_config.params",
               "clutch_msgs_config.schema")
