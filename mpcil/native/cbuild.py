"""Compile a C source into a shared library, cached on disk under a hash of what built it.

Used by the CasADi backend (:mod:`mpcil.mpc.codegen`) and the QP kernel
(:mod:`mpcil.mpc.qp_kernel`). A library is named ``<name>_<key>.so`` (its source beside it as
``<name>_<key>.c``), where ``key`` hashes the source, the files it includes (``includes``, e.g.
the headers of ``mpcil/mpc/csrc``), the compiler command and its version, the flags and the
caller's ``extra_key`` (e.g. the CPU for ``-march=native``). It is built in a temporary
directory inside the cache directory and moved into place with :func:`os.replace`, which is
atomic: two processes building at once both produce a complete library and the last rename
wins.

A cached library is trusted only if it verifies (docs/reliability.md, "Kernel cache"): the
SHA-256 recorded beside it at build time (``<name>_<key>.sha256``) matches its bytes, and the
library and its checksum are owned by the current user and not group- or world-writable.
Otherwise one line on stderr says why and it is rebuilt. An unwritable cache directory is
replaced, with one line on stderr, by a private temporary one (built once per process and
removed when the process exits); so is a cache directory another user could change (owned by
someone else, or group- or world-writable: it or a directory between it and the cache root),
and nothing is loaded from it. New cache directories are made with mode 700. Without a
compiler, or when compilation fails, the caller gets ``None`` and a ``RuntimeWarning`` saying
what it falls back to.
"""

from __future__ import annotations

import atexit
import hashlib
import os
import platform
import shutil
import stat
import subprocess
import sys
import tempfile
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import ctypes

COMPILERS = ("cc", "gcc", "clang")
"""Compiler commands tried after ``$CC``, in order."""

AUTO = "auto"
"""``compiler=AUTO``: use :func:`find_compiler`."""

_PRIVATE_DIRS: dict[Path, Path] = {}


def cache_dir(kind: str) -> Path:
    """Where the compiled libraries of one kind are cached.

    Args:
        kind: a directory name (``qp``, ``casadi``, ...).

    Returns:
        ``$MPCIL_CACHE`` (default ``~/.cache/mpcil``) ``/ kind``.

    Raises:
        ValueError: an empty name or one with a path separator.
    """
    if not kind or os.sep in kind:
        raise ValueError(f"cache kind must be a non-empty directory name, got {kind!r}")
    root = os.environ.get("MPCIL_CACHE") or os.path.join(os.path.expanduser("~"), ".cache", "mpcil")
    return Path(root) / kind


def cpu_signature() -> str:
    """Part of the cache key of libraries built with ``-march=native``.

    Returns:
        The CPU's machine type, model name and feature flags.
    """
    try:
        with open("/proc/cpuinfo") as f:
            lines = [ln for ln in f if ln.startswith(("model name", "flags"))][:2]
    except OSError:
        lines = []
    return platform.machine() + "".join(lines)


def find_compiler() -> str | None:
    """The C compiler to build with.

    Returns:
        The first of ``$CC``, ``cc``, ``gcc``, ``clang`` on ``PATH``, or None.
    """
    for cc in (os.environ.get("CC"), *COMPILERS):
        if cc and shutil.which(cc):
            return cc
    return None


def compiler_version(cc: str) -> str:
    """The compiler's version line (part of the cache key).

    Args:
        cc: the compiler command.

    Returns:
        The first line of ``cc --version``; ``"unknown"`` if it cannot be run.
    """
    try:
        return subprocess.run(
            [cc, "--version"], capture_output=True, text=True, timeout=30
        ).stdout.splitlines()[0]
    except (OSError, subprocess.SubprocessError, IndexError):
        return "unknown"


def _remove_private_dirs() -> None:
    for private in _PRIVATE_DIRS.values():
        shutil.rmtree(private, ignore_errors=True)


atexit.register(_remove_private_dirs)


def _say(message: str) -> None:
    """One line on stderr (the cache's notices: not warnings, which filters may hide)."""
    print(f"mpcil: {message}", file=sys.stderr, flush=True)


def _cache_root() -> Path:
    """``$MPCIL_CACHE`` (default ``~/.cache/mpcil``): the directory :func:`cache_dir` is in."""
    return cache_dir("kind").parent


def _chain(directory: Path) -> list[Path]:
    """The directories whose owner and mode decide who can change ``directory``'s entries:
    ``directory`` itself and, when it lies in the cache root, every directory between them,
    the root included (outermost first)."""
    directory = Path(os.path.abspath(directory))
    root = Path(os.path.abspath(_cache_root()))
    if directory != root and root not in directory.parents:
        return [directory]
    chain = [directory]
    while chain[-1] != root:
        chain.append(chain[-1].parent)
    return chain[::-1]


def directory_problem(directory: Path) -> str | None:
    """Why libraries must not be built into or loaded from ``directory``, or ``None``: each
    existing directory of :func:`_chain` must be owned by the current user and not group- or
    world-writable, else another user could replace a library between its check and its load
    (directories not yet made are made private by :func:`_make_private`).

    Args:
        directory: the cache directory libraries would be built into and loaded from.

    Returns:
        One clause naming the directory at fault and why, or ``None``.
    """
    uid = os.getuid()
    for path in _chain(directory):
        try:
            st = os.stat(path)
        except OSError:
            continue  # missing, or a path through a file: the writability check reports it
        if not stat.S_ISDIR(st.st_mode):
            continue
        if st.st_uid != uid:
            return f"{path} is owned by uid {st.st_uid}, not by the current user (uid {uid})"
        if st.st_mode & (stat.S_IWGRP | stat.S_IWOTH):
            return f"{path} is group- or world-writable (mode {stat.S_IMODE(st.st_mode):o})"
    return None


def _private_dir(directory: Path, message: str) -> Path:
    """A private temporary directory standing in for ``directory`` for the rest of the
    process (mode 700, removed at exit), announced once with ``message``."""
    if directory in _PRIVATE_DIRS:
        return _PRIVATE_DIRS[directory]
    private = Path(tempfile.mkdtemp(prefix="mpcil-cbuild-"))
    _PRIVATE_DIRS[directory] = private
    _say(message.replace("{private}", str(private)))
    return private


def _trusted_dir(directory: Path) -> Path:
    """``directory`` if :func:`directory_problem` finds nothing, else (one line on stderr) a
    private temporary directory: nothing is built into or loaded from an untrusted one."""
    if directory in _PRIVATE_DIRS:
        return _PRIVATE_DIRS[directory]
    problem = directory_problem(directory)
    if problem is None:
        return directory
    return _private_dir(
        directory,
        f"kernel cache {directory} is not private ({problem}): another user could replace a "
        "library in it, so nothing is loaded from it; building in the private temporary cache "
        "{private}, removed when this process exits (make it private with chmod go-w and an "
        "owner of your own, or set $MPCIL_CACHE to a directory only you can write)",
    )


def _make_private(directory: Path) -> None:
    """Make ``directory`` and its missing parents with mode 700 (whatever the umask, a new
    cache directory is never group- or world-writable)."""
    missing = []
    path = Path(os.path.abspath(directory))
    while not path.exists() and path != path.parent:
        missing.append(path)
        path = path.parent
    for path in reversed(missing):
        try:
            os.mkdir(path, 0o700)
        except FileExistsError:
            pass  # made concurrently: its mode is checked on the next build


def _writable_dir(directory: Path) -> Path:
    """``directory`` (created) if a temporary directory can be made in it, else a private
    temporary directory reused for the rest of the process and removed at exit."""
    if directory in _PRIVATE_DIRS:
        return _PRIVATE_DIRS[directory]
    try:
        _make_private(directory)
        directory.mkdir(parents=True, exist_ok=True)
        tempfile.TemporaryDirectory(dir=directory).cleanup()
        return directory
    except OSError as exc:
        return _private_dir(
            directory,
            f"kernel cache {directory} is not writable ({exc.strerror or exc}); building in "
            "the private temporary cache {private}, removed when this process exits (set "
            "$MPCIL_CACHE to a writable directory to keep the build)",
        )


def checksum_path(lib: Path) -> Path:
    """Where the SHA-256 of ``lib`` is recorded.

    Args:
        lib: the library's path.

    Returns:
        ``<stem>.sha256`` beside it (sha256sum format).
    """
    return lib.with_suffix(".sha256")


def _sha256(path: Path) -> str:
    with open(path, "rb") as f:
        return (
            hashlib.file_digest(f, "sha256").hexdigest()
            if hasattr(hashlib, "file_digest")
            else hashlib.sha256(f.read()).hexdigest()
        )


def verify_library(lib: Path) -> str | None:
    """Why the cached ``lib`` must not be loaded: it verifies when its checksum file exists, both
    are regular files owned by the current user and not group- or world-writable, and the
    recorded SHA-256 matches the library's bytes.

    Args:
        lib: the cached library.

    Returns:
        The reason, or None if it verifies.
    """
    sums = checksum_path(lib)
    uid = os.getuid()
    for path in (lib, sums):
        try:
            st = os.lstat(path)
        except FileNotFoundError:
            return "missing its checksum file" if path == sums else "missing"
        except OSError as exc:
            return f"unreadable ({exc.strerror})"
        if not stat.S_ISREG(st.st_mode):
            return f"{path.name} is not a regular file"
        if st.st_uid != uid:
            return f"{path.name} is owned by uid {st.st_uid}, not by the current user (uid {uid})"
        if st.st_mode & (stat.S_IWGRP | stat.S_IWOTH):
            return f"{path.name} is group- or world-writable (mode {stat.S_IMODE(st.st_mode):o})"
    try:
        recorded = sums.read_text().split()[0] if sums.stat().st_size else ""
        actual = _sha256(lib)
    except (OSError, UnicodeDecodeError, IndexError) as exc:
        return f"unreadable ({getattr(exc, 'strerror', None) or exc})"
    if recorded != actual:
        return "damaged (its SHA-256 differs from the one recorded when it was built)"
    return None


def _cached(lib: Path, what: str) -> Path | None:
    """``lib`` if it exists and verifies; a damaged or untrusted one is reported (one line)
    and removed where possible, and ``None`` returned so that it is rebuilt."""
    if not (lib.exists() or lib.is_symlink()):
        return None
    reason = verify_library(lib)
    if reason is None:
        return lib
    _say(f"cached {what} {lib} is {reason}: not loading it, rebuilding")
    for path in (lib, checksum_path(lib)):
        try:
            path.unlink(missing_ok=True)
        except OSError:
            pass  # an unwritable directory: the rebuild goes to a private cache
    return None


def build_shared_library(
    source: str,
    name: str,
    cflags: Sequence[str],
    extra_key: Sequence[str] = (),
    directory: Path | None = None,
    *,
    compiler: str | None = AUTO,
    what: str = "the C library",
    fallback: str = "no compiled code is available",
    stacklevel: int = 2,
    includes: Mapping[str, str] | None = None,
    libs: Sequence[str] = (),
) -> Path | None:
    """Compile ``source`` with ``compiler [cflags] source -o lib.so -lm`` into
    ``directory`` (default ``cache_dir(name)``) and return the library's path, reusing a cached
    build with the same key that verifies (:func:`verify_library`).

    ``includes``: files (name -> text) written beside the source for ``#include "name"``; they
    are part of the key. ``libs``: linker arguments put before ``-lm`` (``-lmvec``; part of
    the key when given). ``compiler``: a command, ``None`` (none available) or :data:`AUTO`
    (:func:`find_compiler`). Without a compiler or when compilation fails: a ``RuntimeWarning``
    ("no C compiler ... found: <fallback>" or "compiling <what> with <cc> failed: <fallback>"
    with the compiler's errors), attributed ``stacklevel`` frames up from the caller as in
    :func:`warnings.warn`, and ``None``.

    Args:
        source: the C translation unit.
        name: the library's name (letters, digits, ``_``).
        cflags: compiler flags (part of the key).
        extra_key: more strings of the cache key (e.g. :func:`cpu_signature`).
        directory: the cache directory (default ``cache_dir(name)``).
        compiler: see above.
        what: the library, for messages.
        fallback: what happens without it, for messages.
        stacklevel: frames up from the caller of the warning.
        includes: see above.
        libs: see above.

    Returns:
        The library's path, or None without a working compiler.

    Raises:
        ValueError: a bad ``name`` or include file name.
    """
    if not name or not name.replace("_", "").isalnum():
        raise ValueError(f"library name must be letters, digits and '_', got {name!r}")
    includes = dict(includes or {})
    for inc in includes:
        if not inc or os.sep in inc or inc.startswith("."):
            raise ValueError(f"include file names must be plain file names, got {inc!r}")
    cc = find_compiler() if compiler == AUTO else compiler
    if cc is None:
        warnings.warn(
            f"no C compiler ($CC, {', '.join(COMPILERS)}) found: {fallback}",
            RuntimeWarning,
            stacklevel=stacklevel + 1,
        )
        return None
    cflags = [str(f) for f in cflags]
    parts = [source, *(f"{k}\n{v}" for k, v in sorted(includes.items()))] if includes else [source]
    key = hashlib.sha256(
        "\n".join(
            [
                *parts,
                cc,
                compiler_version(cc),
                *cflags,
                *map(str, extra_key),
                *(["libs", *map(str, libs)] if libs else []),
            ]
        ).encode()
    ).hexdigest()[:20]
    stem = f"{name}_{key}"
    directory = _trusted_dir(Path(directory) if directory is not None else cache_dir(name))
    lib = _cached(directory / f"{stem}.so", what)
    if lib is not None:
        return lib
    directory = _writable_dir(directory)
    lib = _cached(directory / f"{stem}.so", what)
    if lib is not None:
        return lib
    lib = directory / f"{stem}.so"
    with tempfile.TemporaryDirectory(dir=directory) as tmp:
        c_file, out = Path(tmp, f"{stem}.c"), Path(tmp, f"{stem}.so")
        c_file.write_text(source)
        for inc, text in includes.items():
            Path(tmp, inc).write_text(text)
        try:  # relative names in the build directory: the library's bytes do not depend on it
            proc = subprocess.run(
                [shutil.which(cc) or cc, *cflags, c_file.name, "-o", out.name, *libs, "-lm"],
                capture_output=True,
                text=True,
                cwd=tmp,
            )
            errors = proc.stderr if proc.returncode != 0 or not out.exists() else None
        except OSError as exc:
            errors = str(exc)
        if errors is not None:
            warnings.warn(
                f"compiling {what} with {cc} failed: {fallback}\n{errors[-2000:]}",
                RuntimeWarning,
                stacklevel=stacklevel + 1,
            )
            return None
        os.chmod(out, 0o755)  # whatever the umask: never group- or world-writable
        sums = Path(tmp, f"{stem}.sha256")
        sums.write_text(f"{_sha256(out)}  {lib.name}\n")
        os.chmod(sums, 0o644)
        os.replace(sums, checksum_path(lib))
        os.replace(out, lib)
        os.replace(c_file, lib.with_suffix(".c"))
    return lib


__all__ = [
    "AUTO",
    "COMPILERS",
    "build_shared_library",
    "cache_dir",
    "checksum_path",
    "compiler_version",
    "directory_problem",
    "find_compiler",
    "verify_library",
]


def load_library(
    path: str | os.PathLike,
    name: str,
    functions: Mapping[str, tuple[object, Sequence[object]]],
    layout_symbol: str,
    expected_layout: Sequence[int],
) -> ctypes.CDLL:
    """Load a built library with ctypes, declare its functions and check its struct layout.

    Args:
        path: the shared library (:func:`build_shared_library`'s result).
        name: what to call it in the error message.
        functions: ``{symbol: (restype, argtypes)}``.
        layout_symbol: a ``void f(size_t *out)`` that writes ``sizeof`` and the field offsets
            of the struct Python passes.
        expected_layout: the same numbers as ctypes lays the struct out.

    Returns:
        The ``ctypes.CDLL``.

    Raises:
        RuntimeError: the C and ctypes layouts differ (a header and a Structure out of step).
    """
    import ctypes

    import numpy as np

    lib = ctypes.CDLL(str(path))
    for symbol, (restype, argtypes) in functions.items():
        fn = getattr(lib, symbol)
        fn.restype = restype
        fn.argtypes = list(argtypes)
    layout = getattr(lib, layout_symbol)
    layout.restype = None
    layout.argtypes = [ctypes.c_void_p]
    out = np.zeros(len(expected_layout), dtype=np.uintp)
    layout(out.ctypes.data)
    if out.tolist() != list(expected_layout):
        raise RuntimeError(
            f"{name}: C struct layout {out.tolist()} differs from ctypes' {list(expected_layout)}"
        )
    return lib


def struct_layout(spec: Any) -> list[int]:
    """``sizeof`` and the field offsets of a ``ctypes.Structure`` subclass, in field order: what a
    C ``*_layout(size_t *out)`` writes for the same struct (:func:`load_library` compares).

    Args:
        spec: the Structure subclass.

    Returns:
        ``[sizeof, offset_0, offset_1, ...]`` (bytes).
    """
    import ctypes

    return [ctypes.sizeof(spec)] + [getattr(spec, field[0]).offset for field in spec._fields_]
