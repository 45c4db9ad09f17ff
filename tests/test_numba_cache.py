"""numba's cache of a kernel goes stale with the files its compiled code depends on.

numba stamps a cached kernel with its own file only; the controller's cached step bakes in
pid.py's code, so without ``numba_cache.stamp_module_kernels`` an edit of pid.py would leave
the node running the old PID. The packages are copied to a temporary folder with their own
cache, so the repository's cache is untouched (~15 s: two compiles of the controller).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
COMPILE = """
import numpy as np
from clutch_controller import decoupling as d
d.control_batch(0.0, np.zeros((0, d.N_MEASURED)), np.zeros((0, d.N_CONTROL_PARAMS)),
                np.zeros((0, d.N_CONTROL_STATE)), np.zeros((0, d.N_CONTROL_OUT)))
"""


def _index_stamp(tmp: Path) -> int:
    """Load (or compile) the controller's step in a fresh process; the mtime (ns) of its
    cache index, which numba rewrites when it compiles and leaves alone when it loads."""
    env = {**os.environ, "PYTHONPATH": str(tmp), "NUMBA_CACHE_DIR": str(tmp / "cache")}
    env.pop("NUMBA_DISABLE_JIT", None)
    done = subprocess.run([sys.executable, "-c", COMPILE], env=env, capture_output=True,
                          text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    (index,) = (tmp / "cache").rglob("decoupling.control_batch-*.nbi")
    return index.stat().st_mtime_ns


def test_an_edit_of_pid_py_recompiles_the_controllers_cached_step(tmp_path):
    for package, module in (("clutch_controller", "clutch_controller"),
                            ("clutch_msgs_config", "clutch_msgs_config")):
        shutil.copytree(ROOT / package / module, tmp_path / module,
                        ignore=shutil.ignore_patterns("__pycache__"))
    compiled = _index_stamp(tmp_path)
    assert _index_stamp(tmp_path) == compiled          # unchanged sources: loaded, not rebuilt
    pid = tmp_path / "clutch_controller" / "pid.py"
    stat = pid.stat()
    os.utime(pid, ns=(stat.st_atime_ns, stat.st_mtime_ns + 1_000_000_000))  # "edited"
    assert _index_stamp(tmp_path) != compiled          # rebuilt against the new pid.py
