"""A bag read whole into memory (small bags, tests, tools); no ROS imports."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from clutch_bag.storage.metadata import parameters_of
from clutch_bag.storage.msgtypes import typestore
from clutch_bag.storage.reader import BagMessage, BagReader, Damage


@dataclass
class Bag:
    """What a bag folder holds: its messages and what ``BagReader`` found."""

    path: Path
    files: list[Path]
    topics: dict[str, str] = field(default_factory=dict)          # name -> type
    qos: dict[str, list[dict[str, Any]]] = field(default_factory=dict)
    counts: dict[str, int] = field(default_factory=dict)          # as read from the files
    metadata_counts: dict[str, int] | None = None                 # as metadata.yaml says
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    messages: list[BagMessage] = field(default_factory=list)
    truncated: bool = False
    problems: list[str] = field(default_factory=list)
    damage: list[Damage] = field(default_factory=list)

    def parameters(self) -> dict[str, dict[str, Any]]:
        """Parameters in force at the start, per node (from the metadata records)."""
        return parameters_of(self.metadata)

    def decode(self, message: BagMessage) -> Any:
        """The message as a rosbags dataclass."""
        return typestore().deserialize_cdr(message.data, message.msgtype)


def read_bag(path: str | Path, *, topics: Iterable[str] | None = None) -> Bag:
    """Read a bag folder (or one .mcap file) into memory; BagError says why it cannot be
    read. Every message is counted; only those of ``topics`` (all when None) are kept."""
    reader = BagReader(path, topics=topics)
    messages = list(reader.messages())
    return Bag(path=reader.path, files=reader.files, topics=reader.topics, qos=reader.qos,
               counts=reader.counts, metadata_counts=reader.metadata_counts,
               metadata=reader.metadata, messages=messages, truncated=reader.truncated,
               problems=reader.problems, damage=reader.damage)
