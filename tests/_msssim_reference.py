"""The float64 MS-SSIM of the definition, for tests to compare against, and the textured
test images they use.

MS-SSIM from the formulas of Wang, Simoncelli and Bovik 2003 / the authors' msssim.m, in
float64, directly on x and y: scipy's ``correlate2d`` with the 11x11 Gaussian window
(sigma 1.5) in 'valid' mode, no u/v rewrite, no centring, no skipping, no clamping beyond
max(., 0).
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import gaussian_filter
from scipy.signal import correlate2d

WEIGHTS = (0.0448, 0.2856, 0.3001, 0.2363, 0.1333)


def msssim_definition(a: np.ndarray, b: np.ndarray) -> float:
    x, y = a.astype(np.float64), b.astype(np.float64)
    t = np.arange(11) - 5.0
    win = np.exp(-(t[:, None] ** 2 + t[None, :] ** 2) / (2 * 1.5**2))
    win /= win.sum()
    c1, c2 = (0.01 * 255) ** 2, (0.03 * 255) ** 2
    result = 1.0
    for j, beta in enumerate(WEIGHTS):
        mx, my = correlate2d(x, win, "valid"), correlate2d(y, win, "valid")
        sxx = correlate2d(x * x, win, "valid") - mx * mx
        syy = correlate2d(y * y, win, "valid") - my * my
        sxy = correlate2d(x * y, win, "valid") - mx * my
        cs = (2 * sxy + c2) / (sxx + syy + c2)
        if j < len(WEIGHTS) - 1:
            value = cs.mean()
            # imfilter(ones(2)/4, 'symmetric', 'same') then (1:2:end): average each pixel
            # with its right/lower neighbours (the edge row/column repeated) and keep odd ones
            x, y = (np.pad(z, ((0, 1), (0, 1)), mode="symmetric") for z in (x, y))
            x, y = ((z[:-1, :-1] + z[1:, :-1] + z[:-1, 1:] + z[1:, 1:]) / 4 for z in (x, y))
            x, y = x[::2, ::2], y[::2, ::2]
        else:
            value = (((2 * mx * my + c1) / (mx * mx + my * my + c1)) * cs).mean()
        result *= max(value, 0.0) ** beta
    return result


def textured(h: int, w: int, seed: int) -> np.ndarray:
    """uint8 image: smooth structure (Gaussian-filtered noise, sigma 6) plus fine noise."""
    rng = np.random.default_rng(seed)
    smooth = gaussian_filter(rng.normal(0, 1, (h, w)), 6)
    img = 128 + 90 * smooth / np.abs(smooth).max() + rng.normal(0, 8, (h, w))
    return np.clip(np.round(img), 0, 255).astype(np.uint8)
