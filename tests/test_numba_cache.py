"""numba's cache of a kernel goes stale with the files its compiled code depends on.

numba stamps a cached kernel with its own file only; the controller's cached step bakes in
pid.py's code, so without ``numba_cache.stamp_module_kernels`` an edit of pid.py would leave
the node running the old PID. The mechanism is checked on two small modules compiled in
fresh processes with a cache of their own (the repository's cache is untouched; seconds, not
the controller's two compiles), and the controller's step is checked to carry the stamp of
every controller module with compiled code.
"""

from __future__ import annotations

import importlib
import os
import pkgutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

HELPER = """
from numba import njit
OFFSET = 1.0

@njit(cache=True)
def shifted(x):
    return x + OFFSET
"""
KERNEL = """
from numba import njit
from clutch_msgs_config.numba_cache import stamp_module_kernels
from helper_mod import shifted

@njit(cache=True)
def step(x):
    return shifted(x) * 2.0

stamp_module_kernels(globals(), ("helper_mod",))
"""
RUN = "import kernel_mod; print(kernel_mod.step(1.0))"


def _run(tmp: Path) -> tuple[str, int]:
    """The kernel's result in a fresh process and the mtime (ns) of its cache index, which
    numba rewrites when it compiles and leaves alone when it loads."""
    path = os.pathsep.join([str(tmp), str(ROOT / "clutch_msgs_config")])
    env = {**os.environ, "PYTHONPATH": path, "NUMBA_CACHE_DIR": str(tmp / "cache")}
    env.pop("NUMBA_DISABLE_JIT", None)
    done = subprocess.run([sys.executable, "-c", RUN], env=env, capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    (index,) = (tmp / "cache").rglob("kernel_mod.step-*.nbi")
    return done.stdout.strip(), index.stat().st_mtime_ns


def test_an_edit_of_a_module_a_kernel_bakes_in_recompiles_the_cached_kernel(tmp_path):
    helper = tmp_path / "helper_mod.py"
    helper.write_text(HELPER)
    (tmp_path / "kernel_mod.py").write_text(KERNEL)
    result, compiled = _run(tmp_path)
    assert result == "4.0"
    assert _run(tmp_path) == (result, compiled)        # unchanged sources: loaded, not rebuilt
    helper.write_text(HELPER.replace("OFFSET = 1.0", "OFFSET = 3.0"))
    stat = helper.stat()
    os.utime(helper, ns=(stat.st_atime_ns, stat.st_mtime_ns + 1_000_000_000))
    result, rebuilt = _run(tmp_path)
    assert (result, rebuilt != compiled) == ("8.0", True)  # rebuilt against the new helper


def _kernel_modules(package: str) -> set[str]:
    """The modules of ``package`` that define numba-compiled functions."""
    found = set()
    for info in pkgutil.iter_modules(importlib.import_module(package).__path__):
        name = f"{package}.{info.name}"
        module = importlib.import_module(name)
        if any(getattr(getattr(v, "py_func", None), "__module__", None) == name
               for v in vars(module).values()):
            found.add(name)
    return found


def test_the_controllers_step_is_stamped_with_every_controller_module_it_compiles():
    from clutch_controller import decoupling

    kernels = _kernel_modules("clutch_controller")
    assert "clutch_controller.pid" in kernels
    assert kernels <= set(decoupling.CONTROLLER_SOURCES)
    stamp = decoupling.control_batch._cache._cache_file._source_stamp
    pid = os.stat(importlib.import_module("clutch_controller.pid").__file__)
    assert (pid.st_mtime, pid.st_size) in stamp
