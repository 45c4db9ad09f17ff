"""``InChild``: a call made in a forked child while this process goes on with other work.

The outputs of a report or a sweep (PNG figures, an HTML page) are independent and most of
a short command's time: the figures are drawn in a child forked from this process (its
data already in memory, nothing pickled on the way there) while this process writes the
page, where a second CPU is free. With one CPU, no ``fork`` or no child to be had, and when
the child dies (killed, out of memory), the call is made here when its result is asked for.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from concurrent.futures.process import BrokenProcessPool
from typing import Any


class InChild:
    """``call(*args)`` in a forked child; ``result()`` gives its return value or raises what
    it raised."""

    def __init__(self, call: Callable[..., Any], *args: Any) -> None:
        self.call, self.args = call, args
        self.pool = None
        if len(os.sched_getaffinity(0)) > 1 and hasattr(os, "fork"):
            import multiprocessing
            from concurrent.futures import ProcessPoolExecutor

            pool = ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("fork"))
            try:
                self.future = pool.submit(call, *args)
                self.pool = pool
            except (OSError, RuntimeError):  # no child to be had: made here
                pool.shutdown(wait=False)

    def result(self) -> Any:
        if self.pool is None:
            return self.call(*self.args)
        try:
            return self.future.result()
        except BrokenProcessPool:  # the child died: made here
            return self.call(*self.args)
        finally:
            self.pool.shutdown()
