"""Kinematic consistency of recorded laps: catches unit mistakes and swapped columns.

The Frenet kinematics of the model f (paper sec. 4.2, eq. 5 [eq:vehiclemodel];
:func:`mpcil.model.bicycle_ode`) tie the columns of a lap together, with ``v_y = v tan(beta)`` and ``v = 50 km/h``::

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
two columns exchanged) under which every check passes. docs/demos.md states the tolerances.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from itertools import combinations
from typing import Callable

import numpy as np

from mpcil.track import Track
from mpcil.vehicle import V_X, VehicleParams

WINDOW = 20  # samples (2 s at 10 Hz) over which increments are compared with integrals
MIN_SAMPLES = 100  # 10 s: shorter laps measure their factors too loosely and are not checked
DEG = 180.0 / np.pi
G = 9.81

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
    """The column's scale ``k`` in ``column ~ k implied``, as ``1 / slope(implied on column)``."""
    slope = _slope(implied, column)
    return 1.0 / slope if slope != 0 else float("nan")


def factors(lap: dict[str, np.ndarray], track: Track) -> dict[str, float]:
    """Measured factor (column / what the kinematics imply) of every applicable check.

    ``lap`` holds ``t, sigma, d, phi, delta`` and optionally ``beta, yaw_rate, a_y`` (SI units);
    a check whose column is absent, or whose signal is too weak to measure, is left out, and a
    lap shorter than ``MIN_SAMPLES`` gives no factors.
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
    return {k: float(f) for k, f in out.items() if np.isfinite(f)}


def failures(lap: dict[str, np.ndarray], track: Track) -> dict[str, float]:
    """The factors of ``lap`` that are outside their check's accepted range."""
    return {k: f for k, f in factors(lap, track).items() if not CHECKS_BY_COLUMN[k].accepts(f)}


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
    laps: Sequence[dict[str, np.ndarray]], track: Track, steering_ratios: Sequence[float]
) -> Inconsistency | None:
    """``None`` if every lap passes every check; else the first failure, explained if possible."""
    failed = [(i, failures(lap, track)) for i, lap in enumerate(laps)]
    failed = [(i, f) for i, f in failed if f]
    if not failed:
        return None
    first, off = failed[0]
    present = tuple(k for k in laps[first] if k != "t")
    found = None
    for corr in corrections(present, steering_ratios[first]):
        if all(not failures(corr.apply(laps[i]), track) for i, _ in failed):
            found = corr
            break
    measured = factors(laps[first], track)
    if found is None:
        column = check = next(iter(off))
    else:
        column = found.columns[0]
        # quote the corrected column's own check when it failed, else the first failed one
        check = next((c for c in found.columns if c in off), next(iter(off)))
    return Inconsistency(first, column, check, measured[check], off, len(failed), found)
