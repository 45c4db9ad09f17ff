"""Controller cost: the compiled decoupling step against its interpreted source, same run.

Prints per-step cost of ``DecouplingController.step`` (what the node and the offline
simulator call) and of the bare compiled batch step ``control_batch``, for a batch of 1 and
of 1,000 rigs; the offline closed loop of the 3 s standard launch; and the cold (empty numba
cache) and warm import + first-step time. The baseline is the very same source run with
NUMBA_DISABLE_JIT=1 (the readable reference the tests compare against), measured in a
subprocess of this run; each figure is the best of several repeats. Run: make bench.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time

STEPS = {True: (3000, 200), False: (300, 3)}  # (batch 1, batch 1000) steps: compiled, interp.
REPEATS = 5


def _controller(batch: int):
    from clutch_controller.decoupling import DecouplingController, Settings
    from clutch_controller.pid import Gains
    from clutch_msgs_config.config import node_params
    from clutch_msgs_config.vehicle import VehicleParams

    values = node_params("clutch_controller", None, {})
    return DecouplingController(VehicleParams.from_values(values), Settings.from_values(values),
                                Gains.from_values(values, "engine_pid"),
                                Gains.from_values(values, "slip_pid"), batch=batch)


def _per_step(call, steps: int) -> float:
    """Best of REPEATS: seconds per call of ``call(k)`` over ``steps`` consecutive k."""
    best = float("inf")
    k = 1
    for _ in range(REPEATS):
        start = time.perf_counter()
        for j in range(k, k + steps):
            call(j)
        best = min(best, (time.perf_counter() - start) / steps)
        k += steps
    return best


def measure(compiled: bool) -> dict[str, float]:
    import numpy as np

    from clutch_controller.decoupling import control_batch
    from clutch_sim.closed_loop import simulate

    out = {}
    for batch, steps in zip((1, 1000), STEPS[compiled], strict=True):
        ctl = _controller(batch)
        engine = np.full(batch, 95.0)
        clutch = np.full(batch, 40.0)
        wheel = clutch / 13.65
        ctl.step(0.0, engine, clutch, wheel)
        out[f"step_{batch}"] = _per_step(lambda k, c=ctl, e=engine, cl=clutch, w=wheel:
                                         c.step(k * 1e-3, e, cl, w), steps)
        ctl.reset()
        ctl.step(0.0, engine, clutch, wheel)
        args = (ctl._speeds, ctl.params, ctl.state, ctl.commands)
        out[f"kernel_{batch}"] = _per_step(lambda k, a=args: control_batch(k * 1e-3, *a), steps)
    simulate("standard_launch", duration=0.1)
    best = float("inf")
    for _ in range(3 if compiled else 1):
        start = time.perf_counter()
        simulate("standard_launch")
        best = min(best, time.perf_counter() - start)
    out["closed_loop_3s"] = best
    return out


def first_step_time(env: dict[str, str]) -> float:
    """Wall time of a fresh process importing the controller and taking two steps."""
    code = ("import time; t = time.perf_counter(); "
            "from benchmarks.bench_controller import _controller; c = _controller(1); "
            "c.step(0.0, 100.0, 0.0, 0.0); c.step(0.001, 100.0, 0.1, 0.0); "
            "print(time.perf_counter() - t)")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                            env=env, cwd=_ROOT, check=True)
    return float(result.stdout)


_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def main() -> None:
    if "--worker" in sys.argv:
        print(json.dumps(measure(compiled=os.environ.get("NUMBA_DISABLE_JIT") != "1")))
        return
    env = {**os.environ, "PYTHONPATH": _ROOT}
    interpreted = json.loads(subprocess.run(
        [sys.executable, __file__, "--worker"], capture_output=True, text=True, check=True,
        env={**env, "NUMBA_DISABLE_JIT": "1"}).stdout)
    compiled = measure(compiled=True)
    with tempfile.TemporaryDirectory() as cache:
        cold = first_step_time({**env, "NUMBA_CACHE_DIR": cache})
        warm = first_step_time({**env, "NUMBA_CACHE_DIR": cache})
    rows = [("DecouplingController.step, 1 rig", "step_1", 1e6, "us"),
            ("control_batch kernel, 1 rig", "kernel_1", 1e6, "us"),
            ("DecouplingController.step, 1000 rigs", "step_1000", 1e6, "us"),
            ("control_batch kernel, 1000 rigs", "kernel_1000", 1e6, "us"),
            ("offline closed loop, 3 s launch", "closed_loop_3s", 1.0, "s")]
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores "
          "(figures under load are not final)")
    print(f"{'':40s} {'compiled':>12s} {'interpreted':>12s} {'ratio':>8s}")
    for label, key, scale, unit in rows:
        print(f"{label:40s} {compiled[key] * scale:9.2f} {unit:2s} "
              f"{interpreted[key] * scale:9.1f} {unit:2s} {interpreted[key] / compiled[key]:7.0f}x")
    print(f"{'closed loop, simulated s per wall s':40s} {3.0 / compiled['closed_loop_3s']:12.0f} "
          f"{3.0 / interpreted['closed_loop_3s']:12.1f}")
    print(f"import + first step: cold (empty numba cache) {cold:.2f} s, warm {warm:.2f} s")


if __name__ == "__main__":
    main()
