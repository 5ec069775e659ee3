"""A clause's verdict from the paired differences over runs: bootstrap interval and sign test.

A clause ``left op right`` is read on the differences ``d_i = left_i - right_i`` of the runs it
pairs (a constant ``right`` leaves the values themselves, minus the constant). Its evidence is

* the **effect**: the mean difference;
* its **interval**: a seeded bootstrap confidence interval of the mean
  (:func:`scipy.stats.bootstrap`; method, resamples, level and seed from :class:`StatsConfig`);
* an exact one-sided **sign test** (:func:`scipy.stats.binomtest`): ``k`` runs on the claimed
  side of ``n`` (ties dropped for ``<`` and ``>``; for ``==`` a tie is the claim), against
  one half.

The verdict reads the interval: **holds** when it lies on the claimed side (``d < 0`` for
``<``, ``d > 0`` for ``>``, the single point 0 for ``==``), **fails** when it lies on the other
side, **undetermined** otherwise, and always undetermined when there are fewer runs than
:attr:`StatsConfig.min_runs`, the fewest with which an exact sign test of the interval's
one-sided level could reject at all. docs/findings.md argues each choice.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any, Literal, cast

import numpy as np
from scipy import stats

__all__ = [
    "HOLDS",
    "FAILS",
    "UNDETERMINED",
    "INTERVALS",
    "DIRECTIONS",
    "MIN_RESAMPLES",
    "StatsConfig",
    "Evidence",
    "judge",
    "decide",
    "bootstrap_interval",
]

HOLDS, FAILS, UNDETERMINED = "holds", "fails", "undetermined"

INTERVALS = {"bca": "BCa", "percentile": "percentile", "basic": "basic"}
"""``findings.interval`` values -> :func:`scipy.stats.bootstrap` methods."""
DIRECTIONS = ("minimize", "maximize")
MIN_RESAMPLES = 100
"""Fewest bootstrap resamples accepted: below it the interval's ends are a handful of draws."""


@dataclass(frozen=True)
class StatsConfig:
    """The findings app's statistics (the ``findings`` node of conf/config.yaml).

    Attributes:
        interval: bootstrap interval, a key of :data:`INTERVALS`.
        resamples: bootstrap resamples (>= :data:`MIN_RESAMPLES`).
        level: two-sided confidence level of the interval, in (0, 1).
        rng_seed: seed of the bootstrap's generator (the report is reproducible).
        score: metric of the second verdict column (a distributional score read where a
            clause reads ``cl_likelihood``).
        score_direction: ``minimize`` (lower is better, e.g. a distance) or ``maximize``.
    """

    interval: str = "bca"
    resamples: int = 9999
    level: float = 0.95
    rng_seed: int = 0
    score: str = "cl_w1"
    score_direction: str = "minimize"

    def __post_init__(self) -> None:
        problem = self.problem()
        if problem:
            raise ValueError(problem)

    def problem(self) -> str:
        """One line naming the first bad value and what is accepted ('' if none)."""
        level, resamples = self.level, self.resamples
        if isinstance(level, bool) or not isinstance(level, (int, float)):
            return f"findings.level={level!r}: accepted: a confidence level in (0, 1), e.g. 0.95"
        if not (math.isfinite(level) and 0.0 < level < 1.0):
            return f"findings.level={level!r}: accepted: a confidence level in (0, 1), e.g. 0.95"
        if isinstance(resamples, bool) or not isinstance(resamples, int):
            return f"findings.resamples={resamples!r}: accepted: an integer >= {MIN_RESAMPLES}"
        if resamples < MIN_RESAMPLES:
            return f"findings.resamples={resamples}: accepted: an integer >= {MIN_RESAMPLES}"
        if self.interval not in INTERVALS:
            return f"findings.interval={self.interval!r}: accepted: {', '.join(INTERVALS)}"
        if isinstance(self.rng_seed, bool) or not isinstance(self.rng_seed, int):
            return f"findings.rng_seed={self.rng_seed!r}: accepted: an integer"
        if self.rng_seed < 0:
            return f"findings.rng_seed={self.rng_seed}: accepted: an integer >= 0"
        if not isinstance(self.score, str) or not self.score:
            return f"findings.score={self.score!r}: accepted: a metric name, e.g. cl_w1"
        if self.score_direction not in DIRECTIONS:
            return (
                f"findings.score_direction={self.score_direction!r}: accepted: "
                f"{', '.join(DIRECTIONS)}"
            )
        return ""

    @classmethod
    def from_mapping(cls, node: Mapping[str, Any] | None) -> StatsConfig:
        """From a config node (unknown keys refused in one line).

        Raises:
            ValueError: a key that is not a field, or a value out of range.
        """
        node = dict(node or {})
        fields = list(cls.__dataclass_fields__)
        unknown = sorted(set(node) - set(fields))
        if unknown:
            raise ValueError(f"findings.{unknown[0]}: no such key; accepted: {', '.join(fields)}")
        return cls(**node)

    @property
    def alpha(self) -> float:
        """One-sided error of a decision by the interval: ``(1 - level) / 2``."""
        return (1.0 - self.level) / 2.0

    @property
    def min_runs(self) -> int:
        """Fewest runs with which the exact one-sided sign test can reach ``p <= alpha``
        (every run on one side: ``0.5 ** n``): 6 at level 0.95."""
        return max(1, math.ceil(math.log(self.alpha) / math.log(0.5) - 1e-12))

    def as_dict(self) -> dict[str, Any]:
        return {**asdict(self), "min_runs": self.min_runs}


@dataclass
class Evidence:
    """The numbers behind a clause's verdict (None where there are too few runs)."""

    n: int
    effect: float | None = None
    low: float | None = None
    high: float | None = None
    method: str = ""
    k: int = 0
    n_sign: int = 0
    p_sign: float | None = None

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


_SIDE = {"<": "below 0", ">": "above 0", "==": "exactly 0"}


def bootstrap_interval(
    samples: Sequence[np.ndarray], statistic: Callable[..., Any], cfg: StatsConfig
) -> tuple[float, float, str]:
    """(low, high, method used) of the seeded bootstrap interval of ``statistic``.

    Args:
        samples: one array per sample; each is resampled on its own (one sample: the
            differences of a clause; several: the runs of each row, resampled within rows).
        statistic: ``statistic(*samples, axis=-1)``, vectorised over leading batch axes
            (:func:`scipy.stats.bootstrap` with ``vectorized=True``).
        cfg: interval method, resamples, level and seed.

    Returns:
        The interval and the method; where the configured one is undefined (BCa on a
        degenerate or discrete statistic) the percentile interval, named so.
    """
    method = INTERVALS[cfg.interval]

    def run(how: str) -> tuple[float, float]:
        res = stats.bootstrap(
            tuple(samples),
            statistic,
            n_resamples=cfg.resamples,
            confidence_level=cfg.level,
            method=cast(Literal["percentile", "basic", "BCa"], how),
            vectorized=True,
            rng=np.random.default_rng(cfg.rng_seed),
        )
        return float(res.confidence_interval.low), float(res.confidence_interval.high)

    with warnings.catch_warnings():  # BCa's degenerate cases are handled below
        warnings.simplefilter("ignore")
        low, high = run(method)
        if not (math.isfinite(low) and math.isfinite(high)) and method != "percentile":
            low, high = run("percentile")
            method = f"percentile ({method} undefined)"
    return low, high, method


def _interval(d: np.ndarray, cfg: StatsConfig) -> tuple[float, float, str]:
    """(low, high, method used) of the bootstrap interval of the mean of ``d``."""
    if float(np.ptp(d)) == 0.0:  # every run the same: no resample can differ
        return float(d[0]), float(d[0]), "none (no spread)"
    return bootstrap_interval((d,), np.mean, cfg)


def _sign_test(d: np.ndarray, op: str) -> tuple[int, int, float | None]:
    """(runs on the claimed side, runs counted, one-sided exact p against one half)."""
    if op == "==":
        k, n = int(np.sum(d == 0)), len(d)
    else:
        k = int(np.sum(d < 0)) if op == "<" else int(np.sum(d > 0))
        n = int(np.sum(d != 0))
    if n == 0:
        return k, n, None
    return k, n, float(stats.binomtest(k, n, 0.5, alternative="greater").pvalue)


def judge(diffs: Sequence[float], op: str, cfg: StatsConfig) -> tuple[str, str, Evidence]:
    """The verdict of a clause from its paired differences.

    Args:
        diffs: ``left - right`` per run pair (finite values only).
        op: the clause's operator, ``<``, ``>`` or ``==`` (the claim is ``d op 0``).
        cfg: interval method, resamples, level and seed.

    Returns:
        ``(verdict, why, evidence)``.
    """
    d = np.asarray(diffs, dtype=float)
    n = len(d)
    ev = Evidence(n)
    if n == 0:
        return UNDETERMINED, "no runs", ev
    ev.effect = float(np.mean(d))
    ev.k, ev.n_sign, ev.p_sign = _sign_test(d, op)
    if n < cfg.min_runs:
        return UNDETERMINED, f"{n} run(s), at least {cfg.min_runs} needed", ev
    ev.low, ev.high, ev.method = _interval(d, cfg)
    verdict, why = decide(ev.low, ev.high, op, cfg)
    return verdict, why, ev


def decide(low: float, high: float, op: str, cfg: StatsConfig) -> tuple[str, str]:
    """The verdict of a claim ``x op 0`` from the interval ``[low, high]`` of ``x``.

    Args:
        low: the interval's lower end.
        high: its upper end.
        op: ``<``, ``>`` or ``==``.
        cfg: its level (named in the reason).

    Returns:
        ``(verdict, why)``: holds when the interval lies on the claimed side, fails when on the
        other, else undetermined.
    """
    lo, hi = low, high
    if op == "<":
        claimed, other = hi < 0, lo >= 0
    elif op == ">":
        claimed, other = lo > 0, hi <= 0
    else:
        claimed, other = lo == 0 == hi, lo > 0 or hi < 0
    where = f"{cfg.level:g} interval [{_g(lo)}, {_g(hi)}]"
    if claimed:
        return HOLDS, f"{where} {_SIDE[op]}"
    if other:
        return FAILS, f"{where} {'excludes 0' if op == '==' else 'on the other side of 0'}"
    return UNDETERMINED, f"{where} contains 0" if op != "==" else f"{where}: not only 0"


def _g(x: float) -> str:
    return f"{x:.3g}"
