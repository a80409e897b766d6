"""Reading inputs: the one way every command opens a file it was given.

The counterpart of :mod:`outputs`. Every input path (a recording, a learner state, a learner
configuration, a subject profile, a sweep SPEC, a recording hashed for a sweep's cell keys)
goes through here, so that the rules hold for all of them:

- only a regular file is read: a FIFO, a device, a socket or a directory is refused by
  ``stat`` before anything opens it, and opened without blocking and checked again once open
  (the path may have been swapped since), so no reader ever waits on a FIFO that no one
  writes, or streams ``/dev/zero`` for ever;
- a reader states how many bytes it will take, and a larger file is refused before it is
  read (``limit``);
- every failure is one :class:`ReadError` line naming the path and what it was meant to be.
"""

from __future__ import annotations

import contextlib
import os
import stat
from collections.abc import Iterator
from pathlib import Path
from typing import BinaryIO

from .schemas.errors import ReadError

_KINDS = (
    (stat.S_ISDIR, "a directory"),
    (stat.S_ISCHR, "a character device"),
    (stat.S_ISBLK, "a block device"),
    (stat.S_ISFIFO, "a FIFO"),
    (stat.S_ISSOCK, "a socket"),
)


def not_regular(path: str | Path, mode: int, what: str) -> ReadError:
    """The one-line refusal of ``path`` whose ``stat`` mode is not a regular file's."""
    kind = next((name for test, name in _KINDS if test(mode)), "not a regular file")
    if stat.S_ISDIR(mode):
        return ReadError(f"{path}: is a directory, not {what}")
    return ReadError(f"{path}: is {kind}, not {what} (only regular files are read)")


def check_regular(path: str | Path, what: str = "a file") -> Path:
    """``path`` if it names a readable regular file; one :class:`ReadError` line otherwise.

    Checked with ``stat`` (following symlinks) before anything opens the path."""
    p = Path(path)
    try:
        st = os.stat(p)
    except FileNotFoundError:
        raise ReadError(f"{p}: no such file") from None
    except OSError as e:
        raise ReadError(f"{p}: cannot be read ({e.strerror or e})") from None
    if not stat.S_ISREG(st.st_mode):
        raise not_regular(p, st.st_mode, what)
    if not os.access(p, os.R_OK):
        raise ReadError(f"{p}: permission denied")
    return p


@contextlib.contextmanager
def open_regular(
    path: str | Path, what: str = "a file", limit: int | None = None
) -> Iterator[tuple[BinaryIO, int]]:
    """The open file ``path`` and its size in bytes, for reading.

    Refused before opening unless it is a regular file (:func:`check_regular`); opened with
    ``O_NONBLOCK`` (a FIFO swapped in since cannot block the open) and checked again with
    ``fstat`` once open; refused when larger than ``limit`` bytes."""
    p = check_regular(path, what)
    try:
        fd = os.open(p, os.O_RDONLY | os.O_CLOEXEC | getattr(os, "O_NONBLOCK", 0))
    except PermissionError:
        raise ReadError(f"{p}: permission denied") from None
    except OSError as e:
        raise ReadError(f"{p}: cannot be read ({e.strerror or e})") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise not_regular(p, st.st_mode, what)
        if limit is not None and st.st_size > limit:
            raise ReadError(
                f"{p}: {st.st_size:,} bytes, more than the {limit:,} that {what} may hold"
            )
        f = os.fdopen(fd, "rb", closefd=False)
    except BaseException:
        os.close(fd)
        raise
    try:
        with f:
            yield f, st.st_size
    except OSError as e:
        raise ReadError(f"{p}: cannot be read ({e.strerror or e})") from None
    finally:
        os.close(fd)


def read_bytes(path: str | Path, what: str = "a file", limit: int | None = None) -> bytes:
    """The bytes of regular file ``path`` (at most ``limit``; see :func:`open_regular`).

    Reads what the file held when it was opened, never more: a file that grows meanwhile
    is read to its size at the open."""
    with open_regular(path, what, limit) as (f, size):
        return f.read(size)


def read_text(path: str | Path, what: str = "a file", limit: int | None = None) -> str:
    """The UTF-8 text of regular file ``path`` (see :func:`read_bytes`)."""
    data = read_bytes(path, what, limit)
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise ReadError(f"{path}: not UTF-8 text, so not {what} (byte {e.start})") from None


TEXT_LIMIT = 16 << 20
"""The largest configuration text (a learner JSON, a profile, a SPEC) any reader takes: far
beyond any real one, small enough that reading it costs nothing."""
