"""Writing outputs: how every command creates, replaces and refuses the files it writes.

The rules, kept here so that no writer has its own version of them:

- an output is never one of the command's inputs, ``--force`` or not (the same file through
  a symlink or a hard link counts as the same);
- a file is written under a temporary name beside it and renamed onto it when whole, and the
  temporary is created with mode 0o666 so that the user's umask decides who may read it, as
  for any file ``open()`` creates (``tempfile.mkstemp`` would make it 0o600);
- an ``OSError`` on an output (a full disk, a read-only file system, a path through a regular
  file or a symlink loop) becomes one :class:`RecordingError` line naming the path, and the
  temporary is removed;
- an existing output is refused unless ``--force`` (:func:`check_output`), and a symlink, a
  FIFO or anything else that is not a regular file where an output file goes (a symlink or
  a non-directory where an output directory goes, below the directory the user named) is
  refused, ``--force`` or not: it is not something a command made, and writing to it could
  write elsewhere or block;
- two outputs of one run never map to one path (:func:`check_distinct`);
- ownership: a command writing into a directory keeps a manifest there
  (:data:`MANIFEST`, JSON: which command wrote which files and directories). Only what the
  manifest lists is ever deleted (:func:`remove_owned`), a directory only once it is
  empty; nothing is deleted recursively, and a file the command did not create is only
  ever overwritten, and only with ``--force``.
"""

from __future__ import annotations

import contextlib
import json
import os
import secrets
import stat
from collections.abc import Iterable, Iterator, Sequence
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
    check_output(out, force=True)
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


# --- refusing outputs ------------------------------------------------------------------------


def _lstat(path: Path) -> os.stat_result | None:
    """``lstat`` of ``path`` (the link itself, not its target), or None when nothing is
    there; a path through a regular file or a loop is an error naming it."""
    try:
        return os.lstat(path)
    except FileNotFoundError:
        return None
    except OSError as e:
        raise os_error(path, e) from None


def _not_regular(path: Path, mode: int) -> RecordingError | None:
    """The refusal of a non-regular file where an output file goes (None for a regular one)."""
    if stat.S_ISREG(mode):
        return None
    if stat.S_ISDIR(mode):
        return RecordingError(f"{path} is a directory")
    kind = "a symlink" if stat.S_ISLNK(mode) else "not a regular file"
    if stat.S_ISFIFO(mode):
        kind = "a FIFO"
    elif stat.S_ISSOCK(mode):
        kind = "a socket"
    elif stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        kind = "a device"
    return RecordingError(
        f"{path} is {kind}; it is not written through or replaced, --force or not"
    )


def check_output(path: str | Path, force: bool) -> None:
    """Refuse ``path`` as an output file: anything there that is not a regular file (a
    symlink, a directory, a FIFO, a device), ``force`` or not; a regular file unless
    ``force``. Nothing is opened, so nothing can block."""
    p = Path(path)
    st = _lstat(p)
    if st is None:
        return
    refusal = _not_regular(p, st.st_mode)
    if refusal is not None:
        raise refusal
    if not force:
        raise RecordingError(f"{p} exists; use --force to overwrite it")


def check_outputs(paths: Sequence[str | Path], force: bool) -> None:
    """:func:`check_output` for each of ``paths``; without ``force`` the first existing one
    is named with how many of them exist."""
    existing = []
    for p in paths:
        check_output(p, force=True)
        if Path(p).exists():
            existing.append(p)
    if existing and not force:
        more = f" ({len(existing)} of {len(paths)} outputs do)" if len(paths) > 1 else ""
        raise RecordingError(f"{existing[0]} exists{more}; use --force to overwrite")


def check_distinct(values: Iterable[object], option: str) -> None:
    """Refuse a value given twice to ``option`` (two outputs of one run on one path)."""
    seen: set[object] = set()
    for v in values:
        if v in seen:
            raise RecordingError(
                f"{option}: {v} is given twice; two outputs of one run would be one file"
            )
        seen.add(v)


def check_inner_dir(root: str | Path, rel: str | Path) -> Path:
    """``root/rel`` as an output directory: each part of ``rel`` that exists must be a real
    directory (not a symlink, whose target a command would write into); the path."""
    p = Path(root)
    for part in Path(rel).parts:
        p = p / part
        st = _lstat(p)
        if st is None:
            break
        if stat.S_ISLNK(st.st_mode):
            raise RecordingError(
                f"{p} is a symlink; a command never writes through one, --force or not"
            )
        if not stat.S_ISDIR(st.st_mode):
            raise RecordingError(f"{p} exists and is not a directory")
    return Path(root) / rel


def inner_dir(root: str | Path, rel: str | Path) -> Path:
    """Create ``root/rel`` (see :func:`check_inner_dir`) and check it can be written."""
    check_inner_dir(root, rel)
    return output_dir(Path(root) / rel)


# --- the manifest: what a command made in a directory ------------------------------------------

MANIFEST = ".dynswitch-outputs.json"
"""In a directory of outputs: the command that wrote it and the files and directories it
created there (paths relative to the directory), so that a rerun deletes only those."""

_MANIFEST_LIMIT = 64 << 20


def _manifest(root: Path) -> dict[str, set[str]]:
    """The files and directories ``root``'s manifest lists (none when there is no manifest,
    or it is not one: a file of someone else's proves nothing)."""
    from .inputs import read_text
    from .schemas.errors import DynswitchError

    p = root / MANIFEST
    st = _lstat(p)
    if st is None or not stat.S_ISREG(st.st_mode):
        return {"files": set(), "dirs": set()}
    try:
        doc = json.loads(read_text(p, "a manifest of outputs", _MANIFEST_LIMIT))
    except (DynswitchError, ValueError):
        return {"files": set(), "dirs": set()}
    if not isinstance(doc, dict) or doc.get("format") != "dynswitch-outputs":
        return {"files": set(), "dirs": set()}
    out: dict[str, set[str]] = {}
    for k in ("files", "dirs"):
        v = doc.get(k)
        out[k] = (
            {x for x in v if isinstance(x, str) and _safe_rel(x)} if isinstance(v, list) else set()
        )
    return out


def _safe_rel(rel: str) -> bool:
    """Whether ``rel`` stays inside the directory (no absolute path, no ``..``)."""
    p = Path(rel)
    return not p.is_absolute() and ".." not in p.parts and rel not in ("", ".")


def _write_manifest(root: Path, command: str, owned: dict[str, set[str]]) -> None:
    doc = {
        "format": "dynswitch-outputs",
        "command": command,
        "files": sorted(owned["files"]),
        "dirs": sorted(owned["dirs"]),
    }
    write_atomic(root / MANIFEST, (json.dumps(doc, indent=1) + "\n").encode())


def _rel(root: Path, path: str | Path) -> str:
    return Path(os.path.relpath(Path(path), root)).as_posix()


def owned(root: str | Path, path: str | Path) -> bool:
    """Whether ``path`` (in ``root``) is listed in ``root``'s manifest as made there."""
    r = Path(root)
    m = _manifest(r)
    rel = _rel(r, path)
    return rel in m["files"] or rel in m["dirs"]


def own(
    root: str | Path,
    command: str,
    files: Iterable[str | Path] = (),
    dirs: Iterable[str | Path] = (),
) -> None:
    """Add ``files`` and ``dirs`` (paths in ``root``, just written by ``command``) to
    ``root``'s manifest; call it after they are written, so the manifest never lists a
    file of someone else's."""
    r = Path(root)
    m = _manifest(r)
    m["files"] |= {_rel(r, f) for f in files}
    m["dirs"] |= {_rel(r, d) for d in dirs}
    _write_manifest(r, command, m)


def remove_owned(
    root: str | Path, command: str, paths: Iterable[str | Path] | None = None
) -> list[Path]:
    """Delete the files of ``paths`` (every file when None) that ``root``'s manifest lists,
    then the listed directories that are left empty; anything else stays, and nothing is
    deleted recursively or through a symlink. Returns what was deleted."""
    r = Path(root)
    m = _manifest(r)
    if not m["files"] and not m["dirs"]:
        return []
    wanted = None if paths is None else {_rel(r, p) for p in paths}
    gone: list[Path] = []
    for rel in sorted(m["files"]):
        if wanted is not None and rel not in wanted:
            continue
        p = r / rel
        try:
            check_inner_dir(r, Path(rel).parent)
        except RecordingError:
            continue  # behind a symlink planted since: not ours to follow
        st = _lstat(p)
        if st is not None and stat.S_ISREG(st.st_mode):
            try:
                p.unlink()
            except OSError as e:
                raise os_error(p, e) from None
            gone.append(p)
        m["files"].discard(rel)
    if wanted is None:
        # deepest first, so that a parent empties after its children
        for rel in sorted(m["dirs"], key=lambda d: -len(Path(d).parts)):
            p = r / rel
            st = _lstat(p)
            if st is not None and stat.S_ISDIR(st.st_mode):
                with contextlib.suppress(OSError):  # not empty: something else is in it
                    p.rmdir()
                    gone.append(p)
            if not p.exists():
                m["dirs"].discard(rel)
    _write_manifest(r, command, m)
    return gone
