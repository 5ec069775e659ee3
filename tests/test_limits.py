"""Size limits checked before anything is read or allocated (docs/reliability.md, "Size
limits"): a demonstrations file over ``limits.demos_file_mb`` (``check --max-mb``), a CSV that
is binary or sparse, a Parquet file that decompresses over the limit, and a policy network over
``limits.policy_params``. Big files are sparse (``os.truncate``: no disk, never read)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from mpcil.config.build import build_row, check_limits, row_params
from mpcil.config.check import ConfigError
from mpcil.config.preflight import check_command_line, compose_job
from mpcil.core.track import Track
from mpcil.demos import file as file_module
from mpcil.demos.__main__ import main as demos_main
from mpcil.demos.file import MAX_MB, DemosFileError, read_demos_file
from mpcil.policies import nn as nn_module
from mpcil.policies.nn import MAX_PARAMS, NNPolicy
from mpcil.tracking import HASH_EXCLUDE, config_hash

HEADER = b"lap,t,sigma,d,phi,delta\n"


def _sparse(path: Path, size: int, head: bytes = b"") -> Path:
    path.write_bytes(head)
    os.truncate(path, size)
    return path


@pytest.fixture
def never_opened(monkeypatch: pytest.MonkeyPatch):
    """Fail the test if the reader opens a file or pandas parses one."""

    def refuse(*args, **kwargs):
        raise AssertionError("the file was opened")

    monkeypatch.setattr(file_module, "_probe", refuse)  # the reader's first open
    monkeypatch.setattr(file_module, "_check_content", refuse)
    monkeypatch.setattr(pd, "read_csv", refuse)
    monkeypatch.setattr(pd, "read_parquet", refuse)


def _one_error_line(capsys: pytest.CaptureFixture[str]) -> str:
    err = capsys.readouterr().err
    assert err.startswith("error: demonstrations file") and err.count("\n") == 1, err
    return err.strip()


def test_a_2_gb_laps_file_is_refused_before_it_is_read(tmp_path, capsys, never_opened) -> None:
    """The reported case, at the default limit: ``check`` on a 2 GB file grew to 8.5 GB."""
    big = _sparse(tmp_path / "laps.csv", 2 * 2**30, HEADER)
    assert demos_main(["check", str(big)]) == 2
    line = _one_error_line(capsys)
    assert "the file is 2147 MB (2147483648 bytes), over the limit of 200 MB" in line
    assert line.endswith("accepted: files up to 200 MB (raise the limit with --max-mb <MB>)")


def test_the_limit_is_an_option_of_check(tmp_path, capsys, never_opened) -> None:
    small = _sparse(tmp_path / "laps.parquet", 2_000_001)
    assert demos_main(["check", str(small), "--max-mb", "2"]) == 2
    line = _one_error_line(capsys)
    assert "is 2 MB (2000001 bytes), over the limit of 2 MB" in line and "--max-mb <MB>" in line


@pytest.mark.parametrize("head", [b"", HEADER], ids=["all holes", "header then holes"])
def test_a_sparse_csv_within_the_limit_is_refused_without_parsing(
    tmp_path, capsys, monkeypatch, head
) -> None:
    """A 256 MB sparse file gave no answer in 5 minutes (the parser reads its NUL bytes as one
    huge field, about 2 s and 90 MB of memory per MB): refused before parsing."""

    def refuse(*args, **kwargs):
        raise AssertionError("parsed")

    monkeypatch.setattr(pd, "read_csv", refuse)
    sparse = _sparse(tmp_path / "sparse.csv", 16 * 2**20, head)
    assert demos_main(["check", str(sparse), "--max-mb", "20"]) == 2
    line = _one_error_line(capsys)
    assert f"cannot be parsed as CSV (a NUL byte at offset {len(head)}: binary data" in line


def test_a_parquet_file_that_decompresses_over_the_limit(tmp_path) -> None:
    n = 200_000
    frame = pd.DataFrame({c: np.zeros(n) for c in ("lap", "t", "sigma", "d", "phi", "delta")})
    path = tmp_path / "bomb.parquet"
    frame.to_parquet(path, index=False)
    assert path.stat().st_size < 1e6  # small on disk, 9.6 MB in memory
    with pytest.raises(DemosFileError) as err:
        read_demos_file(path, Track.paper(), max_mb=1)
    msg = str(err.value)
    assert "decompresses to 9.6 MB (200000 rows x 6 columns), over the limit of 1 MB" in msg
    assert "raise the limit with max_mb=<MB>" in msg and "\n" not in msg


def test_demos_file_limit_is_a_config_value_checked_by_the_preflight(tmp_path) -> None:
    big = _sparse(tmp_path / "laps.csv", 3_000_000, HEADER)
    job = ["demos=file", f"demos.path={big}", "limits.demos_file_mb=2"]
    with pytest.raises(ConfigError) as err:
        check_command_line(job, tmp_path)
    msg = str(err.value)
    assert "the file is 3 MB (3000000 bytes), over the limit of 2 MB" in msg
    assert msg.endswith("(raise the limit with limits.demos_file_mb=<MB>)") and "\n" not in msg


NN = ["policy=nn", "algo=bc", "action=delta"]


def test_a_huge_network_is_refused_by_the_preflight(monkeypatch) -> None:
    """``policy.hidden=[100000000]`` allocated 9 GB in the run, then died with a traceback."""

    def refuse(*args, **kwargs):
        raise AssertionError("allocated")

    monkeypatch.setattr(nn_module, "mlp", refuse)
    for policy in (NN, ["policy=nnmpc"]):
        with pytest.raises(ConfigError) as err:
            check_command_line([*policy, "policy.hidden=[100000000]"])
        msg = str(err.value)
        assert msg.startswith("policy.hidden: [100000000] gives a policy of 1,")
        assert "over the limit limits.policy_params=10000000" in msg and "\n" not in msg
        assert msg.endswith("(raise the limit with limits.policy_params=<count>)")
    deep = f"policy.hidden=[{','.join(['8'] * 500)}]"
    with pytest.raises(ConfigError, match=r"policy.hidden: \[8, ... \(500 layers\)\] gives"):
        check_command_line([*NN, deep, "limits.policy_params=10000"])
    with pytest.raises(ConfigError, match=r"policy.hidden: hidden=\[0\] must be"):
        check_command_line([*NN, "policy.hidden=[0]"])  # now before the run, too


def test_the_network_limit_is_a_config_value() -> None:
    with pytest.raises(ConfigError, match="over the limit limits.policy_params=100000;"):
        check_command_line([*NN, "policy.hidden=[20000]", "limits.policy_params=100000"])
    assert check_command_line([*NN, "policy.hidden=[20000]", "limits.policy_params=300000"]) == 1
    row = build_row(compose_job([*NN, "policy.hidden=[8,4]", "limits.policy_params=1000"]))
    assert row.policy.keywords["max_params"] == 1000  # the library checks it again
    with pytest.raises(ValueError, match="over the limit of 100; .* max_params=<count>"):
        row.policy(track=Track.paper(), max_params=100)


def test_the_library_refuses_before_allocating(monkeypatch) -> None:
    def refuse(*args, **kwargs):
        raise AssertionError("allocated")

    monkeypatch.setattr(nn_module, "mlp", refuse)
    with pytest.raises(ValueError, match=r"hidden=\[100000000\] gives a policy of 1,100,000,001 "):
        NNPolicy(Track.paper(), hidden=[100_000_000])
    assert NNPolicy.parameter_count() == 3265 < MAX_PARAMS  # the paper's network


@pytest.mark.parametrize(
    "override,fragment",
    [
        ("limits.demos_file_mb=0", "limits.demos_file_mb=0 must be a number > 0 (MB)"),
        ("limits.demos_file_mb=inf", "limits.demos_file_mb=inf must be a number > 0 (MB)"),
        ("limits.policy_params=1.5", "limits.policy_params=1.5 must be an integer > 0"),
        ("+limits.foo=1", "limits.foo: no such limit; accepted keys of limits: demos_file_mb"),
    ],
)
def test_bad_limits_are_one_line(override: str, fragment: str) -> None:
    with pytest.raises(ConfigError) as err:
        check_command_line([override])
    assert fragment in str(err.value) and "\n" not in str(err.value)


def test_limits_change_no_hash_and_are_no_params() -> None:
    """Finished runs made before the limits existed are still found (their configs lack the
    node), and raising a limit reuses them."""
    from mpcil.config.build import _container

    cfg = compose_job(["budget=smoke"])
    resolved = _container(cfg)
    assert "limits" in HASH_EXCLUDE and check_limits(cfg) == {
        "demos_file_mb": MAX_MB,
        "policy_params": MAX_PARAMS,
    }
    old = {k: v for k, v in resolved.items() if k != "limits"}
    assert config_hash(resolved) == config_hash(old)
    raised = _container(compose_job(["budget=smoke", "limits.policy_params=5"]))
    assert config_hash(raised) == config_hash(old)
    assert not [k for k in row_params(cfg) if k.startswith("limits")]
