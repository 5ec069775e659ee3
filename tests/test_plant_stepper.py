"""``Plant.stepper``: the step a rollout's loop calls every time step, prepared once. It gives
``plant.step``'s numbers bit for bit (on one thread or split over two), and it still refuses
what ``step`` refuses."""

from __future__ import annotations

import numpy as np
import pytest

from mpcil.core.track import Track
from mpcil.plants import make_plant
from mpcil.plants.pacejka import PacejkaPlant


@pytest.fixture(scope="module")
def track() -> Track:
    return Track.paper()


def _states(plant, batch: int, rng: np.random.Generator) -> np.ndarray:
    obs = np.zeros((batch, 6))
    obs[:, 0] = rng.normal(0.0, 0.01, batch)
    obs[:, 1] = rng.normal(0.0, 0.05, batch)
    obs[:, 2] = rng.uniform(0.0, plant.track.length - 50.0, batch)
    obs[:, 3] = rng.uniform(-0.5, 0.5, batch)
    obs[:, 4] = rng.normal(0.0, 0.02, batch)
    obs[:, 5] = rng.normal(0.0, 0.02, batch)
    return plant.initial_state(obs)


@pytest.mark.parametrize("threads", [1, 2])
@pytest.mark.parametrize("action", ["delta", "delta_rate"])
def test_pacejka_stepper_equals_step_bit_for_bit(track, threads, action):
    plant = PacejkaPlant(track, threads=threads)
    reference = PacejkaPlant(track)  # one thread, plain step
    rng = np.random.default_rng(3)
    for batch in (1, 3, 10):
        step = plant.stepper(action, batch)
        state = _states(plant, batch, rng)
        expected = state.copy()
        for _ in range(20):  # a closed loop: the buffers are reused, the state fed back
            u = rng.normal(0.0, 0.05, batch)
            state = step(state, u)
            expected = reference.step(expected, u, action)
            np.testing.assert_array_equal(state, expected)


def test_pacejka_stepper_keeps_its_h_when_step_is_called_between(track):
    # the stepper and step(..., dt) share the compiled function and its buffers: a step of
    # another dt (the same substep count, another substep length) must not leak into it
    plant = PacejkaPlant(track)
    rng = np.random.default_rng(4)
    state = _states(plant, 4, rng)
    u = rng.normal(0.0, 0.05, 4)
    step = plant.stepper("delta_rate", 4)
    first = step(state, u)
    other = plant.step(state, u, "delta_rate", dt=0.095)  # 10 substeps of 0.0095 s
    assert not np.array_equal(other, first)
    np.testing.assert_array_equal(step(state, u), first)


def test_pacejka_stepper_refuses_what_step_refuses(track):
    plant = PacejkaPlant(track)
    state = _states(plant, 3, np.random.default_rng(5))
    step = plant.stepper("delta", 3)
    with pytest.raises(ValueError, match="non-finite"):
        step(state, np.array([0.0, np.nan, 0.0]))
    with pytest.raises(ValueError):
        step(state[:, :6], np.zeros(3))  # not the plant's internal state
    with pytest.raises(ValueError, match="action"):
        plant.stepper("torque", 3)
    with pytest.raises(ValueError, match="dt"):
        plant.stepper("delta", 3, dt=0.0)


@pytest.mark.parametrize("bad", [0, -1, 1.5, True])
def test_pacejka_threads_must_be_a_positive_integer(track, bad):
    with pytest.raises(ValueError, match="threads must be an integer >= 1"):
        PacejkaPlant(track, threads=bad)


def test_the_base_stepper_calls_step(track):
    plant = make_plant("bicycle", track)
    rng = np.random.default_rng(6)
    state = plant.initial_state(np.zeros((2, 6)))
    u = rng.normal(0.0, 0.05, 2)
    np.testing.assert_array_equal(
        plant.stepper("delta", 2)(state, u), plant.step(state, u, "delta")
    )


def test_a_subclass_that_steps_otherwise_keeps_its_step(track):
    class Halved(PacejkaPlant):
        def step(self, state, u, action, dt=0.1):
            return super().step(state, 0.5 * np.asarray(u), action, dt)

    plant, base = Halved(track), PacejkaPlant(track)
    state = _states(plant, 2, np.random.default_rng(7))
    u = np.array([0.02, -0.03])
    np.testing.assert_array_equal(
        plant.stepper("delta", 2)(state, u), base.step(state, 0.5 * u, "delta")
    )
