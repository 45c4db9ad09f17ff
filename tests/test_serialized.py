"""The rig's samples serialized once per layout (clutch_msgs_config.serialized) are the bytes
rclpy's own serializer makes, and read back as the values sent."""

from __future__ import annotations

import math
import random
from array import array

import pytest
from rclpy.serialization import deserialize_message, serialize_message
from std_msgs.msg import Float64MultiArray

from clutch_msgs_config import interface as itf
from clutch_msgs_config.serialized import PackedMultiArray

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
