"""Sensor faults between the simulated driveline and the rig's interface (no ROS imports).

What the controller gets: white noise per speed signal (sigma, rad/s), a pure delay (s),
dropped samples (probability), a frozen sensor (the speeds stop changing). Works on a batch
whose rigs may each have their own settings. The actuator side (lags, offsets, torque and
friction errors) is simulated inside the plant kernel (``clutch_plant.driveline``), so the
plant node and the offline simulator share one implementation of it.

The numerics are numba-compiled over plain arrays (``sense_rig`` for one rig, callable from
other compiled code such as the offline closed loop; ``sense_batch`` for a batch), so the plant
node (a batch of one) and the offline simulator measure the very same numbers. Per rig and
sample, in this order: the true speeds enter a delay line and the sample ``delay`` periods
old comes out (the oldest one kept during the first periods); a frozen sensor repeats the
value it had when it froze; noise is added; the sample is dropped with probability
``drop_rate`` (never when the caller forbids drops, as a lockstep node does).

Random numbers: Philox4x32-10, the counter-based generator of Salmon, Moraes, Dror & Shaw,
"Parallel random numbers: as easy as 1, 2, 3" (SC11, 2011; Random123), keyed with the rig's
``faults.seed``, its counter the rig's sample index. Sample k of a rig uses three blocks
(counters (k, 0, j, 0), j = 0, 1, 2): 53-bit uniforms from word pairs, Box-Muller for the
three normal deviates, one uniform for the drop. So a rig's numbers depend only on its seed
and its sample index: the same alone, in a batch, in the node and offline. (The rig's index
in a batch is deliberately not part of the key: a sweep point equals its single run; vary
``faults.seed`` for independent draws.) Every integer operation stays inside 64 bits
(32x32-bit products), so the interpreted source (``NUMBA_DISABLE_JIT=1``) gives the same
numbers as the compiled one.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import fields
from functools import cached_property

import numpy as np
from numba import njit

from clutch_msgs_config.numba_cache import stamp_module_kernels
from clutch_msgs_config.params import SENSOR_FAULTS
from clutch_msgs_config.schema import kernel_layout, layout_size, values_dataclass

# settings of one rig (one row per rig; ``FaultSettings.row``)
SETTINGS = kernel_layout("SensorSettings", (
    "sigma_engine", "sigma_clutch", "sigma_wheel",  # rad/s
    "delay",                # whole control periods
    "drop_rate",            # probability
    "frozen",               # flag
    "key0", "key1",         # Philox key words (the seed)
))
N_SENSOR_PARAMS = layout_size(SETTINGS)
# state of one rig
STATE = kernel_layout("SensorState", (
    "count",                # samples measured (the generator's counter)
    "kept",                 # samples held in the delay line (at most its depth)
    "frozen_set",           # flag: the frozen value below is held
    "frozen_engine", "frozen_clutch", "frozen_wheel",  # rad/s
    "dropped",              # samples dropped
))
N_SENSOR_STATE = layout_size(STATE)

_MASK32 = np.uint64(0xFFFFFFFF)
_SHIFT32 = np.uint64(32)
_M0 = np.uint64(0xD2511F53)
_M1 = np.uint64(0xCD9E8D57)
_W0 = np.uint64(0x9E3779B9)
_W1 = np.uint64(0xBB67AE85)
_TWO_PI = 2.0 * math.pi


@njit(cache=True)
def philox4x32(c0, c1, c2, c3, k0, k1):
    """Philox4x32-10 of the counter (c0..c3) under the key (k0, k1): four 32-bit words, all
    as uint64 holding 32-bit values."""
    for r in range(10):
        if r > 0:
            k0 = (k0 + _W0) & _MASK32
            k1 = (k1 + _W1) & _MASK32
        p0 = _M0 * c0
        p1 = _M1 * c2
        c0, c1, c2, c3 = ((p1 >> _SHIFT32) ^ c1 ^ k0, p1 & _MASK32,
                          (p0 >> _SHIFT32) ^ c3 ^ k1, p0 & _MASK32)
    return c0, c1, c2, c3


@njit(cache=True, inline="always")
def _unit(hi, lo):
    """A uniform double in [0, 1) from two 32-bit words (53 bits, as numpy's random)."""
    return (float(hi >> np.uint64(5)) * 67108864.0 + float(lo >> np.uint64(6))) \
        / 9007199254740992.0


@njit(cache=True)
def draws(f, count):
    """The random numbers of a rig's sample ``count``: three standard normal deviates and
    one uniform in [0, 1), from the rig's settings row ``f`` (its key)."""
    k0 = np.uint64(f[SETTINGS.key0])
    k1 = np.uint64(f[SETTINGS.key1])
    c0 = np.uint64(count) & _MASK32
    c1 = np.uint64(count) >> _SHIFT32
    a0, a1, a2, a3 = philox4x32(c0, c1, np.uint64(0), np.uint64(0), k0, k1)
    b0, b1, b2, b3 = philox4x32(c0, c1, np.uint64(1), np.uint64(0), k0, k1)
    d0, d1, _, _ = philox4x32(c0, c1, np.uint64(2), np.uint64(0), k0, k1)
    # Box-Muller on (0, 1] x [0, 1): radius, then the angle
    radius = math.sqrt(-2.0 * math.log(1.0 - _unit(a0, a1)))
    angle = _TWO_PI * _unit(a2, a3)
    radius2 = math.sqrt(-2.0 * math.log(1.0 - _unit(b0, b1)))
    angle2 = _TWO_PI * _unit(b2, b3)
    return (radius * math.cos(angle), radius * math.sin(angle), radius2 * math.cos(angle2),
            _unit(d0, d1))


@njit(cache=True, _nrt=False)
def sense_rig(engine, clutch, wheel, f, s, ring, allow_drop, measured):
    """One sample of one rig's sensors: true speeds (rad/s) in, ``measured`` (3,) written;
    ``f`` settings row, ``s`` state row, ``ring`` (depth, 3) its delay line (depth greater
    than the delay). Returns False when the sample is dropped (``measured`` is written
    anyway)."""
    depth = ring.shape[0]
    count = int(s[STATE.count])
    slot = count % depth
    ring[slot, 0] = engine
    ring[slot, 1] = clutch
    ring[slot, 2] = wheel
    kept = min(int(s[STATE.kept]) + 1, depth)
    s[STATE.kept] = kept
    age = min(int(f[SETTINGS.delay]), kept - 1)
    old = (count - age) % depth
    for i in range(3):
        measured[i] = ring[old, i]
    if f[SETTINGS.frozen] > 0.5:
        if s[STATE.frozen_set] < 0.5:
            s[STATE.frozen_set] = 1.0
            for i in range(3):
                s[STATE.frozen_engine + i] = measured[i]
        for i in range(3):
            measured[i] = s[STATE.frozen_engine + i]
    else:
        s[STATE.frozen_set] = 0.0
    noise0, noise1, noise2, uniform = draws(f, count)
    s[STATE.count] = count + 1
    measured[0] += f[SETTINGS.sigma_engine] * noise0
    measured[1] += f[SETTINGS.sigma_clutch] * noise1
    measured[2] += f[SETTINGS.sigma_wheel] * noise2
    if allow_drop and f[SETTINGS.drop_rate] > 0.0 and uniform < f[SETTINGS.drop_rate]:
        s[STATE.dropped] += 1.0
        return False
    return True


@njit(cache=True, _nrt=False)
def sense_batch(true, f, s, ring, allow_drop, measured, kept):
    """``sense_rig`` for every rig: ``true`` and ``measured`` (N, 3), ``kept`` (N,) bool."""
    for r in range(true.shape[0]):
        kept[r] = sense_rig(true[r, 0], true[r, 1], true[r, 2], f[r], s[r], ring[r], allow_drop,
                            measured[r])


# the cached kernels bake in the slots schema.kernel_layout gave the layouts above
stamp_module_kernels(globals(), ("clutch_msgs_config.schema",))


@values_dataclass(SENSOR_FAULTS, prefix="faults.")
class FaultSettings:
    """One rig's sensor faults (the ``faults.*`` sensor parameters: sigmas in rad/s, the
    delay in s, the drop probability, the frozen flag, the generator's seed)."""

    @cached_property
    def active(self) -> bool:  # asked every control period: computed once
        return any(getattr(self, f.name) for f in fields(self) if f.name != "seed")

    def row(self, period: float) -> np.ndarray:
        """The settings row of the compiled code (``SETTINGS`` slots) for a control period in s."""
        row = np.zeros(N_SENSOR_PARAMS)
        row[SETTINGS.sigma_engine] = self.noise_engine_speed
        row[SETTINGS.sigma_clutch] = self.noise_clutch_speed
        row[SETTINGS.sigma_wheel] = self.noise_wheel_speed
        row[SETTINGS.delay] = int(round(self.sensor_delay / period))
        row[SETTINGS.drop_rate] = self.drop_rate
        row[SETTINGS.frozen] = 1.0 if self.frozen else 0.0
        row[SETTINGS.key0] = int(self.seed) & 0xFFFFFFFF
        row[SETTINGS.key1] = (int(self.seed) >> 32) & 0xFFFFFFFF
        return row


class FaultInjector:
    """Applies sensor faults every control period of ``period`` seconds to ``size`` rigs:
    one ``FaultSettings`` for all of them, or one per rig. Each rig draws its noise and drops
    from its own counter-based generator keyed with its ``seed`` (module docstring), so a rig
    measures the same in a batch as alone, in the node as offline.

    The arrays of the compiled code are attributes: ``params`` (N, N_SENSOR_PARAMS),
    ``state`` (N, N_SENSOR_STATE) and the delay lines ``ring`` (N, depth, 3)."""

    def __init__(self, settings: FaultSettings | Sequence[FaultSettings], period: float,
                 size: int = 1) -> None:
        self.period = period
        self.size = size
        per_rig = self._per_rig(settings)
        self.params = np.zeros((size, N_SENSOR_PARAMS))
        self.state = np.zeros((size, N_SENSOR_STATE))
        self.ring = np.zeros((size, 1, 3))
        self._true = np.zeros((size, 3))
        self._measured = np.zeros((size, 3))
        self._kept = np.ones(size, dtype=bool)
        self.update(per_rig)

    def _per_rig(self, settings) -> list[FaultSettings]:
        per_rig = [settings] * self.size if isinstance(settings, FaultSettings) \
            else list(settings)
        if len(per_rig) != self.size:
            raise ValueError(f"{len(per_rig)} fault settings for a batch of {self.size} rigs")
        return per_rig

    @property
    def settings(self) -> FaultSettings:
        """The first rig's settings (a node's one rig)."""
        return self._settings[0]

    @property
    def dropped(self) -> int:
        """Samples dropped so far (all rigs)."""
        return int(self.state[:, STATE.dropped].sum())

    def update(self, settings: FaultSettings | Sequence[FaultSettings]) -> None:
        """New settings, live, from the next sample on; the delay line and each generator's
        counter are kept (a longer delay reaches back as far as samples were kept, a frozen
        sensor freezes at the next sample)."""
        per_rig = self._per_rig(settings)
        self._settings = per_rig
        self.active = any(s.active for s in per_rig)
        for r, s in enumerate(per_rig):
            self.params[r] = s.row(self.period)
        depth = int(self.params[:, SETTINGS.delay].max()) + 1
        old = self.ring.shape[1]
        if depth > old:  # keep the kept samples at their ring positions
            grown = np.zeros((self.size, depth, 3))
            for r in range(self.size):
                count, kept = int(self.state[r, STATE.count]), int(self.state[r, STATE.kept])
                for k in range(count - kept, count):
                    grown[r, k % depth] = self.ring[r, k % old]
            self.ring = grown

    def measure(self, engine, clutch, wheel, *, allow_drop: bool = True
                ) -> tuple[np.ndarray, np.ndarray] | None:
        """Measured (engine, clutch, wheel) speeds as a (3, N) array and a kept mask; None
        when every sample of the batch is dropped (never with ``allow_drop=False``)."""
        self._true[:, 0] = engine
        self._true[:, 1] = clutch
        self._true[:, 2] = wheel
        sense_batch(self._true, self.params, self.state, self.ring, allow_drop,
                    self._measured, self._kept)
        if not self._kept.any():
            return None
        return self._measured.T.copy(), self._kept.copy()
