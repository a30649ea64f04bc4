"""Writing outputs without ever losing a file: atomic replacement and guarded destinations.

``impc bench export STORE --out STORE`` once replaced a 400-trial SQLite store by its own CSV.
Every output now goes through :func:`atomic_path`: written to a temporary file in the same
folder and renamed over the destination only when complete, so a crash or a full disk leaves
the old file intact; and :func:`guard_output` refuses a destination that is one of the command's
inputs (after resolving links) or any existing SQLite file unless the user forces it.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterable, Iterator
from pathlib import Path

from impc_framework.errors import SpecError

SQLITE_MAGIC = b"SQLite format 3\x00"
# Files SQLite keeps next to a database; overwriting one corrupts the store as surely.
_SIDECARS = ("-wal", "-shm", "-journal", ".lock")


def is_sqlite(path: str | Path) -> bool:
    """Whether ``path`` is an existing file that starts with SQLite's header."""
    try:
        with open(path, "rb") as fh:
            return fh.read(len(SQLITE_MAGIC)) == SQLITE_MAGIC
    except OSError:
        return False


def guard_output(
    out: str | Path, field: str, *, inputs: Iterable[str | Path] = (), force: bool = False
) -> Path:
    """``out`` unless it would destroy data: raise :class:`SpecError` naming ``field``.

    Refused always: a destination that resolves to one of ``inputs`` or to a file SQLite keeps
    beside one (``-wal``, ``-shm``, …), or an existing directory. Refused unless ``force``: any
    other existing SQLite file.
    """
    out = Path(out)
    target = out.resolve()
    protected = set()
    for source in inputs:
        resolved = Path(source).resolve()
        protected |= {resolved, *(resolved.with_name(resolved.name + s) for s in _SIDECARS)}
    if target in protected:
        raise SpecError(field, str(out), "is an input of this command; choose another path")
    if target.is_dir():
        raise SpecError(field, str(out), "is a directory; give a file path")
    if is_sqlite(target) and not force:
        raise SpecError(
            field, str(out), "is an existing SQLite file; refusing to overwrite it (pass --force)"
        )
    return out


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """A temporary path beside ``path`` (same suffix) that replaces ``path`` on success.

    The caller writes the whole output to the yielded path; the rename is atomic on POSIX, so
    readers see the old file or the new one, never a half-written one. On an exception the
    temporary file is removed and ``path`` is untouched. Missing parent folders are created.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=path.suffix, dir=path.parent)
    os.close(fd)
    tmp = Path(name)
    try:
        yield tmp
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        # mkstemp makes the file private (0600); give it the mode a plain open() would have.
        os.chmod(tmp, path.stat().st_mode & 0o7777 if path.exists() else 0o666 & ~_umask())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def atomic_write(path: str | Path, data: str | bytes, encoding: str = "utf-8") -> Path:
    """Write ``data`` to ``path`` atomically (see :func:`atomic_path`); returns ``path``."""
    with atomic_path(path) as tmp:
        if isinstance(data, bytes):
            tmp.write_bytes(data)
        else:
            tmp.write_text(data, encoding=encoding)
    return Path(path)
