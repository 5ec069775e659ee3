"""The figure of the driver families: lateral position over the paper road (docs/human.md).

    python -m mpcil.demos.figure --output docs/human_families.png [--seeds 0,1,2] [--n-laps 10]

One panel per driver family (:mod:`mpcil.human.families`), its calibrated drivers (one colour
per driver seed, the seed's laps thin, their mean thick) on ``Track.paper()`` with the default
plant, the lane lines dashed; the bottom panel is the road's curvature.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from typing import Any

import numpy as np


def plot_families(
    seeds: Sequence[int] = (0, 1, 2), n_laps: int = 10, plant_name: str = "pacejka"
) -> Any:
    """Lateral position ``d`` over ``sigma`` of each family's drivers on the paper road.

    Args:
        seeds: driver seeds (one colour each).
        n_laps: laps per driver.
        plant_name: the plant, with its default parameters (its calibrations are used).

    Returns:
        The matplotlib figure.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mpcil.core.track import Track
    from mpcil.demos.synthetic import generate
    from mpcil.human.families import FAMILIES

    track = Track.paper()
    fams = list(FAMILIES.values())
    fig, axes = plt.subplots(
        len(fams) + 1,
        1,
        figsize=(10, 2.6 * len(fams) + 1.6),
        sharex=True,
        gridspec_kw={"height_ratios": [3] * len(fams) + [1]},
    )
    colours = plt.get_cmap("tab10")
    half = track.lane_width / 2
    for ax, fam in zip(axes, fams):
        for i, seed in enumerate(seeds):
            demos = generate(
                track, plant_name, n_laps=n_laps, seed=seed, progress=False, driver=fam.name
            )
            grid = np.linspace(0.0, track.length, 1201)
            d = np.array([np.interp(grid, lap.sigma, lap.d) for lap in demos.laps])
            for row in d:
                ax.plot(grid, row, color=colours(i), lw=0.5, alpha=0.35)
            ax.plot(grid, d.mean(axis=0), color=colours(i), lw=1.8, label=f"driver seed {seed}")
        for y in (-half, half):
            ax.axhline(y, color="k", ls="--", lw=0.8)
        ax.axhline(0.0, color="0.6", lw=0.5)
        ax.set_ylabel("d (m)")
        ax.set_ylim(-half - 0.2, half + 0.2)
        ax.set_title(f"demos.driver={fam.name}: {fam.summary}", fontsize=9, loc="left")
        ax.legend(loc="upper right", fontsize=7, ncol=len(seeds))
    s = np.linspace(0.0, track.length, 2401)
    axes[-1].plot(s, 1e3 * track.kappa(s), color="k", lw=1.0)
    axes[-1].set_ylabel("kappa (1/km)")
    axes[-1].set_xlabel("sigma (m)")
    fig.suptitle(
        f"Lateral position on the paper road, {n_laps} laps per driver (thin) and their mean "
        "(thick); d > 0 is left",
        fontsize=10,
    )
    fig.tight_layout()
    return fig


def main(argv: list[str] | None = None) -> int:
    """``python -m mpcil.demos.figure``: write the figure (module docstring)."""
    ap = argparse.ArgumentParser(prog="python -m mpcil.demos.figure", description=__doc__)
    ap.add_argument("--output", default="docs/human_families.png", help="PNG file to write")
    ap.add_argument("--seeds", default="0,1,2", help="driver seeds, comma-separated")
    ap.add_argument("--n-laps", type=int, default=10, help="laps per driver")
    args = ap.parse_args(argv)
    try:
        seeds = [int(x) for x in args.seeds.split(",") if x.strip()]
    except ValueError:
        ap.error(f"--seeds {args.seeds!r}: accepted: integers separated by commas, e.g. 0,1,2")
    if not seeds or args.n_laps < 1:
        ap.error("--seeds needs at least one seed and --n-laps at least 1")
    fig = plot_families(seeds, args.n_laps)
    fig.savefig(args.output, dpi=110)
    print(f"wrote {args.output}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
