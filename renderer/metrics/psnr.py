"""Peak signal-to-noise ratio of two luma (or single-channel) frames."""

from __future__ import annotations

import math

import numpy as np

PSNR_CAP_DB = 100.0


def mse(reference: np.ndarray, distorted: np.ndarray) -> float:
    """Mean squared error ``MSE = mean((ref - dist)^2)``, accumulated in float64.

    For 8-bit inputs the float64 sum is exact (squared differences are integers and their
    sum stays far below 2**53), so MSE matches ffmpeg's integer sum of squared errors.
    """
    _check_pair(reference, distorted)
    d = np.subtract(reference, distorted, dtype=np.float64).ravel()
    return float(np.dot(d, d)) / d.size


def psnr_from_mse(value: float, peak: float = 255.0, cap: float = PSNR_CAP_DB) -> float:
    """``PSNR = 10 log10(peak^2 / MSE)`` in dB, limited to ``cap`` (identical frames)."""
    if value <= 0.0:
        return cap
    return min(cap, 10.0 * math.log10(peak * peak / value))


def psnr(reference: np.ndarray, distorted: np.ndarray, *, peak: float = 255.0,
         cap: float = PSNR_CAP_DB) -> float:
    """PSNR of one frame pair: ``10 log10(peak^2 / MSE)`` dB, ``cap`` when MSE = 0.

    ``peak`` is 255 for 8-bit samples whatever their range (limited-range Y is not
    rescaled), which is also what ffmpeg's ``psnr`` filter uses for ``psnr_y``.
    Reference: e.g. Z. Wang and A. C. Bovik, "Mean squared error: love it or leave it?",
    IEEE Signal Processing Magazine 26(1), 2009, eq. (2).
    """
    return psnr_from_mse(mse(reference, distorted), peak, cap)


def _check_pair(a: np.ndarray, b: np.ndarray) -> None:
    if a.shape != b.shape:
        raise ValueError(f"frames differ in shape: {a.shape} vs {b.shape}")
    if a.size == 0:
        raise ValueError("empty frames")
