"""Compile a C source into a shared library, cached on disk under a hash of what built it.

Used by the CasADi backend (:mod:`mpcil.mpc.codegen`) and the QP kernel
(:mod:`mpcil.mpc.qp_kernel`). A library is named ``<name>_<key>.so`` (its source beside it as
``<name>_<key>.c``), where ``key`` hashes the source, the compiler command and its version, the
flags and the caller's ``extra_key`` (e.g. the CPU for ``-march=native``). It is built in a
temporary directory inside the cache directory and moved into place with :func:`os.replace`,
which is atomic: two processes building at once both produce a complete library and the last
rename wins. An unwritable cache directory is replaced by a private temporary one (built once
per process). Without a compiler, or when compilation fails, the caller gets ``None`` and a
``RuntimeWarning`` saying what it falls back to.
"""

from __future__ import annotations

import hashlib
import os
import platform
import shutil
import subprocess
import tempfile
import warnings
from collections.abc import Sequence
from pathlib import Path

COMPILERS = ("cc", "gcc", "clang")
"""Compiler commands tried after ``$CC``, in order."""

AUTO = "auto"
"""``compiler=AUTO``: use :func:`find_compiler`."""

_PRIVATE_DIRS: dict[Path, Path] = {}


def cache_dir(kind: str) -> Path:
    """``$MPCIL_CACHE`` (default ``~/.cache/mpcil``) ``/ kind``."""
    if not kind or os.sep in kind:
        raise ValueError(f"cache kind must be a non-empty directory name, got {kind!r}")
    root = os.environ.get("MPCIL_CACHE") or os.path.join(os.path.expanduser("~"), ".cache", "mpcil")
    return Path(root) / kind


def cpu_signature() -> str:
    """The CPU's machine type, model name and feature flags: part of the cache key of libraries
    built with ``-march=native``."""
    try:
        with open("/proc/cpuinfo") as f:
            lines = [ln for ln in f if ln.startswith(("model name", "flags"))][:2]
    except OSError:
        lines = []
    return platform.machine() + "".join(lines)


def find_compiler() -> str | None:
    """The first of ``$CC``, ``cc``, ``gcc``, ``clang`` on ``PATH``, or ``None``."""
    for cc in (os.environ.get("CC"), *COMPILERS):
        if cc and shutil.which(cc):
            return cc
    return None


def compiler_version(cc: str) -> str:
    """First line of ``cc --version`` (``"unknown"`` if it cannot be run)."""
    try:
        return subprocess.run([cc, "--version"], capture_output=True, text=True,
                              timeout=30).stdout.splitlines()[0]
    except (OSError, subprocess.SubprocessError, IndexError):
        return "unknown"


def _writable_dir(directory: Path) -> Path:
    """``directory`` (created) if a temporary directory can be made in it, else a private
    temporary directory reused for the rest of the process."""
    if directory in _PRIVATE_DIRS:
        return _PRIVATE_DIRS[directory]
    try:
        directory.mkdir(parents=True, exist_ok=True)
        tempfile.TemporaryDirectory(dir=directory).cleanup()
        return directory
    except OSError:
        private = Path(tempfile.mkdtemp(prefix="mpcil-cbuild-"))
        _PRIVATE_DIRS[directory] = private
        return private


def build_shared_library(source: str, name: str, cflags: Sequence[str],
                         extra_key: Sequence[str] = (), directory: Path | None = None, *,
                         compiler: str | None = AUTO, what: str = "the C library",
                         fallback: str = "no compiled code is available",
                         stacklevel: int = 2) -> Path | None:
    """Compile ``source`` with ``compiler [cflags] source -o lib.so -lm`` into
    ``directory`` (default ``cache_dir(name)``) and return the library's path, reusing a cached
    build with the same key.

    ``compiler``: a command, ``None`` (none available) or :data:`AUTO` (:func:`find_compiler`).
    Without a compiler or when compilation fails: a ``RuntimeWarning`` ("no C compiler ... found:
    <fallback>" or "compiling <what> with <cc> failed: <fallback>" with the compiler's errors),
    attributed ``stacklevel`` frames up from the caller as in :func:`warnings.warn`, and ``None``.
    """
    if not name or not name.replace("_", "").isalnum():
        raise ValueError(f"library name must be letters, digits and '_', got {name!r}")
    cc = find_compiler() if compiler == AUTO else compiler
    if cc is None:
        warnings.warn(f"no C compiler ($CC, {', '.join(COMPILERS)}) found: {fallback}",
                      RuntimeWarning, stacklevel=stacklevel + 1)
        return None
    cflags = [str(f) for f in cflags]
    key = hashlib.sha256("\n".join([source, cc, compiler_version(cc), *cflags,
                                    *map(str, extra_key)]).encode()).hexdigest()[:20]
    stem = f"{name}_{key}"
    directory = Path(directory) if directory is not None else cache_dir(name)
    lib = directory / f"{stem}.so"
    if lib.exists():
        return lib
    directory = _writable_dir(directory)
    lib = directory / f"{stem}.so"
    if lib.exists():
        return lib
    with tempfile.TemporaryDirectory(dir=directory) as tmp:
        c_file, out = Path(tmp, f"{stem}.c"), Path(tmp, f"{stem}.so")
        c_file.write_text(source)
        try:
            proc = subprocess.run([cc, *cflags, str(c_file), "-o", str(out), "-lm"],
                                  capture_output=True, text=True)
            errors = proc.stderr if proc.returncode != 0 or not out.exists() else None
        except OSError as exc:
            errors = str(exc)
        if errors is not None:
            warnings.warn(f"compiling {what} with {cc} failed: {fallback}\n{errors[-2000:]}",
                          RuntimeWarning, stacklevel=stacklevel + 1)
            return None
        os.replace(out, lib)
        os.replace(c_file, lib.with_suffix(".c"))
    return lib


__all__ = ["AUTO", "COMPILERS", "build_shared_library", "cache_dir", "compiler_version",
           "find_compiler"]
