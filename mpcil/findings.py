"""The paper's findings checked on the tracked runs: claim, numbers, verdict (an app).

    python -m mpcil.findings                              # after experiment=table1
    python -m mpcil.findings --by condition               # after experiment=sensitivity
    python -m mpcil.findings --sweep latest --format markdown
    python -m mpcil.findings --where budget=paper --format json --plots docs/findings
    python -m mpcil.findings --level 0.9 --resamples 1999 --interval percentile

Reads the FINISHED row runs of an MLflow experiment as :mod:`mpcil.table` does (``--where``
filters, never mixing budgets, plants or backends), keeps the newest run per row, training seed
and demonstration seed, reads them on one design (paired or crossed seeds,
:mod:`mpcil.report.findings_design`: the runs left out are named with why) and evaluates the
predicates of :mod:`mpcil.report.findings_rules` on the paired differences over runs (bootstrap
interval and sign test, :mod:`mpcil.report.findings_stats`; their settings are the ``findings`` node
of conf/config.yaml, overridden by the options). Every finding that reads the CL likelihood
is evaluated a second time on a distributional score (``findings.score``), and each row's
variance is split between the driver and the initialisation on a crossed design. Runs carry a ``condition`` param (the sensitivity study's factor; ``baseline`` by default):
one condition is reported at a time, or all of them as a matrix with ``--by condition``. In a
condition, a row that has no run at all (the factor does not change it: e.g. ``sc_raw`` only
runs the SC rows) is read from ``condition=baseline``, and the report says so; a row with only
FAILED, KILLED or RUNNING runs is missing. After the findings, each condition reports Q2-Q4
(:mod:`mpcil.report.findings_questions`): the rows' CL ranking on the held-out road against the
training road, each verdict per driver family (the param ``demos.driver``; the findings
themselves read the default family,
:data:`mpcil.report.table_rows.DEFAULT_DRIVER`), and DAgger against BC at equal
labels; a question without its runs is ``no runs``. A sweep logs its report to its parent run
when it ends (:func:`log_to_parent`); ``--sweep`` rereads one sweep's runs and logs there again.

The app's pieces live in :mod:`mpcil.report`: the runs as observations on one design
(:mod:`mpcil.report.findings_observations`), the report per condition with its inherited rows
(:mod:`mpcil.report.findings_report`) and its Q2-Q4 (:mod:`mpcil.report.findings_answers`), and
the formats (:mod:`mpcil.report.findings_format`, with one finding in
:mod:`mpcil.report.findings_format_finding` and Q2-Q4 in
:mod:`mpcil.report.findings_format_questions`); this module reads the store, composes the factor
presets (:func:`factor_changes`), runs them and logs the results, and re-exports their public
names.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from mpcil import table
from mpcil.config.where import check_where
from mpcil.report import findings_report
from mpcil.report.findings_answers import STUDY
from mpcil.report.findings_format import FORMATS, SPLIT_HEAD, SPLIT_TITLE, format_report, matrix
from mpcil.report.findings_format_finding import evidence_text
from mpcil.report.findings_observations import observations, seed_key
from mpcil.report.findings_report import ConditionReport, Report
from mpcil.report.findings_rules import FAILS, FINDINGS, HOLDS, UNDETERMINED, Finding
from mpcil.report.findings_stats import StatsConfig
from mpcil.tracking import (
    KIND_ROW,
    KIND_SWEEP,
    TAG_KIND,
    TAG_PARENT,
    Tracker,
    TrackingError,
    quiet_run_urls,
    with_retry,
)
from mpcil.tracking.store import open_store

__all__ = [
    "FORMATS",
    "SPLIT_HEAD",
    "SPLIT_TITLE",
    "STUDY",
    "ConditionReport",
    "Report",
    "build_report",
    "evidence_text",
    "factor_changes",
    "find_sweep",
    "format_report",
    "log_to_parent",
    "main",
    "matrix",
    "observations",
    "read_runs",
    "seed_key",
    "stats_defaults",
]

REPORT_MD, REPORT_JSON, REPORT_HTML = "findings.md", "findings.json", "findings.html"
PLOT_DIR = "findings"
"""Artifact directory of the forest plots in a sweep's parent run."""


def stats_defaults() -> StatsConfig:
    """The ``findings`` node of the packaged conf/config.yaml (the app's defaults).

    Returns:
        The statistics settings (interval method, resamples, level, rng seed, score) that
        :func:`build_report` uses when none are given.

    Raises:
        ValueError: a bad value or an unknown key in that node.
    """
    import yaml

    from mpcil.config.preflight import CONFIG_DIR

    node = yaml.safe_load((CONFIG_DIR / "config.yaml").read_text()).get("findings") or {}
    return StatsConfig.from_mapping(node)


_FACTOR_CHANGES: dict[tuple[str, str], bool] = {}
_BUDGET_OF_STAGE = {  # the budget fields a built-in stage reads (mpcil.algos.Budget)
    "bc": ("ol_",),
    "sl": ("ol_", "sl_"),
    "sc": ("sc_", "cl_", "max_cl_"),
    "dagger": ("dagger_", "ol_", "cl_"),
}


def _budget_used(cfg: dict[str, Any]) -> dict[str, Any]:
    """The budget fields the row's stages read (all of them for a stage mpcil does not know):
    a factor on the SC budget does not change a row without SC."""
    budget = dict(cfg.get("budget") or {})
    stages = list(((cfg.get("algo") or {}).get("stages") or {}))
    if any(st not in _BUDGET_OF_STAGE for st in stages):
        return budget
    prefixes = tuple(p for st in stages for p in _BUDGET_OF_STAGE[st])
    shared = ("val_windows", "max_ol_batches")
    return {
        k: v
        for k, v in budget.items()
        if k.startswith(prefixes) or (k in shared and any(st in ("bc", "sl") for st in stages))
    }


def factor_changes(row: str, condition: str) -> bool:
    """Does the factor preset ``sens/<condition>`` change the config of the row preset ``row``?

    Both are composed (``[row,sens/<condition>]`` against ``row``) and compared, ``condition``
    aside. A row it does not change may be read from the baseline; one it changes may not.

    Args:
        row: a row preset name under conf/experiment (a Table 1 row).
        condition: a factor preset name under conf/experiment/sens.

    Returns:
        True when the composed configs differ (the result is cached per pair); False when they
        are equal or when either preset does not exist (a user's own condition: its rows are
        read as before).
    """
    key = (row, condition)
    if key not in _FACTOR_CHANGES:
        from mpcil.config.build import _container
        from mpcil.config.preflight import CONFIG_DIR, compose_job

        exp = CONFIG_DIR / "experiment"
        if (
            not (exp / f"{row}.yaml").is_file()
            or not (exp / "sens" / f"{condition}.yaml").is_file()
        ):
            _FACTOR_CHANGES[key] = False
        else:
            sweep = "+experiment@_global_"
            base = _container(compose_job([f"{sweep}={row}"]))
            cfg = _container(compose_job([f"{sweep}=[{row},sens/{condition}]"]))
            for c in (base, cfg):
                c.pop("condition", None)
                c["budget"] = _budget_used(c)
            _FACTOR_CHANGES[key] = base != cfg
    return _FACTOR_CHANGES[key]


def build_report(
    records: Sequence[table.RunRecord],
    attempted: dict[str, set[str]] | None = None,
    by_condition: bool = False,
    stats: StatsConfig | None = None,
    findings: Sequence[Finding] = FINDINGS,
    condition: str | None = None,
) -> Report:
    """Evaluate ``findings`` on FINISHED ``records``, with the config's statistics and the
    factor presets (:func:`mpcil.report.findings_report.build_report`).

    Args:
        records: FINISHED row runs (already filtered).
        attempted: per condition, the rows with any run at all (any status); a row absent
            here has no run under that condition and is read from the baseline.
        by_condition: one report per condition (else the baseline's, or the only one).
        stats: interval method, resamples, level, seed and score (default
            :func:`stats_defaults`).
        findings: the findings to evaluate (default: the paper's, :data:`FINDINGS`).
        condition: report this condition only (its missing rows still read from the baseline).

    Returns:
        One :class:`ConditionReport` per condition read (or one in all), with the statistics
        used and the messages to print.
    """
    return findings_report.build_report(
        records,
        attempted or {},
        by_condition=by_condition,
        stats=stats or stats_defaults(),
        findings=findings,
        condition=condition,
        factor_changes=factor_changes,
    )


# --------------------------------------------------------------------------- reading runs
def _row_runs(tracker: Tracker, finished: bool) -> list[Any]:
    status = " and attributes.status = 'FINISHED'" if finished else ""
    return tracker.search(f"tags.`{TAG_KIND}` = '{KIND_ROW}'{status}")


def find_sweep(tracker: Tracker, which: str) -> Any:
    """The parent run ``which``: a run id, ``latest``, or an experiment preset name (the
    newest sweep whose overrides contain ``experiment=<name>``).

    Args:
        tracker: the open MLflow store of the experiment.
        which: ``latest``, a parent run id or an experiment preset name.

    Returns:
        The MLflow run of that sweep's parent.

    Raises:
        ValueError: the experiment has no sweep parent runs, or none matches ``which`` (the
            line lists up to ten that exist).
    """
    sweeps = tracker.search(f"tags.`{TAG_KIND}` = '{KIND_SWEEP}'")
    if not sweeps:
        raise ValueError("no sweep parent runs in this experiment; run python -m mpcil.run -m ...")
    if which == "latest":
        return sweeps[0]
    for r in sweeps:
        if r.info.run_id == which:
            return r
    named = [
        r
        for r in sweeps
        if f"experiment={which}" in r.data.tags.get("mpcil.sweep_overrides", "").split()
    ]
    if named:
        return named[0]
    listed = "; ".join(f"{r.info.run_id} ({r.info.run_name})" for r in sweeps[:10])
    raise ValueError(
        f"--sweep {which!r}: no such sweep; accepted: latest, an experiment name, or a parent "
        f"run id: {listed}"
    )


def _sweep_run_ids(tracker: Tracker, parent: Any) -> set[str]:
    """Runs of a sweep: its children, plus the runs it reused (listed in its findings.json)."""
    ids = {r.info.run_id for r in tracker.search(f"tags.`{TAG_PARENT}` = '{parent.info.run_id}'")}
    with tempfile.TemporaryDirectory() as tmp:
        try:
            path = with_retry(
                tracker.client.download_artifacts, parent.info.run_id, REPORT_JSON, tmp
            )
            ids |= set(json.loads(Path(path).read_text()).get("run_ids", []))
        except Exception:  # noqa: BLE001 - no report logged yet
            pass
    return ids


def read_runs(
    tracker: Tracker, where: dict[str, str] | None = None, run_ids: set[str] | None = None
) -> tuple[list[table.RunRecord], dict[str, set[str]]]:
    """FINISHED row runs matching ``where`` (and among ``run_ids``), and per condition the rows
    with any run at all.

    Args:
        tracker: the experiment's tracker.
        where: param -> value filters (``--where``, ``condition`` aside).
        run_ids: only these runs (one sweep's), or None for all.

    Returns:
        ``(records, attempted)``: the FINISHED runs' records, and per condition the rows with
        any run.

    Raises:
        ValueError: a filter names a param no run has, or the filters keep no FINISHED run
            (:func:`mpcil.config.where.check_where`).
    """
    finished: list[table.RunRecord] = []
    attempted: dict[str, set[str]] = {}
    runs = [
        r for r in _row_runs(tracker, finished=False) if run_ids is None or r.info.run_id in run_ids
    ]
    done = [dict(r.data.params) for r in runs if r.info.status == "FINISHED"]
    check_where(where or {}, done, table.param_matches)
    for r in runs:
        params = dict(r.data.params)
        if where and not all(table.param_matches(params, k, v) for k, v in where.items()):
            continue
        rec = table.record_of(r)
        attempted.setdefault(table.condition_of(rec), set()).add(rec.row)
        if r.info.status == "FINISHED":
            finished.append(rec)
    return finished, attempted


def log_to_parent(
    tracker: Tracker,
    parent_run_id: str,
    run_ids: Sequence[str],
    stats: StatsConfig | Mapping[str, Any] | None = None,
) -> str:
    """Log the findings of a sweep's runs to its parent: ``findings.html``, ``findings.md``,
    ``findings.json`` and one forest plot per finding, ``findings/forest_<key>.png``.

    Args:
        tracker: the experiment's tracker.
        parent_run_id: the sweep's parent run.
        run_ids: the sweep's runs (any status).
        stats: the statistics' settings, or the sweep config's ``findings`` node
            (default: :func:`stats_defaults`).

    Returns:
        What was logged, in one line.
    """
    from mpcil.report.findings_plot import figures

    if stats is not None and not isinstance(stats, StatsConfig):
        stats = StatsConfig.from_mapping(stats)
    wanted = set(run_ids)
    runs = [with_retry(tracker.client.get_run, rid) for rid in dict.fromkeys(run_ids)]
    records = [table.record_of(r) for r in runs if r.info.status == "FINISHED"]
    attempted: dict[str, set[str]] = {}
    for r in runs:
        rec = table.record_of(r)
        attempted.setdefault(table.condition_of(rec), set()).add(rec.row)
    report = build_report(records, attempted, by_condition=True, stats=stats)
    data = report.as_dict()
    data["run_ids"] = sorted(wanted)
    run = tracker.open_run(parent_run_id)
    run.log_text(format_report(report, "html"), REPORT_HTML)
    run.log_text(format_report(report, "markdown"), REPORT_MD)
    run.log_text(json.dumps(data, indent=1) + "\n", REPORT_JSON)
    n_plots = 0
    for name, fig in figures(report):
        run.log_figure(fig, f"{PLOT_DIR}/{name}")
        n_plots += 1
    verdicts = [r.verdict for c in report.conditions for r in c.results]
    counts = ", ".join(f"{verdicts.count(v)} {v}" for v in (HOLDS, FAILS, UNDETERMINED))
    return (
        f"logged {REPORT_HTML}/.md/.json and {n_plots} forest plot(s) in {PLOT_DIR}/ "
        f"({len(report.conditions)} condition(s): {counts})"
    )


# --------------------------------------------------------------------------- app
def build_parser() -> argparse.ArgumentParser:
    """The command line of ``python -m mpcil.findings`` (format, store, sweep, filters, stats).

    Returns:
        The parser; its statistics options override the ``findings`` config node.
    """
    p = argparse.ArgumentParser(prog="python -m mpcil.findings", description=__doc__.split("\n")[0])
    p.add_argument("--format", choices=FORMATS, default="text")
    p.add_argument("--experiment", default="mpcil", help="MLflow experiment (default: mpcil)")
    p.add_argument(
        "--tracking-uri",
        default=None,
        help="MLflow URI (default: $MLFLOW_TRACKING_URI or sqlite:///mlflow.db)",
    )
    p.add_argument(
        "--where",
        action="append",
        default=[],
        metavar="PARAM=VALUE",
        help="keep runs whose param matches, e.g. --where budget=paper (repeatable)",
    )
    p.add_argument(
        "--sweep",
        "--experiment-parent",
        dest="sweep",
        default=None,
        metavar="RUN_ID|latest|EXPERIMENT",
        help="only the runs of one sweep (its parent run id, latest, or e.g. sensitivity); "
        "the report is logged to that parent run",
    )
    p.add_argument(
        "--by",
        choices=("condition",),
        default=None,
        help="one report per condition and the findings x condition matrix",
    )
    stats = p.add_argument_group(
        "statistics", "defaults: the findings node of conf/config.yaml (docs/findings.md)"
    )
    stats.add_argument(
        "--interval", default=None, help="bootstrap interval: bca, percentile or basic"
    )
    stats.add_argument("--resamples", type=int, default=None, help="bootstrap resamples (>= 100)")
    stats.add_argument("--level", type=float, default=None, help="confidence level, in (0, 1)")
    stats.add_argument("--rng-seed", type=int, default=None, help="seed of the bootstrap")
    stats.add_argument(
        "--score", default=None, metavar="METRIC", help="metric of the second verdict column"
    )
    stats.add_argument(
        "--score-direction", default=None, help="minimize (lower is better) or maximize"
    )
    p.add_argument(
        "--plots",
        default=None,
        metavar="DIR",
        help="also write one forest plot per finding here (forest_<key>.png)",
    )
    p.add_argument("--output", default=None, metavar="PATH", help="also write the report here")
    p.add_argument("--no-log", action="store_true", help="with --sweep: do not log the report")
    return p


_OPTION = {
    "interval": "--interval",
    "resamples": "--resamples",
    "level": "--level",
    "rng_seed": "--rng-seed",
    "score": "--score",
    "score_direction": "--score-direction",
}


def _stats_of(args: argparse.Namespace) -> StatsConfig:
    """The config's ``findings`` node with the options given on the command line.

    Raises:
        ValueError: one line naming the option (or config key) and what is accepted.
    """
    base = stats_defaults().as_dict()
    base.pop("min_runs")
    given = {k: getattr(args, k) for k in _OPTION if getattr(args, k) is not None}
    try:
        return StatsConfig(**{**base, **given})
    except ValueError as exc:
        msg = str(exc)
        for key, option in _OPTION.items():
            if key in given and msg.startswith(f"findings.{key}="):
                msg = option + " " + msg.split("=", 1)[1]
        raise ValueError(msg) from None


def main(argv: Sequence[str] | None = None) -> int:
    """Read the runs, evaluate the findings, print the report and log it to the sweep's parent.

    Args:
        argv: command-line arguments (default: ``sys.argv[1:]``).

    Returns:
        0 on success; 2 after printing one ``error:`` line for a bad option or an unreadable
        store.
    """
    args = build_parser().parse_args(argv)
    quiet_run_urls()
    try:
        stats = _stats_of(args)  # refused before the store is opened
        tracker = open_store(args.tracking_uri, args.experiment)
        parent = find_sweep(tracker, args.sweep) if args.sweep else None
        ids = _sweep_run_ids(tracker, parent) if parent is not None else None
        where = table.parse_where(args.where)
        condition = where.pop("condition", None)  # the baseline is read too, for its rows
        records, attempted = read_runs(tracker, where, ids)
        report = build_report(
            records,
            attempted,
            by_condition=args.by == "condition",
            stats=stats,
            condition=condition,
        )
        for msg in report.messages:
            print(msg, file=sys.stderr, flush=True)
        text = format_report(report, args.format)
        if args.output:
            Path(args.output).write_text(text)
        if args.plots:
            from mpcil.report.findings_plot import write_forest_plots

            paths = write_forest_plots(report, args.plots)
            print(f"mpcil.findings: {len(paths)} forest plot(s) in {args.plots}", file=sys.stderr)
        if parent is not None and not args.no_log:
            logged_as = log_to_parent(tracker, parent.info.run_id, sorted(ids or ()), stats)
            print(
                f"mpcil.findings: sweep parent run {parent.info.run_id}: {logged_as}",
                file=sys.stderr,
            )
    except (ValueError, TrackingError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    sys.stdout.write(text)
    return 0


def cli() -> None:
    """Console-script entry point (``mpcil-findings``)."""
    sys.exit(main())


if __name__ == "__main__":
    cli()
