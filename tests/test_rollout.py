"""Closed-loop rollouts: length, s0 handling, recorded signals, staying on the road."""

import numpy as np
import pytest
import torch
from _fixtures import FeedbackDriver, small_track

from mpcil.config.factories import make_policy
from mpcil.core.track import Track
from mpcil.core.vehicle import DT, V_X
from mpcil.plants import make_plant
from mpcil.sim.rollout import closed_loop, differentiable_rollout, lap_steps, simulate


@pytest.fixture(scope="module")
def track():
    return small_track()


@pytest.fixture(scope="module")
def plant(track):
    return make_plant("bicycle", track)


class ConstantRate(torch.nn.Module):
    """Steering-rate policy: a fixed rate (rad/s)."""

    kind, action, nx = "const_rate", "delta_rate", 6

    def __init__(self, rate: float) -> None:
        super().__init__()
        self.rate = rate

    def forward(self, s):
        return torch.full((s.shape[0], 1), self.rate, dtype=s.dtype)


def test_lap_length_and_start(track, plant):
    assert lap_steps(track, V_X) == round(320.0 / (V_X * DT)) == 230
    lap = closed_loop(FeedbackDriver(track), plant)
    assert len(lap) == 230
    np.testing.assert_allclose(lap.t[:3], [0.0, 0.1, 0.2])
    assert lap.sigma[0] == 0.0 and lap.d[0] == 0.0 and lap.phi[0] == 0.0
    # constant speed on the centreline-ish path: the lap covers the road
    assert lap.sigma[-1] == pytest.approx(320.0 - V_X * DT, abs=1.0)
    assert lap.meta["policy"] == "feedback" and lap.meta["plant"] == "bicycle"


def test_s0_handling(track, plant):
    s0 = [0.0, 0.0, 100.0, 0.5, 0.01]  # 5 values: delta = 0 appended
    lap = closed_loop(FeedbackDriver(track), plant, s0=s0)
    assert len(lap) == round(220.0 / (V_X * DT)) == 158
    assert (lap.sigma[0], lap.d[0], lap.phi[0]) == (100.0, 0.5, 0.01)
    assert len(closed_loop(FeedbackDriver(track), plant, s0=s0, n_steps=12)) == 12
    with pytest.raises(ValueError, match="5 or 6 columns"):
        closed_loop(FeedbackDriver(track), plant, s0=[0.0, 1.0])
    with pytest.raises(ValueError, match="single state"):
        closed_loop(FeedbackDriver(track), plant, s0=np.zeros((2, 6)))
    with pytest.raises(ValueError, match="past the road's end"):
        closed_loop(FeedbackDriver(track), plant, s0=[0, 0, 400.0, 0, 0])
    with pytest.raises(ValueError, match="plant's track"):
        closed_loop(FeedbackDriver(track), plant, track=Track.paper())


def test_feedback_driver_stays_on_road(track, plant):
    lap = closed_loop(FeedbackDriver(track, offset=-0.5, weave=0.0), plant)
    assert np.abs(lap.d).max() < track.lane_width / 2
    # the driver converges to its preferred offset on the final straight
    assert lap.d[-20:].mean() == pytest.approx(-0.5, abs=0.1)


def test_recorded_signals_delta(track, plant):
    drv = FeedbackDriver(track)
    lap = closed_loop(drv, plant)
    np.testing.assert_array_equal(lap.action, lap.delta)  # delta = commanded angle = action
    np.testing.assert_array_equal(lap.actions("delta"), lap.action)
    # replaying the recorded actions on the plant reproduces the states and a_y
    state = plant.initial_state(np.zeros((1, 6)))
    for t in range(len(lap)):
        obs = plant.observe(state)[0]
        np.testing.assert_allclose(obs[:5], lap.states("delta")[t], atol=1e-12)
        assert plant.lateral_acceleration(state)[0] == pytest.approx(lap.a_y[t], abs=1e-12)
        state = plant.step(state, np.array([lap.action[t]]), "delta")


def test_recorded_signals_delta_rate(track, plant):
    lap = closed_loop(ConstantRate(0.002), plant, n_steps=50)
    assert lap.delta[0] == 0.0
    np.testing.assert_allclose(lap.delta, 0.002 * lap.t, atol=1e-15)  # angle at t, ramped
    np.testing.assert_allclose(lap.actions("delta_rate")[:-1], 0.002, rtol=1e-9)
    np.testing.assert_array_equal(lap.action, 0.002)


def test_off_road_car_keeps_going(track, plant):
    lap = closed_loop(ConstantRate(0.01), plant)
    assert len(lap) == 230 and np.all(np.isfinite(lap.d))
    assert np.abs(lap.d).max() > 20.0  # far off the 3.5 m lane, still simulated


def test_batched_simulate_matches_single_laps(track, plant):
    s0 = np.array([[0, 0, 0, 0.3, 0, 0], [0, 0, 10.0, -0.4, 0.01, 0.002]])
    out = simulate(FeedbackDriver(track), plant, s0, n_steps=40)
    assert out["obs"].shape == (2, 40, 6) and out["action"].shape == (2, 40)
    for i in range(2):
        lap = closed_loop(FeedbackDriver(track), plant, s0=s0[i], n_steps=40)
        np.testing.assert_allclose(out["obs"][i, :, 3], lap.d, atol=1e-13)
        np.testing.assert_allclose(out["action"][i], lap.action, atol=1e-13)


def test_differentiable_rollout_forward_equals_plant(track, plant):
    pol = make_policy("nn", track, seed=0)
    s0 = np.array([[0, 0, 5.0, 0.2, 0.0, 0.0]] * 3)
    states, valid = differentiable_rollout(pol, plant, s0, 30)
    assert states.shape == (3, 31, 5) and bool(valid.all()) and states.requires_grad
    ref = simulate(pol, plant, s0, n_steps=31)
    np.testing.assert_allclose(states.detach().numpy(), ref["obs"][:, :, :5], atol=1e-12)


def test_nn_lap_on_paper_road():
    track = Track.paper()
    plant = make_plant("bicycle", track)
    lap = closed_loop(make_policy("nn", track), plant)
    assert len(lap) == 864 and np.all(np.isfinite(lap.d))


class BlowsUp:
    """The bicycle plant, except that sample 1's state turns non-finite at step 3."""

    def __init__(self, plant):
        self.inner, self.track, self.v_x, self.calls = plant, plant.track, plant.v_x, 0

    def initial_state(self, s0):
        return self.inner.initial_state(s0)

    def observe(self, state):
        return self.inner.observe(state)

    def step(self, state, u, action, dt=DT):
        self.calls += 1
        out = self.inner.step(state, u, action, dt)
        if self.calls == 3:
            out[1] = np.nan
        return out


def test_a_sample_that_blows_up_is_frozen_and_gets_no_gradient(track, plant):
    s0 = np.array([[0, 0, 20.0, 0.2, 0.0, 0.0], [0, 0, 40.0, -0.3, 0.01, 0.0]])
    pol = make_policy("nn", track, seed=1)
    states, valid = differentiable_rollout(pol, BlowsUp(plant), s0, 8)
    assert valid.tolist() == [True, False]
    frozen = states[1, 2:].detach()
    assert torch.isfinite(frozen).all() and (frozen == frozen[0]).all()  # kept at step 2
    (states[:, 1:, 3] ** 2).sum().backward()
    both = [p.grad.clone() for p in pol.parameters()]
    pol.zero_grad()
    alone, _ = differentiable_rollout(pol, plant, s0[:1], 8)
    (alone[:, 1:, 3] ** 2).sum().backward()
    assert max(float(g.abs().max()) for g in both) > 0
    for g, p in zip(both, pol.parameters()):  # sample 1 adds nothing to the gradient
        torch.testing.assert_close(g, p.grad, rtol=1e-12, atol=1e-15)
