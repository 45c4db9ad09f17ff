"""Labelled Float64MultiArray samples serialized without rclpy's per-message conversion.

A rig sample is a ``std_msgs/Float64MultiArray`` whose layout never changes; only its
doubles do. Its CDR serialization is therefore a fixed prefix (encapsulation header, the
layout, ``data_offset``, the data length) followed by the doubles. ``PackedMultiArray`` takes
that prefix once from rclpy's own serializer, checks it (the serialized probe must end with
exactly its packed doubles), and then builds each sample's bytes with one ``struct`` pack;
``Publisher.publish(bytes)`` sends them as they are (rcl's serialized publish). Readers get
the same bytes as from ``publish(msg)``. Measured on the 2-core VM (benchmarks/bench_lockstep.py):
a 17-double state costs ~4.4 us filled and published as a message, ~1.7 us packed and
published as bytes.
"""

from __future__ import annotations

import struct
from array import array
from collections.abc import Sequence


def _fixed_prefix(message, fields: struct.Struct, probe: Sequence) -> bytes | None:
    """The bytes rclpy's serialization of ``message`` (holding ``probe``) has before the
    ``fields``-packed probe, or None when it does not end with exactly those bytes."""
    from rclpy.serialization import serialize_message

    raw = serialize_message(message)
    tail = fields.pack(*probe)
    return raw[:len(raw) - len(tail)] if raw.endswith(tail) else None


class PackedMultiArray:
    """Serialize labelled Float64MultiArray samples of ``len(labels)`` doubles.

    ``message`` is the same sample as an rclpy message (its layout labelled); ``pack`` gives
    the CDR bytes of a sample, ``fill`` puts it into ``message`` (for in-process delivery).
    Where the check fails (a serializer that pads or another byte order) ``pack`` falls back
    to rclpy's serialization of the message, so the bytes are right either way.
    """

    def __init__(self, labels: Sequence[str]) -> None:
        from rclpy.serialization import serialize_message
        from std_msgs.msg import Float64MultiArray, MultiArrayDimension

        size = len(labels)
        self.size = size
        self.message = Float64MultiArray()
        self.message.layout.dim = [MultiArrayDimension(label=",".join(labels), size=size,
                                                       stride=size)]
        self._doubles = struct.Struct(f"<{size}d")
        probe = tuple(k + 0.25 for k in range(size))
        self.message.data = array("d", probe)
        self._serialize = serialize_message
        self._prefix = _fixed_prefix(self.message, self._doubles, probe)

    def pack(self, values: Sequence[float]) -> bytes:
        """The serialized message with these ``size`` doubles."""
        if len(values) != self.size:
            raise ValueError(f"{len(values)} values for a layout of {self.size}")
        if self._prefix is None:
            self.fill(values)
            return self._serialize(self.message)
        return self._prefix + self._doubles.pack(*values)

    def fill(self, values: Sequence[float]):
        """``message`` with these doubles as its data (a new array: a message handed on
        before keeps its own)."""
        self.message.data = array("d", values)
        return self.message


class PackedFields:
    """Serialize a message whose CDR is a fixed prefix and then its fields in ``fmt``
    (``struct`` format, little-endian): ``std_msgs/Float64`` ("<d"), ``rosgraph_msgs/Clock``
    ("<iI": sec, nanosec). Not ``std_msgs/Bool``: rclpy pads its one byte to four with
    whatever the buffer held, so no fixed bytes equal it (the check falls back).

    ``fill(message, values)`` sets the fields of an rclpy ``message``; the prefix is taken
    from rclpy's serialization of a probe and checked as ``PackedMultiArray`` does, with the
    same fall-back to the message (``pack`` then returns it filled, which ``publish`` takes
    too). Measured on the 2-core VM: a Float64 costs ~2.1 us published as a message, ~1.3 us
    as bytes.
    """

    def __init__(self, message, fmt: str, fill, probe: Sequence) -> None:
        self.message = message
        self._fill = fill
        self._fields = struct.Struct(fmt)
        fill(message, probe)
        self._prefix = _fixed_prefix(message, self._fields, probe)

    def pack(self, *values):
        """The serialized message with these field values (or the filled message)."""
        if self._prefix is None:
            self._fill(self.message, values)
            return self.message
        return self._prefix + self._fields.pack(*values)


def packed_float64() -> PackedFields:
    from std_msgs.msg import Float64

    def fill(msg, values) -> None:
        msg.data = float(values[0])
    return PackedFields(Float64(), "<d", fill, (0.25,))


def packed_clock() -> PackedFields:
    from rosgraph_msgs.msg import Clock

    def fill(msg, values) -> None:
        msg.clock.sec, msg.clock.nanosec = int(values[0]), int(values[1])
    return PackedFields(Clock(), "<iI", fill, (7, 250))
