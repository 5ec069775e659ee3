"""The shared C build helper: cache reuse, concurrent builds, fallbacks with warnings, and a
cache that verifies what it loads (docs/reliability.md, "Kernel cache")."""

from __future__ import annotations

import ctypes
import os
import pwd
import shutil
import stat
import subprocess
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import pytest

from mpcil.native import cbuild

SOURCE = "double mpcil_twice(double x) { return 2.0 * x; }\n"
FLAGS = ("-O2", "-fPIC", "-shared")
needs_cc = pytest.mark.skipif(cbuild.find_compiler() is None, reason="no C compiler")


def _twice(path: Path, x: float) -> float:
    lib = ctypes.CDLL(str(path))
    lib.mpcil_twice.restype, lib.mpcil_twice.argtypes = ctypes.c_double, [ctypes.c_double]
    return lib.mpcil_twice(x)


def _build(directory: str) -> str:
    return str(cbuild.build_shared_library(SOURCE, "t", FLAGS, directory=Path(directory)))


@needs_cc
def test_library_is_built_once_and_keyed_by_its_inputs(tmp_path):
    lib = cbuild.build_shared_library(SOURCE, "t", FLAGS, directory=tmp_path)
    assert lib is not None and lib.parent == tmp_path and _twice(lib, 1.25) == 2.5
    assert lib.with_suffix(".c").read_text() == SOURCE
    mtime = lib.stat().st_mtime_ns
    assert cbuild.build_shared_library(SOURCE, "t", FLAGS, directory=tmp_path) == lib
    assert lib.stat().st_mtime_ns == mtime
    other = cbuild.build_shared_library(
        SOURCE, "t", FLAGS, extra_key=("cpu B",), directory=tmp_path
    )
    assert other is not None and other != lib
    assert sorted(p.suffix for p in tmp_path.iterdir()) == [
        ".c",
        ".c",
        ".sha256",
        ".sha256",
        ".so",
        ".so",
    ]  # no temp left


@needs_cc
def test_concurrent_builds_yield_one_complete_library(tmp_path):
    with ProcessPoolExecutor(2) as pool:
        paths = set(pool.map(_build, [str(tmp_path)] * 4))
    assert len(paths) == 1
    assert _twice(Path(paths.pop()), -3.0) == -6.0
    assert len(list(tmp_path.iterdir())) == 3


@needs_cc
def test_unwritable_cache_builds_in_a_private_directory(tmp_path):
    (tmp_path / "file").write_text("not a directory")
    lib = cbuild.build_shared_library(SOURCE, "t", FLAGS, directory=tmp_path / "file" / "cache")
    assert lib is not None and not lib.is_relative_to(tmp_path) and _twice(lib, 4.0) == 8.0
    assert (
        cbuild.build_shared_library(SOURCE, "t", FLAGS, directory=tmp_path / "file" / "cache")
        == lib
    )


def test_missing_or_failing_compiler_warns_and_returns_none(tmp_path):
    with pytest.warns(RuntimeWarning, match=r"no C compiler .* found: use plan B"):
        assert (
            cbuild.build_shared_library(
                SOURCE, "t", FLAGS, directory=tmp_path, compiler=None, fallback="use plan B"
            )
            is None
        )
    with pytest.warns(
        RuntimeWarning, match="compiling the thing with /nonexistent/cc failed: use plan B"
    ):
        assert (
            cbuild.build_shared_library(
                SOURCE,
                "t",
                FLAGS,
                directory=tmp_path,
                compiler="/nonexistent/cc",
                what="the thing",
                fallback="use plan B",
            )
            is None
        )


@needs_cc
def test_compile_error_warns_with_the_compiler_output(tmp_path):
    with pytest.warns(
        RuntimeWarning, match=r"(?s)compiling the thing with .* failed: use plan B\n.*error"
    ):
        assert (
            cbuild.build_shared_library(
                "this is not C",
                "t",
                FLAGS,
                directory=tmp_path,
                what="the thing",
                fallback="use plan B",
            )
            is None
        )
    assert list(tmp_path.iterdir()) == []


def test_bad_names_are_rejected(monkeypatch, tmp_path):
    with pytest.raises(ValueError, match="library name"):
        cbuild.build_shared_library(SOURCE, "../t", FLAGS, directory=tmp_path)
    with pytest.raises(ValueError, match="cache kind"):
        cbuild.cache_dir("")
    monkeypatch.setenv("MPCIL_CACHE", str(tmp_path))
    assert cbuild.cache_dir("qp") == tmp_path / "qp"


# ---------------------------------------------------------------------- kernel cache integrity
def _damage_truncated(lib: Path) -> None:
    data = lib.read_bytes()
    lib.write_bytes(data[: len(data) // 2])


def _damage_random(lib: Path) -> None:
    lib.write_bytes(os.urandom(lib.stat().st_size))


def _damage_empty(lib: Path) -> None:
    lib.write_bytes(b"")


def _no_checksum(lib: Path) -> None:  # a library cached by an older mpcil
    cbuild.checksum_path(lib).unlink()


def _world_writable(lib: Path) -> None:
    lib.chmod(0o777)


def _group_writable_checksum(lib: Path) -> None:
    cbuild.checksum_path(lib).chmod(0o664)


def _foreign_owner(lib: Path) -> None:
    nobody = pwd.getpwnam("nobody")
    os.chown(lib, nobody.pw_uid, nobody.pw_gid)


CASES = {
    "truncated": (_damage_truncated, "damaged"),
    "random bytes": (_damage_random, "damaged"),
    "empty": (_damage_empty, "damaged"),
    "no checksum": (_no_checksum, "missing its checksum file"),
    "world-writable": (_world_writable, "group- or world-writable"),
    "group-writable checksum": (_group_writable_checksum, "group- or world-writable"),
    "foreign owner": (_foreign_owner, "owned by uid"),
}


@needs_cc
@pytest.mark.parametrize("case", list(CASES))
def test_untrusted_cached_library_is_reported_and_rebuilt(tmp_path, capfd, case):
    damage, reason = CASES[case]
    if case == "foreign owner" and os.getuid() != 0:
        pytest.skip("chown to another user needs root")
    lib = cbuild.build_shared_library(SOURCE, "t", FLAGS, directory=tmp_path)
    good = lib.read_bytes()
    capfd.readouterr()
    damage(lib)
    again = cbuild.build_shared_library(SOURCE, "t", FLAGS, directory=tmp_path)
    err = capfd.readouterr().err.splitlines()
    assert (
        len(err) == 1
        and err[0].startswith("mpcil: cached the C library")
        and reason in err[0]
        and err[0].endswith("rebuilding")
    ), err
    assert again == lib and cbuild.verify_library(lib) is None
    st = lib.stat()
    assert st.st_uid == os.getuid() and not st.st_mode & 0o022
    assert len(lib.read_bytes()) == len(good) and _twice(lib, 1.5) == 3.0  # a working library
    assert cbuild.build_shared_library(SOURCE, "t", FLAGS, directory=tmp_path) == lib
    assert capfd.readouterr().err == ""  # verified, reused silently


@needs_cc
def test_damaged_qp_kernel_in_the_cache_is_rebuilt(tmp_path, capfd):
    from mpcil.mpc import qp_kernel

    lib = qp_kernel.build(1, directory=tmp_path)
    _damage_truncated(lib)
    capfd.readouterr()
    assert qp_kernel.build(1, directory=tmp_path) == lib
    assert "damaged" in capfd.readouterr().err
    assert qp_kernel.open_library(lib, 1).mpcil_qp_lanes() == 1


_BUILD_IN_SUBPROCESS = """
import sys
from pathlib import Path
from mpcil.native import cbuild
lib = cbuild.build_shared_library({source!r}, "t", {flags!r}, directory=Path(sys.argv[1]))
import ctypes
f = ctypes.CDLL(str(lib)).mpcil_twice
f.restype, f.argtypes = ctypes.c_double, [ctypes.c_double]
print(lib, f(2.0))
"""


def _build_elsewhere(directory: Path, tmpdir: Path) -> subprocess.CompletedProcess:
    """Build in a fresh process whose temporary files go to ``tmpdir``."""
    tmpdir.mkdir(exist_ok=True)
    code = _BUILD_IN_SUBPROCESS.format(source=SOURCE, flags=FLAGS)
    return subprocess.run(
        [sys.executable, "-c", code, str(directory)],
        capture_output=True,
        text=True,
        env={**os.environ, "TMPDIR": str(tmpdir)},
        timeout=120,
    )


def _check_private_build(proc: subprocess.CompletedProcess, directory: Path, tmpdir: Path):
    assert proc.returncode == 0, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith(
        f"mpcil: kernel cache {directory} is not writable"
    ), proc.stderr
    assert "private temporary cache" in lines[0]
    path, value = proc.stdout.split()
    assert float(value) == 4.0 and Path(path).is_relative_to(tmpdir)
    assert list(tmpdir.iterdir()) == []  # the private cache is gone with the process


@needs_cc
def test_cache_under_a_file_builds_privately_and_leaves_nothing_behind(tmp_path):
    (tmp_path / "file").write_text("not a directory")
    directory = tmp_path / "file" / "cache"
    _check_private_build(_build_elsewhere(directory, tmp_path / "tmp"), directory, tmp_path / "tmp")


@needs_cc
@pytest.mark.skipif(shutil.which("chattr") is None, reason="needs chattr")
def test_read_only_cache_directory_builds_privately_and_leaves_nothing_behind(tmp_path):
    """A genuinely read-only directory (immutable: even root cannot write in it), holding a
    damaged library that cannot be removed."""
    directory = tmp_path / "cache"
    lib = cbuild.build_shared_library(SOURCE, "t", FLAGS, directory=directory)
    _damage_truncated(lib)
    if subprocess.run(["chattr", "+i", str(directory)], capture_output=True).returncode != 0:
        pytest.skip("this file system does not support chattr +i")
    try:
        with pytest.raises(OSError):
            (directory / "probe").write_text("")
        proc = _build_elsewhere(directory, tmp_path / "tmp")
    finally:
        subprocess.run(["chattr", "-i", str(directory)], check=True)
    assert proc.returncode == 0, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 2 and "damaged" in lines[0], lines  # one line per fault
    assert lines[1].startswith(f"mpcil: kernel cache {directory} is not writable")
    path, value = proc.stdout.split()
    assert float(value) == 4.0 and Path(path).is_relative_to(tmp_path / "tmp")
    assert list((tmp_path / "tmp").iterdir()) == []


def _dir_world_writable(directory: Path) -> None:
    directory.chmod(0o777)


def _dir_group_writable(directory: Path) -> None:
    directory.chmod(0o775)


def _dir_foreign_owner(directory: Path) -> None:
    nobody = pwd.getpwnam("nobody")
    os.chown(directory, nobody.pw_uid, nobody.pw_gid)


DIR_CASES = {
    "world-writable root": ("root", _dir_world_writable, "group- or world-writable (mode 777)"),
    "group-writable root": ("root", _dir_group_writable, "group- or world-writable (mode 775)"),
    "world-writable kind": ("kind", _dir_world_writable, "group- or world-writable (mode 777)"),
    "foreign owner root": ("root", _dir_foreign_owner, "owned by uid"),
    "foreign owner kind": ("kind", _dir_foreign_owner, "owned by uid"),
}


@needs_cc
@pytest.mark.parametrize("case", list(DIR_CASES))
def test_untrusted_cache_directory_is_refused_and_never_loaded_from(
    tmp_path, monkeypatch, capfd, case
):
    """A cache directory another user can change ($MPCIL_CACHE or its per-kind directory):
    one line, a private build, and the library already in it is neither loaded nor touched
    (it verifies: only the directory is wrong)."""
    which, spoil, reason = DIR_CASES[case]
    if "foreign" in case and os.getuid() != 0:
        pytest.skip("chown to another user needs root")
    root = tmp_path / "cache"
    monkeypatch.setenv("MPCIL_CACHE", str(root))
    planted = cbuild.build_shared_library(SOURCE, "t", FLAGS)
    assert planted is not None and planted.parent == root / "t"
    capfd.readouterr()
    spoiled = root if which == "root" else root / "t"
    spoil(spoiled)
    before = {p.name: p.read_bytes() for p in planted.parent.iterdir()}
    lib = cbuild.build_shared_library(SOURCE, "t", FLAGS)
    err = capfd.readouterr().err.splitlines()
    assert len(err) == 1, err
    assert err[0].startswith(f"mpcil: kernel cache {root / 't'} is not private ({spoiled} ")
    assert reason in err[0] and "nothing is loaded from it" in err[0]
    assert lib is not None and not lib.is_relative_to(root) and _twice(lib, 2.0) == 4.0
    assert lib.parent.stat().st_mode & 0o077 == 0  # the private cache is private
    assert {p.name: p.read_bytes() for p in planted.parent.iterdir()} == before  # untouched
    assert cbuild.build_shared_library(SOURCE, "t", FLAGS) == lib  # once per process
    assert capfd.readouterr().err == ""


@needs_cc
def test_new_cache_directories_are_private_whatever_the_umask(tmp_path, monkeypatch, capfd):
    """With umask 002 (user private groups) new cache directories would be group-writable, and
    refused by the next process: mpcil makes them with mode 700."""
    monkeypatch.setenv("MPCIL_CACHE", str(tmp_path / "a" / "cache"))
    old = os.umask(0o002)
    try:
        lib = cbuild.build_shared_library(SOURCE, "t", FLAGS)
    finally:
        os.umask(old)
    assert lib is not None and lib.parent == tmp_path / "a" / "cache" / "t"
    for d in (tmp_path / "a", tmp_path / "a" / "cache", lib.parent):
        assert stat.S_IMODE(d.stat().st_mode) == 0o700, d
    assert cbuild.directory_problem(lib.parent) is None
    capfd.readouterr()
    assert cbuild.build_shared_library(SOURCE, "t", FLAGS) == lib
    assert capfd.readouterr().err == ""
