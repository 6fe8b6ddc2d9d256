"""Files written whole or not at all: the pieces the gain store and the signing timestamp
share.

``os.write`` may write fewer bytes than asked (a nearly full filesystem); the rest goes in the
next call, which fails with ``ENOSPC`` when there is no room left.  Ignoring the count renames
a torn record into place.  :func:`write_all_fd` continues short writes and raises on a failing
one; :func:`write_verified` also fsyncs and reads the file back, so a caller may rename it
over the previous generation only once it is known complete on disk.
"""

from __future__ import annotations

import errno
import os
from pathlib import Path


def write_all_fd(fd: int, data: bytes, name: str = "") -> None:
    """Write every byte of ``data`` to ``fd`` (continuing short writes), fsync, and check
    the file's size and content; raises ``OSError`` otherwise."""
    view = memoryview(data)
    while view:
        n = os.write(fd, view)
        if n <= 0:  # no progress and no error: treat as a full disk, never spin
            raise OSError(errno.ENOSPC, "write made no progress", name)
        view = view[n:]
    os.fsync(fd)
    if os.fstat(fd).st_size != len(data) or os.pread(fd, len(data) + 1, 0) != data:
        raise OSError(errno.EIO, "file read back differs from what was written", name)


def write_verified(path: Path, data: bytes, mode: int = 0o600) -> None:
    """Create or truncate ``path`` and write ``data`` as its whole content (see
    :func:`write_all_fd`).  On error the partial file is left for the caller to remove."""
    fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_TRUNC, mode)
    try:
        write_all_fd(fd, data, str(path))
    finally:
        os.close(fd)
