"""The CDR codec of the contract's messages (clutch_msgs_config.serialized): the rig's
samples serialized once per layout are the bytes rclpy's own serializer and rosbags make, and
read back (by rclpy, and in place by the codec) as the values sent."""

from __future__ import annotations

import math
import random
from array import array

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from std_msgs.msg import Float64MultiArray

from clutch_msgs_config import interface as itf
from clutch_msgs_config.serialized import (
    MultiArrayCodec,
    PackedMultiArray,
    multiarray_data_offset,
)

LAYOUTS = (itf.STATE_LABELS, itf.COMMAND_LABELS, itf.CONTROLLER_STATUS_LABELS, ("x",))


@pytest.mark.parametrize("labels", LAYOUTS, ids=lambda labels: f"{len(labels)} doubles")
def test_packed_bytes_equal_rclpy_serialization(labels):
    packer = PackedMultiArray(labels)
    rng = random.Random(len(labels))
    special = [math.nan, math.inf, -math.inf, -0.0, 5e-324, 1.7976931348623157e308]
    for k in range(50):
        values = tuple(special[(k + i) % len(special)] if k % 5 == 0 else
                       rng.uniform(-1e6, 1e6) for i in range(len(labels)))
        msg = Float64MultiArray()
        msg.layout = packer.message.layout
        msg.data = array("d", values)
        assert packer.pack(values) == serialize_message(msg)


def test_packed_sample_reads_back_with_its_labels():
    packer = PackedMultiArray(itf.STATE_LABELS)
    values = tuple(float(k) * 1.5 for k in range(len(itf.STATE_LABELS)))
    msg = deserialize_message(packer.pack(values), Float64MultiArray)
    assert itf.labels_of(msg.layout.dim[0].label) == itf.STATE_LABELS
    assert tuple(msg.data) == values


def test_fill_gives_a_new_array_each_time():
    """A message handed on in-process keeps its values when the next sample is filled."""
    packer = PackedMultiArray(itf.COMMAND_LABELS)
    first = packer.fill((1.0, 2.0, 3.0)).data
    packer.fill((4.0, 5.0, 6.0))
    assert tuple(first) == (1.0, 2.0, 3.0)
    assert tuple(packer.message.data) == (4.0, 5.0, 6.0)


def test_a_sample_of_the_wrong_size_is_refused():
    with pytest.raises(ValueError, match="2 values for a layout of 3"):
        PackedMultiArray(itf.COMMAND_LABELS).pack((1.0, 2.0))


@pytest.mark.parametrize("make, values", [
    ("float64", [(0.0,), (-0.0,), (1.5,), (math.nan,), (math.inf,), (-1e300,), (5e-324,)]),
    ("clock", [(0, 0), (1, 999_999_999), (2_147_483_647, 4_294_967_295), (-1, 5)]),
])
def test_packed_fields_equal_rclpy_serialization(make, values):
    from rosgraph_msgs.msg import Clock
    from std_msgs.msg import Float64

    from clutch_msgs_config import serialized

    packer = getattr(serialized, f"packed_{make}")()
    for fields in values:
        if make == "clock":
            msg = Clock()
            msg.clock.sec, msg.clock.nanosec = fields
        else:
            msg = Float64(data=fields[0])
        packed = packer.pack(*fields)
        assert isinstance(packed, bytes)  # the fast path, not the fall-back
        assert packed == serialize_message(msg)
        back = deserialize_message(packed, type(msg))
        assert back == msg or math.isnan(fields[0])  # NaN != NaN


def _rosbags_array(labels: tuple[str, ...], values, *, little_endian: bool = True,
                   dims: int = 1) -> bytes:
    """A labelled Float64MultiArray serialized by rosbags' CDR (``dims`` dimensions)."""
    from clutch_bag.bag import typestore

    store = typestore()
    types = store.types
    dim = types["std_msgs/msg/MultiArrayDimension"]
    msg = types[itf.FLOAT64_MULTI_ARRAY](
        layout=types["std_msgs/msg/MultiArrayLayout"](
            dim=[dim(label=",".join(labels) + "x" * k, size=len(labels), stride=len(labels))
                 for k in range(dims)], data_offset=0),
        data=np.asarray(values, float))
    return bytes(store.serialize_cdr(msg, itf.FLOAT64_MULTI_ARRAY, little_endian=little_endian))


# labels of 1 to 8 characters: the string's end lands on every alignment of the next field
CODEC_LAYOUTS = (*LAYOUTS, *(("a" * n,) for n in range(1, 9)), ("ab", "cd", "e"))


@pytest.mark.parametrize("labels", CODEC_LAYOUTS, ids=lambda labels: ",".join(labels)[:20])
def test_the_codec_reads_the_bytes_rclpy_and_rosbags_make(labels):
    """rclpy's padding bytes hold whatever its buffer held, rosbags' are zero: each
    serializer's samples are read in place by a codec of its own first sample, and rosbags
    decodes the packed bytes to the values sent."""
    from clutch_bag.bag import typestore

    values = tuple(1.5 * k - 7.0 for k in range(len(labels)))
    packer = PackedMultiArray(labels)
    decoded = typestore().deserialize_cdr(packer.pack(values), itf.FLOAT64_MULTI_ARRAY)
    assert decoded.layout.dim[0].label == ",".join(labels)
    assert tuple(decoded.data) == values
    for raw in (packer.pack(values), _rosbags_array(labels, values)):
        assert multiarray_data_offset(raw) == len(raw) - 8 * len(labels)
        codec = MultiArrayCodec.of_sample(raw, len(labels))
        assert codec is not None and codec.length == len(raw) == len(packer.codec.prefix) \
            + 8 * len(labels)
        other = bytearray(raw)
        other[12] ^= 0x20        # the label's first character: another layout, same length
        rows, ok = codec.rows([raw, codec.pack([v + 1.0 for v in values]), bytes(other)])
        assert ok.tolist() == [True, True, False]
        assert rows.tolist() == [list(values), [v + 1.0 for v in values]]


def test_the_codec_finds_the_doubles_after_any_number_of_dimensions():
    for dims in (0, 2, 3):
        raw = _rosbags_array(("ab", "c"), (2.0, 3.0), dims=dims)
        assert multiarray_data_offset(raw) == len(raw) - 16
        assert MultiArrayCodec.of_sample(raw, 2).rows([raw])[0].tolist() == [[2.0, 3.0]]


def test_the_codec_refuses_what_it_cannot_read_in_place():
    labels = itf.COMMAND_LABELS
    raw = _rosbags_array(labels, (1.0, 2.0, 3.0))
    big_endian = _rosbags_array(labels, (1.0, 2.0, 3.0), little_endian=False)
    assert multiarray_data_offset(big_endian) is None
    assert MultiArrayCodec.of_sample(big_endian, 3) is None
    assert MultiArrayCodec.of_sample(raw, 2) is None          # not 2 doubles at its end
    assert multiarray_data_offset(raw[:10]) is None          # cut inside the layout
    assert multiarray_data_offset(b"\x00\x01\x00") is None
