"""The bag API in one import: rosbag2-compatible MCAP bag folders (no ROS imports).

Writing (``BagWriter``), streaming reading also of damaged or truncated bags
(``BagReader``), reading whole into memory (``read_bag``), repair (``repair``), the rosbag2
metadata (``BagInfo``, ``qos_dict``) and the message types (``typestore``); each lives in its
module of ``clutch_bag.storage``.
"""

from clutch_bag.storage.errors import BagError, BagWriteError, write_error_reason
from clutch_bag.storage.in_memory import Bag, read_bag
from clutch_bag.storage.metadata import INFINITE, BagInfo, parameters_of, qos_dict
from clutch_bag.storage.msgtypes import typestore
from clutch_bag.storage.reader import BagMessage, BagReader, Damage
from clutch_bag.storage.recovery import repair
from clutch_bag.storage.writer import BagWriter

__all__ = [
    "INFINITE", "Bag", "BagError", "BagInfo", "BagMessage", "BagReader", "BagWriteError",
    "BagWriter", "Damage", "parameters_of", "qos_dict", "read_bag", "repair", "typestore",
    "write_error_reason",
]
