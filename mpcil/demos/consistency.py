"""Kinematic consistency of recorded laps: catches unit mistakes and swapped columns.

The Frenet kinematics of the model f (paper sec. 4.2, eq. 5 [eq:vehiclemodel];
:func:`mpcil.core.model.bicycle_ode`) tie the columns of a lap together, with ``v_y = v tan(beta)`` and ``v = 50 km/h``::

    sigma_dot = v (cos(phi) - tan(beta) sin(phi)) / (1 - kappa(sigma) d)
    d_dot     = v (sin(phi) + tan(beta) cos(phi))
    phi_dot   = r - kappa(sigma) sigma_dot
    a_y       = v (beta_dot + r)                  (the MPC model's definition)
    delta     ~ (L / v + m v (l_r / c_f - l_f / c_r) / L) r   (steady cornering, nominal car)

Each check measures one column's scale: the least-squares factor between the column and what
the other columns imply, on 1 s windows (increments of a signal against the integral of its
rate), which averages sensor noise instead of differentiating it. An honest file gives factors
near 1; a unit mistake gives its factor (57.3 for degrees, 1/9.81 for g, ~15 for a
steering-wheel angle, 1/1000 for km, -1 for a flipped sign). When a check fails,
:func:`diagnose` looks for the single correction (one column rescaled, all angles rescaled, or
two columns exchanged) under which every check passes. A channel that holds one value in
every row (:func:`constant_channel`: dead or constant) and one recorded late
(:func:`diagnose_lag`: its lag, by cross-correlation, against the channel it should follow)
are found too. docs/demos.md states the tolerances.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from itertools import combinations
from typing import Callable

import numpy as np

from mpcil.core.track import Track
from mpcil.core.vehicle import V_X, VehicleParams

WINDOW = 20  # samples (2 s at 10 Hz) over which increments are compared with integrals
MIN_SAMPLES = 100  # 10 s: shorter laps measure their factors too loosely and are not checked
DEG = 180.0 / np.pi
G = 9.81
WEAK = 0.01  # a factor below this: the column carries (almost) no signal

_P = VehicleParams()
_L = _P.lf + _P.lr
STEER_GAIN = _L / V_X + _P.mass * V_X * (_P.lr / _P.cf - _P.lf / _P.cr) / _L
"""Steady-state road-wheel angle per yaw rate of the nominal car at 50 km/h (s)."""
BETA_GAIN = (_P.lr - _P.mass * _P.lf * V_X**2 / (_P.cr * _L)) / V_X
"""Steady-state side-slip per yaw rate of the nominal car (s); stands in for a missing beta."""


@dataclass(frozen=True)
class Check:
    """One kinematic relation: which column's scale it measures and the accepted factors."""

    column: str
    relation: str
    low: float
    high: float
    needs: tuple[str, ...] = ()

    def accepts(self, factor: float) -> bool:
        return bool(np.isfinite(factor) and self.low <= factor <= self.high)


CHECKS = (
    Check(
        "sigma",
        "the arc-length rate is {f} the speed v (cos(phi) - tan(beta) sin(phi)) / "
        "(1 - kappa d) at v = 50 km/h",
        0.95,
        1.05,
    ),
    Check(
        "phi",
        "phi is {f} the heading error the lateral-deviation rate implies "
        "(d_dot = v (sin(phi) + tan(beta) cos(phi)))",
        0.8,
        1.25,
    ),
    Check(
        "yaw_rate",
        "the yaw rate is {f} the heading rate plus curvature times arc-length rate "
        "(r = phi_dot + kappa(sigma) sigma_dot)",
        0.8,
        1.25,
        ("yaw_rate",),
    ),
    Check(
        "a_y",
        "a_y is {f} speed times yaw rate plus side-slip rate (a_y = v (beta_dot + r))",
        0.8,
        1.25,
        ("a_y",),
    ),
    Check(
        "delta",
        "delta is {f} the road-wheel angle the yaw rate needs on the nominal car "
        f"(delta ~ {STEER_GAIN:.3f} s x r)",
        0.5,
        2.0,
    ),
)
CHECKS_BY_COLUMN = {c.column: c for c in CHECKS}
SIGNED = ("d", "phi", "delta", "beta", "yaw_rate", "a_y")
ANGLES = ("phi", "delta", "beta", "yaw_rate")


def _window_increment(x: np.ndarray) -> np.ndarray:
    return x[WINDOW:] - x[:-WINDOW]


def _window_integral(y: np.ndarray, t: np.ndarray) -> np.ndarray:
    c = np.concatenate([[0.0], np.cumsum(0.5 * (y[1:] + y[:-1]) * np.diff(t))])
    return c[WINDOW:] - c[:-WINDOW]


def _window_mean(y: np.ndarray) -> np.ndarray:
    c = np.concatenate([[0.0], np.cumsum(y)])
    return (c[WINDOW:] - c[:-WINDOW]) / WINDOW


def _despiked(x: np.ndarray) -> np.ndarray:
    """``x`` with isolated spikes (over 8 robust standard deviations from the running median of
    5 samples) replaced by that median: one bad sample must not pass for a unit mistake, while
    a rescaled column has no spikes and is left as it is."""
    if x.size < 5:
        return x
    padded = np.pad(x, 2, mode="edge")
    med = np.median(np.lib.stride_tricks.sliding_window_view(padded, 5), axis=1)
    res = x - med
    spread = 1.4826 * float(np.median(np.abs(res)))
    spikes = np.abs(res) > 8.0 * spread + 1e-12 * (1.0 + float(np.max(np.abs(x))))
    return np.where(spikes, med, x) if spikes.any() else x


def _slope(y: np.ndarray, x: np.ndarray) -> float:
    """Least-squares ``k`` in ``y ~ k x``, refitted once without the windows whose residual is
    over 4 robust standard deviations; NaN when ``x`` carries no signal."""
    keep = np.ones(x.size, bool)
    k = float("nan")
    for _ in range(2):
        xx = float(x[keep] @ x[keep])
        if not xx > 1e-18 * max(x.size, 1):
            return float("nan")
        k = float(x[keep] @ y[keep]) / xx
        res = np.abs(y - k * x)
        spread = 1.4826 * float(np.median(res))
        keep = res <= 4.0 * spread + 1e-15
        if keep.sum() < 0.5 * x.size:  # no clear majority: keep the plain fit
            break
    return k


def _scale(implied: np.ndarray, column: np.ndarray) -> float:
    """The column's scale ``k`` in ``column ~ k implied``, as ``1 / slope(implied on column)``;
    when the column itself carries no signal (dead, or scaled far below SI units, e.g. x1e-9)
    while the implied side does, the direct ``slope(column on implied)`` (near 0), so that such
    a column fails its check instead of leaving it out."""
    slope = _slope(implied, column)
    if np.isnan(slope):
        return _slope(column, implied)
    return 1.0 / slope if slope != 0 else float("nan")


def factors(lap: dict[str, np.ndarray], track: Track, skip: Sequence[str] = ()) -> dict[str, float]:
    """Measured factor (column / what the kinematics imply) of every applicable check.

    ``lap`` holds ``t, sigma, d, phi, delta`` and optionally ``beta, yaw_rate, a_y`` (SI units);
    a check whose column is absent or in ``skip`` (channels accepted as constant), or where
    neither side carries a signal, is left out, and a lap shorter than ``MIN_SAMPLES`` gives no
    factors.
    """
    if lap["t"].size < MIN_SAMPLES:
        return {}
    lap = {k: v if k == "t" else _despiked(v) for k, v in lap.items()}
    t, sigma, d, phi, delta = (lap[k] for k in ("t", "sigma", "d", "phi", "delta"))
    with np.errstate(all="ignore"):
        kappa = track.kappa(sigma)
        s_dot = np.gradient(sigma, t)
        r = lap["yaw_rate"] if "yaw_rate" in lap else np.gradient(phi, t) + kappa * s_dot
        beta = lap["beta"] if "beta" in lap else BETA_GAIN * r
        v = V_X
        out: dict[str, float] = {}
        rate = v * (np.cos(phi) - np.tan(beta) * np.sin(phi)) / (1.0 - kappa * d)
        travelled = _window_integral(rate, t).sum()
        out["sigma"] = _window_increment(sigma).sum() / travelled if travelled > 0 else np.nan
        # each factor is 1 / slope of (what the kinematics imply) on (the column's term): the
        # column's own integral or mean is the regressor, so noise in the implied side (from
        # differences of other columns) does not bias it
        # small-angle form of the d rate: d_dot ~ v (phi + beta)
        out["phi"] = _scale(
            _window_increment(d) - _window_integral(v * beta, t), _window_integral(v * phi, t)
        )
        if "yaw_rate" in lap:
            out["yaw_rate"] = _scale(
                _window_increment(phi) + _window_integral(kappa * s_dot, t),
                _window_integral(lap["yaw_rate"], t),
            )
        if "a_y" in lap:
            out["a_y"] = _scale(
                v * (_window_increment(beta) + _window_integral(r, t)),
                _window_integral(lap["a_y"], t),
            )
        out["delta"] = _scale(_window_mean(STEER_GAIN * r), _window_mean(delta))
    return {k: float(f) for k, f in out.items() if np.isfinite(f) and k not in skip}


def failures(
    lap: dict[str, np.ndarray], track: Track, skip: Sequence[str] = ()
) -> dict[str, float]:
    """The factors of ``lap`` that are outside their check's accepted range."""
    return {
        k: f for k, f in factors(lap, track, skip).items() if not CHECKS_BY_COLUMN[k].accepts(f)
    }


@dataclass(frozen=True)
class Correction:
    """A candidate explanation of a failed check: ``apply`` undoes the mistake."""

    columns: tuple[str, ...]
    mistake: str
    apply: Callable[[dict[str, np.ndarray]], dict[str, np.ndarray]]


def _scaled(columns: tuple[str, ...], by: float) -> Callable:
    def apply(lap: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        return {**lap, **{c: lap[c] * by for c in columns}}

    return apply


def _swapped(a: str, b: str) -> Callable:
    def apply(lap: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        return {**lap, a: lap[b], b: lap[a]}

    return apply


def corrections(present: tuple[str, ...], steering_ratio: float) -> list[Correction]:
    """Every single mistake mpcil can name, for the columns ``present``, likeliest first."""
    out: list[Correction] = []
    if "sigma" in present:
        out.append(
            Correction(
                ("sigma",), "arc length in km instead of m (x1/1000)", _scaled(("sigma",), 1000.0)
            )
        )
    if "a_y" in present:
        out.append(
            Correction(
                ("a_y",), f"an acceleration in g instead of m/s^2 (x1/{G})", _scaled(("a_y",), G)
            )
        )
    if "delta" in present:
        out.append(
            Correction(
                ("delta",),
                "a steering-wheel angle where the road-wheel angle "
                f"belongs (x steering ratio {steering_ratio:g})",
                _scaled(("delta",), 1.0 / steering_ratio),
            )
        )
    for c in ANGLES:
        if c in present:
            unit = (
                "a yaw rate in deg/s instead of rad/s"
                if c == "yaw_rate"
                else "an angle in degrees instead of radians"
            )
            out.append(Correction((c,), f"{unit} (x{DEG:.1f})", _scaled((c,), 1.0 / DEG)))
    angles = tuple(c for c in ANGLES if c in present)
    if len(angles) > 1:
        out.append(
            Correction(
                angles,
                f"every angle in degrees instead of radians (x{DEG:.1f})",
                _scaled(angles, 1.0 / DEG),
            )
        )
    if "delta" in present:
        out.append(
            Correction(
                ("delta",),
                "a steering-wheel angle in degrees where the "
                f"road-wheel angle in rad belongs (x{steering_ratio:g} x "
                f"{DEG:.1f})",
                _scaled(("delta",), 1.0 / (DEG * steering_ratio)),
            )
        )
    for c in SIGNED:
        if c in present:
            out.append(
                Correction(
                    (c,),
                    "the opposite sign convention (x-1; accepted: d and "
                    "angles positive to the left, counter-clockwise)",
                    _scaled((c,), -1.0),
                )
            )
    swappable = [c for c in SIGNED if c in present]
    for a, b in combinations(swappable, 2):
        out.append(Correction((a, b), f"columns '{a}' and '{b}' swapped", _swapped(a, b)))
    return out


@dataclass
class Inconsistency:
    """The first failed check of a file, and the correction that explains it (if one does)."""

    lap_index: int
    column: str  # the column the finding names (the corrected one when explained)
    check: str  # the check whose relation and factor the message quotes
    factor: float
    failed: dict[str, float]
    n_failed_laps: int
    correction: Correction | None

    def describe(self) -> tuple[str, str]:
        """``(problem, accepted)`` for a one-line error message."""
        check = CHECKS_BY_COLUMN[self.check]
        problem = check.relation.format(f=f"x{self.factor:.4g}")
        if self.correction is not None:
            problem += f"; likely {self.correction.mistake}"
        elif abs(self.factor) < WEAK:
            problem += (
                f"; '{self.check}' carries almost no signal: a dead channel or one scaled far "
                "below SI units"
            )
        else:
            problem += (
                "; no single unit mistake (degrees x57.3, g x1/9.81, steering-wheel angle "
                "x~15, km x1/1000, sign x-1) or column swap explains it: were the laps "
                "driven on this track, at 50 km/h?"
            )
        others = {k: v for k, v in self.failed.items() if k != self.check}
        if others:
            problem += " (also off: " + ", ".join(f"{k} x{v:.4g}" for k, v in others.items()) + ")"
        accepted = (
            f"SI units (m, rad, rad/s, m/s^2) at about 50 km/h, the factor of "
            f"'{self.check}' within {check.low:g}-{check.high:g} (or read with "
            "kinematics=False)"
        )
        return problem, accepted


def diagnose(
    laps: Sequence[dict[str, np.ndarray]],
    track: Track,
    steering_ratios: Sequence[float],
    skip: Sequence[str] = (),
) -> Inconsistency | None:
    """``None`` if every lap passes every check; else the first failure, explained if possible.

    ``skip``: columns accepted as constant, whose checks are left out."""
    failed = [(i, failures(lap, track, skip)) for i, lap in enumerate(laps)]
    failed = [(i, f) for i, f in failed if f]
    if not failed:
        return None
    first, off = failed[0]
    present = tuple(k for k in laps[first] if k != "t")
    found = None
    for corr in corrections(present, steering_ratios[first]):
        if all(not failures(corr.apply(laps[i]), track, skip) for i, _ in failed):
            found = corr
            break
    measured = factors(laps[first], track, skip)
    if found is None:
        column = check = next(iter(off))
    else:
        column = found.columns[0]
        # quote the corrected column's own check when it failed, else the first failed one
        check = next((c for c in found.columns if c in off), next(iter(off)))
    return Inconsistency(first, column, check, measured[check], off, len(failed), found)


# --- dead, constant and lagged channels ------------------------------------------------------

CHANNELS = SIGNED
"""The recorded channels that must vary over a file (every lap of a real drive steers, turns and
drifts in its lane); one that is truly constant is accepted by name (``demos.allow_constant``)."""


@dataclass(frozen=True)
class ChannelFinding:
    """A channel that is dead, constant or lagged, with the lap (index) whose rows are named."""

    column: str
    lap_index: int
    problem: str
    accepted: str
    n_laps: int = 1  # how many laps show it (the whole file for dead and constant channels)


def _allow_hint(column: str) -> str:
    return (
        f"(a channel that is truly constant: demos.allow_constant=[{column}], or check "
        f"--allow-constant {column})"
    )


def constant_channel(
    laps: Sequence[dict[str, np.ndarray]], allow: Sequence[str] = ()
) -> ChannelFinding | None:
    """The first channel of :data:`CHANNELS` present in ``laps`` that holds one value in every
    row of every lap (0: a dead channel), unless named in ``allow``; else ``None``."""
    for column in CHANNELS:
        if column in allow or not laps or column not in laps[0]:
            continue
        values = np.concatenate([np.asarray(lap[column], dtype=float) for lap in laps])
        if values.size == 0 or np.any(values != values[0]):
            continue
        value = float(values[0])
        what = "0 (a dead channel)" if value == 0 else f"{value:g} (a constant channel)"
        n = len(laps)
        problem = f"{column} is {what} in every row of {'the lap' if n == 1 else f'all {n} laps'}"
        if column in CHECKS_BY_COLUMN:
            problem += " (its kinematic factor: x0)" if value == 0 else ""
        accepted = f"a recorded '{column}' that varies over the laps {_allow_hint(column)}"
        return ChannelFinding(column, 0, problem, accepted, n)
    return None


MAX_LAG = 30  # samples (3 s) searched either way
LAG_STEP = 0.1  # s, the sampling step the lags are counted in


@dataclass(frozen=True)
class LagCheck:
    """One channel and the one it follows: their lag (s) by cross-correlation must lie in
    ``low``-``high`` (positive: ``column`` is behind)."""

    column: str
    reference: str
    relation: str
    low: float
    high: float
    needs: tuple[str, ...] = ()

    def accepts(self, lag: float) -> bool:
        return bool(self.low - 1e-9 <= lag <= self.high + 1e-9)


LAG_CHECKS = (
    LagCheck("d", "phi", "the lateral-deviation rate d_dot = v (phi + beta)", -0.3, 0.3),
    LagCheck(
        "phi",
        "yaw_rate",
        "the heading rate phi_dot = r - kappa(sigma) sigma_dot",
        -0.3,
        0.3,
        ("yaw_rate",),
    ),
    LagCheck(
        "a_y", "yaw_rate", "the lateral acceleration a_y = v (beta_dot + r)", -0.3, 0.3, ("a_y",)
    ),
    LagCheck(
        "delta",
        "yaw_rate",
        f"the steady-cornering steering delta ~ {STEER_GAIN:.3f} s x r (the yaw rate follows "
        "the steering)",
        -0.5,
        0.3,
    ),
)
"""Honest exports of bicycle, pacejka and commonroad: d, phi, a_y 0 s (+-0.1 s with twice a
careful recording's noise), delta -0.1 to -0.2 s (the car answers the steering)."""
LAG_CHECKS_BY_COLUMN = {c.column: c for c in LAG_CHECKS}


def _xcorr_lag(column: np.ndarray, reference: np.ndarray) -> float:
    """Lag (s) of ``column`` behind ``reference``: the shift of largest normalised
    cross-correlation within +-``MAX_LAG`` samples; NaN when either carries no signal."""
    a, b = column - column.mean(), reference - reference.mean()
    if not (a @ a > 1e-24 * a.size and b @ b > 1e-24 * b.size):
        return float("nan")
    best, best_k = -np.inf, 0
    for k in range(-MAX_LAG, MAX_LAG + 1):
        x, y = (a[k:], b[: a.size - k]) if k >= 0 else (a[:k], b[-k:])
        c = float(x @ y) / (float(np.linalg.norm(x) * np.linalg.norm(y)) + 1e-300)
        if c > best:
            best, best_k = c, k
    return best_k * LAG_STEP


def lags(lap: dict[str, np.ndarray], track: Track, skip: Sequence[str] = ()) -> dict[str, float]:
    """Measured lag (s, positive: behind) of every applicable :data:`LAG_CHECKS` column against
    what its reference implies, on the same 2 s windows as :func:`factors`; columns absent or in
    ``skip`` are left out, and a lap shorter than ``MIN_SAMPLES`` gives none."""
    if lap["t"].size < MIN_SAMPLES:
        return {}
    lap = {k: v if k == "t" else _despiked(v) for k, v in lap.items()}
    t, sigma, d, phi, delta = (lap[k] for k in ("t", "sigma", "d", "phi", "delta"))
    out: dict[str, float] = {}
    with np.errstate(all="ignore"):
        kappa = track.kappa(sigma)
        s_dot = np.gradient(sigma, t)
        r = lap["yaw_rate"] if "yaw_rate" in lap else np.gradient(phi, t) + kappa * s_dot
        beta = lap["beta"] if "beta" in lap else BETA_GAIN * r

        def integral(y: np.ndarray) -> np.ndarray:
            return _window_integral(y, t)

        out["d"] = _xcorr_lag(_window_increment(d), integral(V_X * (phi + beta)))
        if "yaw_rate" in lap:
            out["phi"] = _xcorr_lag(_window_increment(phi), integral(r - kappa * s_dot))
        if "a_y" in lap:
            out["a_y"] = _xcorr_lag(
                integral(lap["a_y"]), V_X * (_window_increment(beta) + integral(r))
            )
        out["delta"] = _xcorr_lag(_window_mean(delta), _window_mean(r))
    return {k: v for k, v in out.items() if np.isfinite(v) and k not in skip}


def lag_failures(
    lap: dict[str, np.ndarray], track: Track, skip: Sequence[str] = ()
) -> dict[str, float]:
    """The lags of ``lap`` outside their check's accepted range."""
    return {
        k: v for k, v in lags(lap, track, skip).items() if not LAG_CHECKS_BY_COLUMN[k].accepts(v)
    }


def _shifted(x: np.ndarray, samples: int) -> np.ndarray:
    """``x`` moved ``samples`` earlier (undoing a lag of that many samples), ends held."""
    if samples > 0:
        return np.concatenate([x[samples:], np.full(samples, x[-1])])
    if samples < 0:
        return np.concatenate([np.full(-samples, x[0]), x[:samples]])
    return x


def diagnose_lag(
    laps: Sequence[dict[str, np.ndarray]], track: Track, skip: Sequence[str] = ()
) -> ChannelFinding | None:
    """``None`` if every lap passes every lag check; else the first lagged channel: the one
    whose shift by a measured lag makes every lag check of the first failing lap pass (a lag in
    ``phi`` also shows as ``d`` ahead of it), else the failing check's own column."""
    failed = [(i, lag_failures(lap, track, skip)) for i, lap in enumerate(laps)]
    failed = [(i, f) for i, f in failed if f]
    if not failed:
        return None
    first, off = failed[0]
    lap = laps[first]
    column, lag = next(iter(off.items()))
    candidates = [c for c in (*off, *CHANNELS) if c in lap and c not in skip]
    amounts = sorted({abs(v) for v in off.values()})
    found = False
    for c in dict.fromkeys(candidates):
        for amount in amounts:
            for sign in (1, -1):
                shift = int(round(sign * amount / LAG_STEP))
                if not lag_failures({**lap, c: _shifted(lap[c], shift)}, track, skip):
                    column, lag, found = c, sign * amount, True
                    break
            if found:
                break
        if found:
            break
    check = LAG_CHECKS_BY_COLUMN.get(column) or LAG_CHECKS_BY_COLUMN[next(iter(off))]
    against = check.reference if check.column == column else check.column
    way = "behind" if lag > 0 else "ahead of"
    problem = (
        f"{column} is {abs(lag):.1f} s {way} {against} (by cross-correlation over "
        f"{check.relation}): a lagged channel"
    )
    accepted = (
        f"columns sampled at the same instants: the lag of '{check.column}' against "
        f"'{check.reference}' within {check.low:g} to {check.high:g} s (or read with "
        "kinematics=False)"
    )
    return ChannelFinding(column, first, problem, accepted, len(failed))
