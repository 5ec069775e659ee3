"""Steering reversal rate (Markkula & Engstrom 2006; paper sec. 4.4): known answers."""

from pathlib import Path

import numpy as np
import pytest
import scipy.io
from scipy import signal as sps

from mpcil import metrics
from mpcil.metrics.signals import (
    butter_lowpass_filtfilt,
    count_upward_reversals,
    srr_per_minute,
    stationary_points,
    steering_reversals,
)

DATA = Path(__file__).parent / "data" / "srr"
rad = np.radians


def test_reexported_from_package():
    assert metrics.srr_per_minute is srr_per_minute


def test_design_known_answer_unfiltered():
    # docs/metrics.md's known answer: 3 reversals in 7 s (duration = (n - 1) dt) = 25.714 per minute
    x = rad([0, 6, 2, 8, 7, 1, 3, 0])
    assert steering_reversals(x, 1.0, gap_deg=5.0, cutoff_hz=None) == 3
    assert srr_per_minute(x, 1.0, gap_deg=5.0, cutoff_hz=None) == pytest.approx(
        3 / 7 * 60, abs=1e-9
    )
    assert srr_per_minute(x, 1.0, gap_deg=5.0, cutoff_hz=None) == pytest.approx(25.714, abs=1e-3)


def test_hand_counted_sequences():
    # upward 0->6 and 2->8, downward 8->1: stationary points 0, 6, 2, 8, 1, 3 (last never counts)
    assert list(stationary_points([0, 6, 2, 8, 7, 1, 3, 0])) == [0, 1, 2, 3, 5, 6]
    # square wave: up 0->10 twice, down 10->0 once in 4 s
    assert steering_reversals(rad([0, 10, 0, 10, 0]), 1.0, 5.0, None) == 3
    assert srr_per_minute(rad([0, 10, 0, 10, 0]), 1.0, 5.0, None) == pytest.approx(45.0)
    # a monotonic ramp and a constant never reverse
    assert steering_reversals(rad(np.linspace(0, 90, 50)), 0.1, 5.0, None) == 0
    assert steering_reversals(np.zeros(30), 0.1, 5.0, None) == 0
    # the gap is strict: a swing of exactly 5 degrees is not a reversal, 5.01 is
    assert steering_reversals(rad([0, 5, 0]), 1.0, 5.0, None) == 0
    assert steering_reversals(rad([0, 5.01, 0]), 1.0, 5.0, None) == 1


def test_moving_pointer_follows_the_signal_down():
    # 0 -> -3 moves the pointer down, then -3 -> 3 is a 6-degree upward reversal
    assert count_upward_reversals(np.array([0.0, -3.0, 3.0]), np.arange(3), 5.0) == 1
    # 0 -> 4 -> 2 -> 6: 4 is not > 5 above 0, 2 does not lower the pointer below 0, 6 > 5
    assert count_upward_reversals(np.array([0.0, 4.0, 2.0, 6.0]), np.arange(4), 5.0) == 1


@pytest.mark.parametrize("dt, n", [(0.1, 601), (1 / 30, 1801)])
def test_design_known_answer_cosine(dt, n):
    # 10 cos(2 pi 0.25 t) deg over 60 s, 0.6 Hz filter, gap 5: extrema at t = 0, 2, ..., 58 s
    t = np.arange(n) * dt
    assert srr_per_minute(rad(10 * np.cos(2 * np.pi * 0.25 * t)), dt, 5.0, 0.6) == pytest.approx(
        29.0
    )


def test_filter_removes_small_fast_wiggles():
    # 601 samples: both components end at 0, so the forward-backward filter's odd extension
    # (which pins the filtered ends to the raw end values) adds no edge reversal
    t = np.arange(601) * 0.1
    slow = 10 * np.sin(2 * np.pi * 0.1 * t)  # 0 -> max, then 11 max <-> min swings
    fast = 4 * np.sin(2 * np.pi * 2.0 * t)  # 8 deg peak to peak at 2 Hz
    x = rad(slow + fast)
    assert steering_reversals(rad(slow), 0.1, 5.0, 0.6) == 12
    assert steering_reversals(x, 0.1, 5.0, 0.6) == 12
    assert steering_reversals(x, 0.1, 5.0, None) > 200


SEQUENCES = ["CurvedRoadBaseline", "CurvedRoadVisualTask", "CurvedRoadCognitiveTask"]
# tests/data/srr/README.md: reference reversals per minute
REFERENCE = {
    (3.0, 0.6): [12.0, 19.2, 19.2],
    (0.1, 2.0): [64.8, 93.6, 132.0],
    (5.0, 0.6): [7.2, 12.0, 7.2],
}


@pytest.mark.parametrize("gap, cutoff", list(REFERENCE))
def test_real_recordings_match_reference(gap, cutoff):
    mat = scipy.io.loadmat(DATA / "TestSequences.mat")
    fs = float(np.squeeze(mat["SampleRate_Hz"]))
    assert fs == 30.0
    for seq, ref in zip(SEQUENCES, REFERENCE[(gap, cutoff)]):
        wheel_deg = np.squeeze(mat[f"TestSequence_{seq}_deg"]).astype(float)
        assert wheel_deg.size == 751
        assert srr_per_minute(
            rad(wheel_deg), 1 / fs, gap_deg=gap, cutoff_hz=cutoff
        ) == pytest.approx(ref, abs=1e-9), seq


def test_filter_matches_matlab_filtfilt_padding():
    # MATLAB filtfilt (the reference implementation) pads 3 x (3 - 1) = 6 samples, odd extension
    rng = np.random.default_rng(0)
    x = np.cumsum(rng.normal(size=500))
    b, a = sps.butter(2, 0.6, fs=30.0)
    ref = sps.filtfilt(b, a, x, padtype="odd", padlen=6)
    np.testing.assert_allclose(
        butter_lowpass_filtfilt(x, 1 / 30, 0.6, order=2), ref, rtol=0, atol=1e-9
    )


def test_filtfilt_is_zero_phase_with_squared_gain():
    t = np.arange(0, 200, 0.1)
    x = np.sin(2 * np.pi * 0.3 * t)
    y = butter_lowpass_filtfilt(x, 0.1, 0.6, order=2)
    gain = 1 / (1 + (0.3 / 0.6) ** 4)  # |H|^2 of a 2nd-order Butterworth
    mid = slice(300, -300)
    np.testing.assert_allclose(y[mid], gain * x[mid], atol=2e-3)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(wheel_angle_rad=np.zeros(1), dt=0.1), "at least 2"),
        (dict(wheel_angle_rad=np.zeros((3, 3)), dt=0.1), "1-D"),
        (dict(wheel_angle_rad=np.array([0.0, np.nan, 1.0]), dt=0.1), "finite"),
        (dict(wheel_angle_rad=np.zeros(50), dt=0.0), "dt"),
        (dict(wheel_angle_rad=np.zeros(50), dt=0.1, gap_deg=-1.0), "gap_deg"),
        (dict(wheel_angle_rad=np.zeros(50), dt=0.1, cutoff_hz=5.0), "Nyquist"),
        (dict(wheel_angle_rad=np.zeros(5), dt=0.1), "more than 6"),
    ],
)
def test_bad_input_is_rejected(kwargs, match):
    with pytest.raises(ValueError, match=match):
        srr_per_minute(**kwargs)
