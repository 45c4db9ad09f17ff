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
"""

from __future__ import annotations

from clutch_controller.layout import KERNEL_BASE, C, X
from clutch_controller.pid import kernel
from clutch_msgs_config.numba_cache import stamp_module_kernels


@kernel
def hold_ceiling(c, x, hold, load, engine_error):
    """The terminal hold (N*m) kept to what the engine carries with its reserve
    (``load`` = T_L - d_c and ``engine_error`` = d_e in N*m; reserve 0: as it is)."""
    reserve = c[C.observer_hold_engine_reserve]
    if not reserve > 0.0:
        return hold
    je, j1 = c[C.engine_inertia], c[C.reflected_inertia]
    drag = c[C.engine_damping] * x[X.obs_engine_speed]
    surplus = c[C.engine_torque_max] + engine_error - drag - je * reserve
    ceiling = (j1 * surplus + je * load) / (je + j1)
    return max(min(hold, ceiling), 0.0)


stamp_module_kernels(globals(), KERNEL_BASE)
