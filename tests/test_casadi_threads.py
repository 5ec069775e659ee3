"""``BatchFunction(threads=k)`` and ``plant.threads``: a batch split over threads gives the same
numbers as one thread, bit for bit, and the C call really runs without the GIL."""

from __future__ import annotations

import pickle
import threading
import time

import numpy as np
import pytest

from mpcil.core.track import Track
from mpcil.native.casadi_c import BatchFunction

pytest.importorskip("vehiclemodels")
from mpcil.plants.commonroad import CommonRoadPlant

BATCHES = (1, 2, 3, 10, 64)


@pytest.fixture(scope="module")
def track() -> Track:
    return Track.paper()


@pytest.fixture(scope="module")
def plant(track: Track) -> CommonRoadPlant:
    return CommonRoadPlant(track, threads=1)


def _random_state(plant: CommonRoadPlant, b: int, rng: np.random.Generator) -> np.ndarray:
    s0 = np.zeros((b, 6))
    s0[:, 0] = rng.normal(0.0, 0.01, b)  # beta
    s0[:, 1] = rng.normal(0.0, 0.05, b)  # yaw rate
    s0[:, 2] = rng.uniform(0.0, plant.track.length, b)
    s0[:, 3] = rng.uniform(-0.5, 0.5, b)
    s0[:, 4] = rng.normal(0.0, 0.02, b)
    s0[:, 5] = rng.normal(0.0, 0.01, b)
    return plant.initial_state(s0)


def _compiled_substep(plant: CommonRoadPlant, threads: int) -> BatchFunction:
    plant._substep_function("delta", 20)  # builds the symbolic substep
    fn = BatchFunction(plant._symbolic["delta"], iterate=20, threads=threads)
    if not fn.compiled():
        pytest.skip("no C compiler: the threads only split the compiled call")
    return fn


@pytest.mark.parametrize("threads", [2, 3])
def test_threaded_batch_equals_one_thread_on_random_batches(plant, threads):
    one, many = _compiled_substep(plant, 1), _compiled_substep(plant, threads)
    rng = np.random.default_rng(7)
    for b in BATCHES:
        for _ in range(2):  # the cached buffers are reused on the second call
            state = _random_state(plant, b, rng)
            u = rng.normal(0.0, 0.02, b)
            expected = one(state, u, 0.005)[0]
            np.testing.assert_array_equal(many(state, u, 0.005)[0], expected)
            assert np.abs(expected - state).max() > 1e-6  # the state moved
        ranges = many._buffers(b)[4]
        assert len(ranges) == min(threads, b)  # really split
        bounds = [r[:2] for r in ranges]  # contiguous, covering the batch
        assert bounds[0][0] == 0 and bounds[-1][1] == b
        assert all(a[1] == c[0] and a[0] < a[1] for a, c in zip(bounds, bounds[1:]))
        work = {r[-2] for r in ranges}  # each range its own w array
        assert len(work) == len(ranges)


def test_threaded_plant_equals_one_thread_along_a_lap(track, plant):
    """Closed-loop lane keeping over a lap (864 steps) at B = 10, and 100 steps at 1, 2, 3, 64."""
    threaded = CommonRoadPlant(track, threads=2)
    if not threaded._substep_function("delta", 20).compiled():
        pytest.skip("no C compiler")
    for b, steps in ((10, 864), (1, 100), (2, 100), (3, 100), (64, 100)):
        s0 = np.zeros((b, 6))
        s0[:, 3] = np.linspace(-0.4, 0.4, b)
        x1 = x2 = plant.initial_state(s0)
        for _ in range(steps):
            obs = plant.observe(x1)
            u = 2.6 * track.kappa(obs[:, 2] + 10.0) - 0.04 * obs[:, 3] - 0.5 * obs[:, 4]
            x1, x2 = plant.step(x1, u, "delta"), threaded.step(x2, u, "delta")
            np.testing.assert_array_equal(x2, x1)
        assert np.abs(plant.observe(x1)[:, 3]).max() < 1.0  # still near the centreline
    assert len(threaded._substep_function("delta", 20)._buffers(10)[4]) == 2


def test_threaded_call_releases_the_gil(plant):
    """While one thread is inside the C call another runs Python (ctypes.CDLL drops the GIL)."""
    fn = _compiled_substep(plant, 1)
    state = _random_state(plant, 1500, np.random.default_rng(1))
    u = np.zeros(1500)
    fn(state, u, 0.005)  # buffers built
    span: list[float] = []

    def call() -> None:
        span.append(time.perf_counter())
        fn(state, u, 0.005)
        span.append(time.perf_counter())

    worker = threading.Thread(target=call)
    ticks = []
    worker.start()
    while worker.is_alive():
        ticks.append(time.perf_counter())
    worker.join()
    t0, t1 = span
    assert t1 - t0 > 0.06  # a long call (~70 us a sample)
    # held GIL: at most a switch interval (5 ms) of ticks after t0 and before t1
    inside = [t for t in ticks if t0 + 0.02 < t < t1 - 0.02]
    assert len(inside) > 100


def test_threaded_function_survives_pickling(plant):
    fn = _compiled_substep(plant, 2)
    state = _random_state(plant, 4, np.random.default_rng(3))
    u = np.full(4, 0.01)
    expected = fn(state, u, 0.005)[0]  # pool and buffers built
    clone = pickle.loads(pickle.dumps(fn))
    assert clone.threads == 2
    np.testing.assert_array_equal(clone(state, u, 0.005)[0], expected)


@pytest.mark.parametrize("bad", [0, -1, 1.5, "2", True, None])
def test_bad_threads_are_rejected_in_one_line(track, plant, bad):
    with pytest.raises(ValueError, match=r"threads must be an integer >= 1") as err:
        BatchFunction(plant._symbolic_substep("delta"), threads=bad)
    assert "\n" not in str(err.value)
    with pytest.raises(ValueError, match=r"commonroad threads must be an integer >= 1"):
        CommonRoadPlant(track, threads=bad)


def _helper_threads() -> int:
    return sum(t.name == "mpcil-casadi" for t in threading.enumerate())


def test_helper_threads_end_with_their_function(plant):
    import gc

    before = _helper_threads()
    fn = _compiled_substep(plant, 3)
    state = _random_state(plant, 6, np.random.default_rng(4))
    fn(state, np.zeros(6), 0.005)
    assert _helper_threads() == before + 2
    del fn
    gc.collect()
    deadline = time.perf_counter() + 10.0
    while _helper_threads() > before and time.perf_counter() < deadline:
        time.sleep(0.01)
    assert _helper_threads() == before


_INHERITED: list[BatchFunction] = []


def _call_inherited(state: np.ndarray, u: np.ndarray) -> np.ndarray:
    return _INHERITED[0](state, u, 0.005)[0]  # the parent's object, copied by fork


def test_threaded_function_works_in_a_forked_child(plant):
    """A child forked after the helpers started makes its own (it would hang on the parent's)."""
    import multiprocessing

    fn = _compiled_substep(plant, 2)
    state = _random_state(plant, 4, np.random.default_rng(5))
    u = np.full(4, -0.01)
    expected = fn(state, u, 0.005)[0]  # the parent's helper thread is running
    _INHERITED[:] = [fn]
    try:
        with multiprocessing.get_context("fork").Pool(1) as pool:
            got = pool.apply_async(_call_inherited, (state, u)).get(timeout=30)
    finally:
        _INHERITED.clear()
    np.testing.assert_array_equal(got, expected)
