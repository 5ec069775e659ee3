"""Table 1 and Figure 3 from the tracked runs, the paper's values beside ours (an app).

    python -m mpcil.table                                  # Markdown to stdout
    python -m mpcil.table --format latex --figure fig3.png
    python -m mpcil.table --where budget=paper --where plant=pacejka --rows row4_nnmpc_sl_rate
    python -m mpcil.table --track heldout                  # the rows on their held-out road

Reads the FINISHED row runs of an MLflow experiment. Per row and seed (training seed and
demonstration seed) the newest run counts;
with several seeds every number is the mean over seeds, and the spread over seeds is shown as
``± std`` (single-valued columns) or in brackets (columns that are themselves mean ± std, whose
second number is the spread within the lap). Runs of different budgets, plants or MPC backends
are never mixed, nor runs of different study conditions (param ``condition``; the baseline
is shown unless ``--where condition=NAME``): the table shows one such group and says on stderr
which, and how to pick another (``--where budget=paper --where plant=pacejka --where
backend=qp``). A sweep logs its
own Table 1, Figure 3 and the ceiling figure to its parent run when it ends
(:func:`log_to_parent`); ``--log``
also writes them to a report run (``mpcil.kind = report``). See docs/reproduce.md.

The app's pieces live in :mod:`mpcil.report`: the rows and run records
(:mod:`mpcil.report.table_rows`), which runs make a table and their statistics
(:mod:`mpcil.report.table_select`), the text formats (:mod:`mpcil.report.table_format`) and the
figures (:mod:`mpcil.report.table_figures`); this module reads the store, runs them and logs
the results, and re-exports their public names.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from mpcil.config.where import check_where
from mpcil.report.table_figures import figure3, figure_ceiling, figure_label
from mpcil.report.table_format import (
    ceiling_rows,
    format_table,
    html_table,
    to_frame,
    with_ceilings,
)
from mpcil.report.table_rows import (
    BASELINE,
    CEILING_ROWS,
    DRIVER_PARAM,
    FIGURE_ROWS,
    GROUP_KEYS,
    GROUPS,
    HUMAN_LABEL,
    METRICS,
    PRESET_ROWS,
    W1,
    RowStats,
    RunRecord,
    param_matches,
    record_of,
    run_label,
)
from mpcil.report.table_select import (
    HELDOUT,
    ROADS,
    aggregate,
    by_condition,
    by_driver,
    condition_of,
    group_text,
    groups,
    pick_condition,
    pick_driver,
    pick_group,
    pick_road,
)
from mpcil.tracking import (
    KIND_REPORT,
    KIND_ROW,
    TAG_KIND,
    Tracker,
    TrackingError,
    quiet_run_urls,
    with_retry,
)
from mpcil.tracking.store import open_store

__all__ = [
    "PRESET_ROWS",
    "METRICS",
    "RowStats",
    "collect",
    "aggregate",
    "to_frame",
    "format_table",
    "html_table",
    "figure3",
    "figure_label",
    "ceiling_rows",
    "figure_ceiling",
    "with_ceilings",
    "main",
    "run_label",
    "groups",
    "pick_group",
    "pick_road",
    "log_to_parent",
    # re-exported from mpcil.report.table_* for the callers of mpcil.table
    "BASELINE",
    "CEILING_ROWS",
    "FIGURE_ROWS",
    "GROUPS",
    "GROUP_KEYS",
    "HELDOUT",
    "HUMAN_LABEL",
    "ROADS",
    "W1",
    "RunRecord",
    "by_condition",
    "condition_of",
    "group_text",
    "param_matches",
    "parse_where",
    "pick_condition",
    "record_of",
]


def collect(tracker: Tracker, where: dict[str, str] | None = None) -> list[RunRecord]:
    """FINISHED row runs of the experiment whose params match ``where``.

    ``backend=X`` keeps the runs of backend X and the rows without an MPC (backend ``none``).

    Args:
        tracker: the experiment's tracker.
        where: param -> value filters (``--where``; None: all runs).

    Returns:
        The matching runs' records.

    Raises:
        ValueError: a filter names a param no run has, or the filters keep no run
            (:func:`mpcil.config.where.check_where`: one line naming what is accepted).
    """
    runs = tracker.search(f"tags.`{TAG_KIND}` = '{KIND_ROW}' and attributes.status = 'FINISHED'")
    records = [record_of(r) for r in runs]
    where = where or {}
    check_where(where, [r.params for r in records], param_matches)
    return [r for r in records if all(param_matches(r.params, k, v) for k, v in where.items())]


# --------------------------------------------------------------------------- app
def log_to_parent(tracker: Tracker, parent_run_id: str, run_ids: Sequence[str]) -> str:
    """Log a sweep's Table 1 and Figure 3 to its parent run.

    ``table1.html`` (the page the UI's artifact view shows whole: :func:`html_table`),
    ``table1.md``, ``table1.csv`` and ``table1.json`` (``mlflow.log_table``: the UI's artifact view
    shows it as a table) from the FINISHED runs ``run_ids``, and ``figure3.png`` if at least one of
    them is not the Human row. A sweep over several budgets, plants or backends gets one table per
    group, suffixed with the group.

    Args:
        tracker: the sweep's experiment.
        parent_run_id: the sweep's parent run.
        run_ids: the sweep's row runs.

    Returns:
        A line saying what was logged.
    """
    records = [record_of(with_retry(tracker.client.get_run, rid)) for rid in dict.fromkeys(run_ids)]
    found: dict[tuple[tuple[str, str], ...], list[RunRecord]] = {}
    conditions = by_condition(records)
    several_drivers = len(by_driver(records)) > 1
    for cond, recs_of in conditions.items():
        for driver, recs_by in by_driver(recs_of).items():
            for key, recs in groups(recs_by).items():
                labels = list(zip(GROUP_KEYS, key))
                if len(conditions) > 1:
                    labels.append(("condition", cond))
                if several_drivers:
                    labels.append((DRIVER_PARAM, driver))
                found[tuple(labels)] = recs
    run = tracker.open_run(parent_run_id)
    logged = []
    for group, recs in found.items():
        suffix = "" if len(found) == 1 else "_" + "_".join(v or "none" for _, v in group)
        stats = aggregate(recs)
        caption = " ".join(f"{k}={v or '?'}" for k, v in group)
        caption += f": {len(stats)} row(s) from {len(recs)} run(s)"
        run.log_text(html_table(stats, caption), f"table1{suffix}.html")
        run.log_text(format_table(stats, "markdown"), f"table1{suffix}.md")
        run.log_text(format_table(stats, "csv"), f"table1{suffix}.csv")
        with_retry(tracker.client.log_table, parent_run_id, to_frame(stats), f"table1{suffix}.json")
        logged.append(f"table1{suffix}.html/.md/.csv/.json ({len(stats)} rows)")
        if any(st.row != "human" for st in stats):
            import matplotlib.pyplot as plt

            fig = figure3(tracker, stats)
            run.log_figure(fig, f"figure3{suffix}.png")
            plt.close(fig)
            logged.append(f"figure3{suffix}.png")
            if any(ceiling_rows(st) for st in stats if st.params.get("policy") == "human"):
                fig = figure_ceiling(stats)
                run.log_figure(fig, f"ceiling{suffix}.png")
                plt.close(fig)
                logged.append(f"ceiling{suffix}.png")
    return "logged " + ", ".join(logged)


def _log_report(tracker: Tracker, texts: dict[str, str], figure_path: Path | None) -> str:
    found = tracker.search(f"tags.`{TAG_KIND}` = '{KIND_REPORT}'", max_results=1)
    if found:
        run = tracker.open_run(found[0].info.run_id)
        tracker.set_status(run.run_id, "RUNNING")
    else:
        run = tracker.start_run("table1", {TAG_KIND: KIND_REPORT})
    for name, text in texts.items():
        run.log_text(text, name)
    if figure_path is not None:
        run.log_file(figure_path)
    run.finish("FINISHED")
    return run.run_id


def parse_where(items: Sequence[str]) -> dict[str, str]:
    """``--where PARAM=VALUE`` items as a dict.

    Args:
        items: the ``--where`` values.

    Returns:
        ``{param: value}``, both stripped.

    Raises:
        ValueError: an item without ``=``.
    """
    out = {}
    for item in items:
        if "=" not in item:
            raise ValueError(f"--where {item!r}: expected PARAM=VALUE, e.g. budget=paper")
        k, v = item.split("=", 1)
        out[k.strip()] = v.strip()
    return out


def build_parser() -> argparse.ArgumentParser:
    """The command line of ``python -m mpcil.table`` (docs/tracking.md).

    Returns:
        The argument parser.
    """
    p = argparse.ArgumentParser(prog="python -m mpcil.table", description=__doc__.split("\n")[0])
    p.add_argument("--format", choices=("markdown", "latex", "csv", "html"), default="markdown")
    p.add_argument("--experiment", default="mpcil", help="MLflow experiment (default: mpcil)")
    p.add_argument(
        "--tracking-uri",
        default=None,
        help="MLflow URI (default: $MLFLOW_TRACKING_URI or sqlite:///mlflow.db)",
    )
    p.add_argument(
        "--rows",
        nargs="+",
        default=None,
        help="rows (run names) to include, in order (default: all found)",
    )
    p.add_argument(
        "--where",
        action="append",
        default=[],
        metavar="PARAM=VALUE",
        help="keep runs whose param matches, e.g. --where budget=paper (repeatable)",
    )
    p.add_argument(
        "--track",
        choices=ROADS,
        default="train",
        help="train: the metrics on the road each run was trained on (default); heldout: on its "
        "held-out road (metrics heldout/*, docs/track.md)",
    )
    p.add_argument("--figure", default=None, metavar="PATH", help="write Figure 3 (png/pdf/svg)")
    p.add_argument(
        "--figure-rows",
        nargs="+",
        default=None,
        help=f"rows of the figure (default: {', '.join(FIGURE_ROWS)})",
    )
    p.add_argument(
        "--ceiling-figure",
        default=None,
        metavar="PATH",
        help="write the rows' CL and W1 against the noise ceiling (png/pdf/svg)",
    )
    p.add_argument("--output", default=None, metavar="PATH", help="also write the table here")
    p.add_argument(
        "--log",
        action="store_true",
        help="also log the table (and figure) to a report run of the experiment",
    )
    p.add_argument(
        "--no-log",
        action="store_true",
        help="do not log anything (the default; kept for old scripts)",
    )
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Print Table 1 of a store's runs (and write or log its figures when asked).

    Args:
        argv: the arguments (default: ``sys.argv[1:]``).

    Returns:
        The exit status: 0, or 2 with one ``error:`` line on stderr (a bad option, a store
        fault, no such rows).
    """
    import os

    args = build_parser().parse_args(argv)
    os.environ.setdefault("MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR", "false")
    quiet_run_urls()
    try:
        tracker = open_store(args.tracking_uri, args.experiment)
        records = collect(tracker, parse_where(args.where))
        records, message = pick_road(records, args.track)
        if message:
            print(message, file=sys.stderr, flush=True)
        records, message = pick_condition(records)
        if message:
            print(message, file=sys.stderr, flush=True)
        records, message = pick_driver(records)
        if message:
            print(message, file=sys.stderr, flush=True)
        _, records, message = pick_group(records)
        if message:
            print(message, file=sys.stderr, flush=True)
        stats = aggregate(records, args.rows)
        text = format_table(stats, args.format)
        figure_path = None
        if args.figure:
            where = HELDOUT if args.track == "heldout" else ""
            fig = figure3(tracker, stats, args.figure_rows, artifacts=where)
            figure_path = Path(args.figure)
            figure_path.parent.mkdir(parents=True, exist_ok=True)
            fig.savefig(figure_path)
        if args.ceiling_figure:
            path = Path(args.ceiling_figure)
            path.parent.mkdir(parents=True, exist_ok=True)
            figure_ceiling(stats).savefig(path)
            print(f"ceiling figure written to {path}", file=sys.stderr)
        if args.output:
            Path(args.output).write_text(text)
        if args.log and not args.no_log:
            ext = {"markdown": "md", "latex": "tex", "csv": "csv", "html": "html"}[args.format]
            try:
                _log_report(tracker, {f"table1.{ext}": text}, figure_path)
            except Exception as exc:  # noqa: BLE001 - a read-only store still gets its table
                print(
                    f"mpcil.table: warning: the report run was not logged ({_short(exc)})",
                    file=sys.stderr,
                    flush=True,
                )
    except (ValueError, TrackingError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    sys.stdout.write(text)
    if figure_path is not None:
        print(f"figure written to {figure_path}", file=sys.stderr)
    return 0


def _short(exc: BaseException) -> str:
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text if len(text) < 300 else text[:300] + "..."


def cli() -> None:
    """Console-script entry point (``mpcil-table``)."""
    sys.exit(main())


if __name__ == "__main__":
    cli()
