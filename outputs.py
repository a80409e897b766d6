"""Writing outputs: how every command creates, replaces and refuses the files it writes.

Three rules, kept here so that no writer has its own version of them:

- an output is never one of the command's inputs, ``--force`` or not (the same file through
  a symlink or a hard link counts as the same);
- a file is written under a temporary name beside it and renamed onto it when whole, and the
  temporary is created with mode 0o666 so that the user's umask decides who may read it, as
  for any file ``open()`` creates (``tempfile.mkstemp`` would make it 0o600);
- an ``OSError`` on an output (a full disk, a read-only file system, a path through a regular
  file or a symlink loop) becomes one :class:`RecordingError` line naming the path, and the
  temporary is removed.
"""

from __future__ import annotations

import contextlib
import os
import secrets
from collections.abc import Iterable, Iterator
from pathlib import Path

from .schemas.errors import RecordingError


def os_error(path: str | Path, e: OSError) -> RecordingError:
    """The one-line error for ``e`` raised while writing ``path``."""
    reason = e.strerror or str(e) or type(e).__name__
    return RecordingError(f"cannot write {path}: {reason}")


def same_file(a: str | Path, b: str | Path) -> bool:
    """Whether ``a`` and ``b`` are one file (one inode, through symlinks and hard links);
    paths that do not exist are compared by their resolved names."""
    try:
        return os.path.samefile(a, b)
    except (OSError, ValueError):
        return os.path.realpath(a) == os.path.realpath(b)


def check_not_inputs(outputs: Iterable[str | Path], inputs: Iterable[str | Path]) -> None:
    """Refuse when an output is one of the inputs, naming both in full."""
    ins = [Path(i) for i in inputs if i is not None]
    for o in outputs:
        if o is None:
            continue
        for i in ins:
            if same_file(o, i):
                raise RecordingError(
                    f"{os.path.abspath(o)} is the input {os.path.abspath(i)}; "
                    "a command never writes over its inputs, --force or not"
                )


def output_dir(path: str | Path) -> Path:
    """Create the directory ``path`` (and its parents) and check that it can be written,
    before any work is done; refuses with one line otherwise."""
    d = Path(path)
    try:
        d.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        raise RecordingError(f"{d} exists and is not a directory") from None
    except OSError as e:
        raise os_error(d, e) from None
    if not os.access(d, os.W_OK | os.X_OK):
        # access() reports a read-only file system as EROFS even to root
        probe = d / f".{secrets.token_hex(6)}.probe"
        try:
            os.close(os.open(probe, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600))
        except OSError as e:
            raise os_error(d, e) from None
        probe.unlink()
    return d


def _create_temporary(path: Path) -> Path:
    """An empty new file beside ``path`` (hidden, ``.partial``), created exclusively with
    mode 0o666 less the umask."""
    output_dir(path.parent)
    for _ in range(100):
        tmp = path.with_name(f".{path.name}.{secrets.token_hex(4)}.partial")
        try:
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_CLOEXEC, 0o666)
        except FileExistsError:
            continue
        except OSError as e:
            raise os_error(path, e) from None
        os.close(fd)
        return tmp
    raise RecordingError(f"cannot write {path}: no free temporary name beside it")


@contextlib.contextmanager
def replacing(path: str | Path) -> Iterator[Path]:
    """A temporary path beside ``path`` for a writer that takes a path; when the block ends
    without an error it is renamed onto ``path`` (an existing file is replaced whole, or
    kept), otherwise removed. ``OSError`` inside the block becomes one line naming ``path``.
    """
    out = Path(path)
    if out.is_dir():
        raise RecordingError(f"{out} is a directory")
    tmp = _create_temporary(out)
    try:
        yield tmp
        os.replace(tmp, out)
    except OSError as e:
        tmp.unlink(missing_ok=True)
        raise os_error(out, e) from None
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_atomic(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file and a rename."""
    with replacing(path) as tmp, open(tmp, "wb") as f:
        f.write(data)
