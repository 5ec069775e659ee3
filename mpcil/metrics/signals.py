"""Signal-level metric functions: steering reversal rate and lateral jerk (paper sec. 4.4).

Pure numpy/scipy functions on 1-D arrays sampled every ``dt`` seconds. The registered metrics in
:mod:`mpcil.metrics.builtin` apply them to trajectories; the synthetic human driver calibrates
itself with them, so both see exactly the same definitions (docs/metrics.md).
"""

from __future__ import annotations

import numpy as np
from scipy import signal as _sps

__all__ = [
    "butter_lowpass_filtfilt",
    "stationary_points",
    "count_upward_reversals",
    "steering_reversals",
    "srr_per_minute",
    "lateral_jerk_signal",
]


def _as_signal(x: np.ndarray, name: str, min_len: int = 2) -> np.ndarray:
    arr = np.asarray(x, dtype=float)
    if arr.ndim != 1 and arr.ndim > 0 and arr.size == max(arr.shape):
        arr = arr.reshape(-1)  # a row or column vector
    if arr.ndim != 1:
        raise ValueError(f"{name} must be a 1-D array, got shape {np.shape(x)}")
    if arr.size < min_len:
        raise ValueError(f"{name} needs at least {min_len} samples, got {arr.size}")
    if not np.all(np.isfinite(arr)):
        bad = int(np.flatnonzero(~np.isfinite(arr))[0])
        raise ValueError(f"{name} must be finite; sample {bad} is {arr[bad]}")
    return arr


def _check_dt(dt: float) -> float:
    dt = float(dt)
    if not np.isfinite(dt) or dt <= 0:
        raise ValueError(f"dt must be a positive number of seconds, got {dt}")
    return dt


def butter_lowpass_filtfilt(
    x: np.ndarray, dt: float, cutoff_hz: float, order: int = 2
) -> np.ndarray:
    """Zero-phase Butterworth low-pass: ``order``-th order filter run forward then backward.

    The filter is designed with ``scipy.signal.butter(order, cutoff_hz, fs=1/dt)`` as
    second-order sections and applied with ``scipy.signal.sosfiltfilt``. The edges are padded by
    odd (point-symmetric) extension of ``3 * order`` samples with the filter state initialised to
    the steady state of the first sample, which is what MATLAB's ``filtfilt`` does for a
    2nd-order filter (3 x (filter length - 1) = 6 samples), the setting of Markkula & Engstrom's
    reference implementation. The overall magnitude response is ``|H|^2`` (-6 dB at the cutoff).

    Args:
        x: the 1-D signal, finite.
        dt: sample time (s).
        cutoff_hz: cutoff frequency, in (0, Nyquist).
        order: filter order.

    Returns:
        The filtered signal, same length.

    Raises:
        ValueError: a bad signal, dt, cutoff or order, or a signal too short for the padding.
    """
    dt = _check_dt(dt)
    arr = _as_signal(x, "signal")
    order = int(order)
    if order < 1:
        raise ValueError(f"filter order must be a positive integer, got {order}")
    fs = 1.0 / dt
    cutoff_hz = float(cutoff_hz)
    if not (0.0 < cutoff_hz < fs / 2):
        raise ValueError(
            f"cutoff_hz must lie in (0, Nyquist = {fs / 2:g} Hz) for dt = {dt:g} s, got {cutoff_hz:g}"
        )
    padlen = 3 * order
    if arr.size <= padlen:
        raise ValueError(
            f"a {order}-th order forward-backward filter needs more than {padlen} samples, "
            f"got {arr.size}"
        )
    sos = _sps.butter(order, cutoff_hz, btype="low", fs=fs, output="sos")
    return _sps.sosfiltfilt(sos, arr, padtype="odd", padlen=padlen)


def stationary_points(x: np.ndarray) -> np.ndarray:
    """Indices of the stationary points of a sampled signal (Markkula & Engstrom 2006).

    Sample ``k`` (``0 <= k <= n-2``) is stationary when the backward difference into it and the
    forward difference out of it have strictly opposite signs (a local extremum), or when the
    backward difference into it is zero (a flat stretch; the first sample, whose backward
    difference is defined as 0, is therefore always included). The last sample never is.

    Args:
        x: the sampled signal.

    Returns:
        The indices, increasing.
    """
    arr = np.asarray(x, dtype=float).reshape(-1)
    if arr.size < 2:
        return np.zeros(0, dtype=int)
    back = np.concatenate([[0.0], np.diff(arr)])  # back[k] = x[k] - x[k-1], back[0] = 0
    s_in, s_out = np.sign(back[:-1]), np.sign(back[1:])
    return np.flatnonzero((np.abs(s_in - s_out) == 2) | (back[:-1] == 0))


def count_upward_reversals(x: np.ndarray, extrema: np.ndarray, gap: float) -> int:
    """Upward reversals of at least ``gap`` between the stationary points ``extrema`` of ``x``.

    Moving-pointer rule: the pointer starts at the first stationary point; a later stationary
    point more than ``gap`` above the pointer is a reversal and the pointer moves to it; a point
    at or below the pointer moves the pointer down to it; anything else is skipped.

    Args:
        x: the signal (degrees).
        extrema: indices from :func:`stationary_points`.
        gap: the reversal threshold (degrees).

    Returns:
        The number of reversals.
    """
    values = np.asarray(x, dtype=float)[np.asarray(extrema, dtype=int)]
    if values.size == 0:
        return 0
    count = 0
    ref = values[0]
    for v in values[1:]:
        if v - ref > gap:
            count += 1
            ref = v
        elif v <= ref:
            ref = v
    return count


def steering_reversals(
    wheel_angle_rad: np.ndarray, dt: float, gap_deg: float = 5.0, cutoff_hz: float | None = 0.6
) -> int:
    """Number of steering-wheel reversals larger than ``gap_deg`` (Markkula & Engstrom 2006).

    The wheel angle (rad) is converted to degrees, low-passed by a 2nd-order Butterworth at
    ``cutoff_hz`` applied forward-backward (``cutoff_hz=None``: unfiltered), its stationary
    points found, and the reversals counted upward on the signal and upward on the negated
    signal (i.e. downward), with the moving-pointer rule of :func:`count_upward_reversals`.

    Args:
        wheel_angle_rad: steering-wheel angle (rad), 1-D, finite.
        dt: sample time (s).
        gap_deg: reversal threshold (degrees; the paper: 5).
        cutoff_hz: low-pass cutoff (Hz; the paper: 0.6), or None.

    Returns:
        The number of reversals.

    Raises:
        ValueError: a bad signal, dt, gap or cutoff.
    """
    dt = _check_dt(dt)
    gap_deg = float(gap_deg)
    if not np.isfinite(gap_deg) or gap_deg <= 0:
        raise ValueError(f"gap_deg must be a positive angle in degrees, got {gap_deg}")
    theta = np.degrees(_as_signal(wheel_angle_rad, "wheel_angle_rad"))
    if cutoff_hz is not None:
        theta = butter_lowpass_filtfilt(theta, dt, cutoff_hz, order=2)
    ext = stationary_points(theta)
    return count_upward_reversals(theta, ext, gap_deg) + count_upward_reversals(
        -theta, ext, gap_deg
    )


def srr_per_minute(
    wheel_angle_rad: np.ndarray, dt: float, gap_deg: float = 5.0, cutoff_hz: float | None = 0.6
) -> float:
    """Steering reversal rate in reversals per minute (paper sec. 4.4; Markkula & Engstrom 2006).

    ``steering_reversals(...) / duration * 60`` with ``duration = (n - 1) * dt``, the time
    spanned by the ``n`` samples (as in the reference MATLAB implementation). Example:
    ``[0, 6, 2, 8, 7, 1, 3, 0]`` degrees at 1 Hz, unfiltered, gap 5 -> 3 reversals in 7 s
    = 25.714 per minute.

    Args:
        wheel_angle_rad: steering-wheel angle (rad), 1-D, finite.
        dt: sample time (s).
        gap_deg: reversal threshold (degrees).
        cutoff_hz: low-pass cutoff (Hz), or None for unfiltered.

    Returns:
        Reversals per minute.

    Raises:
        ValueError: a bad signal, dt, gap or cutoff.
    """
    n_rev = steering_reversals(wheel_angle_rad, dt, gap_deg=gap_deg, cutoff_hz=cutoff_hz)
    duration = (np.asarray(wheel_angle_rad).size - 1) * float(dt)
    return 60.0 * n_rev / duration


def lateral_jerk_signal(
    a_y: np.ndarray, dt: float, cutoff_hz: float | None = 0.5, order: int = 4
) -> np.ndarray:
    """Lateral jerk signal ``j_y = d a_y / dt`` (m/s^3), same length as ``a_y``.

    mpcil's definition (the paper does not state one): the lateral acceleration (m/s^2) is
    low-passed by an ``order``-th order Butterworth at ``cutoff_hz`` applied forward-backward
    (:func:`butter_lowpass_filtfilt`; ``cutoff_hz=None``: unfiltered), then differentiated with
    second-order central differences (one-sided at the two ends, ``numpy.gradient``). The metric
    ``lateral_jerk`` reports the mean and std of ``|j_y|``.

    Args:
        a_y: lateral acceleration (m/s^2), 1-D, finite.
        dt: sample time (s).
        cutoff_hz: low-pass cutoff (Hz), or None for unfiltered.
        order: Butterworth order.

    Returns:
        ``j_y`` (m/s^3), same length as ``a_y``.

    Raises:
        ValueError: a bad signal, dt or cutoff.
    """
    dt = _check_dt(dt)
    a = _as_signal(a_y, "a_y")
    if cutoff_hz is not None:
        a = butter_lowpass_filtfilt(a, dt, cutoff_hz, order=order)
    return np.gradient(a, dt, edge_order=2 if a.size >= 3 else 1)
