"""Writing a run's record files whole or not at all, and telling a full disk from a bug.

A checkpoint or a summary is written to a temporary file beside it and renamed into place, so a
reader (or a crash) never sees half a file. When the write itself fails because the disk is full,
the failure comes in two shapes: ``OSError(ENOSPC)`` (or ``EDQUOT``, a quota) from Python's own
writes, and a ``RuntimeError`` from torch's zip serializer, which reports a short write as
``unexpected pos N vs M`` (or ``file write failed``) after a 30-line traceback. Both become one
:class:`RecordWriteError` here, with the temporary file removed, so the command line can say in
one line what happened and how to go on (``robonet resume``). This module imports nothing of robonet.
"""

from __future__ import annotations

import errno
import os
from collections.abc import Callable
from pathlib import Path

#: What torch's stream writer says when the bytes it wrote did not all reach the file.
_TORCH_SHORT_WRITE = ("unexpected pos", "file write failed", "write failed")
_DISK_FULL_ERRNOS = {errno.ENOSPC, getattr(errno, "EDQUOT", errno.ENOSPC)}


class RecordWriteError(OSError):
    """A record file (``checkpoint.pt``, ``summary.json``) could not be written; nothing half-written is left.

    ``disk_full`` says whether the cause was a full disk (or quota); ``path`` is the file that was
    being written. It is an ``OSError``, so code that handles failed writes in general handles it.
    """

    def __init__(self, path: Path, disk_full: bool, cause: BaseException):
        self.path, self.disk_full, self.cause = Path(path), disk_full, cause
        why = "the disk is full" if disk_full else f"{type(cause).__name__}: {' '.join(str(cause).split())[:160]}"
        super().__init__(errno.ENOSPC if disk_full else errno.EIO, f"cannot write {self.path}: {why}")


def is_disk_full(err: BaseException) -> bool:
    """Whether ``err`` is how a write reports a full disk (an ``OSError`` or torch's short-write ``RuntimeError``)."""
    if isinstance(err, RecordWriteError):
        return err.disk_full
    if isinstance(err, OSError):
        return err.errno in _DISK_FULL_ERRNOS
    if isinstance(err, RuntimeError):
        text = str(err).lower()
        return any(marker in text for marker in _TORCH_SHORT_WRITE)
    # SQLite's own word for it (sqlite3.OperationalError), from the archive's commit of a row.
    return type(err).__name__ == "OperationalError" and "disk is full" in str(err).lower()


def write_atomic(path: str | os.PathLike, write: Callable[[Path], None]) -> Path:
    """Call ``write(tmp)`` on a temporary file beside ``path``, then rename it into place.

    A failed write (``OSError``, or torch's ``RuntimeError``) removes the temporary file and raises
    :class:`RecordWriteError`; the file at ``path``, if any, is the previous complete one.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f"{path.name}.tmp")
    try:
        write(tmp)
        os.replace(tmp, path)
    except (OSError, RuntimeError) as err:
        tmp.unlink(missing_ok=True)
        if isinstance(err, RecordWriteError):
            raise
        raise RecordWriteError(path, is_disk_full(err), err) from err
    except BaseException:   # Ctrl-C mid-write: no temporary file either
        tmp.unlink(missing_ok=True)
        raise
    return path


def write_text_atomic(path: str | os.PathLike, text: str) -> Path:
    """:func:`write_atomic` of a text file (UTF-8)."""
    return write_atomic(path, lambda tmp: tmp.write_text(text, encoding="utf-8"))
