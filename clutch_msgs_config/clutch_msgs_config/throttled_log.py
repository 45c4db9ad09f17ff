"""Log lines a flood of bad input cannot flood (no ROS imports): at most one line of a kind
per ``every`` seconds; the lines left out are counted and the next line of the kind says how
many, with the kind's own counter."""

from __future__ import annotations

import math
import time as wall
from collections.abc import Callable, Mapping
from typing import Any

LOG_EVERY = 2.0  # s between two log lines of one kind


class ThrottledLog:
    """``log(kind, text, warn=...)`` on ``logger`` (an rclpy logger: ``warning``, ``info``).
    ``counters[kind]``, when there, is quoted as "N so far"; ``suppressed()`` is called for
    every line left out (the node counts it as it counts the rest)."""

    def __init__(self, logger: Any, counters: Mapping[str, int],
                 suppressed: Callable[[], None], every: float = LOG_EVERY) -> None:
        self._logger = logger
        self._counters = counters
        self._suppressed = suppressed
        self._every = every
        self._last: dict[str, float] = {}      # kind -> monotonic time of its last line
        self._unlogged: dict[str, int] = {}    # kind -> lines left out since its last line

    def __call__(self, kind: str, text: str, *, warn: bool = True) -> None:
        """``text`` as a WARNING (INFO: not ``warn``) line, unless one of ``kind`` went out
        less than ``every`` s ago."""
        now = wall.monotonic()
        if now - self._last.get(kind, -math.inf) < self._every:
            self._unlogged[kind] = self._unlogged.get(kind, 0) + 1
            self._suppressed()
            return
        self._last[kind] = now
        unlogged = self._unlogged.pop(kind, 0)
        count = self._counters.get(kind)
        notes = ([f"{count} so far"] if count is not None else []) + (
            [f"{unlogged} such lines not logged since the last"] if unlogged else [])
        line = f"{text} ({'; '.join(notes)})" if notes else text
        if warn:  # one call site per severity: rclpy refuses to change it at one
            self._logger.warning(line)
        else:
            self._logger.info(line)
