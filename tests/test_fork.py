"""Compiled kernels in a forked child (docs/reliability.md, "Fork"): a process that used the
``qp`` or ``casadi`` MPC backend or a threaded plant with ``threads=2`` is forked (as a
``multiprocessing`` fork worker would be), and the child's call must return the parent's numbers.
A regression hangs the child: it is killed after ``TIMEOUT`` seconds and the test fails."""

from __future__ import annotations

import os
import pickle
import select
import signal
import time
import traceback
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
import torch

from mpcil.core.track import Track
from mpcil.mpc import MPCLayer
from mpcil.native.cbuild import find_compiler
from mpcil.native.forksafe import ForkSafePool, fork_generation

TIMEOUT = 120.0
"""Seconds a child may take before it counts as hung (its work takes milliseconds)."""

needs_cc = pytest.mark.skipif(find_compiler() is None, reason="no C compiler")


def in_forked_child(fn: Callable[[], Any], timeout: float = TIMEOUT) -> Any:
    """``fn()`` run in a child made by ``os.fork()``; its result, or the test fails (with the
    child's traceback, or after ``timeout`` seconds when the child hangs: it is then killed)."""
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: never returns into pytest
        code = 1
        try:
            os.close(r)
            try:
                payload = pickle.dumps(("ok", fn()))
                code = 0
            except BaseException:  # noqa: BLE001 - reported to the parent
                payload = pickle.dumps(("error", traceback.format_exc()))
            view = memoryview(payload)
            while view:
                view = view[os.write(w, view) :]
        finally:
            os._exit(code)
    os.close(w)
    chunks, deadline = [], time.monotonic() + timeout
    try:
        while True:
            left = deadline - time.monotonic()
            ready, _, _ = select.select([r], [], [], max(left, 0.0))
            if not ready:
                os.kill(pid, signal.SIGKILL)
                os.waitpid(pid, 0)
                pytest.fail(f"the forked child did not answer within {timeout:g} s (hung)")
            chunk = os.read(r, 1 << 16)
            if not chunk:
                break
            chunks.append(chunk)
    finally:
        os.close(r)
    _, status = os.waitpid(pid, 0)
    kind, value = pickle.loads(b"".join(chunks)) if chunks else ("error", f"status {status}")
    if kind != "ok":
        pytest.fail(f"the forked child failed:\n{value}")
    return value


@pytest.fixture(scope="module")
def track() -> Track:
    return Track.paper()


def _batch(layer: MPCLayer, track: Track, b: int = 20) -> tuple[torch.Tensor, torch.Tensor]:
    rng = np.random.default_rng(3)
    x0 = torch.zeros(b, layer.nx, dtype=torch.float64)
    x0[:, 2] = torch.as_tensor(rng.uniform(0, track.length, b))
    x0[:, 3] = torch.as_tensor(rng.normal(0, 0.5, b))
    theta = torch.as_tensor(rng.normal(0, 0.3, (b, layer.n_theta)))
    return x0, theta


@needs_cc
@pytest.mark.parametrize("backend", ["qp", "casadi"])
def test_a_forked_child_solves_with_the_parents_threaded_backend(track: Track, backend: str):
    """threads=2 (the default): the parent's pool has run a task before the fork."""
    layer = MPCLayer(track, "delta_rate", 9.72, "setpoint", backend=backend, threads=2)
    x0, theta = _batch(layer, track)
    with torch.no_grad():
        parent = layer(x0, theta).numpy()
    assert layer.backend._pool is not None  # the batch was split over the pool

    def child() -> np.ndarray:
        with torch.no_grad():
            return layer(x0, theta).numpy()

    in_child = in_forked_child(child)
    with torch.no_grad():  # the parent's pool still works after the fork
        again = layer(x0, theta).numpy()
    # the same call from the same state (casadi warm-starts from the previous solve)
    np.testing.assert_array_equal(in_child, again)
    np.testing.assert_allclose(in_child, parent, atol=1e-6)


@needs_cc
def test_a_forked_child_steps_the_parents_threaded_plant(track: Track):
    """The compiled plant's persistent helper threads (mpcil.native.casadi_c) in a child."""
    from mpcil.plants import PacejkaPlant

    plant = PacejkaPlant(track, threads=2)
    rng = np.random.default_rng(0)
    s0 = np.zeros((64, 6))
    s0[:, 2] = rng.uniform(0, track.length, 64)
    s0[:, 3] = rng.normal(0, 0.5, 64)
    state = plant.initial_state(s0)
    u = rng.normal(0, 0.01, (64, 1))
    parent = plant.step(state, u, "delta")
    np.testing.assert_array_equal(in_forked_child(lambda: plant.step(state, u, "delta")), parent)


def test_fork_safe_pool_in_a_child_and_a_grandchild():
    pool, g0 = ForkSafePool(1), fork_generation()
    assert pool.submit(pow, 2, 10).result() == 1024

    def child() -> tuple[int, list[int], int]:
        grandchild = in_forked_child(lambda: (fork_generation(), pool.submit(pow, 3, 2).result()))
        return fork_generation(), list(pool.map(abs, [-1, -2])), grandchild

    generation, mapped, (grand_generation, nine) = in_forked_child(child)
    assert (generation, mapped, grand_generation, nine) == (g0 + 1, [1, 2], g0 + 2, 9)
    assert fork_generation() == g0 and pool.submit(pow, 2, 3).result() == 8
    pool.shutdown()
    with pytest.raises(ValueError, match="workers must be an integer >= 1"):
        ForkSafePool(0)
