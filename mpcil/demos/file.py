"""``demos=file``: a user's own laps from a CSV or Parquet file (schema: docs/demos.md).

One row per sample, SI units, 10 Hz:

=========  ====  ========  ==========================================================
column     unit  required  meaning
=========  ====  ========  ==========================================================
lap        -     yes       integer lap id; a lap's rows are contiguous and in time order
t          s     yes       time, strictly increasing within a lap, step 0.1 s (+-1 ms)
sigma      m     yes       arc length along the road's centreline, non-decreasing
d          m     yes       lateral deviation, positive to the left
phi        rad   yes       heading error (vehicle yaw minus road heading)
delta      rad   yes       road-wheel steering angle (steering-wheel angle / ratio)
beta       rad   no        side-slip angle; kinematic estimate if absent
yaw_rate   rad/s no        yaw rate; kinematic estimate if absent
a_y        m/s2  no        lateral acceleration; ``v (d beta/dt + yaw_rate)`` if absent
steering_  -     no        steering-wheel / road-wheel angle, constant within a lap (the
ratio                      SRR metric's wheel angle); 15 (or the caller's value) if absent
=========  ====  ========  ==========================================================

Other columns are ignored. Every problem raises :class:`DemosFileError` with one line that
names the file, the column and the row (1-based data row; for CSV also the file line) and says
what is accepted. Laps are also checked for kinematic consistency
(:mod:`mpcil.demos.consistency`), which names the likely unit mistake.
"""

from __future__ import annotations

import hashlib
import io
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mpcil.core.track import Track
from mpcil.core.trajectory import Trajectory
from mpcil.core.vehicle import DT
from mpcil.demos import consistency
from mpcil.demos.base import Demonstrations

REQUIRED = ("lap", "t", "sigma", "d", "phi", "delta")
OPTIONAL = ("beta", "yaw_rate", "a_y")
RATIO_COLUMN = "steering_ratio"
DEFAULT_STEERING_RATIO = 15.0
RATIO_RANGE = (5.0, 30.0)  # steering ratios of road cars are 10-25
SUFFIXES = {".csv": "csv", ".parquet": "parquet", ".pq": "parquet"}
DT_TOLERANCE = 1e-3  # s
MIN_SAMPLES = 20  # 2 s: the shortest lap the metrics' filters and the OL windows accept
SIGMA_MARGIN = 10.0  # m beyond both ends of the road
MAX_MB = 200.0
"""Largest file read by default, in MB (10^6 bytes), checked before it is opened (and, for
Parquet, its uncompressed size): the paper's 10 laps are 1.6 MB of CSV, so 200 MB holds over a
hundred such sets, while reading takes about four times the file's size in memory. The app's
value is ``limits.demos_file_mb``; ``python -m mpcil.demos check --max-mb``."""

# |value| <= limit: physical plausibility (also catches degrees or centimetres given as rad/m)
LIMITS = {
    "d": (20.0, "m"),
    "phi": (np.pi / 2, "rad"),
    "delta": (0.6, "rad (road-wheel angle)"),
    "beta": (0.5, "rad"),
    "yaw_rate": (2.0, "rad/s"),
    "a_y": (15.0, "m/s^2"),
}


class DemosFileError(ValueError):
    """A demonstrations file that cannot be used; the message says where and what is accepted."""


class _Reader:
    def __init__(self, path: Path) -> None:
        self.path = path
        self.is_csv = SUFFIXES.get(path.suffix.lower()) == "csv"

    def fail(
        self,
        problem: str,
        accepted: str,
        column: str | None = None,
        row: int | None = None,
        last_row: int | None = None,
    ) -> DemosFileError:
        """One line: file, column, row (or rows ``row``-``last_row``), problem, what is accepted."""
        where = []
        if column is not None:
            where.append(f"column '{column}'")
        if row is not None and last_row is not None:
            where.append(
                f"rows {row + 1}-{last_row + 1}"
                + (f" (lines {row + 2}-{last_row + 2})" if self.is_csv else "")
            )
        elif row is not None:
            where.append(f"row {row + 1}" + (f" (line {row + 2})" if self.is_csv else ""))
        loc = (", " + ", ".join(where)) if where else ""
        return DemosFileError(
            _one_line(f"demonstrations file '{self.path}'{loc}: {problem}; accepted: {accepted}")
        )


def _one_line(text: str, limit: int | None = None) -> str:
    """``text`` with control characters shown as escapes and whitespace runs collapsed."""
    if limit is not None and len(text) > 8 * limit:
        text = text[: 8 * limit]  # a huge header or message: only its start is shown
    text = re.sub(r"[\x00-\x08\x0b-\x1f\x7f]", lambda m: repr(m.group())[1:-1], text)
    text = " ".join(text.split())
    return text if limit is None or len(text) <= limit else text[:limit] + "..."


def read_demos_file(
    path: str | Path,
    track: Track,
    steering_ratio: float | None = None,
    resample: bool = False,
    kinematics: bool = True,
    max_mb: float = MAX_MB,
    limit_option: str = "max_mb=",
    data: bytes | None = None,
    allow_constant: Sequence[str] = (),
) -> Demonstrations:
    """Read a user's laps (CSV or Parquet, by suffix) into :class:`Demonstrations`.

    Args:
        path: ``.csv``, ``.parquet`` or ``.pq`` file with the columns of the module docstring.
        track: the road the laps were driven on (their ``sigma`` must lie on it).
        steering_ratio: steering-wheel / road-wheel angle for the SRR metric, for files without
            a ``steering_ratio`` column (default 15); a file's own column wins, and a
            different explicit value is an error.
        resample: if False (default) time must be sampled at 0.1 s (+-1 ms); if True each lap
            is linearly interpolated onto a 0.1 s grid from its first sample (source steps
            must be <= 0.5 s; low-pass the data first if it is sampled much faster).
        kinematics: check every lap for kinematic consistency (docs/demos.md, "Kinematic
            checks"); turn off only for data you trust that was recorded at another speed.
        max_mb: largest file accepted, in MB (10^6 bytes), checked before the file is read;
            for Parquet also its uncompressed size (from its footer).
        limit_option: what raises ``max_mb``, named in the message (the app's
            ``limits.demos_file_mb=``, the command line's ``--max-mb ``).
        data: the file's bytes, already read by the caller (:func:`read_bytes`), so that what
            the caller fingerprinted is what is parsed; None reads ``path`` once here.
        allow_constant: channels (of ``d, phi, delta, beta, yaw_rate, a_y``) accepted although
            they hold one value in every row (a sensor that is truly constant); their own
            kinematic and lag checks are left out. Any other dead or constant channel is
            refused.

    Returns:
        The laps; ``meta["sha256"]`` is the sha256 of the bytes that were parsed.

    Raises:
        DemosFileError: the file cannot be used (one line: where, what, what is accepted).
    """
    import pandas as pd

    path = Path(path)
    r = _Reader(path)
    allow = check_allow_constant(allow_constant)
    kind = SUFFIXES.get(path.suffix.lower())
    if kind is None:
        raise r.fail(
            f"unsupported file type '{path.suffix or '(none)'}'", "a .csv, .parquet or .pq file"
        )
    if data is None:
        data = read_bytes(path, max_mb, limit_option)
    else:
        _check_bytes_size(len(data), r, max_mb, limit_option)
    if not data:
        raise r.fail(
            "the file is empty",
            f"a header with columns {', '.join(REQUIRED)} and at least one lap of rows",
        )
    _check_content(data, kind, r, max_mb, limit_option)
    try:
        if kind == "csv":
            frame = pd.read_csv(io.BytesIO(data), skipinitialspace=True)
        else:
            frame = pd.read_parquet(io.BytesIO(data))
    except Exception as exc:  # pandas / pyarrow raise many types
        msg = _one_line(str(exc), 200) or type(exc).__name__
        raise r.fail(
            f"cannot be parsed as {kind.upper()} ({msg})",
            f"a {kind.upper()} table with columns {', '.join(REQUIRED)}",
        ) from exc
    frame.columns = [str(c).strip() for c in frame.columns]
    missing = [c for c in REQUIRED if c not in frame.columns]
    if missing:
        found = _one_line(", ".join(frame.columns), 120) or "none"
        raise r.fail(
            f"missing column(s) {', '.join(missing)} (found: {found})",
            f"required columns {', '.join(REQUIRED)}; optional {', '.join(OPTIONAL)}, "
            f"{RATIO_COLUMN}",
            column=missing[0],
        )
    if len(frame) == 0:
        raise r.fail("the file has a header but no rows", "at least one lap of rows")
    present = [c for c in OPTIONAL if c in frame.columns]
    extra = [RATIO_COLUMN] if RATIO_COLUMN in frame.columns else []
    cols = {c: _numeric(frame[c], c, r) for c in (*REQUIRED, *present, *extra)}
    try:
        _check_values(cols, r, track)
    except DemosFileError as out_of_range:
        if kinematics:  # a unit mistake the checks can name (with its factor) is the better line
            _explain(cols, r, track, resample, steering_ratio, allow)
        raise out_of_range from None
    laps = [
        _lap_data(cols, rows, lap_id, r, resample) for lap_id, rows in _split_laps(cols["lap"], r)
    ]
    ratios = [_steering_ratio(lap, r, steering_ratio) for lap in laps]
    _check_channels(laps, r, allow)
    if kinematics:
        _check_kinematics(laps, ratios, r, track, allow)
    trajectories = [_trajectory(lap, ratio, track) for lap, ratio in zip(laps, ratios)]
    return Demonstrations(
        trajectories,
        track,
        source=f"file:{path.name}",
        meta={
            "path": str(path.resolve()),
            "sha256": hashlib.sha256(data).hexdigest(),
            "columns": list(frame.columns),
            "computed": [c for c in OPTIONAL if c not in present],
            "steering_ratio_source": "file" if extra else "default",
            "resampled": bool(resample),
            "kinematics_checked": kinematics,
            "allow_constant": list(allow),
        },
    )


def read_bytes(path: str | Path, max_mb: float = MAX_MB, limit_option: str = "max_mb=") -> bytes:
    """The whole file, read once, after the size limit and the file type are checked.

    The caller hashes these bytes and parses the same bytes (:func:`read_demos_file`'s
    ``data=``), so a file replaced while a run starts cannot give a run whose fingerprint is
    one file's and whose laps are another's.

    Args:
        path: the ``.csv``, ``.parquet`` or ``.pq`` file.
        max_mb: largest file accepted, in MB (10^6 bytes), checked on the stat and again on the
            bytes read.
        limit_option: what raises ``max_mb``, named in the message.

    Returns:
        The file's bytes.

    Raises:
        DemosFileError: the file is missing, not a regular file, over ``max_mb`` or unreadable.
    """
    path = Path(path)
    r = _Reader(path)
    _check_size(path, r, max_mb, limit_option)
    _probe(path, r)
    try:
        with path.open("rb") as fh:
            data = fh.read()
    except OSError as exc:
        raise r.fail(
            f"cannot be read ({exc.strerror or exc})",
            "a .csv or .parquet file the current user can read",
        ) from None
    _check_bytes_size(len(data), r, max_mb, limit_option)  # it may have grown since the stat
    return data


def _check_bytes_size(size: int, r: _Reader, max_mb: float, option: str) -> None:
    if size > max_mb * 1e6:
        raise r.fail(
            f"the file is {size / 1e6:.4g} MB ({size} bytes), over the limit of {max_mb:g} MB",
            f"files up to {max_mb:g} MB (raise the limit with {option}<MB>)",
        )


def _probe(path: Path, r: _Reader) -> None:
    """Fail with one line unless ``path`` is a regular file (it is then read by
    :func:`read_bytes`, which reports an unreadable one)."""
    import stat

    try:
        mode = path.stat().st_mode
    except FileNotFoundError:
        raise r.fail(
            "the file does not exist", "a path to an existing .csv or .parquet file"
        ) from None
    except OSError as exc:
        raise r.fail(
            f"cannot be accessed ({exc.strerror or exc})", "a readable .csv or .parquet file"
        ) from None
    if stat.S_ISDIR(mode):
        raise r.fail("is a directory", "a path to a .csv or .parquet file")
    if not stat.S_ISREG(mode):
        what = (
            "a FIFO (named pipe)"
            if stat.S_ISFIFO(mode)
            else "a socket"
            if stat.S_ISSOCK(mode)
            else "a device"
            if stat.S_ISCHR(mode) or stat.S_ISBLK(mode)
            else "not a regular file"
        )
        raise r.fail(
            f"is {what}, not a regular file",
            "a regular .csv or .parquet file (copy a stream to a file first)",
        )


def _check_size(path: Path, r: _Reader, max_mb: float, option: str) -> None:
    """Fail with one line if ``path`` is a regular file over ``max_mb`` MB (before opening it;
    anything else is left to :func:`_probe`)."""
    import stat

    try:
        st = path.stat()
    except OSError:
        return
    if stat.S_ISREG(st.st_mode) and st.st_size > max_mb * 1e6:
        raise r.fail(
            f"the file is {st.st_size / 1e6:.4g} MB ({st.st_size} bytes), over the limit of "
            f"{max_mb:g} MB",
            f"files up to {max_mb:g} MB (raise the limit with {option}<MB>)",
        )


def _check_content(data: bytes, kind: str, r: _Reader, max_mb: float, option: str) -> None:
    """Before parsing: a CSV must hold no NUL byte (binary data, or a sparse file's holes,
    which the CSV parser reads slowly as one huge field); a Parquet file's size in memory, from
    its footer (its row groups' uncompressed size, at least 8 bytes a value), must be within
    ``max_mb``."""
    if kind == "csv":
        at = data.find(b"\0")
        if at >= 0:
            raise r.fail(
                f"cannot be parsed as CSV (a NUL byte at offset {at}: binary data, not text)",
                f"a CSV table with columns {', '.join(REQUIRED)}",
            )
        return
    try:
        import pyarrow as pa  # type: ignore[import-untyped]
        import pyarrow.parquet as pq  # type: ignore[import-untyped]

        meta = pq.read_metadata(pa.BufferReader(data))
        encoded = sum(meta.row_group(i).total_byte_size for i in range(meta.num_row_groups))
    except Exception:  # noqa: BLE001 - an unreadable footer is the parser's one line
        return
    size = max(encoded, 8 * meta.num_rows * meta.num_columns)  # 8 bytes a number in memory
    if size > max_mb * 1e6:
        raise r.fail(
            f"the file decompresses to {size / 1e6:.4g} MB ({meta.num_rows} rows x "
            f"{meta.num_columns} columns), over the limit of {max_mb:g} MB",
            f"tables up to {max_mb:g} MB uncompressed (raise the limit with {option}<MB>)",
        )


def _numeric(series: Any, column: str, r: _Reader) -> np.ndarray:
    import pandas as pd

    values = pd.to_numeric(series, errors="coerce").to_numpy(dtype=float)
    bad = np.flatnonzero(np.isnan(values) & series.notna().to_numpy())
    if bad.size:
        raise r.fail(
            f"value {series.iloc[bad[0]]!r} is not a number",
            "numbers (SI units)",
            column,
            int(bad[0]),
        )
    missing = np.flatnonzero(~np.isfinite(values))
    if missing.size:
        i = int(missing[0])
        what = "is empty or NaN" if np.isnan(values[i]) else f"is {values[i]}"
        raise r.fail(f"value {what}", "finite numbers in every row", column, i)
    return values


def _check_values(cols: dict[str, np.ndarray], r: _Reader, track: Track) -> None:
    lap = cols["lap"]
    frac = np.flatnonzero(lap != np.round(lap))
    if frac.size:
        raise r.fail(
            f"lap id {lap[frac[0]]:g} is not an integer", "integer lap ids", "lap", int(frac[0])
        )
    for name, (limit, unit) in LIMITS.items():
        if name not in cols:
            continue
        over = np.flatnonzero(np.abs(cols[name]) > limit)
        if over.size:
            i = int(over[0])
            raise r.fail(
                f"value {cols[name][i]:g} is out of the physical range"
                + _unit_hint(name, np.max(np.abs(cols[name])), limit),
                f"|{name}| <= {limit:.4g} {unit}",
                name,
                i,
            )
    lo, hi = -SIGMA_MARGIN, track.length + SIGMA_MARGIN
    off = np.flatnonzero((cols["sigma"] < lo) | (cols["sigma"] > hi))
    if off.size:
        i = int(off[0])
        raise r.fail(
            f"sigma {cols['sigma'][i]:g} m is not on the track (length {track.length:g} m)",
            f"{lo:g} <= sigma <= {hi:g} m",
            "sigma",
            i,
        )


# (factor, mistake) a column out of its range may have; the first that brings it in is named
_RANGE_MISTAKES = {
    "d": [(100.0, "a length in cm instead of m (x100)")],
    "phi": [(consistency.DEG, "an angle in degrees instead of radians (x57.3)")],
    "delta": [
        (consistency.DEG, "an angle in degrees instead of radians (x57.3)"),
        (DEFAULT_STEERING_RATIO * consistency.DEG, "a steering-wheel angle in degrees (x15 x57.3)"),
    ],
    "beta": [(consistency.DEG, "an angle in degrees instead of radians (x57.3)")],
    "yaw_rate": [(consistency.DEG, "a rate in deg/s instead of rad/s (x57.3)")],
    "a_y": [(100.0, "an acceleration in cm/s^2 (x100)")],
}


def _unit_hint(column: str, largest: float, limit: float) -> str:
    for factor, mistake in _RANGE_MISTAKES.get(column, []):
        if largest / factor <= limit:
            return f"; likely {mistake}"
    return ""


def _split_laps(lap: np.ndarray, r: _Reader) -> list[tuple[int, np.ndarray]]:
    starts = np.flatnonzero(np.concatenate([[True], lap[1:] != lap[:-1]]))
    ids = lap[starts].astype(int)
    seen: set[int] = set()
    for s, lap_id in zip(starts, ids):
        if lap_id in seen:
            raise r.fail(
                f"lap {lap_id} appears again after other laps",
                "the rows of each lap contiguous, in time order",
                "lap",
                int(s),
            )
        seen.add(lap_id)
    ends = np.concatenate([starts[1:], [lap.size]])
    return [(int(i), np.arange(s, e)) for i, s, e in zip(ids, starts, ends)]


class _Lap(dict[str, np.ndarray]):
    """One lap's columns (after resampling), with its id and its first and last file rows."""

    lap_id: int
    first_row: int
    last_row: int


def _lap_data(
    cols: dict[str, np.ndarray], rows: np.ndarray, lap_id: int, r: _Reader, resample: bool
) -> _Lap:
    t = cols["t"][rows]
    if rows.size < MIN_SAMPLES:
        raise r.fail(
            f"lap {lap_id} has {rows.size} samples",
            f"at least {MIN_SAMPLES} samples ({MIN_SAMPLES * DT:g} s) per lap",
            "lap",
            int(rows[0]),
        )
    step = np.diff(t)
    back = np.flatnonzero(step <= 0)
    if back.size:
        i = int(rows[back[0] + 1])
        raise r.fail(
            f"time {cols['t'][i]:g} s does not increase (previous {t[back[0]]:g} s) in "
            f"lap {lap_id}",
            "strictly increasing t within each lap",
            "t",
            i,
        )
    if resample:
        gap = np.flatnonzero(step > 0.5)
        if gap.size:
            i = int(rows[gap[0] + 1])
            raise r.fail(
                f"time step {step[gap[0]]:g} s is too long to resample",
                "steps <= 0.5 s when resample=True",
                "t",
                i,
            )
    else:
        off = np.flatnonzero(np.abs(step - DT) > DT_TOLERANCE)
        if off.size:
            i = int(rows[off[0] + 1])
            raise r.fail(
                f"time step {step[off[0]]:g} s in lap {lap_id}",
                f"samples every {DT:g} s (+-{DT_TOLERANCE:g} s), or read with resample=True",
                "t",
                i,
            )
    sigma = cols["sigma"][rows]
    back = np.flatnonzero(np.diff(sigma) < -1e-6)
    if back.size:
        i = int(rows[back[0] + 1])
        raise r.fail(
            f"sigma goes backwards ({sigma[back[0]]:g} -> {sigma[back[0] + 1]:g} m) "
            f"in lap {lap_id}",
            "non-decreasing sigma within each lap",
            "sigma",
            i,
        )
    data = {c: v[rows] for c, v in cols.items() if c != "lap"}
    if resample:
        grid = t[0] + DT * np.arange(int(np.floor((t[-1] - t[0]) / DT + 1e-9)) + 1)
        data = {c: np.interp(grid, t, v) for c, v in data.items()}
        data["t"] = grid
    lap = _Lap(data)
    lap.lap_id, lap.first_row, lap.last_row = lap_id, int(rows[0]), int(rows[-1])
    return lap


def _steering_ratio(lap: _Lap, r: _Reader, given: float | None) -> float:
    """The lap's steering ratio: its ``steering_ratio`` column, else ``given``, else 15."""
    if RATIO_COLUMN not in lap:
        return float(given) if given is not None else DEFAULT_STEERING_RATIO
    values = lap.pop(RATIO_COLUMN)
    lo, hi = RATIO_RANGE
    changed = np.flatnonzero(values != values[0])
    if changed.size:
        raise r.fail(
            f"the steering ratio changes within lap {lap.lap_id} ({values[0]:g} -> "
            f"{values[changed[0]]:g})",
            "one steering ratio per lap",
            RATIO_COLUMN,
            lap.first_row + int(changed[0]),
        )
    ratio = float(values[0])
    if not lo <= ratio <= hi:
        raise r.fail(
            f"steering ratio {ratio:g} is not a road car's",
            f"{lo:g} <= {RATIO_COLUMN} <= {hi:g} (steering-wheel / road-wheel angle)",
            RATIO_COLUMN,
            lap.first_row,
        )
    if given is not None and float(given) != ratio:
        raise r.fail(
            f"the file's steering ratio {ratio:g} differs from the one asked for "
            f"({float(given):g})",
            "either the file's column or steering_ratio=, not two different values",
            RATIO_COLUMN,
            lap.first_row,
        )
    return ratio


def _explain(
    cols: dict[str, np.ndarray],
    r: _Reader,
    track: Track,
    resample: bool,
    steering_ratio: float | None,
    allow: tuple[str, ...] = (),
) -> None:
    """After a range failure: raise the kinematic finding if a unit mistake explains it."""
    try:
        laps = [
            _lap_data(cols, rows, lap_id, r, resample)
            for lap_id, rows in _split_laps(cols["lap"], r)
        ]
        ratios = [_steering_ratio(lap, r, steering_ratio) for lap in laps]
    except DemosFileError:
        return  # the range error stays the message
    finding = consistency.diagnose(laps, track, ratios, allow)
    if finding is not None and finding.correction is not None:
        _check_kinematics(laps, ratios, r, track, allow)


def check_allow_constant(names: Sequence[str] | str | None) -> tuple[str, ...]:
    """``names`` as a tuple of channel names, each one of ``d, phi, delta, beta, yaw_rate,
    a_y`` (a ``ValueError`` naming the accepted ones otherwise)."""
    if names is None:
        return ()
    items = (names,) if isinstance(names, str) else tuple(str(n) for n in names)
    bad = [n for n in items if n not in consistency.CHANNELS]
    if bad:
        raise ValueError(
            f"demos.allow_constant: {', '.join(repr(b) for b in bad)} is not a channel; "
            f"accepted: a list of {', '.join(consistency.CHANNELS)} (default empty)"
        )
    return tuple(dict.fromkeys(items))


def _check_channels(laps: list[_Lap], r: _Reader, allow: tuple[str, ...]) -> None:
    """Raise if a channel holds one value in every row of the file (dead or constant)."""
    finding = consistency.constant_channel(laps, allow)
    if finding is not None:
        raise r.fail(
            finding.problem, finding.accepted, finding.column, laps[0].first_row, laps[-1].last_row
        )


def _check_kinematics(
    laps: list[_Lap], ratios: list[float], r: _Reader, track: Track, allow: tuple[str, ...] = ()
) -> None:
    """Raise the first kinematic inconsistency, with its likely unit mistake (module doc), then
    the first lagged channel."""
    finding = consistency.diagnose(laps, track, ratios, allow)
    if finding is None:
        lagged = consistency.diagnose_lag(laps, track, allow)
        if lagged is None:
            return
        lap = laps[lagged.lap_index]
        laps_note = f" (in {lagged.n_laps} of {len(laps)} laps)" if len(laps) > 1 else ""
        raise r.fail(
            f"lap {lap.lap_id}: {lagged.problem}{laps_note}",
            lagged.accepted,
            lagged.column,
            lap.first_row,
            lap.last_row,
        )
    lap = laps[finding.lap_index]
    problem, accepted = finding.describe()
    laps_note = f" (in {finding.n_failed_laps} of {len(laps)} laps)" if len(laps) > 1 else ""
    raise r.fail(
        f"lap {lap.lap_id}: {problem}{laps_note}",
        accepted,
        finding.column,
        lap.first_row,
        lap.last_row,
    )


def _trajectory(lap: _Lap, steering_ratio: float, track: Track) -> Trajectory:
    data = _complete(dict(lap), track)
    return Trajectory(
        t=data["t"] - data["t"][0],
        beta=data["beta"],
        yaw_rate=data["yaw_rate"],
        sigma=data["sigma"],
        d=data["d"],
        phi=data["phi"],
        delta=data["delta"],
        a_y=data["a_y"],
        action=data["delta"].copy(),
        dt=DT,
        lane_width=track.lane_width,
        steering_ratio=steering_ratio,
        meta={"source": "file", "lap": lap.lap_id, "t0": float(data["t"][0])},
    )


def _complete(data: dict[str, np.ndarray], track: Track) -> dict[str, np.ndarray]:
    """Fill ``beta``, ``yaw_rate``, ``a_y`` from the kinematics (paper eq. 5 [eq:vehiclemodel])
    when absent.

    With ``s_dot``, ``d_dot`` by central differences: the body-frame velocity is the rotation
    by ``-phi`` of ``(s_dot (1 - kappa d), d_dot)``, so ``beta = atan2(v_y, v_x)``;
    ``yaw_rate = phi_dot + kappa s_dot``; ``a_y = v_x (beta_dot + yaw_rate)``.
    """
    t, sigma, d, phi = data["t"], data["sigma"], data["d"], data["phi"]
    kappa = track.kappa(sigma)
    s_dot = np.gradient(sigma, t)
    d_dot = np.gradient(d, t)
    along = s_dot * (1.0 - kappa * d)
    v_x = np.cos(phi) * along + np.sin(phi) * d_dot
    v_y = -np.sin(phi) * along + np.cos(phi) * d_dot
    if "beta" not in data:
        data["beta"] = np.arctan2(v_y, v_x)
    if "yaw_rate" not in data:
        data["yaw_rate"] = np.gradient(phi, t) + kappa * s_dot
    if "a_y" not in data:
        data["a_y"] = v_x * (np.gradient(data["beta"], t) + data["yaw_rate"])
    return data


def write_demos_file(demos: Demonstrations, path: str | Path) -> Path:
    """Write ``demos`` in the schema :func:`read_demos_file` reads (CSV or Parquet by suffix),
    with every column, the steering ratio included, so that reading it back is exact."""
    import pandas as pd

    path = Path(path)
    kind = SUFFIXES.get(path.suffix.lower())
    if kind is None:
        raise ValueError(
            f"cannot write demonstrations to '{path}': unsupported file type "
            f"'{path.suffix or '(none)'}'; accepted: .csv, .parquet, .pq"
        )
    parts = []
    for i, lap in enumerate(demos.laps):
        parts.append(
            pd.DataFrame(
                {
                    "lap": np.full(len(lap), i, dtype=np.int64),
                    "t": lap.t,
                    "sigma": lap.sigma,
                    "d": lap.d,
                    "phi": lap.phi,
                    "delta": lap.delta,
                    "beta": lap.beta,
                    "yaw_rate": lap.yaw_rate,
                    "a_y": lap.a_y,
                    RATIO_COLUMN: np.full(len(lap), float(lap.steering_ratio)),
                }
            )
        )
    frame = pd.concat(parts, ignore_index=True)
    path.parent.mkdir(parents=True, exist_ok=True)
    if kind == "csv":
        frame.to_csv(path, index=False, float_format="%.17g")
    else:
        frame.to_parquet(path, index=False)
    return path
