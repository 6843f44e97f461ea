"""Multi-scale structural similarity (MS-SSIM) of two luma frames.

Z. Wang, E. P. Simoncelli and A. C. Bovik, "Multi-scale structural similarity for image
quality assessment", Proc. 37th Asilomar Conference on Signals, Systems and Computers, 2003,
following the authors' reference code ``msssim.m`` / ``ssim_index_new.m``.

At scale j = 1..M, with a Gaussian window w (11x11, sigma 1.5, sum 1) applied in 'valid' mode
(no padding):

    mu_x = w * x,  sigma_x^2 = w * x^2 - mu_x^2,  sigma_xy = w * (x y) - mu_x mu_y
    cs_j = mean( (2 sigma_xy + C2) / (sigma_x^2 + sigma_y^2 + C2) )
    l    = (2 mu_x mu_y + C1) / (mu_x^2 + mu_y^2 + C1)
    ssim_M = mean( l * (2 sigma_xy + C2) / (sigma_x^2 + sigma_y^2 + C2) )

C1 = (0.01 L)^2, C2 = (0.03 L)^2, L = 255. Between scales both images are low-passed with a
2x2 average and every second sample is kept (``imfilter(img, ones(2)/4, 'symmetric', 'same')``
then ``img(1:2:end, 1:2:end)``; an odd last row/column is averaged with itself). Then

    MS-SSIM = prod_{j<M} max(cs_j, 0)^beta_j * max(ssim_M, 0)^beta_M

with beta = (0.0448, 0.2856, 0.3001, 0.2363, 0.1333). The clamp at 0 is ours: msssim.m would
return a complex number for a negative mean (anti-correlated images); 0 is the natural floor.

Implementation: the separable 'valid' Gaussian filter is a banded matrix product computed
block-wise with BLAS, in float32. The formulas are evaluated on u = x + y and v = x - y
(exact algebraic rewrite, see ``_scale_terms``), which needs four filtered maps instead of
five; u is centred on the frames' global mean so that ``w * u^2 - mu_u^2`` loses little to
float32 cancellation. Agreement with a float64 direct implementation: ~1e-7 (tests).
"""

from __future__ import annotations

import functools

import numpy as np

WEIGHTS = (0.0448, 0.2856, 0.3001, 0.2363, 0.1333)
WINDOW = 11
SIGMA = 1.5
K1, K2, L = 0.01, 0.03, 255.0
_BLOCK = 16  # fastest of 16..128 for 1080p on a Haswell-class core (bench)


def gaussian_1d(size: int = WINDOW, sigma: float = SIGMA) -> np.ndarray:
    """Normalised 1-D Gaussian; its outer product with itself is MATLAB's
    ``fspecial('gaussian', size, sigma)``."""
    x = np.arange(size, dtype=np.float64) - (size - 1) / 2
    g = np.exp(-(x * x) / (2 * sigma * sigma))
    return g / g.sum()


def min_size(scales: int = len(WEIGHTS), window: int = WINDOW) -> int:
    """Smallest frame side for which every scale still holds one 'valid' window.

    Scale sizes are n, ceil(n/2), ceil(n/4)...; for 5 scales and an 11-tap window: 161.
    """
    n = window
    for _ in range(scales - 1):
        n = 2 * n - 1
    return n


@functools.lru_cache(maxsize=8)
def _band(block: int, taps: bytes) -> np.ndarray:
    g = np.frombuffer(taps, dtype=np.float32)
    t = np.zeros((block, block + len(g) - 1), np.float32)
    for i in range(block):
        t[i, i:i + len(g)] = g
    return t


def _valid_filter(x: np.ndarray, g: np.ndarray) -> np.ndarray:
    """Separable 'valid' correlation of a 2-D float32 array with the 1-D kernel ``g``."""
    k = len(g)
    band = _band(_BLOCK, g.astype(np.float32).tobytes())
    h, w = x.shape
    ho, wo = h - k + 1, w - k + 1
    # Columns: out[:, c:c+n] = x[:, c:c+n+k-1] @ band[:n, :n+k-1].T (a strided view, no copy).
    tmp = np.empty((h, wo), np.float32)
    bt = band.T
    for c in range(0, wo, _BLOCK):
        n = min(_BLOCK, wo - c)
        np.matmul(x[:, c:c + n + k - 1], bt[:n + k - 1, :n], out=tmp[:, c:c + n])
    out = np.empty((ho, wo), np.float32)
    for r in range(0, ho, _BLOCK):
        n = min(_BLOCK, ho - r)
        np.matmul(band[:n, :n + k - 1], tmp[r:r + n + k - 1], out=out[r:r + n])
    return out


def downsample(x: np.ndarray) -> np.ndarray:
    """2x2 average then keep every second sample, as msssim.m (odd edges averaged with
    themselves, i.e. MATLAB's 'symmetric' padding)."""
    h, w = x.shape
    if h % 2 or w % 2:
        x = np.pad(x, ((0, h % 2), (0, w % 2)), mode="edge")
    h2, w2 = x.shape[0] // 2, x.shape[1] // 2
    s = x.reshape(h2, 2, w2, 2)
    out = s[:, 0, :, 0] + s[:, 0, :, 1]
    out += s[:, 1, :, 0]
    out += s[:, 1, :, 1]
    out *= np.float32(0.25)
    return out


def _scale_terms(u: np.ndarray, v: np.ndarray, g: np.ndarray, c1: float, c2: float,
                 offset: float, last: bool) -> float:
    """Mean cs (or, at the last scale, mean ssim) from u = x + y - 2 offset, v = x - y.

    With sigma_u^2 = sigma_x^2 + sigma_y^2 + 2 sigma_xy and sigma_v^2 = sigma_x^2 +
    sigma_y^2 - 2 sigma_xy, the cs term is exactly
    (sigma_u^2 - sigma_v^2 + 2 C2) / (sigma_u^2 + sigma_v^2 + 2 C2), and with
    mu_u = mu_x + mu_y, mu_v = mu_x - mu_y the luminance term is
    (mu_u^2 - mu_v^2 + 2 C1) / (mu_u^2 + mu_v^2 + 2 C1).
    """
    mu = _valid_filter(u, g)
    mv = _valid_filter(v, g)
    su = _valid_filter(u * u, g)
    sv = _valid_filter(v * v, g)
    mu2 = mu * mu
    mv2 = np.multiply(mv, mv, out=mv)
    su -= mu2  # sigma_u^2
    sv -= mv2  # sigma_v^2
    num = su - sv
    num += np.float32(2.0 * c2)
    su += sv
    su += np.float32(2.0 * c2)
    num /= su  # cs map
    if not last:
        return float(num.mean(dtype=np.float64))
    # luminance: the true mu_u is mu + 2 offset; mu_v is offset-free
    mu += np.float32(2.0 * offset)
    np.multiply(mu, mu, out=mu2)
    lum = mu2 - mv2
    lum += np.float32(2.0 * c1)
    mu2 += mv2
    mu2 += np.float32(2.0 * c1)
    lum /= mu2
    lum *= num
    return float(lum.mean(dtype=np.float64))


def msssim(reference: np.ndarray, distorted: np.ndarray, *, weights=WEIGHTS,
           window: int = WINDOW, sigma: float = SIGMA, k1: float = K1, k2: float = K2,
           peak: float = L) -> float:
    """MS-SSIM of two (H, W) frames (any real dtype), in [0, 1]; 1 for identical frames.

    Raises ValueError when the short side is below ``min_size()`` (161 px by default).
    """
    if reference.shape != distorted.shape or reference.ndim != 2:
        raise ValueError(f"frames must be equal 2-D shapes, got {reference.shape} and "
                         f"{distorted.shape}")
    need = min_size(len(weights), window)
    if min(reference.shape) < need:
        raise ValueError(f"MS-SSIM with {len(weights)} scales and a {window}x{window} window "
                         f"needs frames of at least {need}x{need} px, got "
                         f"{reference.shape[1]}x{reference.shape[0]}")
    g = gaussian_1d(window, sigma).astype(np.float32)
    c1, c2 = (k1 * peak) ** 2, (k2 * peak) ** 2
    # u and v straight from the input (uint8 frames need no separate float copies).
    u = np.add(reference, distorted, dtype=np.float32)
    v = np.subtract(reference, distorted, dtype=np.float32)
    # Centre u on the frames' global mean so that second moments lose little to float32
    # cancellation; variances do not depend on it and the luminance term adds it back.
    offset = 0.5 * float(u.mean(dtype=np.float64))
    u -= np.float32(2.0 * offset)
    result = 1.0
    for j, beta in enumerate(weights):
        last = j == len(weights) - 1
        value = _scale_terms(u, v, g, c1, c2, offset, last)
        result *= max(value, 0.0) ** beta
        if not last:
            u, v = downsample(u), downsample(v)
    return float(result)
