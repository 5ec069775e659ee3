"""MPCLayer input edge cases on every backend: non-float inputs, empty batches, infeasible
starts."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from mpcil.core.track import Track
from mpcil.mpc import MPCLayer

BACKENDS = ("qp", "casadi", "cvxpylayers")


@pytest.fixture(scope="module")
def track() -> Track:
    return Track.paper()


@pytest.fixture(scope="module")
def layers(track: Track) -> dict[str, MPCLayer]:
    return {name: MPCLayer(track, "delta", 30.0, "weights", backend=name) for name in BACKENDS}


def _theta(layer: MPCLayer, batch: int) -> torch.Tensor:
    return torch.as_tensor(layer.problem.default_theta()).expand(batch, -1).clone()


@pytest.mark.parametrize("backend", BACKENDS)
def test_integer_inputs_are_cast_to_float64(layers, backend: str) -> None:
    layer = layers[backend]
    x_int = torch.tensor([[0, 0, 100, 1, 0], [0, 0, 400, -1, 0]])  # int64: d = +-1 m
    expected = layer(x_int.double(), _theta(layer, 2))
    assert expected.abs().min() > 1e-3  # a real steering answer, not 0
    got = layer(x_int, _theta(layer, 2))
    assert got.dtype == torch.float64
    close = {"rtol": 0.0, "atol": 1e-12}  # casadi warm-starts from the previous call
    torch.testing.assert_close(got, expected, **close)
    # integer theta (log-weights 0, offset 0), numpy and list inputs too
    th_int = torch.tensor([[0, 0, 0, 0]] * 2)
    torch.testing.assert_close(
        layer(x_int, th_int), layer(x_int.double(), th_int.double()), **close
    )
    torch.testing.assert_close(layer(x_int.numpy(), _theta(layer, 2)), expected, **close)
    torch.testing.assert_close(layer(x_int.tolist(), _theta(layer, 2)), expected, **close)


def test_float32_keeps_its_dtype_and_complex_is_rejected(layers) -> None:
    layer = layers["qp"]
    x = torch.tensor([[0.0, 0.0, 100.0, 1.0, 0.0]])
    out = layer(x.float(), _theta(layer, 1).float())
    assert out.dtype == torch.float32
    with pytest.raises(TypeError, match="complex.*accepted: real tensors"):
        layer(x.to(torch.complex128), _theta(layer, 1))


@pytest.mark.parametrize("backend", BACKENDS)
def test_empty_batch(layers, backend: str) -> None:
    layer = layers[backend]
    x0 = torch.zeros(0, layer.nx, dtype=torch.float64, requires_grad=True)
    theta = torch.zeros(0, layer.n_theta, dtype=torch.float64, requires_grad=True)
    u0 = layer(x0, theta)
    assert u0.shape == (0, 1) and u0.dtype == torch.float64
    assert layer.status.converged.shape == (0,) and layer.status.n_failed == 0
    u0.sum().backward()
    assert x0.grad.shape == (0, layer.nx) and theta.grad.shape == (0, layer.n_theta)
    # shared (1-D) theta with B = 0: its gradient is a zero vector of its own shape
    shared = torch.as_tensor(layer.problem.default_theta()).clone().requires_grad_(True)
    layer(torch.zeros(0, layer.nx, dtype=torch.float64), shared).sum().backward()
    torch.testing.assert_close(shared.grad, torch.zeros_like(shared))
    # integer empty batch, no grad
    assert layer(torch.zeros(0, layer.nx, dtype=torch.int64), theta.detach()).shape == (0, 1)


def test_cvxpylayers_reports_infeasible_starts(layers) -> None:
    """phi = 1.5 rad cannot be brought inside |phi| <= 0.8 in one step: the hard boxes are
    infeasible. d = 30 m (far outside the lane) is feasible through the soft lane."""
    x0 = torch.tensor(
        [
            [0.0, 0.0, 100.0, 0.5, 0.0],
            [0.0, 0.0, 100.0, 0.0, 1.5],
            [0.0, 0.0, 100.0, 30.0, 0.0],
            [0.0, 0.0, 300.0, 0.0, -1.2],
        ],
        dtype=torch.float64,
    )
    expected_ok = np.array([True, False, True, False])
    statuses = {}
    for name in ("qp", "cvxpylayers"):
        layer = layers[name]
        x = x0.clone().requires_grad_(True)
        th = _theta(layer, 4).requires_grad_(True)
        u0 = layer(x, th)
        statuses[name] = layer.status
        np.testing.assert_array_equal(layer.status.converged, expected_ok, err_msg=name)
        np.testing.assert_array_equal(layer.status.fallback, ~expected_ok, err_msg=name)
        fallback = layer.problem.fallback_control(x0.numpy())
        np.testing.assert_array_equal(u0.detach().numpy()[~expected_ok], fallback[~expected_ok])
        u0.sum().backward()
        assert torch.all(x.grad[~torch.as_tensor(expected_ok)] == 0)
        assert torch.all(th.grad[~torch.as_tensor(expected_ok)] == 0)
        assert torch.all(x.grad[0].abs().sum() > 0)
    assert layers["cvxpylayers"].status.n_failed == 2
