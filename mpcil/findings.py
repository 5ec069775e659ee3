"""The paper's findings checked on the tracked runs: claim, numbers, verdict (an app).

    python -m mpcil.findings                              # after experiment=table1
    python -m mpcil.findings --by condition               # after experiment=sensitivity
    python -m mpcil.findings --sweep latest --format markdown
    python -m mpcil.findings --where budget=paper --min-seeds 1 --format json

Reads the FINISHED row runs of an MLflow experiment as :mod:`mpcil.table` does (``--where``
filters, never mixing budgets, plants or backends), keeps the newest run per row, training seed
and demonstration seed, and evaluates the predicates of :mod:`mpcil.report.findings_rules` seed by
seed. Runs carry a ``condition`` param (the sensitivity study's factor; ``baseline`` by default):
one condition is reported at a time, or all of them as a matrix with ``--by condition``. In a
condition, a row that has no run at all (the factor does not change it: e.g. ``sc_raw`` only
runs the SC rows) is read from ``condition=baseline``, and the report says so; a row with only
FAILED, KILLED or RUNNING runs is missing. A sweep logs its report to its parent run when it
ends (:func:`log_to_parent`); ``--sweep`` rereads one sweep's runs and logs there again.
See docs/findings.md.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mpcil import table
from mpcil.config.where import check_where
from mpcil.report.findings_rules import (
    FAILS,
    FINDINGS,
    HOLDS,
    UNDETERMINED,
    Finding,
    FindingResult,
    Observations,
    SeedKey,
    evaluate_all,
)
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
    "ConditionReport",
    "Report",
    "build_report",
    "format_report",
    "log_to_parent",
    "main",
    "observations",
    "seed_key",
]

FORMATS = ("text", "markdown", "json", "html")
REPORT_MD, REPORT_JSON, REPORT_HTML = "findings.md", "findings.json", "findings.html"


def seed_key(rec: table.RunRecord) -> SeedKey:
    """(training seed, demonstration seed) of a run (``file`` demonstrations: ``file``)."""
    return (str(rec.params.get("seed", "0")), str(rec.params.get("demos_seed", "0")))


def _seed_free(records: Sequence[table.RunRecord]) -> frozenset[str]:
    return frozenset(r.row for r in records if r.params.get("policy") == "human")


def observations(records: Sequence[table.RunRecord]) -> Observations:
    """The newest run per row and seed key, as metric values."""
    values: dict[str, dict[SeedKey, dict[str, float]]] = {}
    ids: dict[str, dict[SeedKey, str]] = {}
    for rec in sorted(records, key=lambda r: (r.start_time, r.end_time)):
        values.setdefault(rec.row, {})[seed_key(rec)] = dict(rec.metrics)
        ids.setdefault(rec.row, {})[seed_key(rec)] = rec.run_id
    return Observations(values, _seed_free(records) | {"human"}, ids)


@dataclass
class ConditionReport:
    """The findings of one condition, and where its rows came from."""

    condition: str
    group: str
    results: list[FindingResult]
    inherited: list[str] = field(default_factory=list)
    run_ids: list[str] = field(default_factory=list)
    n_runs: int = 0

    def as_dict(self) -> dict[str, Any]:
        return {
            "condition": self.condition,
            "group": self.group,
            "rows_from_baseline": self.inherited,
            "n_runs": self.n_runs,
            "run_ids": self.run_ids,
            "findings": [r.as_dict() for r in self.results],
        }


@dataclass
class Report:
    """Findings per condition (one entry unless ``--by condition``), and what was read."""

    conditions: list[ConditionReport]
    min_seeds: int
    messages: list[str] = field(default_factory=list)

    def as_dict(self) -> dict[str, Any]:
        return {
            "min_seeds": self.min_seeds,
            "conditions": [c.as_dict() for c in self.conditions],
            "messages": self.messages,
        }


def _condition_report(
    condition: str,
    records: Sequence[table.RunRecord],
    baseline: Sequence[table.RunRecord],
    attempted: dict[str, set[str]],
    findings: Sequence[Finding],
    min_seeds: int,
) -> tuple[ConditionReport, str]:
    key, mine, message = table.pick_group(records)
    group = table.group_text(key) if key is not None else ""
    inherited: list[str] = []
    use = list(mine)
    why: dict[str, str] = {}
    if condition != table.BASELINE and key is not None:
        have = {r.row for r in mine}
        tried = attempted.get(condition, set())
        same = [r for r in baseline if _group_key(r) == key or _backend_free(r, key)]
        for row in sorted({r.row for r in same} - have):
            if row in tried:  # the factor changes this row but its runs did not finish
                why[row] = f"no FINISHED run of {row} under condition={condition}"
                continue
            if factor_changes(row, condition):  # the factor changes this row: never run
                why[row] = f"{row} was not run under condition={condition}, whose factor changes it"
                continue
            inherited.append(row)
            use += [r for r in same if r.row == row]
    for row in attempted.get(condition, set()) - {r.row for r in use}:
        why.setdefault(row, f"no FINISHED run of {row} under condition={condition}")
    obs = observations(use)
    obs.missing_why.update(why)
    for row in inherited:
        obs.notes[row] = f"from condition={table.BASELINE}"
    results = evaluate_all(obs, findings, min_seeds)
    ids = sorted({r.run_id for r in use})
    report = ConditionReport(condition, group, results, inherited, ids, len(use))
    return report, message.replace("mpcil.table", f"mpcil.findings: condition={condition}")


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
    aside. A row it does not change may be read from the baseline; one it changes may not. False
    when either preset does not exist (a user's own condition: its rows are read as before).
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


def _group_key(rec: table.RunRecord) -> tuple[str, str, str]:
    return (
        rec.params.get("budget", ""),
        rec.params.get("plant", ""),
        rec.params.get("backend", "none") or "none",
    )


def _backend_free(rec: table.RunRecord, key: tuple[str, str, str]) -> bool:
    budget, plant, backend = _group_key(rec)
    return backend == "none" and (budget, plant) == key[:2]


def build_report(
    records: Sequence[table.RunRecord],
    attempted: dict[str, set[str]] | None = None,
    by_condition: bool = False,
    min_seeds: int = 3,
    findings: Sequence[Finding] = FINDINGS,
    condition: str | None = None,
) -> Report:
    """Evaluate ``findings`` on FINISHED ``records``.

    Args:
        records: FINISHED row runs (already filtered).
        attempted: per condition, the rows with any run at all (any status); a row absent
            here has no run under that condition and is read from the baseline.
        by_condition: one report per condition (else the baseline's, or the only one).
        min_seeds: seeds needed before a clause can hold or fail.
        condition: report this condition only (its missing rows still read from the baseline).
    """
    if min_seeds < 1:
        raise ValueError(f"min_seeds={min_seeds}: accepted: an integer >= 1")
    attempted = attempted or {}
    by: dict[str, list[table.RunRecord]] = {}
    for rec in records:
        by.setdefault(table.condition_of(rec), []).append(rec)
    if not by:
        raise ValueError("no FINISHED row runs match; run python -m mpcil.run -m experiment=table1")
    messages = []
    if condition is not None:
        if condition not in by:
            raise ValueError(
                f"condition={condition}: no FINISHED runs; conditions with runs: "
                f"{', '.join(sorted(by))}"
            )
        names = [condition]
    elif by_condition:
        names = ([table.BASELINE] if table.BASELINE in by else []) + sorted(
            set(by) - {table.BASELINE}
        )
    else:
        newest = max(by, key=lambda c: max(r.start_time for r in by[c]))
        names = [table.BASELINE if table.BASELINE in by else newest]
        if len(by) > 1:
            others = ", ".join(sorted(set(by) - set(names)))
            messages.append(
                f"mpcil.findings: condition={names[0]}; other conditions, not mixed in: "
                f"{others}. All of them: --by condition; one: --where condition=NAME"
            )
    baseline = by.get(table.BASELINE, [])
    out = []
    for name in names:
        rep, msg = _condition_report(name, by[name], baseline, attempted, findings, min_seeds)
        out.append(rep)
        if msg:
            messages.append(msg)
    return Report(out, min_seeds, messages)


# --------------------------------------------------------------------------- formatting
def _num(x: float) -> str:
    if not math.isfinite(x):
        return str(x)
    if x == int(x) and abs(x) < 1e6:
        return str(int(x))
    return f"{x:.3g}" if abs(x) < 100 else f"{x:.0f}"


def _numbers(c: Any, limit: int = 9) -> str:
    """``a op b`` per seed, e.g. ``0.11<0.89 (s0/d0)``; constants are shown once."""
    if not c.seeds:
        return ""
    const = c.constant
    parts = []
    for (s, d), a, b, t in list(zip(c.seeds, c.left, c.right, c.true))[:limit]:
        mark = "" if t else "✗"
        parts.append(f"{_num(a)}{'' if const else ' vs ' + _num(b)}{mark} ({s}/{d})")
    more = f", ... ({len(c.seeds) - limit} more)" if len(c.seeds) > limit else ""
    return ", ".join(parts) + more


def _text_condition(rep: ConditionReport) -> list[str]:
    head = f"condition={rep.condition}" + (f" ({rep.group})" if rep.group else "")
    lines = [head, "=" * len(head)]
    if rep.inherited:
        lines.append(f"rows from condition={table.BASELINE}: {', '.join(rep.inherited)}")
    for r in rep.results:
        f = r.finding
        lines += [
            "",
            f"{f.key} [{r.verdict}] {f.title}",
            f"  claim: {f.claim}",
            f"  source: {f.source}",
            f"  rows: {', '.join(f.rows())}; metrics: {', '.join(f.metrics())}",
        ]
        for c in r.clauses:
            lines.append(f"  - {c.clause}: {c.verdict} ({c.why})")
            if c.seeds:
                lines.append(f"      {_numbers(c)}")
        for c in r.diagnostics:
            lines.append(f"  diagnostic (not in the verdict): {c.clause}: {c.verdict} ({c.why})")
            if c.seeds:
                lines.append(f"      {_numbers(c)}")
        if r.verdict != HOLDS:
            lines.append(f"  why: {r.why}")
    return lines


def _md_condition(rep: ConditionReport) -> list[str]:
    lines = [f"## condition={rep.condition}", ""]
    if rep.group:
        lines += [f"Runs: {rep.group}, {rep.n_runs} run(s).", ""]
    if rep.inherited:
        lines += [f"Rows from condition={table.BASELINE}: {', '.join(rep.inherited)}.", ""]
    for r in rep.results:
        f = r.finding
        lines += [
            f"### {f.key}: {f.title} — **{r.verdict}**",
            "",
            f"{f.claim} ({f.source})",
            "",
            "| clause | verdict | seeds true | numbers (seed/demos seed) |",
            "|---|---|---|---|",
        ]
        for c in r.clauses:
            lines.append(f"| `{c.clause}` | {c.verdict} | {c.tally} | {_numbers(c) or c.why} |")
        for c in r.diagnostics:
            lines.append(
                f"| diagnostic `{c.clause}` | {c.verdict} (not in the verdict) | {c.tally} | "
                f"{_numbers(c) or c.why} |"
            )
        lines += ["", f"Verdict: **{r.verdict}** ({r.why}).", ""]
    return lines


def _cell(r: FindingResult) -> str:
    tallies = " ".join(c.tally for c in r.clauses)
    return f"{r.verdict} ({tallies})"


def matrix(report: Report, fmt: str = "markdown") -> str:
    """Finding x condition -> verdict, with each clause's ``seeds true / seeds`` in brackets."""
    names = [c.condition for c in report.conditions]
    rows = []
    for i, f in enumerate(report.conditions[0].results if report.conditions else []):
        rows.append(
            [f"{f.finding.key} {f.finding.title}"]
            + [_cell(c.results[i]) for c in report.conditions]
        )
    if fmt == "markdown":
        out = ["| finding | " + " | ".join(names) + " |", "|---|" + "---|" * len(names)]
        out += ["| " + " | ".join(r) + " |" for r in rows]
        return "\n".join(out) + "\n"
    width = [max(len(x) for x in col) for col in zip(["finding", *names], *rows)]
    out = ["  ".join(x.ljust(w) for x, w in zip(["finding", *names], width))]
    out += ["  ".join(x.ljust(w) for x, w in zip(r, width)) for r in rows]
    return "\n".join(out) + "\n"


def format_report(report: Report, fmt: str = "text") -> str:
    """The report as ``text``, ``markdown``, ``json`` or ``html`` (the Markdown report as a
    self-contained page, which MLflow's artifact view shows whole)."""
    if fmt == "json":
        return json.dumps(report.as_dict(), indent=1) + "\n"
    if fmt == "html":
        from mpcil.report import htmlpage

        return htmlpage.page("Findings", htmlpage.markdown(format_report(report, "markdown")))
    if fmt not in FORMATS:
        raise ValueError(f"unknown findings format {fmt!r}; accepted: {', '.join(FORMATS)}")
    lines: list[str] = []
    if fmt == "markdown":
        lines += ["# Findings", ""]
        lines += [
            f"Verdicts per seed (at least {report.min_seeds} seeds; `seeds true` = seeds in "
            "which a clause is true / seeds with every value). Generated by "
            "`python -m mpcil.findings`.",
            "",
        ]
    if len(report.conditions) > 1:
        if fmt == "markdown":
            lines += ["## Matrix", "", matrix(report, "markdown")]
        else:
            lines += ["findings x condition (verdict, seeds true per clause)", ""]
            lines += [matrix(report, "text")]
    for rep in report.conditions:
        lines += _md_condition(rep) if fmt == "markdown" else _text_condition(rep) + [""]
    return "\n".join(lines).rstrip("\n") + "\n"


# --------------------------------------------------------------------------- reading runs
def _row_runs(tracker: Tracker, finished: bool) -> list[Any]:
    status = " and attributes.status = 'FINISHED'" if finished else ""
    return tracker.search(f"tags.`{TAG_KIND}` = '{KIND_ROW}'{status}")


def find_sweep(tracker: Tracker, which: str) -> Any:
    """The parent run ``which``: a run id, ``latest``, or an experiment preset name (the
    newest sweep whose overrides contain ``experiment=<name>``)."""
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
    tracker: Tracker, parent_run_id: str, run_ids: Sequence[str], min_seeds: int = 3
) -> str:
    """Log the findings of a sweep's runs to its parent: ``findings.html``, ``findings.md`` and
    ``findings.json``.

    Several conditions give the matrix and every condition's report. Returns what was logged.
    """
    wanted = set(run_ids)
    runs = [with_retry(tracker.client.get_run, rid) for rid in dict.fromkeys(run_ids)]
    records = [table.record_of(r) for r in runs if r.info.status == "FINISHED"]
    attempted: dict[str, set[str]] = {}
    for r in runs:
        rec = table.record_of(r)
        attempted.setdefault(table.condition_of(rec), set()).add(rec.row)
    report = build_report(records, attempted, by_condition=True, min_seeds=min_seeds)
    data = report.as_dict()
    data["run_ids"] = sorted(wanted)
    run = tracker.open_run(parent_run_id)
    run.log_text(format_report(report, "html"), REPORT_HTML)
    run.log_text(format_report(report, "markdown"), REPORT_MD)
    run.log_text(json.dumps(data, indent=1) + "\n", REPORT_JSON)
    verdicts = [r.verdict for c in report.conditions for r in c.results]
    counts = ", ".join(f"{verdicts.count(v)} {v}" for v in (HOLDS, FAILS, UNDETERMINED))
    return f"logged {REPORT_HTML}/.md/.json ({len(report.conditions)} condition(s): {counts})"


# --------------------------------------------------------------------------- app
def build_parser() -> argparse.ArgumentParser:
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
    p.add_argument(
        "--min-seeds",
        type=int,
        default=3,
        help="seeds a clause needs before it holds or fails (default 3)",
    )
    p.add_argument("--output", default=None, metavar="PATH", help="also write the report here")
    p.add_argument("--no-log", action="store_true", help="with --sweep: do not log the report")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    quiet_run_urls()
    try:
        tracker = open_store(args.tracking_uri, args.experiment)
        if args.min_seeds < 1:
            raise ValueError(f"--min-seeds {args.min_seeds}: accepted: an integer >= 1")
        parent = find_sweep(tracker, args.sweep) if args.sweep else None
        ids = _sweep_run_ids(tracker, parent) if parent is not None else None
        where = table.parse_where(args.where)
        condition = where.pop("condition", None)  # the baseline is read too, for its rows
        records, attempted = read_runs(tracker, where, ids)
        report = build_report(
            records,
            attempted,
            by_condition=args.by == "condition",
            min_seeds=args.min_seeds,
            condition=condition,
        )
        for msg in report.messages:
            print(msg, file=sys.stderr, flush=True)
        text = format_report(report, args.format)
        if args.output:
            Path(args.output).write_text(text)
        if parent is not None and not args.no_log:
            logged_as = log_to_parent(
                tracker, parent.info.run_id, sorted(ids or ()), min_seeds=args.min_seeds
            )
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
