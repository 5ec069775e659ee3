"""Do the findings generalise? The questions Q2-Q4 as predicates over per-run values.

* **Q2**, the rows' CL ranking on the held-out road matches the training road: Kendall's tau-b
  between the rows' mean CL on the training road and their mean ``heldout/`` CL, with a seeded
  bootstrap interval that resamples the runs within each row (:func:`rank_agreement`). The claim
  is ``tau > 0`` (the held-out road orders the rows more concordantly than discordantly), judged
  by the interval as a finding's clause is (:func:`mpcil.report.findings_stats.decide`).
* **Q3**, each verdict is the same under the second driver family: the findings evaluated on the
  runs of each driver family apart, and per finding whether the verdicts agree
  (:func:`agreement`).
* **Q4**, DAgger beats BC at equal labels: a finding like the others (:data:`Q4`), row 9 against
  the label-matched BC row 11, paired by seed.

A question whose runs are absent is :data:`NO_RUNS`, never a verdict and never an error of the
findings' report. Plain Python, no MLflow (:mod:`mpcil.findings` reads the runs); the readings
are argued in docs/findings.md.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mpcil.report.findings_rules import (
    CL,
    FAILS,
    HOLDS,
    UNDETERMINED,
    Finding,
    FindingResult,
    combine,
    gt,
    m,
)
from mpcil.report.findings_stats import Evidence, StatsConfig, bootstrap_interval, decide

__all__ = [
    "NO_RUNS",
    "MIN_ROWS",
    "Q2",
    "Q3",
    "Q4",
    "Question",
    "RankRow",
    "RankResult",
    "Agreement",
    "QuestionResult",
    "kendall_tau_b",
    "rank_agreement",
    "agreement",
    "compare_families",
]

NO_RUNS = "no runs"
"""A question none of whose runs are in the store (a status, not a verdict)."""

MIN_ROWS = 3
"""Fewest rows a ranking is read on: two rows make one pair, whose tau is +1 or -1 alone."""


@dataclass(frozen=True)
class Question:
    """A question of mpcil's beyond the paper: its key, title, claim and what it reads."""

    key: str
    title: str
    claim: str
    source: str


Q2 = Question(
    "Q2",
    "The rows' CL ranking on the held-out road matches the training road",
    "Ordered by their mean CL likelihood, the rows come in the same order on a road they were "
    "not trained on as on the training road: Kendall's tau between the two orders is above 0.",
    "mpcil's held-out road (eval_track); not a claim of the paper",
)
Q3 = Question(
    "Q3",
    "Each verdict is the same under the second driver family",
    "Every finding reaches the same verdict on the demonstrations of each driver family "
    "(demos.driver) as on the reference family's.",
    "mpcil's driver families (demos.driver); not a claim of the paper",
)
Q4 = Finding(
    "Q4",
    "DAgger beats BC at equal labels (beyond the paper)",
    "The NN trained by DAgger has a higher CL likelihood than the NN trained by BC on as many "
    "human labels (more synthetic laps), so Q1 is not a matter of data volume.",
    "mpcil's rows 9 and 11; not a claim of the paper",
    (gt(m("9", CL), m("11", CL)),),
)
"""Q4 as a finding: read by :func:`mpcil.report.findings_rules.evaluate` like F1-F7."""


# --------------------------------------------------------------------------- Q2
def kendall_tau_b(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Kendall's tau-b of ``x`` and ``y`` along the last axis (leading axes: a batch).

    ``sum_{i<j} sgn(x_i - x_j) sgn(y_i - y_j) / sqrt(n_x n_y)``, ``n_x`` the pairs not tied in
    ``x`` (Kendall 1945; the variant and the value of :func:`scipy.stats.kendalltau`, which
    takes ~0.6 ms a call against microseconds here for a whole batch of resamples).

    Args:
        x: values, shape ``(..., n)``.
        y: values, the same shape.

    Returns:
        tau-b, shape ``(...)``; NaN where every value of ``x`` or of ``y`` is tied.
    """
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    i, j = np.triu_indices(x.shape[-1], k=1)
    sx = np.sign(x[..., i] - x[..., j])
    sy = np.sign(y[..., i] - y[..., j])
    den = np.sqrt(np.sum(sx * sx, axis=-1) * np.sum(sy * sy, axis=-1))
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(den > 0, np.sum(sx * sy, axis=-1) / np.where(den > 0, den, 1.0), np.nan)


@dataclass
class RankRow:
    """One row of a ranking: its runs and its mean on each road."""

    row: str
    n: int
    train: float
    heldout: float


@dataclass
class RankResult:
    """Q2 on one metric: ``tau(metric, heldout/metric) > 0`` and its evidence.

    ``evidence.effect`` is tau of the rows' means, ``low``/``high`` its interval, ``n`` the
    runs read; ``concordant``/``discordant`` count the row pairs the two roads order alike or
    not (ties in neither).
    """

    metric: str
    heldout_metric: str
    verdict: str
    why: str
    rows: list[RankRow] = field(default_factory=list)
    evidence: Evidence = field(default_factory=lambda: Evidence(0))
    concordant: int = 0
    discordant: int = 0

    @property
    def clause(self) -> str:
        """The claim tested, as text: ``kendall_tau(<metric>, <heldout metric>) > 0``."""
        return f"kendall_tau({self.metric}, {self.heldout_metric}) > 0"

    def as_dict(self) -> dict[str, Any]:
        """The ranking's result as JSON-ready values (an entry of Q2's ``ranks``).

        Returns:
            Its clause, metrics, verdict and reason, each row's means, the tau with its interval
            and the concordant and discordant pair counts.
        """
        return {
            "clause": self.clause,
            "metric": self.metric,
            "heldout_metric": self.heldout_metric,
            "verdict": self.verdict,
            "why": self.why,
            **self.evidence.as_dict(),
            "concordant": self.concordant,
            "discordant": self.discordant,
            "rows": [vars(r) for r in self.rows],
        }


def rank_agreement(
    pairs: Mapping[str, Sequence[tuple[float, float]]],
    metric: str,
    heldout_metric: str,
    stats: StatsConfig | None = None,
) -> RankResult:
    """Q2 on one metric: do the rows' means on the two roads rank the rows alike?

    Args:
        pairs: row -> one ``(training-road value, held-out value)`` per run (finite values).
        metric: the training-road metric's name; heldout_metric: the held-out one's.
        stats: the interval's method, resamples, level and seed; ``min_runs`` is the fewest runs
            a row needs (default :class:`StatsConfig`).

    Returns:
        The verdict of ``tau > 0`` by its interval (the runs of each row resampled within the
        row, each resample's rows' means ranked again); undetermined with the count when a row
        has fewer than ``min_runs`` runs or there are fewer than :data:`MIN_ROWS` rows;
        :data:`NO_RUNS` without rows.
    """
    stats = stats or StatsConfig()
    rows = [r for r in pairs if len(pairs[r])]
    data = [np.asarray(pairs[r], dtype=float).reshape(-1, 2) for r in rows]
    table = [
        RankRow(r, len(d), float(d[:, 0].mean()), float(d[:, 1].mean())) for r, d in zip(rows, data)
    ]
    res = RankResult(metric, heldout_metric, UNDETERMINED, "", table)
    n = sum(len(d) for d in data)
    res.evidence = Evidence(n)
    if not rows:
        res.verdict, res.why = NO_RUNS, f"no run has both {metric} and {heldout_metric}"
        return res
    x = np.array([t.train for t in table])
    y = np.array([t.heldout for t in table])
    tau = float(kendall_tau_b(x, y))
    i, j = np.triu_indices(len(rows), k=1)
    prod = np.sign(x[i] - x[j]) * np.sign(y[i] - y[j])
    res.concordant, res.discordant = int(np.sum(prod > 0)), int(np.sum(prod < 0))
    res.evidence.effect = None if np.isnan(tau) else tau
    few = [f"{t.row}: {t.n} run(s)" for t in table if t.n < stats.min_runs]
    if few:
        res.why = f"{'; '.join(few)}, at least {stats.min_runs} needed per row"
        return res
    if len(rows) < MIN_ROWS:
        res.why = f"{len(rows)} row(s), at least {MIN_ROWS} needed for a ranking"
        return res
    if np.isnan(tau):
        res.why = "tau undefined: every row has the same mean on a road"
        return res

    def statistic(*idx: np.ndarray, axis: int = -1) -> np.ndarray:
        means = [d[np.asarray(k, dtype=int)].mean(axis=-2) for d, k in zip(data, idx)]
        both = np.stack(np.broadcast_arrays(*means), axis=-2)  # (..., rows, 2)
        return kendall_tau_b(both[..., 0], both[..., 1])

    samples = [np.arange(len(d), dtype=float) for d in data]
    ev = res.evidence
    ev.low, ev.high, ev.method = bootstrap_interval(samples, statistic, stats)
    res.verdict, res.why = decide(ev.low, ev.high, ">", stats)
    return res


# --------------------------------------------------------------------------- Q3
@dataclass
class Agreement:
    """One finding under every driver family: its verdicts and whether they agree.

    ``verdict``: holds when every family reaches the same decided verdict (both hold or both
    fail), fails when decided verdicts differ, undetermined when a family's is undetermined.
    """

    finding: Finding
    families: list[str]
    results: dict[str, FindingResult]
    verdict: str
    why: str
    score: dict[str, FindingResult | None] = field(default_factory=dict)
    score_verdict: str | None = None

    def as_dict(self) -> dict[str, Any]:
        """The agreement as JSON-ready values (an entry of Q3's ``agreements``).

        Returns:
            The finding's key and title, the agreement's verdict and reason, and each family's
            verdict on the finding (and on its second column).
        """
        return {
            "key": self.finding.key,
            "title": self.finding.title,
            "verdict": self.verdict,
            "why": self.why,
            "verdicts": {f: self.results[f].verdict for f in self.families},
            "score_verdict": self.score_verdict,
            "score_verdicts": {
                f: (None if r is None else r.verdict) for f, r in self.score.items()
            },
            "clauses": [
                {
                    "clause": c.clause,
                    "by_driver": {
                        f: {"verdict": fc.verdict, **fc.evidence.as_dict()}
                        for f in self.families
                        for fc in [self.results[f].clauses[i]]
                    },
                }
                for i, c in enumerate(self.results[self.families[0]].clauses)
            ],
        }


def agreement(verdicts: Mapping[str, str]) -> tuple[str, str]:
    """Whether the verdicts of one finding under each family (in order) agree.

    Args:
        verdicts: family -> the finding's verdict on that family's runs.

    Returns:
        ``(verdict, why)``: holds when all are the same decided verdict, fails when decided
        verdicts differ, else undetermined.
    """
    undecided = [f for f, v in verdicts.items() if v not in (HOLDS, FAILS)]
    said = ", ".join(f"{v} under demos.driver={f}" for f, v in verdicts.items())
    if undecided:
        return UNDETERMINED, said
    if len(set(verdicts.values())) == 1:
        return HOLDS, said
    return FAILS, said


def compare_families(
    results: Mapping[str, Sequence[FindingResult]],
    score: Mapping[str, Sequence[FindingResult | None]] | None = None,
) -> list[Agreement]:
    """Per finding, its verdicts under each driver family and their agreement.

    Args:
        results: family -> the findings' results on that family's runs (the same findings in
            the same order; the reference family first).
        score: family -> the second column's results (None where a finding has none).

    Returns:
        One :class:`Agreement` per finding.
    """
    families = list(results)
    out = []
    for i, first in enumerate(results[families[0]]):
        per = {f: results[f][i] for f in families}
        verdict, why = agreement({f: r.verdict for f, r in per.items()})
        ag = Agreement(first.finding, families, per, verdict, why)
        if score is not None:
            ag.score = {f: score[f][i] if i < len(score[f]) else None for f in families}
            got = {f: r.verdict for f, r in ag.score.items() if r is not None}
            ag.score_verdict = agreement(got)[0] if len(got) == len(families) else None
        out.append(ag)
    return out


# --------------------------------------------------------------------------- results
@dataclass
class QuestionResult:
    """A question's verdict (or :data:`NO_RUNS`), why, and what it rests on.

    Attributes:
        key, title, claim, source: the question.
        verdict: holds, fails, undetermined or no runs.
        why: the reason, in one line.
        ranks: Q2: the ranking on CL, then on the second column's score.
        road: Q2: the roads read (training and held-out).
        agreements: Q3: one per finding.
        families: Q3: the driver families read, the reference first, with their run counts.
        finding: Q4: the finding's result; score: its second column.
    """

    key: str
    title: str
    claim: str
    source: str
    verdict: str
    why: str
    ranks: list[RankResult] = field(default_factory=list)
    road: str = ""
    agreements: list[Agreement] = field(default_factory=list)
    families: list[tuple[str, int]] = field(default_factory=list)
    finding: FindingResult | None = None
    score: FindingResult | None = None

    def as_dict(self) -> dict[str, Any]:
        """The question's result as JSON-ready values (an entry of findings.json's ``questions``).

        Returns:
            The question, its verdict and reason, and what only that question has: Q2 its road
            and rankings, Q3 its families and agreements, Q4 its finding's results.
        """
        out: dict[str, Any] = {
            "key": self.key,
            "title": self.title,
            "claim": self.claim,
            "source": self.source,
            "verdict": self.verdict,
            "why": self.why,
        }
        if self.key == "Q2":
            out["road"] = self.road
            out["ranks"] = [r.as_dict() for r in self.ranks]
        if self.key == "Q3":
            out["families"] = [{"driver": f, "runs": n} for f, n in self.families]
            out["agreements"] = [a.as_dict() for a in self.agreements]
        if self.key == "Q4":
            out["finding"] = None if self.finding is None else self.finding.as_dict()
            out["score_finding"] = None if self.score is None else self.score.as_dict()
        return out


def q3_verdict(agreements: Sequence[Agreement]) -> tuple[str, str]:
    """Q3 over every finding: the three-valued conjunction of their agreements.

    Args:
        agreements: one per finding, each across the driver families read.

    Returns:
        The verdict (holds only when every agreement holds) and its reason: the disagreeing
        findings' reasons, joined, when it does not hold.
    """
    verdict = combine(a.verdict for a in agreements)
    if verdict == HOLDS:
        return verdict, "every finding reaches the same verdict under every family"
    return verdict, "; ".join(
        f"{a.finding.key}: {a.why}" for a in agreements if a.verdict == verdict
    )
