"""The road: a centreline of straights, circular arcs and clothoids (paper sec. 4.1).

Curvature is piecewise linear in the arc length ``sigma`` (a clothoid is a linear ramp of
curvature), so it is stored exactly as knots and evaluated with one formula that works for numpy,
torch and CasADi alike::

    kappa(sigma) = sum_j slope_jump_j * max(0, sigma - sigma_j)

The road is open: it starts and ends on a straight and continues straight beyond both ends, so
look-ahead features and MPC horizons past the finish line see ``kappa = 0``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, TypeGuard

import numpy as np
import numpy.typing as npt

if TYPE_CHECKING:
    import torch


@dataclass(frozen=True)
class Curve:
    """One curve: clothoid entry, constant-curvature arc, clothoid exit (lengths in m)."""

    kappa: float  # 1/m, > 0 turns left
    arc: float
    entry: float
    exit: float


@dataclass
class Track:
    """A road given by the knots of its piecewise-linear curvature.

    Args:
        knots_sigma: increasing arc-length positions (m), starting at 0.
        knots_kappa: curvature at each knot (1/m); the first and last must be 0.
        lane_width: width ``w`` of the lane; the lane constraint is ``|d| <= w/2``.
    """

    knots_sigma: np.ndarray
    knots_kappa: np.ndarray
    lane_width: float = 3.5
    name: str = "custom"
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        s = np.asarray(self.knots_sigma, dtype=float)
        k = np.asarray(self.knots_kappa, dtype=float)
        if s.ndim != 1 or s.shape != k.shape or s.size < 2:
            raise ValueError("knots_sigma and knots_kappa must be 1-D arrays of equal length >= 2")
        if np.any(np.diff(s) <= 0):
            raise ValueError("knots_sigma must be strictly increasing")
        if abs(k[0]) > 0 or abs(k[-1]) > 0:
            raise ValueError("the road must start and end straight (kappa = 0 at both ends)")
        if self.lane_width <= 0:
            raise ValueError(f"lane_width must be positive, got {self.lane_width}")
        self.knots_sigma, self.knots_kappa = s, k
        slopes = np.diff(k) / np.diff(s)
        # slope jumps at every knot: 0 -> slopes[0] -> ... -> slopes[-1] -> 0
        self._jumps = np.diff(np.concatenate([[0.0], slopes, [0.0]]))
        self._geometry = self._integrate_geometry()

    # ------------------------------------------------------------------ curvature
    @property
    def length(self) -> float:
        """Length of the road (m), from the first knot to the last."""
        return float(self.knots_sigma[-1] - self.knots_sigma[0])

    def kappa(self, sigma: npt.ArrayLike) -> np.ndarray:
        """Curvature at arc length(s) ``sigma`` (vectorised numpy).

        Args:
            sigma: arc length(s) (m), any shape.

        Returns:
            kappa (1/m), same shape; 0 beyond both ends.
        """
        sigma = np.asarray(sigma, dtype=float)
        return np.interp(sigma, self.knots_sigma, self.knots_kappa, left=0.0, right=0.0)

    def kappa_torch(self, sigma: torch.Tensor) -> torch.Tensor:
        """Differentiable curvature for torch tensors of any shape.

        Args:
            sigma: arc lengths (m), a tensor.

        Returns:
            kappa (1/m), same shape, dtype and device (piecewise linear, differentiable).
        """
        import torch

        knots = torch.as_tensor(self.knots_sigma, dtype=sigma.dtype, device=sigma.device)
        jumps = torch.as_tensor(self._jumps, dtype=sigma.dtype, device=sigma.device)
        return (torch.relu(sigma.unsqueeze(-1) - knots) * jumps).sum(-1)

    def kappa_casadi(self, sigma: Any) -> Any:
        """Exact CasADi expression of the curvature (SX or MX ``sigma``).

        Args:
            sigma: a CasADi symbol or expression.

        Returns:
            kappa(sigma) as a CasADi expression (the MPC's model, paper sec. 4.2).
        """
        import casadi as ca

        out = 0
        for s_j, jump in zip(self.knots_sigma, self._jumps):
            if jump != 0.0:
                out = out + float(jump) * ca.fmax(0, sigma - float(s_j))
        return out

    # ------------------------------------------------------------------ geometry
    def _integrate_geometry(self, ds: float = 0.25) -> dict[str, np.ndarray]:
        n = int(np.ceil(self.length / ds)) + 1
        s = np.linspace(self.knots_sigma[0], self.knots_sigma[-1], n)
        k = self.kappa(s)
        h = np.diff(s)
        psi = np.concatenate([[0.0], np.cumsum(0.5 * (k[1:] + k[:-1]) * h)])
        # trapezoid on cos/sin of heading; ds small enough for mm accuracy at these curvatures
        c, sn = np.cos(psi), np.sin(psi)
        x = np.concatenate([[0.0], np.cumsum(0.5 * (c[1:] + c[:-1]) * h)])
        y = np.concatenate([[0.0], np.cumsum(0.5 * (sn[1:] + sn[:-1]) * h)])
        return {"sigma": s, "psi": psi, "x": x, "y": y}

    def heading(self, sigma: npt.ArrayLike) -> np.ndarray:
        """Heading of the centreline (rad) at ``sigma``; straight beyond both ends.

        Args:
            sigma: arc length(s) (m).

        Returns:
            The heading (rad), same shape.
        """
        g = self._geometry
        return np.interp(np.asarray(sigma, dtype=float), g["sigma"], g["psi"])

    def to_cartesian(self, sigma: npt.ArrayLike, d: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Frenet ``(sigma, d)`` to Cartesian ``(x, y)``; ``d`` positive to the left.

        Args:
            sigma: arc length(s) (m).
            d: lateral offset(s) (m), broadcast with ``sigma``.

        Returns:
            ``(x, y)`` in m.
        """
        g = self._geometry
        sigma = np.asarray(sigma, dtype=float)
        d = np.asarray(d, dtype=float)
        s_c = np.clip(sigma, g["sigma"][0], g["sigma"][-1])
        psi = np.interp(s_c, g["sigma"], g["psi"])
        x = np.interp(s_c, g["sigma"], g["x"]) + (sigma - s_c) * np.cos(psi)
        y = np.interp(s_c, g["sigma"], g["y"]) + (sigma - s_c) * np.sin(psi)
        return x - d * np.sin(psi), y + d * np.cos(psi)

    def to_frenet(
        self,
        x: npt.ArrayLike,
        y: npt.ArrayLike,
        sigma_guess: npt.ArrayLike | None = None,
        iterations: int = 4,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Cartesian ``(x, y)`` to Frenet ``(sigma, d)``, vectorised (inverse of
        :meth:`to_cartesian`).

        The foot point on the centreline is found by Newton's method on
        ``g(sigma) = (p - c(sigma)) . t(sigma) = 0`` (``g' = -(1 - kappa d)``), started at
        ``sigma_guess`` (e.g. the previous sigma of a simulated car; a local projection, so a
        road passing near itself is not confused) or, without a guess, at the nearest point of the
        sampled centreline.

        Args:
            x: Cartesian x (m).
            y: Cartesian y (m), broadcast with ``x``.
            sigma_guess: start of Newton's method (m), or None.
            iterations: Newton steps.

        Returns:
            ``(sigma, d)`` in m.
        """
        px = np.asarray(x, dtype=float)
        py = np.asarray(y, dtype=float)
        px, py = np.broadcast_arrays(px, py)
        if sigma_guess is None:
            sigma = self._nearest_sample(px.ravel(), py.ravel()).reshape(px.shape)
        else:
            sigma = np.broadcast_to(np.asarray(sigma_guess, dtype=float), px.shape).copy()
        d = np.zeros_like(sigma)
        for _ in range(max(1, int(iterations))):
            cx, cy = self.to_cartesian(sigma, 0.0)
            psi = self.heading(sigma)
            ex, ey = px - cx, py - cy
            along = ex * np.cos(psi) + ey * np.sin(psi)
            d = -ex * np.sin(psi) + ey * np.cos(psi)
            sigma = sigma + along / (1.0 - self.kappa(sigma) * d)
        cx, cy = self.to_cartesian(sigma, 0.0)
        psi = self.heading(sigma)
        d = -(px - cx) * np.sin(psi) + (py - cy) * np.cos(psi)
        return sigma, d

    def _nearest_sample(self, px: np.ndarray, py: np.ndarray, chunk: int = 256) -> np.ndarray:
        g = self._geometry
        out = np.empty(px.shape)
        for i in range(0, px.size, chunk):
            dx = px[i : i + chunk, None] - g["x"][None, :]
            dy = py[i : i + chunk, None] - g["y"][None, :]
            out[i : i + chunk] = g["sigma"][np.argmin(dx * dx + dy * dy, axis=1)]
        return out

    # ------------------------------------------------------------------ constructors
    @classmethod
    def from_curves(
        cls,
        curves: list[Curve],
        straights: list[float],
        lane_width: float = 3.5,
        name: str = "custom",
    ) -> "Track":
        """Build a road as ``straight_0, curve_0, straight_1, ..., curve_{n-1}, straight_n``.

        Args:
            curves: the curves, each a clothoid entry, an arc and a clothoid exit.
            straights: one more straight length (m) than curves.
            lane_width: ``w`` (m).
            name: a label for records.

        Returns:
            The road.

        Raises:
            ValueError: not exactly one more straight than curves.
        """
        if len(straights) != len(curves) + 1:
            raise ValueError("need exactly one more straight than curves")
        s, k = [0.0], [0.0]
        pos = 0.0

        def knot(at: float, kappa: float) -> None:
            if at > s[-1]:
                s.append(at)
                k.append(kappa)

        for straight, c in zip(straights, curves):
            pos += straight
            knot(pos, 0.0)  # clothoid entry starts
            for length, kappa in ((c.entry, c.kappa), (c.arc, c.kappa), (c.exit, 0.0)):
                pos += length
                knot(pos, kappa)
        knot(pos + straights[-1], 0.0)
        meta = {"curves": [c.__dict__ for c in curves], "straights": list(straights)}
        return cls(np.array(s), np.array(k), lane_width=lane_width, name=name, meta=meta)

    @classmethod
    def paper(cls, seed: int = 0, length: float = 1200.0, lane_width: float = 3.5) -> "Track":
        """The default road: ``length`` m with 7 curves of different lengths and curvatures,
        both directions, joined to straights by clothoids (paper sec. 4.1).

        Curves are gentle (radii 330-1000 m) and the clothoids long, because a driver's lateral
        jerk over a lap is bounded below by ``v^2 * TV(kappa) / lap_time``; see docs/track.md.

        Args:
            seed: the curves' random draw.
            length: total length (m; the paper: 1200).
            lane_width: ``w`` (m; 3.5).

        Returns:
            The road (deterministic per seed).
        """
        rng = np.random.default_rng(seed)
        n = 7
        radius = rng.uniform(330.0, 1000.0, n)
        signs = np.array([1, -1, 1, 1, -1, 1, -1], dtype=float)
        if seed:
            rng.shuffle(signs)
        arcs = rng.uniform(25.0, 80.0, n)
        clothoids = rng.uniform(35.0, 60.0, n)
        curves = [
            Curve(kappa=float(sg / r), arc=float(a), entry=float(c), exit=float(c))
            for sg, r, a, c in zip(signs, radius, arcs, clothoids)
        ]
        curve_len = sum(c.arc + c.entry + c.exit for c in curves)
        free = length - curve_len
        if free <= 0:
            raise ValueError(
                f"length={length:g} m: the {n} curves drawn ({curve_len:.1f} m) are longer than "
                f"the road; accepted: a length > {curve_len:.1f} m for seed {seed}"
            )
        w = rng.uniform(0.6, 1.4, n + 1)
        w[0] = w[-1] = 1.0  # start and finish straights of ordinary length
        straights = (free * w / w.sum()).tolist()
        track = cls.from_curves(curves, straights, lane_width=lane_width, name=f"paper-seed{seed}")
        track.meta["seed"] = seed
        return track

    def mirror(self) -> "Track":
        """The same road mirrored left-right: every curvature negated, lengths kept.

        Returns:
            A new road, named ``mirrored-<name>`` (a left curve becomes a right one).
        """
        meta = {**self.meta, "mirrored": True}
        return Track(
            self.knots_sigma.copy(),
            -self.knots_kappa,
            lane_width=self.lane_width,
            name=f"mirrored-{self.name}",
            meta=meta,
        )

    @classmethod
    def mirrored(cls, seed: int = 0, length: float = 1200.0, lane_width: float = 3.5) -> "Track":
        """The paper's road :meth:`paper` mirrored: the same curves turning the other way.

        Args:
            seed: the paper road's draw.
            length: total length (m).
            lane_width: ``w`` (m).

        Returns:
            ``Track.paper(seed, length, lane_width).mirror()``.
        """
        return cls.paper(seed=seed, length=length, lane_width=lane_width).mirror()

    @classmethod
    def generated(
        cls,
        seed: int = 1,
        curves: int = 7,
        kappa_min: float = 0.001,
        kappa_max: float = 1.0 / 330.0,
        arc_min: float = 25.0,
        arc_max: float = 80.0,
        clothoid_min: float = 35.0,
        clothoid_max: float = 60.0,
        straight_spread: float = 0.4,
        length: float = 1200.0,
        lane_width: float = 3.5,
    ) -> "Track":
        """A road of the paper road's family drawn from ``seed`` (paper sec. 4.1; docs/track.md).

        ``curves`` curves, each a clothoid entry, an arc and a symmetric clothoid exit, joined by
        straights. The draw is the paper road's (:meth:`paper`): radii uniform in
        ``[1 / kappa_max, 1 / kappa_min]``, arcs in ``[arc_min, arc_max]``, clothoids in
        ``[clothoid_min, clothoid_max]``, the straights sharing the rest of ``length`` in
        proportions drawn in ``1 +- straight_spread`` (start and finish straights 1); then,
        unlike the paper road, each curve's direction is drawn (left or right, even odds). So
        with the paper's ranges and seed 0 the curves have the paper road's radii and lengths.

        Args:
            seed: the draw (an integer >= 0).
            curves: number of curves (>= 1).
            kappa_min: smallest curvature magnitude of an arc (1/m, > 0).
            kappa_max: largest curvature magnitude of an arc (1/m, >= kappa_min).
            arc_min: shortest constant-curvature arc (m, >= 0).
            arc_max: longest arc (m, >= arc_min).
            clothoid_min: shortest clothoid (m, > 0).
            clothoid_max: longest clothoid (m, >= clothoid_min).
            straight_spread: relative spread of the straights' shares (in [0, 1)).
            length: total length (m).
            lane_width: ``w`` (m).

        Returns:
            The road, named ``generated-seed<seed>`` (deterministic per argument set).

        Raises:
            ValueError: a value out of its range, or curves longer than the road (one line
                naming the key and what is accepted).
        """
        _check_generator(
            seed,
            curves,
            kappa_min,
            kappa_max,
            arc_min,
            arc_max,
            clothoid_min,
            clothoid_max,
            straight_spread,
            length,
            lane_width,
        )
        rng = np.random.default_rng(int(seed))
        n = int(curves)
        radius = rng.uniform(1.0 / kappa_max, 1.0 / kappa_min, n)
        arcs = rng.uniform(arc_min, arc_max, n)
        clothoids = rng.uniform(clothoid_min, clothoid_max, n)
        w = rng.uniform(1.0 - straight_spread, 1.0 + straight_spread, n + 1)
        w[0] = w[-1] = 1.0
        signs = rng.choice(np.array([-1.0, 1.0]), n)
        longest = n * (arc_max + 2.0 * clothoid_max)
        curve_len = float(np.sum(arcs + 2.0 * clothoids))
        free = length - curve_len
        if free <= 0:
            raise ValueError(
                f"length={length:g} m: the {n} curves drawn ({curve_len:.1f} m) are longer than "
                f"the road; accepted: a length > curves * (arc_max + 2 clothoid_max) = "
                f"{longest:g} m"
            )
        straights = (free * w / w.sum()).tolist()
        built = [
            Curve(kappa=float(sg / r), arc=float(a), entry=float(c), exit=float(c))
            for sg, r, a, c in zip(signs, radius, arcs, clothoids)
        ]
        track = cls.from_curves(
            built, straights, lane_width=lane_width, name=f"generated-seed{seed}"
        )
        track.meta["seed"] = int(seed)
        return track

    def self_crossing(self, step: float = 1.0) -> tuple[float, float] | None:
        """Two places far apart along the road whose lanes overlap, if any.

        The centreline is sampled every ``step`` m; two samples more than ``2 w`` apart along
        the road but less than ``w`` apart in the plane have overlapping lanes (``|d| <= w/2``
        each): the road crosses or grazes itself, and a car's Frenet position is ambiguous.

        Args:
            step: sampling of the centreline (m).

        Returns:
            ``(sigma_1, sigma_2)`` (m) of the closest such pair, or None.
        """
        from scipy.spatial import cKDTree

        s = np.arange(0.0, self.length + step, step)
        x, y = self.to_cartesian(s, 0.0)
        pts = np.column_stack([x, y])
        pairs = cKDTree(pts).query_pairs(self.lane_width, output_type="ndarray")
        if pairs.size == 0:
            return None
        far = np.abs(s[pairs[:, 0]] - s[pairs[:, 1]]) > 2.0 * self.lane_width
        if not np.any(far):
            return None
        pairs = pairs[far]
        dist = np.hypot(*(pts[pairs[:, 0]] - pts[pairs[:, 1]]).T)
        i, j = pairs[int(np.argmin(dist))]
        return float(s[i]), float(s[j])

    def describe(self) -> dict[str, Any]:
        """A JSON-able summary (logged with every run).

        Returns:
            The name, length, lane width and curvature knots.
        """
        return {
            "name": self.name,
            "length_m": self.length,
            "lane_width_m": self.lane_width,
            "knots_sigma": self.knots_sigma.tolist(),
            "knots_kappa": self.knots_kappa.tolist(),
        }


def _check_generator(
    seed: object,
    curves: object,
    kappa_min: float,
    kappa_max: float,
    arc_min: float,
    arc_max: float,
    clothoid_min: float,
    clothoid_max: float,
    straight_spread: float,
    length: float,
    lane_width: float,
) -> None:
    """One line naming the first argument of :meth:`Track.generated` out of its range."""

    def integer(value: object) -> TypeGuard[int | np.integer]:
        return isinstance(value, (int, np.integer)) and not isinstance(value, bool)

    def finite(value: object) -> bool:
        return (
            isinstance(value, (int, float, np.number))
            and not isinstance(value, bool)
            and bool(np.isfinite(value))
        )

    if not integer(seed) or seed < 0:
        raise ValueError(f"seed={seed!r}: accepted: an integer >= 0")
    if not integer(curves) or curves < 1:
        raise ValueError(f"curves={curves!r}: accepted: an integer >= 1 (curves on the road)")
    if not finite(kappa_min) or kappa_min <= 0:
        raise ValueError(f"kappa_min={kappa_min!r}: accepted: a curvature > 0 (1/m)")
    if not finite(kappa_max) or kappa_max < kappa_min:
        raise ValueError(
            f"kappa_max={kappa_max!r}: accepted: a curvature >= kappa_min={kappa_min:g} (1/m)"
        )
    for low_name, low, high_name, high, floor in (
        ("arc_min", arc_min, "arc_max", arc_max, 0.0),
        ("clothoid_min", clothoid_min, "clothoid_max", clothoid_max, None),
    ):
        if not finite(low) or (low < 0 if floor == 0.0 else low <= 0):
            bound = ">= 0" if floor == 0.0 else "> 0"
            raise ValueError(f"{low_name}={low!r}: accepted: a length {bound} (m)")
        if not finite(high) or high < low:
            raise ValueError(f"{high_name}={high!r}: accepted: a length >= {low_name}={low:g} (m)")
    if not finite(straight_spread) or not 0 <= straight_spread < 1:
        raise ValueError(f"straight_spread={straight_spread!r}: accepted: a share in [0, 1)")
    if not finite(length) or length <= 0:
        raise ValueError(f"length={length!r}: accepted: a length > 0 (m)")
    if not finite(lane_width) or lane_width <= 0:
        raise ValueError(f"lane_width={lane_width!r}: accepted: a width > 0 (m)")
