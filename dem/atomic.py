"""Files written whole or not at all: the one home of atomic writing for `dem` and `bayescal`.

Every file either package writes goes to a temporary name in the folder of its final name (``.NAME.XXXX.tmp``,
hidden, so a glob for ``*.png`` never sees it), is flushed to disk, and is renamed over the final name only when
it is complete; on any failure the temporary file is removed and the final name is left as it was (absent, or
the previous complete file). So a full disk, an I/O error or a read-only file system never leaves a truncated
file under a final name.

An operating-system failure while writing (ENOSPC, EIO, EROFS, EDQUOT, EACCES, ...) is raised as a
:class:`WriteError`: an OSError whose ``filename`` is the final name and whose one-line message says the file
and the cause (``cannot write runs.nc: No space left on device (ENOSPC)``). Libraries that report an OS failure
in their own words (HDF5's "file write failed: ... errno = 28") are read for the errno. Any other exception
(a bug, a bad value) is re-raised unchanged, after the temporary file is removed.

A new file gets the mode a plain ``open(..., "w")`` would give (0o666 less the umask); a replaced file keeps its
mode.

    write_text(path, text) / write_bytes(path, data)    one file from a string or bytes
    with atomic_open(path, "w") as fh: ...              a file object (csv.writer, json.dump)
    with atomic_path(path) as tmp: lib.save(tmp)        a library that writes to a path (savefig, meshio)
    write_files({path: text_or_bytes, ...})             several files that belong together: all or none
"""

from __future__ import annotations

import errno as _errno
import os
import re
import tempfile
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any

__all__ = ["WriteError", "atomic_open", "atomic_path", "disk_error", "write_bytes", "write_files", "write_text",
           "write_error"]


class WriteError(OSError):
    """A file could not be written (``errno``, ``strerror``, ``filename`` = the final name). Nothing was left
    under that name (a file there before is untouched) and no temporary file is left beside it."""

    def __str__(self) -> str:
        return f"cannot write {self.filename}: {self.strerror}"


# "errno = 28" (HDF5's file-driver messages), "[Errno 28]" (Python's own)
_ERRNO_IN_TEXT = re.compile(r"errno\s*=\s*(\d+)|\[Errno (\d+)\]")


def _errno_of(exc: BaseException) -> int | None:
    """The operating-system errno behind ``exc`` (or one it was raised from), or None if it is not an OS
    failure."""
    seen: set[int] = set()
    e: BaseException | None = exc
    while e is not None and id(e) not in seen:
        seen.add(id(e))
        if isinstance(e, OSError) and isinstance(e.errno, int) and e.errno > 0:
            return e.errno
        if isinstance(e, (OSError, RuntimeError)):  # h5py raises both with the errno in the text
            m = _ERRNO_IN_TEXT.search(str(e))
            if m:
                return int(m.group(1) or m.group(2))
        e = e.__cause__ or e.__context__
    return None


def write_error(exc: BaseException, path: str | Path) -> WriteError | None:
    """``exc`` as the one-line :class:`WriteError` for ``path`` when it is an OS failure (an errno can be
    found), else None."""
    if isinstance(exc, WriteError):
        return exc
    n = _errno_of(exc)
    if n is None:
        return None
    name = _errno.errorcode.get(n, f"errno {n}")
    return WriteError(n, f"{os.strerror(n)} ({name})", str(path))


def disk_error(folder: str | Path, nbytes: int = 1 << 16) -> WriteError | None:
    """What writing ``nbytes`` to a new file in ``folder`` fails with (the OS's own error, as a WriteError
    naming ``folder``), or None when it works: the cause behind a library that says only "disk I/O error" or
    "database or disk is full" (SQLite). The probe file is removed."""
    try:
        with tempfile.TemporaryFile(dir=folder) as fh:
            fh.write(b"\0" * nbytes)
            fh.flush()
            os.fsync(fh.fileno())
    except OSError as exc:
        return write_error(exc, folder)
    return None


def _new_file_mode(path: Path) -> int:
    """The mode the finished file gets: a replaced file's own, else 0o666 less the umask."""
    try:
        return path.stat().st_mode & 0o7777
    except OSError:
        return 0o666 & ~_umask()


def _umask() -> int:
    """The process's umask: from /proc (Linux) without changing it, else set and restored at once (another
    thread creating a file in that instant would see a zero umask, hence /proc first)."""
    try:
        with open("/proc/self/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _temp_beside(path: Path) -> Path:
    """A new empty temporary file in ``path``'s folder (which must exist)."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    return Path(tmp)


def _fsync(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _finish(tmp: Path, path: Path) -> None:
    """Flush ``tmp`` to disk, give it its final mode and rename it to ``path``."""
    _fsync(tmp)
    os.chmod(tmp, _new_file_mode(path))
    os.replace(tmp, path)


def _discard(tmp: Path) -> None:
    try:
        tmp.unlink()
    except FileNotFoundError:
        pass
    except OSError:  # pragma: no cover - nothing better to do; the error being raised says what failed
        pass


@contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside ``path`` for a library to write to; rename it to ``path`` when the block
    ends normally, remove it otherwise. The temporary name does not end in the final suffix: give the library
    the format explicitly (``savefig(tmp, format="png")``). An OS failure is raised as :class:`WriteError`."""
    path = Path(path)
    tmp: Path | None = None
    try:
        tmp = _temp_beside(path)
        yield tmp
        _finish(tmp, path)
    except BaseException as exc:
        if tmp is not None:
            _discard(tmp)
        err = write_error(exc, path) if isinstance(exc, Exception) else None
        if err is None:
            raise
        raise err from None


@contextmanager
def atomic_open(path: str | Path, mode: str = "w", **kwargs: Any) -> Iterator[IO[Any]]:
    """``open(tmp, mode, **kwargs)`` on a temporary file beside ``path`` (``mode`` "w" or "wb"; text mode
    defaults to UTF-8), renamed to ``path`` when the block ends normally and the file is closed."""
    if mode not in ("w", "wb"):
        raise ValueError(f"atomic_open writes a new file: mode 'w' or 'wb', not {mode!r}")
    if mode == "w":
        kwargs.setdefault("encoding", "utf-8")
    with atomic_path(path) as tmp:
        with open(tmp, mode, **kwargs) as fh:
            yield fh


def write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` whole or not at all; return ``path``."""
    with atomic_open(path, "wb") as fh:
        fh.write(data)
    return Path(path)


def write_text(path: str | Path, text: str, encoding: str = "utf-8") -> Path:
    """Write ``text`` to ``path`` whole or not at all (newlines as given); return ``path``."""
    with atomic_open(path, "w", encoding=encoding, newline="") as fh:
        fh.write(text)
    return Path(path)


def write_files(contents: Mapping[str | Path, str | bytes]) -> list[Path]:
    """Write several files that belong together (a posterior and its surrogates): each to its temporary
    name first, and only when every one is complete are they renamed to their final names; if any write
    fails, none is renamed and every temporary file is removed. Text is written as UTF-8. Returns the paths."""
    temps: list[tuple[Path, Path]] = []
    current: Path | None = None
    try:
        for name, data in contents.items():
            current = Path(name)
            tmp = _temp_beside(current)
            temps.append((tmp, current))
            if isinstance(data, str):
                data = data.encode("utf-8")
            with open(tmp, "wb") as fh:
                fh.write(data)
            _fsync(tmp)
            os.chmod(tmp, _new_file_mode(current))
        for tmp, final in temps:
            current = final
            os.replace(tmp, final)
    except BaseException as exc:
        for tmp, _ in temps:
            _discard(tmp)
        err = write_error(exc, current) if isinstance(exc, Exception) and current is not None else None
        if err is None:
            raise
        raise err from None
    return [final for _, final in temps]
