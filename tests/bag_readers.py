"""Every bag reader the tests compare: ours, rosbags, mcap (indexed and streamed), mcap_ros2."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml

from clutch_bag.bag import read_bag, typestore


def every_reader(bag: Path) -> dict[str, list]:
    """(topic, log time, CDR bytes) of every message, sorted, as each reader returns it:
    ours, rosbags' AnyReader, mcap's indexed reader and mcap's record-by-record stream
    reader (what the files hold, index or not); mcap_ros2 decodes them: (topic, log time,
    the decoded ``data`` field); sorted by topic and log time."""
    from mcap.reader import NonSeekingReader, make_reader
    from mcap_ros2.reader import read_ros2_messages
    from rosbags.highlevel import AnyReader

    files = [bag / f for f in yaml.safe_load((bag / "metadata.yaml").read_text())
             ["rosbag2_bagfile_information"]["relative_file_paths"]]
    out: dict[str, list] = {"ours": [(m.topic, m.log_time_ns, m.data)
                                     for m in read_bag(bag).messages]}
    with AnyReader([bag], default_typestore=typestore()) as reader:
        out["rosbags"] = [(c.topic, t, bytes(d)) for c, t, d in reader.messages()]
    out["mcap"], out["mcap_stream"], out["mcap_ros2"] = [], [], []
    for file in files:
        with open(file, "rb") as stream:
            out["mcap"] += [(c.topic, m.log_time, m.data)
                            for _, c, m in make_reader(stream).iter_messages()]
        with open(file, "rb") as stream:
            out["mcap_stream"] += [(c.topic, m.log_time, m.data)
                                   for _, c, m in NonSeekingReader(stream).iter_messages()]
        out["mcap_ros2"] += [(m.channel.topic, m.log_time_ns, data_field(m.ros_msg))
                             for m in read_ros2_messages(str(file))]
    return {name: sorted(messages, key=_order) for name, messages in out.items()}


def _order(message: tuple) -> tuple:
    return message[0], message[1], repr(message[2])


def data_field(message) -> tuple | None:
    """The ``data`` field of a decoded std_msgs message as a tuple (None for others)."""
    return tuple(np.atleast_1d(message.data)) if hasattr(message, "data") else None
