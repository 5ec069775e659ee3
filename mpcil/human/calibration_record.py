"""The calibration record of the synthetic human driver: writing it to the calibration file
(``mpcil/resources/human_params.json``) and the tables the calibration command prints.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from mpcil.human.calibration_targets import targets
from mpcil.human.params import load_calibration, params_path


def write(record: dict[str, Any], path: str | Path | None = None, key: str | None = None) -> Path:
    """Store ``record`` under ``key`` (default: its plant's name), keeping the other entries.

    Args:
        record: a calibration record (:func:`calibrate`), with its ``plant``.
        path: the calibration file (default: the shipped one, :func:`params_path`).
        key: the entry key, e.g. ``pacejka@two_point``.

    Returns:
        The path written.

    Raises:
        ValueError: the existing file is not a calibration file.
    """
    path = Path(path) if path is not None else params_path()
    data = load_calibration(path)
    data.setdefault("calibrations", {})[key or record["plant"]] = record
    data["description"] = (
        "Synthetic human driver parameters calibrated to the paper's human "
        "row by python -m mpcil.human.calibrate (docs/human.md)"
    )
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", encoding="utf-8") as fh:
        json.dump(data, fh, indent=2, sort_keys=False, default=float)
        fh.write("\n")
    return path


def table(record: dict[str, Any]) -> str:
    """The calibration table (Markdown): paper, the mean over the seeds, its spread (std, min,
    max over the seeds; off-road: the total and the per-seed range), tolerance, pass/fail.

    Args:
        record: a calibration record or a :func:`check` result.

    Returns:
        One Markdown row per target of Table 1's human row (docs/human.md shows it).
    """
    n = len(record.get("seeds", [record.get("seed", 0)]))
    lines = [
        f"| statistic | paper | mean (n={n} seeds) | std | min | max | tolerance | pass |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for t in targets():
        ours = record["achieved"][t.key]
        sp = record.get("spread", {}).get(t.key)
        cells = (
            ("-", "-", "-")
            if sp is None
            else (f"{sp['std']:.3f}", f"{sp['min']:.3f}", f"{sp['max']:.3f}")
        )
        ok = "yes" if record["pass"][t.key] else "**no**"
        lines.append(
            f"| {t.label} | {t.paper:g} | {ours:.3f} | {' | '.join(cells)} | {t.tolerance:g} | {ok} |"
        )
    return "\n".join(lines)


def per_seed_table(record: dict[str, Any]) -> str:
    """One row per seed (Markdown): that seed's statistics.

    Args:
        record: a calibration record or a :func:`check` result, with ``per_seed``.

    Returns:
        The table, one column per target; only its header when there are no seeds.
    """
    tgts = targets()
    lines = [
        "| seed | " + " | ".join(t.label for t in tgts) + " |",
        "|---" * (len(tgts) + 1) + "|",
    ]
    for seed, stats in record.get("per_seed", {}).items():
        lines.append(f"| {seed} | " + " | ".join(f"{stats[t.key]:.3f}" for t in tgts) + " |")
    return "\n".join(lines)
