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
    a = reference.reshape(reference.shape[0], -1) if reference.ndim > 1 else reference[None]
    b = distorted.reshape(a.shape)
    sse = 0.0
    for r in range(0, a.shape[0], 64):  # strips of rows: the float64 differences stay in cache
        d = np.subtract(a[r:r + 64], b[r:r + 64], dtype=np.float64).ravel()
        sse += float(np.dot(d, d))
    return sse / a.size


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
