"""A compiled helper library built and loaded on first use, once per process.

The closed-loop C paths (:mod:`mpcil.core.features_c`, :mod:`mpcil.policies.mlp_c`) each compile one shared
library (:func:`mpcil.native.cbuild.build_shared_library`) and load it with ctypes
(:func:`mpcil.native.cbuild.load_library`). :class:`LazyLibrary` is their common memo: the first
call builds and opens it, every later call returns the same ``ctypes.CDLL``, or ``None`` where
it could not be built (no C compiler) or ``MPCIL_CASADI_C=0`` turns compilation off (then the
caller's numpy or torch path is used, with the same numbers). :class:`ShippedLibrary`
describes such a library once (its files, struct, functions, flags), for both.
"""

from __future__ import annotations

import ctypes
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from mpcil.native.casadi_c import compiled_enabled


class LazyLibrary:
    """The library ``open_library(build())``, made once, on the first call.

    Args:
        build: compiles (or takes from the disk cache) the library; its path, or ``None``.
        open_library: loads the library at a path (declares its functions, checks layouts).
    """

    def __init__(self, build: Callable[[], Any], open_library: Callable[[Any], Any]) -> None:
        self._build, self._open = build, open_library
        self._memo: list[Any] = []  # [library or None] once tried

    def __call__(self) -> Any:
        """The loaded library, built on first use; ``None`` without a compiler or with
        ``MPCIL_CASADI_C=0``.

        Returns:
            The ``ctypes.CDLL`` or ``None``.
        """
        if not self._memo:
            path = self._build() if compiled_enabled() else None
            self._memo.append(None if path is None else self._open(path))
        return self._memo[0]


@dataclass(frozen=True)
class ShippedLibrary:
    """A C library shipped as ``mpcil/native/csrc/<stem>.c`` with its header ``<stem>.h``, whose
    functions take a pointer to one typed struct (a ``ctypes.Structure`` that the header
    declares too): how to build it, open it and check the struct's layout, and, as
    :attr:`library`, the process's copy of it (:class:`LazyLibrary`).

    Args:
        stem: the file name without ``.c``; also the cache's and the messages' name.
        spec: the struct as ctypes lays it out.
        layout_symbol: a ``void f(size_t *out)`` that writes the C ``sizeof`` and offsets.
        functions: ``{symbol: (restype, argtypes)}`` to declare.
        cflags: the compiler flags.
        what: what the library computes (for the message when it cannot be built).
        fallback: what runs instead then.
        per_cpu: key the disk cache by the CPU too (for ``-march=native`` builds).
    """

    stem: str
    spec: type[ctypes.Structure]
    layout_symbol: str
    functions: Mapping[str, tuple[Any, Sequence[Any]]]
    cflags: tuple[str, ...]
    what: str
    fallback: str
    per_cpu: bool = False
    library: LazyLibrary = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "library", LazyLibrary(self.build, self.open))

    def sources(self) -> dict[str, str]:
        """The C file and its header (package data in ``mpcil/native/csrc``).

        Returns:
            ``{file name: source text}``.
        """
        root = resources.files("mpcil.native").joinpath("csrc")
        names = (f"{self.stem}.c", f"{self.stem}.h")
        return {name: root.joinpath(name).read_text() for name in names}

    def python_layout(self) -> list[int]:
        """``sizeof`` and the field offsets of :attr:`spec` as ctypes lays it out.

        Returns:
            ``[sizeof, offset_0, ...]`` (bytes).
        """
        from mpcil.native.cbuild import struct_layout

        return struct_layout(self.spec)

    def build(
        self, cflags: tuple[str, ...] | None = None, directory: Path | None = None
    ) -> Path | None:
        """Compile (or reuse from the cache) the library.

        Args:
            cflags: other flags than :attr:`cflags` (a test adds ``-Werror``).
            directory: another cache directory.

        Returns:
            The library's path, or None without a working compiler.
        """
        from mpcil.native.cbuild import build_shared_library, cpu_signature

        files = self.sources()
        return build_shared_library(
            files[f"{self.stem}.c"],
            self.stem,
            self.cflags if cflags is None else cflags,
            extra_key=(cpu_signature(),) if self.per_cpu else (),
            directory=directory,
            what=f"{self.what} (mpcil/native/csrc/{self.stem}.c)",
            fallback=self.fallback,
            stacklevel=4,
            includes={f"{self.stem}.h": files[f"{self.stem}.h"]},
        )

    def open(self, path: Path) -> ctypes.CDLL:
        """Load the library at ``path``, declare :attr:`functions` and check that the C struct's
        layout is :meth:`python_layout`.

        Args:
            path: the built library.

        Returns:
            The loaded library.

        Raises:
            RuntimeError: the C struct's layout differs.
        """
        from mpcil.native.cbuild import load_library

        return load_library(
            path, self.stem, self.functions, self.layout_symbol, self.python_layout()
        )
