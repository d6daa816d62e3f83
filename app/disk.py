"""A full data disk, recognised wherever it surfaces (file writes, SQLite) and told in one sentence.

A small reserve file (``DATA_DIR/.disk-reserve``, ``Settings.disk_reserve_mb``) is kept so
that a job can still record its failure when the disk fills: SQLite needs a few free pages
to write even that. A worker that meets a full disk releases the reserve
(:func:`release_reserve`) and records the job's end; the API's supervisor puts the reserve
back once there is room again (:func:`ensure_reserve`).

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

__all__ = ["is_disk_full", "disk_full_detail", "DISK_FULL_ERRNOS", "ensure_reserve", "release_reserve"]

RESERVE_NAME = ".disk-reserve"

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


def ensure_reserve(data_dir: str | os.PathLike, size_mb: int) -> bool:
    """Create the reserve file when it is missing and the disk has room for it twice over;
    returns whether it is in place."""
    path = Path(data_dir) / RESERVE_NAME
    size = size_mb * 1024 * 1024
    if size <= 0:
        return False
    try:
        if path.is_file() and path.stat().st_size >= size:
            return True
        if shutil.disk_usage(Path(data_dir)).free < 2 * size:
            return False
        with open(path, "wb") as fh:  # written, not truncated: a sparse file would reserve nothing
            block = b"\0" * (1 << 20)
            for _ in range(size_mb):
                fh.write(block)
            fh.flush()
            os.fsync(fh.fileno())
        return True
    except OSError:
        Path(path).unlink(missing_ok=True)
        return False


def release_reserve(data_dir: str | os.PathLike) -> bool:
    """Delete the reserve file (a full disk met); returns whether there was one."""
    path = Path(data_dir) / RESERVE_NAME
    try:
        path.unlink()
        return True
    except FileNotFoundError:
        return False
