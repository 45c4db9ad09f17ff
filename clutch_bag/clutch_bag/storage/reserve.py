"""Disk space held back in the bag folder from the start, so a full disk still gets a whole
bag: the reserve file is given back to write the last file's tail (metadata records,
summary, footer) and ``metadata.yaml``; the room they take is estimated here, from above.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterable, Mapping
from pathlib import Path

from clutch_bag.storage.errors import BagWriteError
from clutch_bag.storage.mcapfile import McapFile

RESERVE_FILE = ".clutch_bag_reserve"
RESERVE_MIN = 256 * 1024         # bytes held at least
FINAL_RECORDS_ROOM = 16 * 1024   # for the records ``BagWriter.close(metadata=...)`` adds
BLOCK = 4096                     # file system allocation unit (tmpfs pages, ext4 blocks)


class SpaceReserve:
    """A file of allocated (fallocate) bytes in ``folder``, grown as the bag's tail grows."""

    def __init__(self, folder: Path) -> None:
        self.path = folder / RESERVE_FILE
        self.size = 0                    # bytes held
        self._fd: int | None = None

    @property
    def held(self) -> bool:
        return self._fd is not None

    def cover(self, room: int) -> None:
        """Hold at least ``room`` bytes (and a few blocks for the file system); when it
        grows, with headroom, so it is allocated once per ~200 chunks."""
        need = max(RESERVE_MIN, room + 4 * BLOCK)
        if need > self.size:
            self.resize(need + RESERVE_MIN // 4)

    def resize(self, size: int) -> None:
        """Grow (fallocate) or shrink (truncate) the reserve file to ``size`` bytes."""
        if self._fd is None:
            self._fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        if size < self.size:
            os.ftruncate(self._fd, size)
        else:
            os.posix_fallocate(self._fd, 0, size)
        self.size = size

    def release(self) -> None:
        """Give the bytes back to the file system (the reserve file goes)."""
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None
            with contextlib.suppress(OSError):
                os.unlink(self.path)
        self.size = 0


def room_would_help(error: BagWriteError | None) -> bool:
    """Whether freeing bytes can cure ``error``: the disk or file size is full (not a
    read-only disk, an I/O error or a file system out of inodes)."""
    if error is None or not error.disk_full:
        return False
    with contextlib.suppress(OSError):
        stat = os.statvfs(error.path.parent)
        if stat.f_files and not stat.f_favail:
            return False
    return True


def metadata_yaml_room(length: int, topics: int, files: int) -> int:
    """Bytes metadata.yaml (now ``length`` characters) takes with its counts and times at
    their widest."""
    return length + 20 * (topics + 3 * files + 8)


def tail_room(file: McapFile, pending: Iterable[tuple[str, Mapping[str, str]]],
              metadata_yaml: int) -> int:
    """Bytes the tail of ``file`` takes: the ``pending`` metadata records (not on disk),
    the final records, the rosbag2 record (``metadata_yaml``: its room), the data end,
    the summary (an upper bound), the footer."""
    channels = len(file.channels)
    records = sum(64 + len(name) + sum(16 + len(k) + len(v) for k, v in data.items())
                  for name, data in pending)
    schemas = sum(64 + len(s.name) + len(s.data) for s in file.schemas.values())
    channel_records = sum(64 + len(c.topic) + sum(16 + len(k) + len(v) for k, v in
                                                  c.metadata.items())
                          for c in file.channels.values())
    return (FINAL_RECORDS_ROOM + records + metadata_yaml + schemas + channel_records
            + 100 + 10 * channels                              # statistics
            + len(file.chunks) * (110 + 10 * channels)         # chunk indexes
            + sum(48 + len(m.name) for m in file.metadata)     # metadata indexes
            + 200)                                             # offsets, footer, magic
