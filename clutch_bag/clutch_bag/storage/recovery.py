"""Recover a truncated or damaged bag: rewrite every readable message whole (no ROS imports).

``BagReader`` reads what is whole (record by record where the index is gone, stepping over
damaged chunks); ``repair`` writes it into a new bag folder with its index, summary and
``metadata.yaml``, and removes the disk-space reserve file a recorder that did not close
its bag left in the original folder (preallocated bytes, no bag data).
"""

from __future__ import annotations

import contextlib
import shutil
from collections.abc import Callable
from pathlib import Path

from clutch_bag.storage.errors import BagWriteError
from clutch_bag.storage.reader import BagMessage, BagReader
from clutch_bag.storage.reserve import RESERVE_FILE
from clutch_bag.storage.writer import BagWriter


def repair(path: str | Path, *, output: str | Path | None = None,
           file_stem: str | None = None,
           observe: Callable[[BagMessage], None] | None = None) -> tuple[Path, BagReader]:
    """Rewrite a (truncated or damaged) bag whole: every readable message once, every
    topic (also those without messages) with its QoS and type hash, the metadata records,
    a new ``metadata.yaml``; ``observe`` sees every message written. Returns the new
    folder and the reader (what was lost). A failed write removes the half-written folder
    and raises BagWriteError."""
    path = Path(path)
    reader = BagReader(path)
    target = Path(output) if output else path.with_name(path.name + "_repaired")
    messages = reader.messages()
    try:
        first = next(messages, None)   # reads summaries, channels and metadata of file 1
        writer = BagWriter(target, ros_distro=_distro(reader), file_stem=file_stem)
        try:
            for name, data in reader.metadata.items():
                if name != "rosbag2":
                    writer.add_metadata(name, data)
            declared: set[str] = set()
            for message in ([first] if first is not None else []):
                _declare(writer, reader, declared)
                writer.write(message.topic, message.log_time_ns, message.data)
                if observe is not None:
                    observe(message)
            for message in messages:
                if message.topic not in declared:
                    _declare(writer, reader, declared)
                writer.write(message.topic, message.log_time_ns, message.data)
                if observe is not None:
                    observe(message)
            _declare(writer, reader, declared)
            for name, data in reader.metadata.items():  # records found after the first file
                if name != "rosbag2" and name not in writer.metadata:
                    writer.add_metadata(name, data)
        finally:
            writer.close()
        if writer.error is not None:
            raise writer.error
    except BagWriteError:
        shutil.rmtree(target, ignore_errors=True)
        raise
    except BaseException:
        if target.exists() and not (target / "metadata.yaml").exists():
            shutil.rmtree(target, ignore_errors=True)
        raise
    if path.is_dir():   # the recovered bag is whole: the held-back space goes back
        with contextlib.suppress(OSError):
            (path / RESERVE_FILE).unlink(missing_ok=True)
    return target, reader


def _declare(writer: BagWriter, reader: BagReader, declared: set[str]) -> None:
    """Declare every topic the reader knows by now (with its type) that is not yet."""
    for topic, msgtype in reader.topics.items():
        if topic not in declared and msgtype:
            writer.add_topic(topic, msgtype, reader.qos.get(topic) or ())
            declared.add(topic)


def _distro(reader: BagReader) -> str | None:
    """The ROS distribution the bag was recorded with (metadata.yaml), if it says."""
    return (reader.info.ros_distro or None) if reader.info is not None else None
