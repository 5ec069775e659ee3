"""mpcil.native.lazy_library.LazyLibrary builds and opens a library once, and not at all with
``MPCIL_CASADI_C=0``."""

from __future__ import annotations

import pytest

from mpcil.native.lazy_library import LazyLibrary


def test_builds_and_opens_once_then_returns_the_same_library() -> None:
    calls: list[str] = []

    def build() -> str:
        calls.append("build")
        return "/some/lib.so"

    def open_library(path: str) -> tuple[str, str]:
        calls.append("open")
        return ("lib", path)

    lib = LazyLibrary(build, open_library)
    assert calls == []  # nothing before the first call
    first = lib()
    assert first == ("lib", "/some/lib.so")
    assert lib() is first and lib() is first
    assert calls == ["build", "open"]


def test_no_path_gives_none_once_without_opening() -> None:
    calls: list[str] = []

    def build() -> None:
        calls.append("build")

    lib = LazyLibrary(build, lambda path: calls.append("open"))
    assert lib() is None and lib() is None
    assert calls == ["build"]


def test_compilation_off_builds_nothing(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("MPCIL_CASADI_C", "0")
    calls: list[str] = []
    lib = LazyLibrary(lambda: calls.append("build") or "x.so", lambda path: path)
    assert lib() is None
    assert calls == []
