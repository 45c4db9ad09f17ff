"""The terminal phase scaled to the engaged gear from the controller's driveline model (numba
kernels, no ROS imports; docs/controllers.md, "Gear schedule").

The terminal hold sets the clutch side's acceleration through lock-up, and the engine must
carry the same acceleration for the slip to close without a step, with a reserve left to
shape the slip's last rad/s. What it can carry is a property of the gear: the engine at its
full torque less the reserve J_e a_r, both sides at one acceleration a,

    J_e (a + a_r) = T_e,max + d_e - b_e w_e - T_cl,   J_1 a = T_cl - (T_L - d_c),
    T_cl,max = (J_1 (T_e,max + d_e - b_e w_e - J_e a_r) + J_e (T_L - d_c)) / (J_e + J_1),

in the commanded clutch torque's terms (d_e, d_c the observers' torque errors; J_1 the
reflected inertia of the gear). In first gear T_cl,max is several times the hold; from third
gear on the slipping phase ends with the engine at full torque and a hold above it: the
engine-priority limit then cuts the clutch torque on every sample with the noise on v1 and
d_e, and each cut kicks the light disc. The ceiling keeps the hold at T_cl,max with
a_r = ``observer.hold_engine_reserve``.

The slip reference's tail asks the clutch side for the acceleration gamma (s + delta) (the
reference's slope; s the slip, delta the undershoot), so the clutch torque falls at about
J_1 gamma^2 (s + delta) as the slip closes: in second gear nearly three times first gear's
rate. The engine carries that fall through its torque-error estimate d_e, which lags it; a
friction error makes d_e proportional to the clutch torque, so the lag becomes a torque
error on the engine that closes the slip faster than planned. The observer law lowers gamma
where J_1 gamma^2 (s_t + delta) at the terminal slip s_t would exceed
``slip_reference.tail_torque_rate``: gamma_g = min(gamma, sqrt(rate / (J_1 (s_t + delta)))).
"""

from __future__ import annotations

import math

from clutch_controller.layout import KERNEL_BASE, LAW_DISTURBANCE_OBSERVER, C, X
from clutch_controller.pid import kernel
from clutch_msgs_config.numba_cache import stamp_module_kernels


@kernel
def reference_gamma(c):
    """The slip reference's decay rate (1/s): slip_reference.gamma, for the observer law at
    most the rate whose tail lets the clutch torque fall at slip_reference.tail_torque_rate
    in this gear (0: gamma as it is)."""
    gamma = c[C.slip_reference_gamma]
    rate = c[C.slip_reference_tail_torque_rate]
    tail = c[C.reflected_inertia] * (c[C.observer_terminal_slip]
                                     + c[C.slip_reference_undershoot])
    if c[C.law] != LAW_DISTURBANCE_OBSERVER or not rate > 0.0 or not tail > 0.0:
        return gamma
    return min(gamma, math.sqrt(rate / tail))


@kernel
def hold_ceiling(c, x, hold, load, engine_error):
    """The terminal hold (N*m) kept to what the engine carries with its reserve
    (``load`` = T_L - d_c and ``engine_error`` = d_e in N*m; reserve 0: as it is). Above the
    hold's start T_0 (``X.hold_start``) the clutch may transmit observer.hold_clutch_margin
    more than the command's rise: the torque errors d_c, d_e are learnt at T_0, and a
    friction error scales the torque with the command where an offset does not."""
    reserve = c[C.observer_hold_engine_reserve]
    if not reserve > 0.0:
        return hold
    je, j1 = c[C.engine_inertia], c[C.reflected_inertia]
    drag = c[C.engine_damping] * x[X.obs_engine_speed]
    surplus = c[C.engine_torque_max] + engine_error - drag - je * reserve
    ceiling = (j1 * surplus + je * load) / (je + j1)
    start = x[X.hold_start]
    if ceiling > start:
        ceiling = start + (ceiling - start) / (1.0 + c[C.observer_hold_clutch_margin])
    return max(min(hold, ceiling), 0.0)


@kernel
def clamp_rate(c):
    """The capacity's ramp after lock-up (N*m/s): clamp_rate, for the observer law scaled
    down with the gear's total ratio below clamp_reference_ratio. The lurch bound
    C = 0.063 m/s^2 i / r_w shrinks with i, and the clamp closes what slip is left when
    lock-up is declared: the same ramp grabs the disc with the same slip rate in every gear."""
    rate = c[C.clamp_rate]
    reference = c[C.clamp_reference_ratio]
    if c[C.law] != LAW_DISTURBANCE_OBSERVER or not reference > 0.0:
        return rate
    return rate * min(c[C.ratio] / reference, 1.0)


stamp_module_kernels(globals(), KERNEL_BASE)
