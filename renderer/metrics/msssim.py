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
from numpy.lib.stride_tricks import as_strided

WEIGHTS = (0.0448, 0.2856, 0.3001, 0.2363, 0.1333)
WINDOW = 11
SIGMA = 1.5
K1, K2, L = 0.01, 0.03, 255.0
_BLOCK = 16  # output rows/columns per matmul block: fewest flops that BLAS still runs fast
_STRIP = 48  # output rows per strip: ~12 maps of 48 x 1910 floats stay in L2/L3 cache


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
    """(block, block + k - 1) matrix whose rows are the kernel shifted by one sample."""
    g = np.frombuffer(taps, dtype=np.float32)
    t = np.zeros((block, block + len(g) - 1), np.float32)
    for i in range(block):
        t[i, i:i + len(g)] = g
    return t


def _filter_cols(x: np.ndarray, band: np.ndarray, out: np.ndarray) -> None:
    """'valid' correlation along axis 1: out[:, c:c+B] = x[:, c:c+B+k-1] @ band.T for every
    block of B output columns, as one batched matmul over strided views (no copies)."""
    b, span = band.shape
    h, w = x.shape
    wo = w - span + b
    nb = wo // b
    it = x.itemsize
    bt = band.T
    if nb:
        xv = as_strided(x, shape=(nb, h, span), strides=(b * it, x.strides[0], it))
        ov = as_strided(out, shape=(nb, h, b), strides=(b * it, out.strides[0], it))
        np.matmul(xv, bt, out=ov)
    c = nb * b
    if c < wo:
        n = wo - c
        np.matmul(x[:, c:], bt[:n + span - b, :n], out=out[:, c:])


def _filter_rows(x: np.ndarray, band: np.ndarray, out: np.ndarray) -> None:
    """'valid' correlation along axis 0, blocks of B output rows in one batched matmul."""
    b, span = band.shape
    h, w = x.shape
    ho = h - span + b
    nb = ho // b
    if nb:
        xv = as_strided(x, shape=(nb, span, w), strides=(b * x.strides[0], x.strides[0],
                                                         x.itemsize))
        np.matmul(band, xv, out=out[:nb * b].reshape(nb, b, w))
    r = nb * b
    if r < ho:
        n = ho - r
        np.matmul(band[:n, :n + span - b], x[r:], out=out[r:])


def _valid_filter(x: np.ndarray, g: np.ndarray) -> np.ndarray:
    """Separable 'valid' correlation of a 2-D float32 array with the 1-D kernel ``g``."""
    x = np.ascontiguousarray(x, dtype=np.float32)
    band = _band(_BLOCK, np.asarray(g, np.float32).tobytes())
    k = len(g)
    tmp = np.empty((x.shape[0], x.shape[1] - k + 1), np.float32)
    _filter_cols(x, band, tmp)
    out = np.empty((x.shape[0] - k + 1, tmp.shape[1]), np.float32)
    _filter_rows(tmp, band, out)
    return out


def downsample(x: np.ndarray) -> np.ndarray:
    """2x2 average then keep every second sample, as msssim.m (odd edges averaged with
    themselves, i.e. MATLAB's 'symmetric' padding)."""
    h, w = x.shape
    if h % 2 or w % 2:
        x = np.pad(x, ((0, h % 2), (0, w % 2)), mode="edge")
    pairs = x[0::2] + x[1::2]  # whole rows: contiguous and cheap
    out = pairs[:, 0::2] + pairs[:, 1::2]
    out *= np.float32(0.25)
    return out


def _scale_terms(u: np.ndarray, v: np.ndarray, g: np.ndarray, c1: float, c2: float,
                 offset: float, last: bool, want_sse: bool = False) -> tuple[float, float]:
    """Mean cs (or, at the last scale, mean ssim) from u = x + y - 2 offset, v = x - y.

    With sigma_u^2 = sigma_x^2 + sigma_y^2 + 2 sigma_xy and sigma_v^2 = sigma_x^2 +
    sigma_y^2 - 2 sigma_xy, the cs term is exactly
    (sigma_u^2 - sigma_v^2 + 2 C2) / (sigma_u^2 + sigma_v^2 + 2 C2), and with
    mu_u = mu_x + mu_y, mu_v = mu_x - mu_y the luminance term is
    (mu_u^2 - mu_v^2 + 2 C1) / (mu_u^2 + mu_v^2 + 2 C1).

    The frame is processed in strips of output rows so that the dozen temporary maps stay
    in cache. Also returns sum(v^2) (the SSE of x - y) when ``want_sse``.
    """
    k = len(g)
    band = _band(_BLOCK, g.tobytes())
    h, w = u.shape
    ho, wo = h - k + 1, w - k + 1
    rows = min(_STRIP, ho)
    span = rows + k - 1
    f32 = np.float32
    sq = np.empty((span, w), f32)
    vbuf = [np.empty((rows, w), f32) for _ in range(4)]
    mu, mv, su, sv, num = (np.empty((rows, wo), f32) for _ in range(5))
    two_c1, two_c2, two_off = f32(2.0 * c1), f32(2.0 * c2), f32(2.0 * offset)
    total = 0.0
    sse = 0.0
    for r0 in range(0, ho, rows):
        n = min(rows, ho - r0)
        m = n + k - 1
        us, vs = u[r0:r0 + m], v[r0:r0 + m]
        # Rows first: the pass across columns is the slower one (small BLAS blocks), and
        # after the row pass it has k - 1 fewer rows to do.
        fu, fv, fu2, fv2 = (b[:n] for b in vbuf)
        _filter_rows(us, band, fu)
        _filter_rows(vs, band, fv)
        np.multiply(us, us, out=sq[:m])
        _filter_rows(sq[:m], band, fu2)
        np.multiply(vs, vs, out=sq[:m])
        if want_sse:  # rows r0..r0+n of v^2 belong to this strip only; the tail to the last
            sse += float(sq[:n].sum(dtype=np.float64))
            if r0 + n == ho:
                sse += float(sq[n:m].sum(dtype=np.float64))
        _filter_rows(sq[:m], band, fv2)
        mu_, mv_, su_, sv_, num_ = (a[:n] for a in (mu, mv, su, sv, num))
        _filter_cols(fu, band, mu_)
        _filter_cols(fv, band, mv_)
        _filter_cols(fu2, band, su_)
        _filter_cols(fv2, band, sv_)
        # sigma_u^2 = w*u^2 - mu_u^2, sigma_v^2 likewise (mu_u is offset by -2 offset: fine,
        # variances do not depend on it)
        np.multiply(mv_, mv_, out=mv_)
        sv_ -= mv_
        t = np.multiply(mu_, mu_, out=num_)
        su_ -= t
        np.subtract(su_, sv_, out=num_)
        num_ += two_c2
        su_ += sv_
        su_ += two_c2
        num_ /= su_  # cs map
        if last:
            # luminance term from the true mu_u = mu + 2 offset and mu_v (offset-free)
            mu_ += two_off
            np.multiply(mu_, mu_, out=mu_)
            np.subtract(mu_, mv_, out=su_)
            su_ += two_c1
            mu_ += mv_
            mu_ += two_c1
            su_ /= mu_
            num_ *= su_
        total += float(num_.sum(dtype=np.float64))
    return total / (ho * wo), sse


def msssim(reference: np.ndarray, distorted: np.ndarray, *, weights=WEIGHTS,
           window: int = WINDOW, sigma: float = SIGMA, k1: float = K1, k2: float = K2,
           peak: float = L) -> float:
    """MS-SSIM of two (H, W) frames (any real dtype), in [0, 1]; 1 for identical frames.

    Raises ValueError when the short side is below ``min_size()`` (161 px by default).
    """
    return msssim_and_sse(reference, distorted, weights=weights, window=window, sigma=sigma,
                          k1=k1, k2=k2, peak=peak)[0]


def msssim_and_sse(reference: np.ndarray, distorted: np.ndarray, *, weights=WEIGHTS,
                   window: int = WINDOW, sigma: float = SIGMA, k1: float = K1,
                   k2: float = K2, peak: float = L,
                   want_sse: bool = False) -> tuple[float, float]:
    """MS-SSIM and, if ``want_sse``, the sum of squared differences (x - y)^2 computed on
    the way (exact for 8-bit input: float32 holds the integer squares exactly)."""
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
    sse = 0.0
    for j, beta in enumerate(weights):
        last = j == len(weights) - 1
        value, part = _scale_terms(u, v, g, c1, c2, offset, last, want_sse and j == 0)
        sse += part
        result *= max(value, 0.0) ** beta
        if not last:
            u, v = downsample(u), downsample(v)
    return float(result), sse
