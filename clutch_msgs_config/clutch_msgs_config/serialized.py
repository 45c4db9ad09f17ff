"""The CDR codec of the contract's messages, without rclpy's per-message conversion.

A rig sample is a labelled ``std_msgs/Float64MultiArray`` whose layout never changes; only its
doubles do. Its CDR (little-endian, as rmw writes it) is therefore a fixed prefix
(encapsulation header, the layout, ``data_offset``, the data length) followed by the
doubles: ``MultiArrayCodec`` packs samples of one layout and reads batches of them back as
rows of doubles; ``multiarray_data_offset`` finds the doubles in any serialized
Float64MultiArray. ``PackedMultiArray`` takes the prefix once from rclpy's own serializer
and checks it (the serialized probe must end with exactly its packed doubles);
``Publisher.publish(bytes)`` sends the packed bytes as they are (rcl's serialized publish),
and readers get the same bytes as from ``publish(msg)``. ``PackedFields`` does the same for
messages of fixed fields (``std_msgs/Float64``, ``rosgraph_msgs/Clock``).
"""

from __future__ import annotations

import struct
from array import array
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

CDR_LITTLE_ENDIAN = 0x01   # second byte of the encapsulation header (CDR_LE)


def _align(pos: int, n: int) -> int:
    return (pos + n - 1) // n * n


def multiarray_data_offset(raw: bytes) -> int | None:
    """Byte offset of ``data[0]`` in a little-endian CDR std_msgs/Float64MultiArray (None:
    not little-endian CDR, or cut short). Offsets align relative to the payload after the
    4-byte encapsulation header."""
    if len(raw) < 8 or raw[1] != CDR_LITTLE_ENDIAN:
        return None
    try:
        pos = 0
        (dims,) = struct.unpack_from("<I", raw, 4 + pos)
        pos += 4
        for _ in range(dims):
            pos = _align(pos, 4)
            (length,) = struct.unpack_from("<I", raw, 4 + pos)
            pos = _align(pos + 4 + length, 4) + 8   # label chars, then size and stride
        pos = _align(pos, 4) + 4                     # data_offset
        pos = _align(pos, 4) + 4                     # data's length
        return 4 + _align(pos, 8)
    except struct.error:
        return None


class MultiArrayCodec:
    """CDR of Float64MultiArray samples of one layout: ``prefix`` then ``size`` doubles."""

    def __init__(self, prefix: bytes, size: int) -> None:
        self.prefix = prefix
        self.size = size
        self.length = len(prefix) + 8 * size    # bytes of one sample
        self._doubles = struct.Struct(f"<{size}d")
        self._prefix_bytes = np.frombuffer(prefix, np.uint8)

    @classmethod
    def of_sample(cls, raw: bytes, size: int) -> MultiArrayCodec | None:
        """The codec of the layout of one serialized sample that holds ``size`` doubles
        (None: it is no little-endian CDR Float64MultiArray ending in ``size`` doubles)."""
        at = multiarray_data_offset(raw)
        if at is None or at + 8 * size != len(raw):
            return None
        return cls(bytes(raw[:at]), size)

    def pack(self, values: Sequence[float]) -> bytes:
        """The serialized sample with these ``size`` doubles."""
        return self.prefix + self._doubles.pack(*values)

    def rows(self, raws: Sequence[bytes]) -> tuple[np.ndarray, np.ndarray]:
        """Serialized samples of ``length`` bytes each, read in place: (one row of doubles
        for each sample whose bytes before the doubles are ``prefix``, which of ``raws``
        those are)."""
        raw = np.frombuffer(b"".join(raws), np.uint8).reshape(len(raws), self.length)
        k = len(self.prefix)
        ok = (raw[:, :k] == self._prefix_bytes).all(axis=1)
        return np.ascontiguousarray(raw[ok, k:]).view("<f8"), ok


def _fixed_prefix(message: Any, fields: struct.Struct, probe: Sequence) -> bytes | None:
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
        probe = tuple(k + 0.25 for k in range(size))
        self.message.data = array("d", probe)
        self._serialize = serialize_message
        prefix = _fixed_prefix(self.message, struct.Struct(f"<{size}d"), probe)
        self.codec = MultiArrayCodec(prefix, size) if prefix is not None else None

    def pack(self, values: Sequence[float]) -> bytes:
        """The serialized message with these ``size`` doubles."""
        if len(values) != self.size:
            raise ValueError(f"{len(values)} values for a layout of {self.size}")
        if self.codec is None:
            self.fill(values)
            return self._serialize(self.message)
        return self.codec.pack(values)

    def fill(self, values: Sequence[float]) -> Any:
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
    too).
    """

    def __init__(self, message: Any, fmt: str, fill: Callable[[Any, Sequence], None],
                 probe: Sequence) -> None:
        self.message = message
        self._fill = fill
        self._fields = struct.Struct(fmt)
        fill(message, probe)
        self._prefix = _fixed_prefix(message, self._fields, probe)

    def pack(self, *values: Any) -> Any:
        """The serialized message with these field values (or the filled message)."""
        if self._prefix is None:
            self._fill(self.message, values)
            return self.message
        return self._prefix + self._fields.pack(*values)


def packed_float64() -> PackedFields:
    """``std_msgs/Float64`` packed from its one double."""
    from std_msgs.msg import Float64

    def fill(msg: Float64, values: Sequence) -> None:
        msg.data = float(values[0])
    return PackedFields(Float64(), "<d", fill, (0.25,))


CLOCK_FIELDS = "<iI"  # rosgraph_msgs/Clock after the CDR header: sec, nanosec
_CLOCK = struct.Struct(CLOCK_FIELDS)


def clock_nanoseconds(raw: bytes) -> int:
    """The time (ns) of a serialized little-endian ``rosgraph_msgs/Clock``."""
    sec, nanosec = _CLOCK.unpack_from(raw, 4)  # after the 4-byte encapsulation header
    return sec * 1_000_000_000 + nanosec


def packed_clock() -> PackedFields:
    """``rosgraph_msgs/Clock`` packed from (sec, nanosec)."""
    from rosgraph_msgs.msg import Clock

    def fill(msg: Clock, values: Sequence) -> None:
        msg.clock.sec, msg.clock.nanosec = int(values[0]), int(values[1])
    return PackedFields(Clock(), CLOCK_FIELDS, fill, (7, 250))
