"""The paper's findings as predicates over per-run values (paper sec. 4.6, Table 1).

A finding is a claim (one sentence), the rows and metrics it reads, and clauses: comparisons
such as ``off_road[row1_nn_bc] > 0`` or ``cl_likelihood[row5] < cl_likelihood[row4]``. Each
clause is read on the paired differences over runs (runs paired by training seed and
demonstration seed; a clause against a constant reads the values themselves), never on the
mean alone: :func:`mpcil.report.findings_stats.judge` gives the effect, its bootstrap interval, the
sign test and the verdict:

* **holds**: the interval lies on the claimed side;
* **fails**: it lies on the other side;
* **undetermined**: a row or metric is missing, fewer runs than the test needs, or the
  interval contains the threshold.

A finding is the conjunction of its clauses in three-valued logic: fails if any clause fails,
else undetermined if any is, else holds. Plain Python, no MLflow (:mod:`mpcil.findings` reads
the runs). The reading of each claim is argued in docs/findings.md.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from mpcil.report.findings_stats import FAILS, HOLDS, UNDETERMINED, Evidence, StatsConfig, judge

__all__ = [
    "HOLDS",
    "FAILS",
    "UNDETERMINED",
    "SeedKey",
    "Observations",
    "Term",
    "Metric",
    "Const",
    "AbsDiff",
    "Clause",
    "ClauseResult",
    "Finding",
    "FindingResult",
    "FINDINGS",
    "ROW",
    "evaluate",
    "evaluate_all",
    "combine",
    "score_variant",
]

SeedKey = tuple[str, str]
"""(training seed, demonstration seed) of a run, as logged (params ``seed``, ``demos_seed``)."""

ROW = {
    "1": "row1_nn_bc",
    "2": "row2_mpc_bc",
    "3": "row3_nnmpc_sl",
    "4": "row4_nnmpc_sl_rate",
    "5": "row5_nnmpc_sl_rate_d9_72",
    "6": "row6_nnmpc_sl_bc_rate_d9_72",
    "7": "row7_nn_bc_sc",
    "8": "row8_nnmpc_sl_sc_rate_d9_72",
    "9": "row9_nn_dagger",
    "10": "row10_nnmpc_sc_rate_d9_72",
    "11": "row11_nn_bc_labels",
    "human": "human",
}
"""Short row keys -> experiment presets (rows 9-11 are mpcil's, beyond the paper's table)."""


@dataclass
class Observations:
    """Metric values of the runs of one condition: ``values[row][(seed, demos_seed)]``.

    Rows in ``seed_free`` (the Human row: the demonstrations' own laps, nothing trained) do
    not depend on the training seed: they are matched on the demonstration seed alone.
    ``notes[row]`` says where a row's runs came from (e.g. inherited from the baseline).
    """

    values: dict[str, dict[SeedKey, dict[str, float]]]
    seed_free: frozenset[str] = frozenset({"human"})
    run_ids: dict[str, dict[SeedKey, str]] = field(default_factory=dict)
    notes: dict[str, str] = field(default_factory=dict)
    missing_why: dict[str, str] = field(default_factory=dict)

    def has_row(self, row: str) -> bool:
        return bool(self.values.get(row))

    def keys_of(self, row: str) -> set[SeedKey]:
        return set(self.values.get(row, {}))

    def get(self, row: str, metric: str, key: SeedKey) -> float | None:
        """The value of ``metric`` of ``row`` in the run of ``key`` (None if absent)."""
        runs = self.values.get(row, {})
        run = runs.get(key)
        if run is None and row in self.seed_free:
            same_demos = [k for k in runs if k[1] == key[1]]
            run = runs[sorted(same_demos)[0]] if same_demos else None
        if run is None or metric not in run:
            return None
        return float(run[metric])


# --------------------------------------------------------------------------- terms
class Term:
    """A number read from the runs for one seed key."""

    def rows(self) -> set[str]:
        return set()

    def metrics(self) -> set[str]:
        return set()

    def value(self, obs: Observations, key: SeedKey) -> float | None:
        raise NotImplementedError

    def text(self) -> str:
        raise NotImplementedError


@dataclass(frozen=True)
class Metric(Term):
    """``metric[row]``: a row's logged metric."""

    row: str
    metric: str

    def rows(self) -> set[str]:
        return {self.row}

    def metrics(self) -> set[str]:
        return {self.metric}

    def value(self, obs: Observations, key: SeedKey) -> float | None:
        return obs.get(self.row, self.metric, key)

    def text(self) -> str:
        return f"{self.metric}[{self.row}]"


@dataclass(frozen=True)
class Const(Term):
    """A fixed threshold."""

    x: float

    def value(self, obs: Observations, key: SeedKey) -> float | None:
        return self.x

    def text(self) -> str:
        return f"{self.x:g}"


@dataclass(frozen=True)
class AbsDiff(Term):
    """``|a - b|``: e.g. the distance of a row's SRR to the human's."""

    a: Term
    b: Term

    def rows(self) -> set[str]:
        return self.a.rows() | self.b.rows()

    def metrics(self) -> set[str]:
        return self.a.metrics() | self.b.metrics()

    def value(self, obs: Observations, key: SeedKey) -> float | None:
        x, y = self.a.value(obs, key), self.b.value(obs, key)
        return None if x is None or y is None else abs(x - y)

    def text(self) -> str:
        return f"|{self.a.text()} - {self.b.text()}|"


def _term(x: Term | float) -> Term:
    return x if isinstance(x, Term) else Const(float(x))


_OPS: dict[str, Callable[[float, float], bool]] = {
    "<": lambda a, b: a < b,
    ">": lambda a, b: a > b,
    "==": lambda a, b: a == b,
}


# --------------------------------------------------------------------------- clauses
@dataclass(frozen=True)
class Clause:
    """``left op right`` for every seed key; ``op`` is one of ``<``, ``>``, ``==``."""

    left: Term
    op: str
    right: Term

    def __post_init__(self) -> None:
        if self.op not in _OPS:
            raise ValueError(f"clause operator {self.op!r}; accepted: {', '.join(_OPS)}")

    def rows(self) -> set[str]:
        return self.left.rows() | self.right.rows()

    def metrics(self) -> set[str]:
        return self.left.metrics() | self.right.metrics()

    def text(self) -> str:
        return f"{self.left.text()} {self.op} {self.right.text()}"


def lt(a: Term | float, b: Term | float) -> Clause:
    return Clause(_term(a), "<", _term(b))


def gt(a: Term | float, b: Term | float) -> Clause:
    return Clause(_term(a), ">", _term(b))


def eq(a: Term | float, b: Term | float) -> Clause:
    return Clause(_term(a), "==", _term(b))


def m(row: str, metric: str) -> Metric:
    """``metric`` of the row ``row`` (a key of :data:`ROW` or a preset name)."""
    return Metric(ROW.get(row, row), metric)


@dataclass
class ClauseResult:
    """A clause's verdict, why, the per-run numbers it used and its evidence."""

    clause: str
    verdict: str
    why: str
    seeds: list[SeedKey]
    left: list[float]
    right: list[float]
    true: list[bool]
    constant: bool = False
    evidence: Evidence = field(default_factory=lambda: Evidence(0))
    op: str = "<"

    @property
    def tally(self) -> str:
        return f"{sum(self.true)}/{len(self.true)}"

    @property
    def diffs(self) -> list[float]:
        """``left - right`` per run (the values minus the constant for a threshold)."""
        return [a - b for a, b in zip(self.left, self.right)]

    def as_dict(self) -> dict[str, Any]:
        return {
            "clause": self.clause,
            "verdict": self.verdict,
            "why": self.why,
            "op": self.op,
            **{k: v for k, v in self.evidence.as_dict().items()},
            "seeds": [f"{s}/{d}" for s, d in self.seeds],
            "left": self.left,
            "right": self.right,
            "true": self.true,
            "constant": self.constant,
        }


def _keys(clause: Clause, obs: Observations) -> set[SeedKey]:
    bound = [r for r in clause.rows() if r not in obs.seed_free]
    if bound:
        keys = set.intersection(*(obs.keys_of(r) for r in bound))
    else:
        keys = set.union(set(), *(obs.keys_of(r) for r in clause.rows()))
    for r in clause.rows() & obs.seed_free:
        demos = {k[1] for k in obs.keys_of(r)}
        keys = {k for k in keys if k[1] in demos}
    return keys


def _seed_order(key: SeedKey) -> tuple[int, str, int, str]:
    s, d = key
    return (len(s), s, len(d), d)


def evaluate_clause(
    clause: Clause, obs: Observations, stats: StatsConfig | None = None
) -> ClauseResult:
    """A clause's verdict over the run pairs where every term has a finite value.

    Args:
        clause: the comparison.
        obs: the runs' values.
        stats: interval method, resamples, level and seed (default :class:`StatsConfig`).

    Returns:
        The verdict, why, the numbers and the evidence (:func:`mpcil.report.findings_stats.judge`).
    """
    stats = stats or StatsConfig()
    const = isinstance(clause.right, Const)
    missing = sorted(r for r in clause.rows() if not obs.has_row(r))
    if missing:
        why = "; ".join(obs.missing_why.get(r, f"no FINISHED runs of {r}") for r in missing)
        return ClauseResult(clause.text(), UNDETERMINED, why, [], [], [], [], const, op=clause.op)
    seeds, left, right, true = [], [], [], []
    skipped = 0
    for key in sorted(_keys(clause, obs), key=_seed_order):
        a, b = clause.left.value(obs, key), clause.right.value(obs, key)
        if a is None or b is None or not (math.isfinite(a) and math.isfinite(b)):
            skipped += 1
            continue
        seeds.append(key)
        left.append(a)
        right.append(b)
        true.append(_OPS[clause.op](a, b))
    lacking = f"; {skipped} run(s) lack a value" if skipped else ""
    if not true:
        metrics = ", ".join(sorted(clause.metrics()))
        why = f"no run with finite values of {metrics} in every row{lacking}"
        return ClauseResult(clause.text(), UNDETERMINED, why, [], [], [], [], const, op=clause.op)
    verdict, why, evidence = judge([a - b for a, b in zip(left, right)], clause.op, stats)
    return ClauseResult(
        clause.text(),
        verdict,
        why + lacking,
        seeds,
        left,
        right,
        true,
        const,
        evidence,
        clause.op,
    )


def combine(verdicts: Iterable[str]) -> str:
    """Three-valued conjunction: fails if any fails, else undetermined if any is, else holds."""
    vs = list(verdicts)
    if FAILS in vs:
        return FAILS
    if UNDETERMINED in vs or not vs:
        return UNDETERMINED
    return HOLDS


# --------------------------------------------------------------------------- findings
@dataclass(frozen=True)
class Finding:
    """A claim of the paper (or a question of mpcil's), its source and its clauses."""

    key: str
    title: str
    claim: str
    source: str
    clauses: tuple[Clause, ...]
    diagnostics: tuple[Clause, ...] = ()
    """Clauses on ``diag/`` metrics that explain the verdict; printed, never part of it."""

    def rows(self) -> list[str]:
        found = set().union(*(c.rows() for c in self.clauses))
        order = list(ROW.values())
        return sorted(found, key=lambda r: (order.index(r) if r in order else len(order), r))

    def metrics(self) -> list[str]:
        return sorted(set().union(*(c.metrics() for c in self.clauses)))


@dataclass
class FindingResult:
    """A finding's verdict, why, and its clauses' results."""

    finding: Finding
    verdict: str
    why: str
    clauses: list[ClauseResult]
    diagnostics: list[ClauseResult] = field(default_factory=list)

    def as_dict(self) -> dict[str, Any]:
        f = self.finding
        return {
            "key": f.key,
            "title": f.title,
            "claim": f.claim,
            "source": f.source,
            "rows": f.rows(),
            "metrics": f.metrics(),
            "verdict": self.verdict,
            "why": self.why,
            "clauses": [c.as_dict() for c in self.clauses],
            "diagnostics": [c.as_dict() for c in self.diagnostics],
        }


def evaluate(
    finding: Finding, obs: Observations, stats: StatsConfig | None = None
) -> FindingResult:
    """The verdict of one finding on the runs ``obs`` (``stats``: :func:`evaluate_clause`)."""
    results = [evaluate_clause(c, obs, stats) for c in finding.clauses]
    verdict = combine(r.verdict for r in results)
    if verdict == HOLDS:
        why = "every clause's interval lies on its claimed side"
    else:
        why = "; ".join(f"{r.clause}: {r.why}" for r in results if r.verdict == verdict)
    diagnostics = [evaluate_clause(c, obs, stats) for c in finding.diagnostics]
    return FindingResult(finding, verdict, why, results, diagnostics)


def evaluate_all(
    obs: Observations,
    findings: Sequence[Finding] | None = None,
    stats: StatsConfig | None = None,
) -> list[FindingResult]:
    """Every finding of ``findings`` (default :data:`FINDINGS`) on ``obs``."""
    return [evaluate(f, obs, stats) for f in (FINDINGS if findings is None else findings)]


def _swap(term: Term, metric: str, score: str) -> Term:
    if isinstance(term, Metric) and term.metric == metric:
        return Metric(term.row, score)
    if isinstance(term, AbsDiff):
        return AbsDiff(_swap(term.a, metric, score), _swap(term.b, metric, score))
    return term


_FLIP = {"<": ">", ">": "<", "==": "=="}


def score_variant(
    finding: Finding, score: str, minimize: bool, metric: str = "cl_likelihood"
) -> Finding | None:
    """The finding with ``metric`` (higher is better) read as the score ``score``.

    Each clause on ``metric`` reads ``score`` instead, its comparison flipped when lower is
    better (``CL[a] > CL[b]`` becomes ``W1[a] < W1[b]``); the other clauses stay. None when
    no clause reads ``metric``. The claim itself is unchanged: this is its second column.
    """
    if not any(metric in c.metrics() for c in finding.clauses):
        return None
    clauses = []
    for c in finding.clauses:
        if metric in c.metrics():
            op = _FLIP[c.op] if minimize else c.op
            c = Clause(_swap(c.left, metric, score), op, _swap(c.right, metric, score))
        clauses.append(c)
    return Finding(finding.key, finding.title, finding.claim, finding.source, tuple(clauses))


CL, OFF, OL, JERK, SRR = "cl_likelihood", "off_road", "ol_error_mean", "lateral_jerk_mean", "srr"

FINDINGS: tuple[Finding, ...] = (
    Finding(
        "F1",
        "NN + BC suffers from covariate shift",
        "The NN trained by BC has the lowest open-loop error of the delta rows, yet in closed "
        "loop it drives off the lane, where MPC + BC, with a higher open-loop error, stays on "
        "it with a higher CL likelihood.",
        "sec. 4.6, Effect of the Differentiable MPC Policy; Table 1 rows 1-2",
        (
            gt(m("1", OFF), 0),
            lt(m("1", CL), m("2", CL)),
            lt(m("1", OL), m("2", OL)),
        ),
    ),
    Finding(
        "F2",
        "MPC + BC is stable and learns the right-hand offset",
        "MPC + BC never leaves the lane, and the preferred offset it learns (d_bar) and its "
        "closed-loop mean d are on the right of the centreline, like the human's.",
        "sec. 4.6, Effect of the Differentiable MPC Policy; Table 1 row 2",
        (
            eq(m("2", OFF), 0),
            lt(m("2", "learned/d_bar"), 0),
            lt(m("2", "lateral_deviation_mean"), 0),
        ),
    ),
    Finding(
        "F3",
        "NN-MPC + SL with the steering rate (30 m) is the best OL policy",
        "Steering rate as action (row 4) beats steering angle (row 3): higher CL likelihood, "
        "less lateral jerk, an SRR closer to the human's, no off-road step; its CL is the "
        "highest of rows 1-4 ('the best overall performance').",
        "sec. 4.6, Effect of the Hierarchical Decomposition; Table 1 rows 1-4",
        (
            gt(m("4", CL), m("3", CL)),
            lt(m("4", JERK), m("3", JERK)),
            lt(AbsDiff(m("4", SRR), m("human", SRR)), AbsDiff(m("3", SRR), m("human", SRR))),
            eq(m("4", OFF), 0),
            gt(m("4", CL), m("1", CL)),
            gt(m("4", CL), m("2", CL)),
        ),
    ),
    Finding(
        "F4",
        "A 9.72 m look-ahead causes causal confusion; SL + BC becomes unstable",
        "Shortening d_la from 30 m to 9.72 m lowers the CL likelihood of NN-MPC + SL, and "
        "adding BC at 9.72 m lowers it further and leaves the road.",
        "sec. 4.6, Effect of the Hierarchical Decomposition; Table 1 rows 4-6",
        (
            lt(m("5", CL), m("4", CL)),
            lt(m("6", CL), m("5", CL)),
            gt(m("6", OFF), 0),
        ),
        diagnostics=(
            # causal confusion: the 9.72 m setpoints follow the current pose more closely ...
            gt(m("5", "diag/sl_gain_d"), m("4", "diag/sl_gain_d")),
            # ... but an under-fitted network does worse than copying the pose
            lt(m("5", "diag/sl_r2_d"), m("5", "diag/sl_r2_d_copy")),
        ),
    ),
    Finding(
        "F5",
        "State cloning stabilises the NN and recovers NN-MPC at 9.72 m",
        "BC + SC keeps the NN on the road with a higher CL likelihood than BC alone, and "
        "SL + SC raises the CL likelihood of NN-MPC at 9.72 m over SL alone with no off-road "
        "step.",
        "sec. 4.6, Effect of the Closed-Loop State Cloning; Table 1 rows 1, 5, 7, 8",
        (
            eq(m("7", OFF), 0),
            gt(m("7", CL), m("1", CL)),
            gt(m("8", CL), m("5", CL)),
            eq(m("8", OFF), 0),
        ),
    ),
    Finding(
        "F6",
        "State cloning without an open-loop warm start fails",
        "NN-MPC at 9.72 m trained by SC alone from random NN parameters stays unstable (leaves "
        "the road) and does not reach the CL likelihood of SL + SC.",
        "sec. 4.6, last paragraph (no table row: mpcil's row 10)",
        (
            gt(m("10", OFF), 0),
            lt(m("10", CL), m("8", CL)),
        ),
    ),
    Finding(
        "F7",
        "NN-MPC + SC is more comfortable than NN + SC",
        "Compared with the NN trained by SC, NN-MPC + SC at 9.72 m has less lateral jerk and "
        "an SRR closer to the human's.",
        "sec. 4.6, Effect of the Closed-Loop State Cloning; Table 1 rows 7-8",
        (
            lt(m("8", JERK), m("7", JERK)),
            lt(AbsDiff(m("8", SRR), m("human", SRR)), AbsDiff(m("7", SRR), m("human", SRR))),
        ),
    ),
    Finding(
        "Q1",
        "DAgger cures NN + BC's covariate shift (beyond the paper)",
        "The NN trained by DAgger (the synthetic human relabels the states the policy visits) "
        "stays on the road with a higher CL likelihood than BC alone.",
        "mpcil's row 9; not a claim of the paper",
        (
            eq(m("9", OFF), 0),
            gt(m("9", CL), m("1", CL)),
        ),
    ),
)
"""The findings mpcil checks, in the paper's order (docs/findings.md argues each reading)."""


def by_key(findings: Iterable[Finding] = FINDINGS) -> Mapping[str, Finding]:
    return {f.key: f for f in findings}
