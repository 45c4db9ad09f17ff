"""numba's on-disk cache of a kernel, made stale by the files its compiled code depends on.

numba stamps a cached function with its own source file only (size and mtime); the compiled
functions it calls from other modules, and the module-level constants it reads (array
indices, enumerations), are baked into the cached machine code. Without a wider stamp an
edit of ``pid.py`` would leave the controller's cached step running the old PID, and an edit
of ``vehicle.py``'s parameter layout would leave the plant indexing the old layout.
No numba import here: it works on the dispatchers it is given.
"""

from __future__ import annotations

import importlib
import os
from collections.abc import Iterable


def stamp_with_sources(dispatcher, modules: Iterable[str]) -> None:
    """Add the size and mtime of each module's file to ``dispatcher``'s cache stamp, so a
    change in any of them recompiles it. Nothing to do without a cache (NUMBA_DISABLE_JIT,
    ``cache=False``, another numba whose cache has no ``_source_stamp``)."""
    cache_file = getattr(getattr(dispatcher, "_cache", None), "_cache_file", None)
    if cache_file is None or not hasattr(cache_file, "_source_stamp"):
        return
    stamps = []
    for name in modules:
        stat = os.stat(importlib.import_module(name).__file__)
        stamps.append((stat.st_mtime, stat.st_size))
    cache_file._source_stamp = (cache_file._source_stamp, *stamps)


def stamp_module_kernels(namespace: dict, modules: Iterable[str]) -> None:
    """``stamp_with_sources`` for every cached kernel defined in the module whose globals are
    ``namespace`` (call it at the module's end: ``stamp_module_kernels(globals(), ...)``)."""
    name = namespace["__name__"]
    for value in list(namespace.values()):
        if getattr(getattr(value, "py_func", None), "__module__", None) == name:
            stamp_with_sources(value, modules)
