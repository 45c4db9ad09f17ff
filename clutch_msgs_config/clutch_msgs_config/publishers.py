"""A sample publisher that sends only while some DDS reader is matched.

Every rig sample topic is reliable and volatile (``interface.PUBLISH_QOS``): a reader that
matches later never gets the samples written before it, so a sample written with no reader
matched reaches nobody. rmw still serializes it into the writer's history (~7 us a message on
the 2-core VM, a publish per topic and period: state, /clock, signals, flags, command,
status). ``ReadersOnlyPublisher`` asks rcl for the matched readers (~4 us) at its first
publish and then at most every ``LOOK_INTERVAL`` of wall time, and sends only while there is
one: a reader that matches mid-run gets the samples from at most ``LOOK_INTERVAL`` after its
match on, as if it had matched that much later. Everything else (``get_subscription_count``,
``wait_for_all_acked``, ``topic_name``, ...) is the rclpy publisher's own.
"""

from __future__ import annotations

import time
from typing import Any

LOOK_INTERVAL = 0.005  # s of wall time between two looks at the matched readers


class ReadersOnlyPublisher:
    """Wraps an rclpy ``Publisher``; ``publish`` sends only while a reader is matched."""

    def __init__(self, publisher: Any, interval: float = LOOK_INTERVAL) -> None:
        self.publisher = publisher
        self.interval = interval
        self._next_look = -float("inf")  # monotonic s of the next look at the readers
        self._read = False               # a reader was matched at the last look
        self.skipped = 0                 # samples not sent: no reader was matched

    def publish(self, msg: Any) -> None:
        now = time.monotonic()
        if now >= self._next_look:
            self._read = self.publisher.get_subscription_count() > 0
            self._next_look = now + self.interval
        if self._read:
            self.publisher.publish(msg)
        else:
            self.skipped += 1

    def __getattr__(self, name: str) -> Any:
        return getattr(self.publisher, name)
