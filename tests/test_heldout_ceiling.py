"""The Human (held-out) rows on the held-out road: the Human row with a noise ceiling scores it
there too (``heldout/ceiling/...``), and ``python -m mpcil.table --track heldout`` prints it."""

from __future__ import annotations

import math

from mpcil.config.build import build_row
from mpcil.config.preflight import compose_job

SHORT = ["curves=2", "length=450"]  # laps of 324 steps: a third of the paper road's cost


def test_the_human_row_scores_its_noise_ceiling_on_the_heldout_road_and_the_table_shows_it():
    from mpcil import table
    from mpcil.experiment import heldout
    from mpcil.experiment.pipeline import call_with, prepare

    cfg = compose_job(
        [
            "experiment=human",
            "budget=smoke",
            "budget.ceiling_laps=2",
            "budget.ceiling_drivers=1",
            "demos.n_laps=2",
            "track=generated",
            "track.seed=2",
            *(f"track.{o}" for o in SHORT),
            "track@eval_track=generated",
            *(f"eval_track.{o}" for o in SHORT),
            "progress=false",
        ]
    )
    row = build_row(cfg)
    assert row.ceiling == {"laps": 2, "drivers": 1} and row.heldout is not None
    prepared = prepare(row)
    policy = call_with(row.policy, track=prepared.track, demos=prepared.demos)
    held = heldout.evaluate(row, policy)
    got = held.metrics
    for s in ("same_driver", "population"):
        for key in ("cl_likelihood", "cl_w1", "off_road"):
            assert math.isfinite(got[f"heldout/ceiling/{s}_{key}"]), (s, key)
    assert got["heldout/ceiling/same_driver_laps"] == 2.0
    assert got["heldout/ceiling/population_laps"] == 2.0  # one other driver, demos.n_laps laps
    # the held-out human's unseen laps against its laps there: a CL of the same order as the
    # held-out human's own, and no lap of a human leaves the road
    assert got["heldout/ceiling/same_driver_off_road"] == 0.0
    assert 0 < got["heldout/ceiling/same_driver_cl_likelihood"] < 10 * got["heldout/cl_likelihood"]
    # the held-out Table 1 prints it as the Human (held-out) rows
    params = {k: str(v) for k, v in row.params.items()}
    rec = table.RunRecord("h", row.name, params, {"cl_likelihood": 1.0, **got}, 0)
    shown, _ = table.pick_road([rec], "heldout")
    text = table.format_table(table.aggregate(shown), "markdown")
    same = next(ln for ln in text.splitlines() if "held-out, same driver" in ln)
    assert f"{got['heldout/ceiling/same_driver_cl_likelihood']:.2f}" in same
    assert "held-out, population" in text
