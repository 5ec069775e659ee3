"""Track geometry (paper sec. 4.1): the default road, kappa in three libraries, heading and
positions against independent integrations, the Frenet round trip, the jerk lower bound."""

import casadi as ca
import numpy as np
import pytest
import torch
from scipy.integrate import quad, solve_ivp

from mpcil.core.track import Curve, Track
from mpcil.core.vehicle import V_X


@pytest.fixture(scope="module")
def track() -> Track:
    return Track.paper()


def curve_regions(track: Track) -> list[float]:
    """Signed peak curvature of each maximal run of non-zero curvature between knots."""
    k = track.knots_kappa
    peaks, current = [], 0.0
    for a, b in zip(k[:-1], k[1:]):
        if a == 0.0 and b == 0.0:
            if current:
                peaks.append(current)
            current = 0.0
        else:
            current = max(current, a, b, key=abs)
    if current:
        peaks.append(current)
    return peaks


def test_paper_track_layout(track):
    assert track.length == pytest.approx(1200.0, abs=1e-9)
    assert track.lane_width == 3.5
    peaks = curve_regions(track)
    assert len(peaks) == 7
    assert sum(p > 0 for p in peaks) == 4 and sum(p < 0 for p in peaks) == 3
    # gentle curves, radii 330-1000 m, as documented
    radii = 1.0 / np.abs(peaks)
    assert radii.min() >= 330.0 and radii.max() <= 1000.0
    # different lengths and curvatures
    lengths = [c["arc"] + c["entry"] + c["exit"] for c in track.meta["curves"]]
    assert len(set(np.round(lengths, 3))) == 7 and len(set(np.round(radii, 3))) == 7
    assert track.knots_kappa[0] == 0.0 and track.knots_kappa[-1] == 0.0


def test_paper_track_is_deterministic_per_seed():
    a, b, c = Track.paper(0), Track.paper(0), Track.paper(3)
    np.testing.assert_array_equal(a.knots_sigma, b.knots_sigma)
    assert not np.array_equal(a.knots_kappa, c.knots_kappa)
    assert c.length == pytest.approx(1200.0)


def test_kappa_is_linear_between_knots_and_zero_outside(track):
    np.testing.assert_allclose(track.kappa(track.knots_sigma), track.knots_kappa, atol=1e-15)
    mid = 0.5 * (track.knots_sigma[1:] + track.knots_sigma[:-1])
    np.testing.assert_allclose(
        track.kappa(mid), 0.5 * (track.knots_kappa[1:] + track.knots_kappa[:-1]), atol=1e-15
    )
    assert np.all(track.kappa(np.array([-50.0, -1e-9, 1200.0 + 1e-6, 1300.0])) == 0.0)


def test_kappa_numpy_torch_casadi_agree(track):
    rng = np.random.default_rng(0)
    sigma = np.concatenate([rng.uniform(-50.0, 1250.0, 500), track.knots_sigma])
    k_np = track.kappa(sigma)
    k_torch = track.kappa_torch(torch.tensor(sigma, dtype=torch.float64)).numpy()
    s = ca.SX.sym("s")
    k_fun = ca.Function("k", [s], [track.kappa_casadi(s)])
    k_ca = np.array([float(k_fun(v)) for v in sigma])
    np.testing.assert_allclose(k_torch, k_np, rtol=0, atol=1e-14)
    np.testing.assert_allclose(k_ca, k_np, rtol=0, atol=1e-14)
    # torch gradient = the slope of the clothoid (away from knots)
    t = torch.tensor([track.knots_sigma[1] + 3.0], dtype=torch.float64, requires_grad=True)
    track.kappa_torch(t).sum().backward()
    slope = (track.knots_kappa[2] - track.knots_kappa[1]) / (
        track.knots_sigma[2] - track.knots_sigma[1]
    )
    assert float(t.grad) == pytest.approx(slope, rel=1e-12)


def test_heading_equals_integral_of_kappa(track):
    sigma = np.linspace(0.0, track.length, 61)
    exact = [
        quad(track.kappa, 0.0, s, points=track.knots_sigma[track.knots_sigma < s], limit=200)[0]
        for s in sigma
    ]
    np.testing.assert_allclose(track.heading(sigma), exact, rtol=0, atol=2e-6)  # measured 4.6e-7
    # known answer: a curve turns by kappa * (arc + (entry + exit) / 2)
    curves = track.meta["curves"]
    total = sum(c["kappa"] * (c["arc"] + 0.5 * (c["entry"] + c["exit"])) for c in curves)
    assert track.heading(track.length) == pytest.approx(total, abs=1e-6)
    assert track.heading(track.length + 100.0) == track.heading(track.length)


def test_positions_match_independent_integration(track):
    def rhs(s, z):
        return [np.cos(z[2]), np.sin(z[2]), float(track.kappa(s))]

    sigma = np.linspace(0.0, track.length, 121)
    sol = solve_ivp(
        rhs,
        (0.0, track.length),
        [0.0, 0.0, 0.0],
        t_eval=sigma,
        rtol=1e-10,
        atol=1e-10,
        max_step=2.0,
    )
    x, y = track.to_cartesian(sigma, 0.0)
    err = np.hypot(x - sol.y[0], y - sol.y[1])
    assert err.max() < 5e-4  # metres, over 1200 m (measured 1.4e-4)
    # a lateral offset d moves the point by |d| along the left normal
    xd, yd = track.to_cartesian(sigma, 1.5)
    psi = track.heading(sigma)
    np.testing.assert_allclose(xd - x, -1.5 * np.sin(psi), atol=1e-12)
    np.testing.assert_allclose(yd - y, 1.5 * np.cos(psi), atol=1e-12)
    # straight continuation beyond the end
    xe, ye = track.to_cartesian(track.length + 10.0, 0.0)
    x1, y1 = track.to_cartesian(track.length, 0.0)
    assert np.hypot(xe - x1, ye - y1) == pytest.approx(10.0, abs=1e-9)


def test_to_frenet_inverts_to_cartesian(track):
    rng = np.random.default_rng(1)
    sigma = rng.uniform(-20.0, track.length + 20.0, 400)
    d = rng.uniform(-3.0, 3.0, 400)
    x, y = track.to_cartesian(sigma, d)
    for guess in (None, sigma + rng.uniform(-2.0, 2.0, 400)):
        s2, d2 = track.to_frenet(x, y, sigma_guess=guess)
        np.testing.assert_allclose(s2, sigma, atol=1e-9)
        np.testing.assert_allclose(d2, d, atol=1e-9)
    s1, d1 = track.to_frenet(0.0, -1.0)
    assert float(s1) == pytest.approx(0.0, abs=1e-12) and float(d1) == pytest.approx(-1.0)


def test_jerk_lower_bound_formula(track):
    """A car on the centreline at constant v has a_y = v^2 kappa(sigma), so its mean |j_y| over
    the lap is exactly v^2 TV(kappa) / lap_time (docs/track.md)."""
    v = V_X
    tv = np.abs(np.diff(track.knots_kappa)).sum()
    lap_time = track.length / v
    bound = v**2 * tv / lap_time
    assert tv == pytest.approx(sum(2 * abs(c["kappa"]) for c in track.meta["curves"]), rel=1e-12)
    assert bound == pytest.approx(0.0561, abs=5e-4)
    t = np.arange(0.0, lap_time, 0.01)
    a_y = v**2 * track.kappa(v * t)
    mean_abs_jerk = np.abs(np.diff(a_y) / 0.01).sum() * 0.01 / lap_time
    assert mean_abs_jerk == pytest.approx(bound, rel=1e-3)


def test_bad_tracks_raise_clear_errors():
    with pytest.raises(ValueError, match="strictly increasing"):
        Track(np.array([0.0, 10.0, 5.0]), np.array([0.0, 0.01, 0.0]))
    with pytest.raises(ValueError, match="start and end straight"):
        Track(np.array([0.0, 10.0]), np.array([0.0, 0.01]))
    with pytest.raises(ValueError, match="lane_width"):
        Track(np.array([0.0, 10.0]), np.array([0.0, 0.0]), lane_width=0.0)
    with pytest.raises(ValueError, match="one more straight"):
        Track.from_curves([Curve(0.01, 10.0, 5.0, 5.0)], [10.0])
    with pytest.raises(ValueError, match="longer than the road"):
        Track.paper(length=300.0)
