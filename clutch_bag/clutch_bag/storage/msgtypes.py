"""ROS 2 message types of the bags: definitions, RIHS01 type hashes and CDR (de)serialization
of every ROS 2 Kilted type, from rosbags' type store (no ROS imports)."""

from __future__ import annotations

from functools import cache

from rosbags.typesys import Stores, get_typestore
from rosbags.typesys.store import Typestore


@cache
def typestore() -> Typestore:
    """The rosbags type store of ROS 2 Kilted (made once)."""
    return get_typestore(Stores.ROS2_KILTED)
