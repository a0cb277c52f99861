"""Compiled (JIT) CasADi functions, cached on disk by the problem's structure.

:func:`compiled_nlp` generates the C code of an NLP solver's functions
(objective, constraints and their derivatives, ``Function.generate_dependencies``),
compiles it with the system C compiler into a shared library and returns its
path; ``casadi.nlpsol(name, plugin, path, options)`` then loads the compiled
functions instead of the interpreted ones.

The library is stored under ``$TUBEHERD_CACHE`` (default
``~/.cache/tubeherd``) in a file named by a SHA-256 of the generated C code,
the compiler and its flags and the CasADi version: the same problem structure
(horizon, m, obstacle slots, bounds layout, settings compiled into the
expressions) finds the same file, so only the first run pays for the compile.
The parameters that change between solves are inputs of the compiled functions
and are not part of the key.

Concurrent processes are safe: each compiles into its own temporary file in the
cache directory and moves it into place with an atomic ``os.replace``; a reader
only ever sees a complete library. Two processes that miss at the same time
both compile, and the second replace is harmless (same content).

Where no C compiler is found, :func:`compiled_nlp` returns None after a
:class:`JITUnavailableWarning`, and the caller keeps the interpreted functions.
"""

from __future__ import annotations

import hashlib
import logging
import os
import shutil
import subprocess
import tempfile
import warnings
from pathlib import Path

import casadi as ca

__all__ = [
    "JITUnavailableWarning",
    "cache_dir",
    "find_compiler",
    "compiled_nlp",
    "compiled_functions",
    "COMPILE_COUNT",
]

_log = logging.getLogger(__name__)

#: Compilations run by this process (the tests check that a cached problem adds none).
COMPILE_COUNT = {"n": 0}

#: Flags of the compile: -O2 on the small per-stage functions takes a few seconds.
_FLAGS = ("-O2", "-fPIC", "-shared", "-fno-math-errno")


class JITUnavailableWarning(UserWarning):
    """No C compiler: the MPC runs with interpreted CasADi functions (slower)."""


def cache_dir() -> Path:
    """``$TUBEHERD_CACHE`` or ``~/.cache/tubeherd``, created if missing."""
    d = Path(os.environ.get("TUBEHERD_CACHE") or Path.home() / ".cache" / "tubeherd")
    d.mkdir(parents=True, exist_ok=True)
    return d


def find_compiler() -> str | None:
    """``$CC`` if set and found, else gcc, cc or clang on the PATH (None if none)."""
    for name in (os.environ.get("CC"), "gcc", "cc", "clang"):
        if name and shutil.which(name):
            return shutil.which(name)
    return None


def compiled_nlp(solver: ca.Function, name: str, *, verbose: bool = False) -> Path | None:
    """The path of the compiled library of ``solver``'s NLP functions (built if missing).

    Parameters
    ----------
    solver : casadi.Function
        An ``nlpsol`` built on the symbolic NLP (interpreted functions).
    name : str
        A readable prefix of the cached file name.
    verbose : bool
        Unused unless debugging: keep the compiler's output.

    Returns
    -------
    Path or None
        None, after a :class:`JITUnavailableWarning`, when there is no C
        compiler or the compile failed.
    """

    def generate(directory: Path, c_name: str) -> None:
        # generate_dependencies takes a bare C name and writes into the working directory.
        cwd = os.getcwd()
        os.chdir(directory)
        try:
            solver.generate_dependencies(c_name, {"with_header": False})
        finally:
            os.chdir(cwd)

    return _compiled(generate, name)


def compiled_functions(
    functions: list[ca.Function], name: str
) -> tuple[list[ca.Function], Path | None]:
    """``functions`` compiled into one cached library, and its path (the same
    functions and None, after a :class:`JITUnavailableWarning`, without a compiler)."""

    def generate(directory: Path, c_name: str) -> None:
        gen = ca.CodeGenerator(c_name, {"with_header": False})
        for f in functions:
            gen.add(f)
        gen.generate(str(directory) + os.sep)

    lib = _compiled(generate, name)
    if lib is None:
        return functions, None
    return [ca.external(f.name(), str(lib)) for f in functions], lib


def _compiled(generate, name: str) -> Path | None:  # noqa: ANN001
    """Generate C code into a temporary directory, compile it once per content, cache it."""
    cc = find_compiler()
    if cc is None:
        warnings.warn(
            "no C compiler found (set $CC or install gcc): the MPC uses interpreted CasADi "
            "functions, about 5-10x slower",
            JITUnavailableWarning,
            stacklevel=3,
        )
        return None
    directory = cache_dir()
    with tempfile.TemporaryDirectory(dir=directory, prefix=".gen-") as tmp:
        c_file = Path(tmp) / f"{name}.c"
        generate(Path(tmp), c_file.name)
        source = c_file.read_bytes()
        key = hashlib.sha256()
        for part in (source, cc.encode(), " ".join(_FLAGS).encode(), ca.__version__.encode()):
            key.update(part)
            key.update(b"\0")
        lib = directory / f"{name}-{key.hexdigest()[:20]}.so"
        if lib.exists():
            return lib
        tmp_lib = Path(tmp) / "out.so"
        _log.info(
            "compiling the MPC functions %s into %s (once for this problem structure)",
            name,
            directory,
        )
        proc = subprocess.run(
            [cc, *_FLAGS, str(c_file), "-o", str(tmp_lib), "-lm"],
            capture_output=True,
            text=True,
            check=False,
        )
        if proc.returncode != 0:
            warnings.warn(
                f"compiling the MPC functions with {cc} failed (rc {proc.returncode}): "
                f"{proc.stderr.strip()[-500:]}; using interpreted CasADi functions",
                JITUnavailableWarning,
                stacklevel=3,
            )
            return None
        COMPILE_COUNT["n"] += 1
        os.replace(tmp_lib, lib)  # atomic: readers see the old state or a complete library
    return lib
