"""Calibrate the synthetic human driver to the paper's human row (Table 1).

    python -m mpcil.human.calibrate [--plant pacejka] [--seeds 0,1,2,3,4] [--budget 100]
        [--plant-param KEY=VALUE ...] [--entry KEY] [--check]

Procedure (docs/human.md, "Calibration"):

1. The driver drives ``--n-laps`` (10) laps of ``Track.paper()`` on the plant (its parameters
   with ``--plant-param``, e.g. ``steer_rate_limit=null``) for each driver seed of ``--seeds``
   (default 0-4; ``--seed N`` is ``--seeds N``): the *same* random numbers for every
   candidate (common random numbers), so the objective is a deterministic function of the
   parameters, and each seed's laps are what ``load_demos(seed=...)`` later produces.
2. Each seed's laps are measured with mpcil's own registered metrics (``mpcil.metrics.compute``
   on a ``MetricContext`` whose rollouts and demonstrations are the laps themselves): lateral
   deviation mean/std, SRR, lateral jerk mean/std, CL likelihood, off-road steps. The loss
   judges the mean over the seeds of each statistic (off-road steps: summed over all seeds).
3. Human-likeness guard: the same driver without noise drives a test road (one curve, then a
   600 m straight) and must come to rest: at most one correction on the last 300 m
   (:func:`late_corrections`). A driver whose corrections sustain themselves (a limit cycle,
   e.g. a 0.6-1.4 Hz weave that the two metric filters treat differently) is rejected.
4. Loss = sum over statistics of ``weight * ((mean - paper) / tolerance)^2`` + 25 per off-road
   step + 10 per late correction beyond one (a lap that does not finish costs 1e4).
5. Search over the free parameters mapped to [0, 1] (log scale where the range spans decades),
   in stages that share ``--budget`` evaluations: a scrambled-Sobol exploration of the steering
   parameters (seeded by the first seed; only when starting from the nominal values), bounded
   Nelder-Mead on the steering parameters (SRR and jerk), on the lateral-position parameters
   (d and the CL likelihood), then on all parameters and statistics. Each stage starts at the
   previous stage's best; the result is the evaluation with the lowest full loss. The first
   stage starts at the existing entry ``--entry`` (default: the plant's name), else at the
   default plant's (``DriverParams()`` with ``--from-nominal`` or when there is none).
6. The best parameters, the mean statistics, each seed's statistics, their spread (std, min,
   max over the seeds), the plant's parameters (``describe()``), targets, seeds and date go to
   ``mpcil/resources/human_params.json`` under ``--entry``; the driver uses the entry made on
   its plant's parameters (:func:`mpcil.human.params.calibration_key`).

``--check`` evaluates an entry on ``--seeds`` (e.g. held-out seeds 5-9) without a search.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any, Sequence

from mpcil.human.calibration_record import per_seed_table, table, write
from mpcil.human.calibration_search import (
    POSITION,
    POSITION_KEYS,
    STAGES,
    STEERING,
    STEERING_KEYS,
    Evaluation,
    SearchStage,
    _plant_factory,
    as_seeds,
    build_plant,
    calibrate,
    check,
    evaluate,
    from_unit,
    make_params,
    mean_statistics,
    spread,
    stages_of,
    to_unit,
)
from mpcil.human.calibration_targets import (
    DEFAULT_SEEDS,
    FAILED_COST,
    METRIC_NAMES,
    OFF_ROAD_COST,
    REST_ALLOWED,
    REST_COST,
    REST_GAP_DEG,
    REST_STRAIGHT,
    REST_WINDOW,
    Target,
    late_corrections,
    late_reversals,
    loss,
    measure,
    passes,
    rest_track,
    targets,
)
from mpcil.human.families import DEFAULT_FAMILY, FAMILIES, Family, family
from mpcil.human.params import DEFAULT_PLANT, entry_family, load_calibration

__all__ = [
    "DEFAULT_SEEDS",
    "FAILED_COST",
    "METRIC_NAMES",
    "OFF_ROAD_COST",
    "POSITION",
    "POSITION_KEYS",
    "REST_ALLOWED",
    "REST_COST",
    "REST_GAP_DEG",
    "REST_STRAIGHT",
    "REST_WINDOW",
    "STAGES",
    "STEERING",
    "STEERING_KEYS",
    "Evaluation",
    "SearchStage",
    "Target",
    "as_seeds",
    "build_plant",
    "calibrate",
    "check",
    "evaluate",
    "from_unit",
    "late_corrections",
    "late_reversals",
    "loss",
    "main",
    "make_params",
    "mean_statistics",
    "measure",
    "parse_plant_params",
    "parse_seeds",
    "passes",
    "per_seed_table",
    "rest_track",
    "spread",
    "stages_of",
    "table",
    "targets",
    "to_unit",
    "write",
]


def parse_seeds(text: str) -> tuple[int, ...]:
    """``"0,1,2"`` -> ``(0, 1, 2)``; a clear error for anything else.

    Args:
        text: the ``--seeds`` option's value.

    Returns:
        The seeds (:func:`as_seeds`).

    Raises:
        ValueError: not distinct integers >= 0 separated by commas.
    """
    try:
        return as_seeds([int(x) for x in text.split(",") if x.strip()])
    except ValueError:
        raise ValueError(
            f"--seeds {text!r}: accepted: distinct integers >= 0 separated by commas, e.g. 0,1,2,3,4"
        ) from None


def parse_plant_params(plant_name: str, items: Sequence[str]) -> dict[str, float | None]:
    """``["key=value", ...]`` -> plant keyword arguments: ``null``/``none`` is None (a field
    switched off, e.g. ``steer_rate_limit=null``), anything else a float. Unknown keys and
    values the plant rejects raise ``ValueError`` with one line naming the accepted fields.

    Args:
        plant_name: an option of the app's ``plant`` group.
        items: the ``--plant-param`` values, each ``key=value``.

    Returns:
        The plant's keyword arguments, checked by building the plant on a short probe road.

    Raises:
        ValueError: an item that is not ``key=value``, a value that is not a number or null,
            an unknown plant or key, or a value the plant rejects.
    """
    from mpcil.core.track import Track

    out: dict[str, float | None] = {}
    for item in items:
        key, sep, text = item.partition("=")
        key, text = key.strip(), text.strip()
        if not sep or not key:
            raise ValueError(
                f"--plant-param {item!r}: accepted: key=value, e.g. yaw_gain_mismatch=0.1"
            )
        if text.lower() in ("null", "none"):
            out[key] = None
            continue
        try:
            out[key] = float(text)
        except ValueError:
            raise ValueError(
                f"--plant-param {item!r}: the value must be a number or null"
            ) from None
    factory, keys = _plant_factory(plant_name)  # an unknown plant fails with or without params
    if out:
        track = Track.from_curves([], [10.0], name="plant-param-check")
        unknown = sorted(set(out) - set(keys))
        try:
            factory(track=track, **out)
        except ValueError as err:
            raise ValueError(f"--plant-param for plant {plant_name!r}: {err}") from None
        except TypeError:
            if unknown:
                raise ValueError(
                    f"--plant-param for plant {plant_name!r}: unknown key(s) {unknown}; "
                    f"accepted: {', '.join(keys)}"
                ) from None
            nulls = sorted(k for k, v in out.items() if v is None)
            raise ValueError(
                f"--plant-param for plant {plant_name!r}: {', '.join(nulls)} cannot be null; "
                "accepted: null only for optional fields (e.g. steer_rate_limit), else a number"
            ) from None
    return out


def main(argv: list[str] | None = None) -> int:
    ap = _parser()
    args = ap.parse_args(argv)
    seeds, plant_kwargs, fam, stages = _checked_options(ap, args)
    entry = args.entry or fam.entry_key(args.plant)
    known = {
        k: v
        for k, v in load_calibration(args.output)["calibrations"].items()
        if entry_family(v) == fam.name
    }
    if args.check:
        return _check_entry(ap, args, entry, known, fam, seeds, plant_kwargs)
    start = _start_params(args, entry, known, fam)
    command = "python -m mpcil.human.calibrate " + " ".join(sys.argv[1:] if argv is None else argv)
    t0 = time.perf_counter()
    record = calibrate(
        args.plant,
        seeds,
        args.budget,
        args.n_laps,
        start=start,
        history_path=args.history,
        plant_kwargs=plant_kwargs,
        command=command,
        driver=fam.name,
        stages=stages,
    )
    path = write(record, args.output, key=entry)
    _print_calibration(record, path, entry, t0)
    return 0


def _parser() -> argparse.ArgumentParser:
    """The command's parser: what to calibrate (plant, driver, seeds, entry), then how."""
    ap = argparse.ArgumentParser(
        prog="python -m mpcil.human.calibrate",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument(
        "--plant",
        default="pacejka",
        help="plant to calibrate on: an option of the app's plant group, a plugin package's "
        "included (python -m mpcil.run --help lists them; default pacejka)",
    )
    ap.add_argument(
        "--driver",
        default=DEFAULT_FAMILY,
        help="driver family to calibrate (demos.driver): "
        + ", ".join(f"{f.name} ({f.summary})" for f in FAMILIES.values())
        + f"; default {DEFAULT_FAMILY}",
    )
    which = ap.add_mutually_exclusive_group()
    which.add_argument(
        "--seeds",
        default=",".join(map(str, DEFAULT_SEEDS)),
        help="driver seeds, comma-separated: each candidate drives --n-laps laps per seed "
        "(common random numbers) and the loss judges the mean over them; the first seeds the "
        f"exploration (default {','.join(map(str, DEFAULT_SEEDS))})",
    )
    which.add_argument("--seed", type=int, default=None, help="one seed: --seeds N")
    ap.add_argument(
        "--plant-param",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a plant parameter (repeatable; null switches an optional one off), e.g. "
        "--plant-param steer_rate_limit=null --plant-param yaw_gain_mismatch=0.1",
    )
    ap.add_argument(
        "--entry",
        default=None,
        help="key of the entry in the JSON file to start from and to write (default: the "
        "plant's name, e.g. pacejka, and PLANT@two_point for --driver two_point; see "
        "docs/human.md for the shipped keys)",
    )
    _add_search_options(ap)
    return ap


def _add_search_options(ap: argparse.ArgumentParser) -> None:
    """The options of the search (budget, stages, laps), its files, --check and --from-nominal."""
    ap.add_argument("--budget", type=int, default=100, help="max objective evaluations")
    ap.add_argument(
        "--stages",
        default=",".join(st.name for st in STAGES),
        help="search stages to run, comma-separated, in this order: explore (only from the "
        "nominal values), steering, position, joint; a small --budget goes further with fewer "
        "(default: all)",
    )
    ap.add_argument(
        "--n-laps", type=int, default=10, help="laps per seed and evaluation (paper: 10)"
    )
    ap.add_argument(
        "--output",
        default=None,
        help="JSON file (default: the shipped mpcil/resources/human_params.json)",
    )
    ap.add_argument(
        "--history", default=None, help="append one JSON line per evaluation to this file"
    )
    ap.add_argument(
        "--check",
        action="store_true",
        help="no search: evaluate the entry's parameters on --seeds (e.g. held-out seeds "
        "5,6,7,8,9) with --plant-param, print the tables, write nothing",
    )
    ap.add_argument(
        "--from-nominal",
        action="store_true",
        help="start at the family's nominal parameters (DriverParams(), TwoPointParams()) with "
        "the exploration stage, even if a calibration of this plant exists",
    )


def _checked_options(
    ap: argparse.ArgumentParser, args: argparse.Namespace
) -> tuple[tuple[int, ...], dict[str, float | None], Family, tuple[SearchStage, ...]]:
    """The seeds, plant parameters, driver family and stages of ``args``; bad ones end the
    command with one line (``ap.error``)."""
    if args.budget < 2 or args.n_laps < 2:
        ap.error("--budget and --n-laps must be at least 2")
    try:
        seeds = (args.seed,) if args.seed is not None else parse_seeds(args.seeds)
        seeds = as_seeds(seeds)
        plant_kwargs = parse_plant_params(args.plant, args.plant_param)
        fam = family(args.driver)
        names = [x.strip() for x in args.stages.split(",") if x.strip()]
        known_stages = [st.name for st in stages_of(fam)]
        if not names or any(n not in known_stages for n in names):
            raise ValueError(
                f"--stages {args.stages!r}: accepted: a comma-separated subset of "
                f"{', '.join(known_stages)}"
            )
        stages = tuple(st for st in stages_of(fam) if st.name in names)
    except ValueError as err:
        ap.error(str(err).replace("demos.driver=", "--driver ").split(" (or a mapping")[0])
    return seeds, plant_kwargs, fam, stages


def _check_entry(
    ap: argparse.ArgumentParser,
    args: argparse.Namespace,
    entry: str,
    known: dict[str, Any],
    fam: Family,
    seeds: tuple[int, ...],
    plant_kwargs: dict[str, float | None],
) -> int:
    """``--check``: evaluate the entry on the seeds and print its tables (nothing written)."""
    if entry not in known:
        ap.error(
            f"--check: no entry {entry!r} of the {fam.name} driver in the calibration file; "
            f"accepted: {sorted(known)}"
        )
    record = check(
        fam.params.from_dict(known[entry]["params"]),
        args.plant,
        seeds,
        args.n_laps,
        plant_kwargs,
    )
    print(f"entry {entry!r} on seeds {','.join(map(str, seeds))} (loss {record['loss']:.3f})")
    print()
    print(table(record))
    print()
    print(per_seed_table(record))
    print(f"\nnoise-free driver comes to rest: {record['comes_to_rest']}")
    return 0


def _start_params(args: argparse.Namespace, entry: str, known: dict[str, Any], fam: Family) -> Any:
    """The search's start: the entry's calibration, else the default plant's, else (or with
    ``--from-nominal``) None, the family's nominal values."""
    start = None
    origin = entry if entry in known else fam.entry_key(DEFAULT_PLANT)
    if origin in known and not args.from_nominal:
        start = fam.params.from_dict(known[origin]["params"])
        print(
            f"starting from the existing {origin!r} calibration "
            f"(use --from-nominal to start at the literature nominal values)"
        )
    return start


def _print_calibration(record: dict[str, Any], path: Path, entry: str, t0: float) -> None:
    """Print the calibration's tables, its guard, its parameters and where it was written."""
    print()
    print(table(record))
    print()
    print(per_seed_table(record))
    print()
    print(
        f"noise-free driver comes to rest: {record['comes_to_rest']} "
        f"({record['achieved']['late_corrections']:.0f} late corrections)"
    )
    print(
        "calibrated parameters: "
        + ", ".join(f"{k}={record['params'][k]:.4g}" for k in record["free"])
    )
    print(
        f"wrote {path} entry {entry!r}  ({record['evaluations']} evaluations, "
        f"{time.perf_counter() - t0:.0f} s wall)"
    )


if __name__ == "__main__":
    sys.exit(main())
