"""Generated C: the compiler, the build cache, and the C sources of the generated controller."""

from impc_framework.codegen.build import (
    CompilerNotFound,
    GeneratedLibrary,
    build_library,
    cache_dir,
    find_compiler,
    solver_library,
)
from impc_framework.codegen.emit import c_array, c_double

__all__ = [
    "CompilerNotFound",
    "GeneratedLibrary",
    "build_library",
    "c_array",
    "c_double",
    "cache_dir",
    "find_compiler",
    "solver_library",
]
