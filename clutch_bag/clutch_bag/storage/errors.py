"""Errors of reading and writing bags."""

from __future__ import annotations

import errno as errnos
from pathlib import Path

_WRITE_REASONS = {
    errnos.ENOSPC: "disk full", errnos.EDQUOT: "disk quota exceeded",
    errnos.EFBIG: "file size limit reached", errnos.EROFS: "read-only file system",
    errnos.EACCES: "permission denied", errnos.EPERM: "permission denied",
    errnos.EIO: "I/O error",
}


class BagError(Exception):
    """A bag that cannot be read or written; the message says what and where."""


def write_error_reason(exc: OSError) -> str:
    """A short phrase for a failed write: 'disk full', 'read-only file system', ..."""
    return _WRITE_REASONS.get(exc.errno, exc.strerror or type(exc).__name__)


class BagWriteError(BagError):
    """Writing a bag failed (disk full, file size limit, read-only, I/O error)."""

    def __init__(self, path: Path, exc: OSError) -> None:
        self.path = path
        self.errno = exc.errno
        self.reason = write_error_reason(exc)
        super().__init__(f"{path}: {self.reason} ({exc.strerror or exc})")

    @property
    def disk_full(self) -> bool:
        """Whether the disk, a quota or the file size limit is full."""
        return self.errno in (errnos.ENOSPC, errnos.EDQUOT, errnos.EFBIG)
