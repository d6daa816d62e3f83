"""A full data disk, recognised wherever it surfaces (file writes, SQLite) and told in one sentence.

The API answers it with 507 (Insufficient Storage) and a job that meets it fails with the same
sentence, instead of a "malformed body", a 500 or a "worker died". The sentence names the disk
by its free space and its role (the data directory's file system), not by a server path; the
server log has the path.
"""

from __future__ import annotations

import errno
import os
import shutil
import sqlite3
from pathlib import Path

__all__ = ["is_disk_full", "disk_full_detail", "DISK_FULL_ERRNOS"]

DISK_FULL_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EFBIG})


def is_disk_full(exc: BaseException) -> bool:
    """An out-of-space error: ``ENOSPC``/``EDQUOT``/``EFBIG`` or SQLite's "disk is full"."""
    seen = set()
    while exc is not None and id(exc) not in seen:  # also when wrapped (raise ... from exc)
        seen.add(id(exc))
        if isinstance(exc, OSError) and exc.errno in DISK_FULL_ERRNOS:
            return True
        if isinstance(exc, sqlite3.OperationalError) and "disk is full" in str(exc):
            return True
        exc = exc.__cause__ or exc.__context__
    return False


def disk_full_detail(data_dir: str | os.PathLike, what: str) -> str:
    """``"disk full: <what>; the data disk of this server (…) has N MB free …"``."""
    try:
        free = shutil.disk_usage(Path(data_dir)).free / 1e6
        room = f"has {free:.1f} MB free"
    except OSError:
        room = "cannot be read"
    return f"disk full: {what}; the server's data disk (the file system of its data directory) {room}; free space and retry"
