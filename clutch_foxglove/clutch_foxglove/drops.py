"""Samples lost on the way to the live view, counted from the plant's own sequence number.

The plant numbers its state samples (``seq``, the first value of the labelled
Float64MultiArray, one per period). The bridge reads that number from the CDR bytes it passes
through, without decoding the message, and counts the gaps: a state ``k + n`` after ``k``
means ``n - 1`` states lost between the plant and the bridge (a full DDS history, the bridge
starved of CPU). A seq that does not grow is a new run (a reset, a restarted plant): the
count goes on from it, nothing is counted as lost. No ROS imports.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field

ENCAPSULATION = 4  # bytes of the CDR encapsulation header; alignment counts from after it


def labelled_seq(cdr: bytes) -> int | None:
    """``data[0]`` of a CDR (little-endian) std_msgs/Float64MultiArray whose first label is
    ``seq`` (the rig's labelled arrays); None for any other message or a short buffer."""
    try:
        at = ENCAPSULATION
        (dims,) = struct.unpack_from("<I", cdr, at)
        at += 4
        first_label = b""
        for index in range(dims):  # MultiArrayDimension: label (string), size, stride (u32)
            (length,) = struct.unpack_from("<I", cdr, at)
            if index == 0:
                first_label = cdr[at + 4:at + 4 + length]
            at = (at + 4 + length + 3) // 4 * 4 + 8
        if not first_label.startswith((b"seq,", b"seq\x00")):
            return None
        at += 8  # data_offset (u32), then the length of data (u32)
        (count,) = struct.unpack_from("<I", cdr, at - 4)
        if count == 0:
            return None
        at = ENCAPSULATION + (at - ENCAPSULATION + 7) // 8 * 8  # float64 alignment
        return int(struct.unpack_from("<d", cdr, at)[0])
    except (struct.error, ValueError, OverflowError):
        return None


@dataclass
class GapCounter:
    """Received and lost samples of one numbered topic while the bridge is subscribed."""

    received: int = 0
    lost: int = 0
    gaps: int = 0
    last: int | None = None
    history: list[tuple[int, int]] = field(default_factory=list)  # (seq after gap, lost)

    def add(self, seq: int | None) -> int:
        """Count one sample of number ``seq``; returns how many were lost before it."""
        self.received += 1
        if seq is None:
            return 0
        missing = 0
        if self.last is not None and seq > self.last + 1:
            missing = seq - self.last - 1
            self.lost += missing
            self.gaps += 1
            self.history = [*self.history[-9:], (seq, missing)]
        self.last = seq
        return missing

    def rebase(self) -> None:
        """Forget the last number (the bridge unsubscribed: what comes next is no gap)."""
        self.last = None

    @property
    def expected(self) -> int:
        return self.received + self.lost

    @property
    def share(self) -> float:
        """Received / (received + lost); 1.0 before any sample."""
        return self.received / self.expected if self.expected else 1.0
