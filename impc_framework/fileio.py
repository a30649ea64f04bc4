"""Writing outputs without ever losing a file: atomic replacement and guarded destinations.

Every output goes through :func:`atomic_path`: written to a temporary file in the same folder
and renamed over the destination only when complete, so a crash or a full disk leaves the old
file intact. :func:`guard_output` refuses a destination that is one of the command's inputs
(after resolving links) or any existing SQLite file unless the user forces it. Only a regular
file or a new path is ever written; a symbolic link is written at its target, and the link
stays (docs/choices.md, "Outputs never lose a file").
"""

from __future__ import annotations

import contextlib
import os
import stat
import tempfile
from collections.abc import Iterable, Iterator, Mapping
from pathlib import Path

from impc_framework.errors import SpecError

SQLITE_MAGIC = b"SQLite format 3\x00"
# Files SQLite keeps next to a database; overwriting one corrupts the store as surely.
_SIDECARS = ("-wal", "-shm", "-journal", ".lock")


_KINDS = (
    (stat.S_ISDIR, "a directory"),
    (stat.S_ISFIFO, "a FIFO (named pipe)"),
    (stat.S_ISCHR, "a character device"),
    (stat.S_ISBLK, "a block device"),
    (stat.S_ISSOCK, "a socket"),
)


def file_kind(path: str | Path) -> str | None:
    """What ``path`` is when it exists and is not a regular file (links followed).

    Only ``stat`` is used: nothing is opened, so a FIFO cannot block the caller.

    Parameters
    ----------
    path : str or pathlib.Path
        The path to look at.

    Returns
    -------
    str or None
        ``"a directory"``, ``"a FIFO (named pipe)"``, ``"a character device"``, ``"a block
        device"``, ``"a socket"`` or ``"not a regular file"``; ``None`` for a regular file or
        a missing path.
    """
    try:
        mode = os.stat(path).st_mode
    except (FileNotFoundError, NotADirectoryError):
        return None
    if stat.S_ISREG(mode):
        return None
    return next((what for test, what in _KINDS if test(mode)), "not a regular file")


def is_sqlite(path: str | Path) -> bool:
    """Whether ``path`` is an existing regular file that starts with SQLite's header.

    Parameters
    ----------
    path : str or pathlib.Path
        The path to look at; only a regular file is opened.

    Returns
    -------
    bool
        ``True`` when its first 16 bytes are ``SQLite format 3\\0``; ``False`` otherwise,
        also when it cannot be read.
    """
    try:
        if not stat.S_ISREG(os.stat(path).st_mode):
            return False
        with open(path, "rb") as fh:
            return fh.read(len(SQLITE_MAGIC)) == SQLITE_MAGIC
    except OSError:
        return False


def guard_output(
    out: str | Path, field: str, *, inputs: Iterable[str | Path] = (), force: bool = False
) -> Path:
    """``out`` unless it would destroy data: raise :class:`SpecError` naming ``field``.

    A symbolic link is judged (and later written) at its target.

    Parameters
    ----------
    out : str or pathlib.Path
        The destination asked for.
    field : str
        The option or argument that named it, for the error (``"out"``).
    inputs : iterable of str or pathlib.Path, optional
        The command's inputs, which the destination must not be.
    force : bool, optional
        Allow overwriting an existing SQLite file that is not an input.

    Returns
    -------
    pathlib.Path
        ``out`` as given (not resolved).

    Raises
    ------
    SpecError
        Always for ``-`` (no output here means stdout), a destination that resolves to one of
        ``inputs`` or to a file SQLite keeps beside one (``-wal``, ``-shm``, ``-journal``,
        ``.lock``), or an existing path that is not a regular file (a directory, a device, a
        FIFO, a socket); unless ``force``, for any other existing SQLite file.
    """
    if str(out) == "-":
        raise SpecError(field, str(out), "stdout is not an output here; give a file path")
    out = Path(out)
    target = out.resolve()
    protected = set()
    for source in inputs:
        resolved = Path(source).resolve()
        protected |= {resolved, *(resolved.with_name(resolved.name + s) for s in _SIDECARS)}
    if target in protected:
        raise SpecError(field, str(out), "is an input of this command; choose another path")
    kind = file_kind(target)
    if kind is not None:
        raise SpecError(
            field, str(out), f"is {kind}; outputs are written only to regular files or new paths"
        )
    if is_sqlite(target) and not force:
        raise SpecError(
            field, str(out), "is an existing SQLite file; refusing to overwrite it (pass --force)"
        )
    return out


def guard_outputs(
    outputs: Mapping[str, str | Path | None],
    *,
    inputs: Iterable[str | Path] = (),
    force: bool = False,
) -> None:
    """:func:`guard_output` for each of a command's outputs, and no two of them the same file.

    Two outputs are the same file when they resolve to the same path or, existing, share an
    inode through a hard link: the second would overwrite the first.

    Parameters
    ----------
    outputs : mapping of str to str, pathlib.Path or None
        ``{field: path}`` of the command's outputs; a ``None`` path is skipped.
    inputs : iterable of str or pathlib.Path, optional
        The command's inputs (see :func:`guard_output`).
    force : bool, optional
        Allow overwriting existing SQLite files (see :func:`guard_output`).

    Raises
    ------
    SpecError
        When :func:`guard_output` refuses one, or one is the same file as an earlier one (the
        error names both fields).
    """
    inputs = list(inputs)
    seen: dict[tuple, str] = {}
    for field, out in outputs.items():
        if out is None:
            continue
        guard_output(out, field, inputs=inputs, force=force)
        target = Path(out).resolve()
        try:
            info = os.stat(target)
            keys = {("path", target), ("inode", info.st_dev, info.st_ino)}
        except FileNotFoundError:
            keys = {("path", target)}
        clash = next((seen[k] for k in keys if k in seen), None)
        if clash is not None:
            raise SpecError(field, str(out), f"is the same file as --{clash}; give another path")
        seen.update(dict.fromkeys(keys, field))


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
    The new file gets the old file's mode, or the mode a plain ``open`` would give.

    Parameters
    ----------
    path : str or pathlib.Path
        The destination; a symbolic link is followed (its target is replaced, the link stays).

    Yields
    ------
    pathlib.Path
        The temporary file to write, in the destination's folder.

    Raises
    ------
    SpecError
        Field ``output``, when ``path`` exists and is not a regular file; it is never replaced.
    """
    path = Path(path).resolve()
    kind = file_kind(path)
    if kind is not None:
        raise SpecError("output", str(path), f"is {kind}; only a regular file is replaced")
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
    """Write ``data`` to ``path`` atomically (see :func:`atomic_path`).

    Parameters
    ----------
    path : str or pathlib.Path
        The destination.
    data : str or bytes
        The whole content; text is encoded with ``encoding``, bytes are written as they are.
    encoding : str, optional
        The encoding of text ``data``.

    Returns
    -------
    pathlib.Path
        ``path``, as a :class:`~pathlib.Path` (not resolved).

    Raises
    ------
    SpecError
        When ``path`` exists and is not a regular file.
    """
    with atomic_path(path) as tmp:
        if isinstance(data, bytes):
            tmp.write_bytes(data)
        else:
            tmp.write_text(data, encoding=encoding)
    return Path(path)
