"""Feature vector chi (paper sec. 4.5) against hand-computed values."""

import numpy as np
import pytest
import torch

from mpcil.core.features import (
    D_SCALE,
    FEATURE_NAMES,
    KAPPA_SCALE,
    LOOKAHEAD_M,
    N_FEATURES,
    PHI_SCALE,
    features,
)
from mpcil.core.track import Curve, Track


@pytest.fixture
def ramp_track():
    # straight to 10 m, clothoid to kappa 0.01 at 30 m, arc to 50 m, clothoid back to 0 at 60 m,
    # straight to 100 m
    return Track(
        np.array([0.0, 10.0, 30.0, 50.0, 60.0, 100.0]), np.array([0.0, 0.0, 0.01, 0.01, 0.0, 0.0])
    )


def test_names_and_count():
    assert N_FEATURES == 9
    assert FEATURE_NAMES[:2] == ("d", "phi")
    assert LOOKAHEAD_M == (0.0, 5.0, 10.0, 15.0, 20.0, 25.0, 30.0)


def test_hand_computed_values(ramp_track):
    # sigma = 12: kappa at 12, 17, 22, 27 on the entry ramp (0.0005 per m after 10 m), 32, 37,
    # 42 on the arc
    s = torch.tensor([[0.01, 0.02, 12.0, 0.7, -0.03]], dtype=torch.float64)
    raw = features(s, ramp_track, normalise=False)[0].numpy()
    expected = np.array([0.7, -0.03, 0.001, 0.0035, 0.006, 0.0085, 0.01, 0.01, 0.01])
    np.testing.assert_allclose(raw, expected, rtol=0, atol=1e-15)
    chi = features(s, ramp_track)[0].numpy()
    scales = np.array([D_SCALE, PHI_SCALE] + [KAPPA_SCALE] * 7)
    np.testing.assert_allclose(chi, expected / scales, rtol=1e-14)
    assert chi[0] == pytest.approx(0.4) and chi[1] == pytest.approx(-0.6)
    assert chi[-1] == pytest.approx(3.0)


def test_exit_ramp_and_beyond_road_end(ramp_track):
    # sigma = 52: 52 (0.008 on the exit ramp), 57 (0.003), then straight; 82 .. beyond 100 m: 0
    s = torch.tensor([[0.0, 0.0, 52.0, 0.0, 0.0], [0.0, 0.0, 95.0, 0.0, 0.0]], dtype=torch.float64)
    raw = features(s, ramp_track, normalise=False).numpy()
    np.testing.assert_allclose(raw[0, 2:], [0.008, 0.003, 0, 0, 0, 0, 0], atol=1e-15)
    np.testing.assert_allclose(raw[1, 2:], 0.0, atol=1e-15)


def test_delta_rate_state_and_gradient(ramp_track):
    s = torch.tensor([[0.0, 0.0, 12.0, 0.5, 0.01, 0.02]], dtype=torch.float64, requires_grad=True)
    chi = features(s, ramp_track, normalise=False)
    chi[0, 2].backward()  # d kappa(sigma) / d sigma on the entry ramp = 0.01 / 20
    np.testing.assert_allclose(s.grad[0].numpy(), [0, 0, 0.0005, 0, 0, 0], atol=1e-15)


def test_bad_shape(ramp_track):
    with pytest.raises(ValueError, match="shape"):
        features(torch.zeros(3, 4, dtype=torch.float64), ramp_track)


def test_constants_first_built_in_inference_mode_serve_autograd():
    """A rollout's forward runs in inference mode; the cached constants it builds must still be
    usable by a differentiable call afterwards (bug: "Inference tensors cannot be saved")."""

    def road() -> Track:
        curve = Curve(kappa=1 / 200, arc=20.0, entry=10.0, exit=10.0)
        return Track.from_curves([curve], [30.0, 30.0], name="inference-mode")

    def gradient(track: Track) -> torch.Tensor:
        s = torch.tensor([[0.0, 0.0, 35.0, 0.2, 0.01]], dtype=torch.float64, requires_grad=True)
        features(s, track).sum().backward()
        assert s.grad is not None
        return s.grad

    track = road()
    with torch.inference_mode():
        features(torch.zeros(1, 5, dtype=torch.float64), track)
    expected = gradient(road())  # constants first built with autograd on
    assert expected[0, 2] != 0 and expected[0, 3] != 0  # d and the road ahead both matter
    torch.testing.assert_close(gradient(track), expected, rtol=0, atol=0)
