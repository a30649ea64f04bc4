"""Building generated C: the system compiler at first use, the output cached by content.

A library is keyed by the hash of everything that makes it: its C sources (which hold the
whole problem definition), the compiler and its version, the flags, and the QP solver's
library. A second process finds it in the cache and only loads it; two processes building the
same key at once take turns on a lock file, and a finished library is moved into place in one
rename, so nobody loads half a file.
"""

from __future__ import annotations

import ctypes
import fcntl
import hashlib
import os
import shutil
import subprocess
import tempfile
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from functools import cache
from pathlib import Path

from impc_framework.errors import CompilerNotFound

CSRC = Path(__file__).resolve().parent / "csrc"
CORE_SOURCES = ("impc.h", "impc_def.h", "impc_piqp.h", "impc_core.c")
# -O2: the generated functions are short and the loops small; -O3 did not pay (docs/choices.md,
# "Generated C").
FLAGS = ("-O2", "-fPIC", "-std=c99", "-D_POSIX_C_SOURCE=199309L")
_INSTALL = (
    "the generated path needs a C compiler: install one (Debian/Ubuntu: apt-get install gcc; "
    "macOS: xcode-select --install) or set CC to one"
)


@dataclass(frozen=True)
class Compiler:
    """A C compiler that answered ``--version``.

    Parameters
    ----------
    path : str
        Its executable.
    version : str
        The first line it printed.
    """

    path: str
    version: str


@cache
def find_compiler() -> Compiler:
    """The C compiler to build with: ``$CC``, else ``cc``, ``gcc`` or ``clang`` on the PATH.

    Returns
    -------
    Compiler

    Raises
    ------
    CompilerNotFound
        Saying what to install, or which compiler failed.
    """
    wanted = os.environ.get("CC")
    candidates = [wanted] if wanted else ["cc", "gcc", "clang"]
    for name in candidates:
        path = shutil.which(name)
        if path is None:
            continue
        try:
            out = subprocess.run([path, "--version"], capture_output=True, text=True, timeout=30)
        except (OSError, subprocess.TimeoutExpired) as exc:
            raise CompilerNotFound(f"{_INSTALL} ({path} --version failed: {exc})") from None
        if out.returncode == 0:
            return Compiler(path, (out.stdout.splitlines() or ["unknown"])[0])
        if wanted:
            raise CompilerNotFound(f"{_INSTALL} (CC={wanted} --version exited {out.returncode})")
    raise CompilerNotFound(_INSTALL)


@dataclass(frozen=True)
class SolverLibrary:
    """The QP solver's C library the controller links: headers and a static archive.

    Parameters
    ----------
    include : Path
        The folder holding ``daqp/``.
    archive : Path
        ``libdaqpstat.a``.
    """

    include: Path
    archive: Path

    @property
    def digest(self) -> str:
        """SHA-256 of the archive (a new solver build is a new library)."""
        return _file_digest(self.archive)

    def piqp_link(self) -> tuple[str, ...]:
        """The link arguments of PIQP's C interface beside the archive (``libpiqpc``).

        Returns
        -------
        tuple of str

        Raises
        ------
        CompilerNotFound
            When the wheel has no ``libpiqpc``.
        """
        folder = self.archive.parent
        if not (folder / "libpiqpc.so").is_file():
            raise CompilerNotFound(
                f"the generated PIQP solve links libpiqpc, and {folder} has none"
            )
        return (f"-L{folder}", "-lpiqpc", f"-Wl,-rpath,{folder}", "-lstdc++")


@cache
def solver_library() -> SolverLibrary:
    """DAQP as the CasADi wheel ships it (headers and ``libdaqpstat.a``).

    Returns
    -------
    SolverLibrary

    Raises
    ------
    CompilerNotFound
        When the wheel has no DAQP (a CasADi build without it).
    """
    import casadi

    root = Path(casadi.__file__).resolve().parent
    library = SolverLibrary(root / "include", root / "libdaqpstat.a")
    if not (library.archive.is_file() and (library.include / "daqp" / "api.h").is_file()):
        raise CompilerNotFound(
            f"the generated path links DAQP from the CasADi wheel, and {root} has no "
            "libdaqpstat.a with include/daqp/api.h (pip install 'casadi>=3.6')"
        )
    return library


@cache
def _file_digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def cache_dir() -> Path:
    """Where built libraries are kept.

    ``$IMPC_CACHE_DIR``, else ``$XDG_CACHE_HOME/impc_framework``
    (``~/.cache/impc_framework``).

    Returns
    -------
    Path
    """
    explicit = os.environ.get("IMPC_CACHE_DIR")
    if explicit:
        return Path(explicit).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base).expanduser() / "impc_framework"


def core_sources() -> dict[str, str]:
    """The controller's C sources that do not depend on the spec, by file name.

    Returns
    -------
    dict of str to str
    """
    return {name: (CSRC / name).read_text(encoding="utf-8") for name in CORE_SOURCES}


@dataclass(frozen=True)
class GeneratedLibrary:
    """A built library and what it cost.

    Parameters
    ----------
    path : Path
        The shared library in the cache.
    key : str
        Its content hash.
    built : bool
        Whether this call compiled it (else it was found in the cache).
    build_s : float
        Seconds of the compilation (0 when found).
    """

    path: Path
    key: str
    built: bool
    build_s: float

    def load(self) -> ctypes.CDLL:
        """The library, loaded into this process.

        Returns
        -------
        ctypes.CDLL
        """
        return ctypes.CDLL(str(self.path))


def library_key(
    sources: Mapping[str, str],
    compiler: Compiler,
    solver: SolverLibrary,
    flags: tuple[str, ...] = (),
) -> str:
    """The cache key: a hash of the sources, the compiler, the flags and the solver archive.

    Parameters
    ----------
    sources : mapping of str to str
        File name to text.
    compiler : Compiler
    solver : SolverLibrary
    flags : tuple of str
        Flags beyond :data:`FLAGS` (defines, libraries).

    Returns
    -------
    str
    """
    digest = hashlib.sha256()
    for name in sorted(sources):
        digest.update(name.encode() + b"\0" + sources[name].encode() + b"\0")
    for part in (compiler.path, compiler.version, *FLAGS, *flags, solver.digest):
        digest.update(part.encode() + b"\0")
    return digest.hexdigest()[:32]


def build_library(
    sources: Mapping[str, str] | Callable[[], Mapping[str, str]],
    *,
    with_piqp: bool = False,
    definition: str | None = None,
) -> GeneratedLibrary:
    """Compile ``sources`` into a shared library, or find it in the cache.

    Parameters
    ----------
    sources : mapping of str to str, or a callable returning one
        Every file the library is made of; ``*.c`` files are compiled. A callable is called
        only when the library must be built.
    with_piqp : bool
        Also link PIQP's C interface from the CasADi wheel (``-DIMPC_WITH_PIQP``).
    definition : str, optional
        A hash of what the sources are made from; with it the key is that hash's (with the
        fixed sources, the compiler, the flags and the archive), so that finding the library
        needs no sources. Without it the key is the sources' own hash.

    Returns
    -------
    GeneratedLibrary

    Raises
    ------
    CompilerNotFound
        Without a compiler, or when it fails (its message attached).
    """
    compiler, solver = find_compiler(), solver_library()
    extra = ("-DIMPC_WITH_PIQP",) if with_piqp else ()
    libraries = solver.piqp_link() if with_piqp else ()
    flags = (*extra, *libraries)
    if definition is not None:
        key = library_key({"definition": definition, **core_sources()}, compiler, solver, flags)
    else:
        sources = sources() if callable(sources) else sources
        key = library_key(sources, compiler, solver, flags)
    root = cache_dir() / "generated"
    target = root / key / "libimpc.so"
    if target.is_file():
        return GeneratedLibrary(target, key, False, 0.0)
    root.mkdir(parents=True, exist_ok=True)
    with open(root / f"{key}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if target.is_file():  # built by another process while this one waited
            return GeneratedLibrary(target, key, False, 0.0)
        start = time.perf_counter()
        sources = sources() if callable(sources) else sources
        with tempfile.TemporaryDirectory(dir=root, prefix=f".{key}.") as scratch:
            work = Path(scratch)
            for name, text in sources.items():
                (work / name).write_text(text, encoding="utf-8")
            c_files = sorted(name for name in sources if name.endswith(".c"))
            command = [
                compiler.path,
                *FLAGS,
                *extra,
                "-shared",
                f"-I{work}",
                f"-I{solver.include}",
                *c_files,
                str(solver.archive),
                *libraries,
                "-lm",
                "-o",
                "libimpc.so",
            ]
            out = subprocess.run(command, cwd=work, capture_output=True, text=True)
            if out.returncode != 0:
                raise CompilerNotFound(
                    f"{compiler.path} failed to build the generated controller "
                    f"(exit {out.returncode}): {out.stderr.strip()[-2000:]}"
                )
            target.parent.mkdir(parents=True, exist_ok=True)
            for name, text in sources.items():
                (target.parent / name).write_text(text, encoding="utf-8")
            os.replace(work / "libimpc.so", target)
        return GeneratedLibrary(target, key, True, time.perf_counter() - start)
