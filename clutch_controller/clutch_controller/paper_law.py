"""The paper's decoupling law (``law = decoupling``, the ``paper`` preset; numba kernel, no ROS
imports): SPEC §3 on the measured speeds and the model torques (docs/controllers.md)."""

from __future__ import annotations

from clutch_controller.layout import (
    ENGINE_GAINS,
    ENGINE_PID,
    KERNEL_BASE,
    SLIP_GAINS,
    SLIP_PID,
    C,
    U,
)
from clutch_controller.limits import (
    clutch_limits,
    engine_torque,
    governor,
    load_torque,
    measured_guard,
    no_kill_report,
    stall_guard,
    write_command,
)
from clutch_controller.phases import lock_up, slip_reference
from clutch_controller.pid import kernel, pid_step, pid_track
from clutch_msgs_config.numba_cache import stamp_module_kernels


@kernel
def paper_law(c, x, u, dt, engine_speed, clutch_speed, wheel_speed):
    """One step of the paper's law from the measured speeds (rad/s) after ``dt`` s:
    T_cl = T_L + J_1 (v1 - v2), T_e = T_cl + b_e w_e + J_e v1 within the limits; locked,
    the engine loop drives the rigid driveline."""
    enabled = c[C.enabled] > 0.5
    slip = engine_speed - clutch_speed
    slip_ref, slip_ref_slope = slip_reference(c, x, dt)
    engine_ref = max(c[C.engine_speed_reference], c[C.engine_speed_min])
    locked = lock_up(c, x, slip, slip_ref, True, dt, enabled)

    v1 = pid_step(c, ENGINE_GAINS, x, ENGINE_PID, engine_ref - engine_speed, dt, 0.0)
    v2 = pid_step(c, SLIP_GAINS, x, SLIP_PID, slip_ref - slip, dt, slip_ref_slope)
    if locked:
        v2 = 0.0
    load = load_torque(c, wheel_speed)
    drag = c[C.engine_damping] * engine_speed if c[C.engine_drag_compensation] > 0.5 else 0.0
    j1 = c[C.reflected_inertia]

    deficit = stall_guard(c, x, engine_speed, dt, enabled)
    measured_guard(c, x, engine_speed, u[U.clutch_torque], u[U.engine_torque], dt,
                   enabled)
    clutch = clutch_limits(c, x, load + j1 * (v1 - v2), v1, drag, deficit, dt, enabled)
    torque, v1_applied = engine_torque(c, x, clutch, load, v1, drag)

    # tell the loops what the limits left of their demand (anti-windup)
    slipping = enabled and not locked
    v2_applied = v1_applied - (clutch - load) / j1
    pid_track(c, ENGINE_GAINS, x, ENGINE_PID, v1_applied)
    if slipping:
        pid_track(c, SLIP_GAINS, x, SLIP_PID, v2_applied)
    governor(x, v2, v2_applied, slipping)
    write_command(x, u, torque, clutch, slip_ref, engine_ref, v1, v2)
    no_kill_report(c, x, u, enabled)


stamp_module_kernels(globals(), (*KERNEL_BASE, "clutch_controller.limits",
                                 "clutch_controller.observers", "clutch_controller.phases",
                                 "clutch_controller.gear_schedule",
                                 "clutch_msgs_config.vehicle"))
