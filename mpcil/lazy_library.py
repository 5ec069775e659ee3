"""A compiled helper library built and loaded on first use, once per process.

The closed-loop C paths (:mod:`mpcil.features_c`, :mod:`mpcil.mlp_c`) each compile one shared
library (:func:`mpcil.mpc.cbuild.build_shared_library`) and load it with ctypes
(:func:`mpcil.mpc.cbuild.load_library`). :class:`LazyLibrary` is their common memo: the first
call builds and opens it, every later call returns the same ``ctypes.CDLL``, or ``None`` where
it could not be built (no C compiler) or ``MPCIL_CASADI_C=0`` turns compilation off (then the
caller's numpy or torch path is used, with the same numbers).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from mpcil.casadi_c import compiled_enabled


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
