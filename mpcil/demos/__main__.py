"""Demonstrations from the command line (docs/demos.md).

    python -m mpcil.demos export laps.csv [--plant pacejka] [--seed 0] [--n-laps 10]
                                          [--driver donges]
    python -m mpcil.demos check my_laps.parquet [--resample] [--no-kinematics] [--factors]
                                               [--max-mb 200] [--allow-constant beta]

``export`` writes the synthetic human's laps in the file schema (an example for your own data);
``check`` validates a file (schema, ranges, kinematic consistency: docs/demos.md) and prints
its human statistics with mpcil's metrics.
"""

from __future__ import annotations

import argparse
import sys

from mpcil.core.track import Track
from mpcil.demos.file import (
    MAX_MB,
    DemosFileError,
    check_allow_constant,
    read_demos_file,
    write_demos_file,
)


def _stats(demos) -> str:
    from mpcil import metrics
    from mpcil.metrics.context import MetricContext

    names = ("lateral_deviation", "srr", "lateral_jerk", "cl_likelihood", "off_road")
    values = metrics.compute(MetricContext(demos.laps, demos), names)
    return "\n".join(f"  {k:24s} {v:10.4f}" for k, v in values.items())


def _factors(demos) -> str:
    """The kinematic factors of the file's own columns (computed columns left out)."""
    from mpcil.demos.consistency import CHECKS, factors

    given = [
        c
        for c in ("t", "sigma", "d", "phi", "delta", "beta", "yaw_rate", "a_y")
        if c not in demos.meta.get("computed", [])
    ]
    per_lap = [factors({c: getattr(lap, c) for c in given}, demos.track) for lap in demos.laps]
    lines = ["  kinematic factors (min-max over laps; accepted range):"]
    for check in CHECKS:
        values = [f[check.column] for f in per_lap if check.column in f]
        if values:
            lines.append(
                f"    {check.column:10s} {min(values):8.4f} - {max(values):8.4f}   "
                f"({check.low:g} - {check.high:g})"
            )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m mpcil.demos",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = ap.add_subparsers(dest="cmd", required=True)
    ex = sub.add_parser("export", help="write the synthetic laps as CSV/Parquet")
    ex.add_argument("path")
    ex.add_argument("--plant", default="pacejka")
    ex.add_argument("--seed", type=int, default=0)
    ex.add_argument("--n-laps", type=int, default=10)
    ex.add_argument(
        "--driver",
        default="donges",
        help="driver family (demos.driver): donges (default) or two_point (docs/human.md)",
    )
    ck = sub.add_parser("check", help="validate a demonstrations file and print its statistics")
    ck.add_argument("path")
    ck.add_argument("--resample", action="store_true", help="resample linearly to 10 Hz")
    ck.add_argument(
        "--no-kinematics",
        action="store_true",
        help="skip the kinematic consistency checks (data you trust)",
    )
    ck.add_argument(
        "--factors",
        action="store_true",
        help="print the measured kinematic factors (min-max over the laps)",
    )
    ck.add_argument(
        "--max-mb",
        type=float,
        default=MAX_MB,
        help=f"largest file read, in MB (default {MAX_MB:g})",
    )
    ck.add_argument(
        "--allow-constant",
        action="append",
        default=[],
        metavar="COLUMN",
        help="accept a channel that is truly constant (repeatable; demos.allow_constant)",
    )
    args = ap.parse_args(argv)
    track = Track.paper()
    if args.cmd == "export":
        from mpcil.demos.synthetic import generate
        from mpcil.human.families import family

        try:
            driver = family(args.driver).name
        except ValueError as exc:
            ap.error(str(exc).replace("demos.driver=", "--driver ").split(" (or a mapping")[0])
        demos = generate(track, args.plant, n_laps=args.n_laps, seed=args.seed, driver=driver)
        path = write_demos_file(demos, args.path)
        print(f"wrote {len(demos)} laps ({demos.n_samples} rows) to {path}")
        return 0
    try:
        if not args.max_mb > 0:
            ap.error(f"--max-mb {args.max_mb:g} must be > 0")
        try:
            check_allow_constant(args.allow_constant)
        except ValueError as exc:
            ap.error(str(exc).replace("demos.allow_constant", "--allow-constant"))
        demos = read_demos_file(
            args.path,
            track,
            resample=args.resample,
            kinematics=not args.no_kinematics,
            max_mb=args.max_mb,
            limit_option="--max-mb ",
            allow_constant=args.allow_constant,
        )
    except DemosFileError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(
        f"{args.path}: {len(demos)} laps, {demos.n_samples} samples, digest "
        f"{demos.digest[:16]}; computed columns: {', '.join(demos.meta['computed']) or 'none'}"
    )
    if args.factors:
        print(_factors(demos))
    print(_stats(demos))
    return 0


if __name__ == "__main__":
    sys.exit(main())
