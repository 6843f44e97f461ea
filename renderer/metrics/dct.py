"""Video-DCT: the DCT-based video quality metric of F. Xiao (2000), frame by frame.

F. Xiao, "DCT-based Video Quality Evaluation", final project report, EE392J, Stanford
University, 2000 (the metric MSU VQMT calls "DCT"). The step-by-step algorithm, with the
source of every constant, is in docs/metrics.md; every choice is a keyword argument here.

For 8x8 blocks b of the (luma) frame and AC frequencies (u, v) != (0, 0):

    C_b(u, v)   orthonormal 2-D DCT-II of the block (so DC = 8 x block mean)
    LC_b(u, v) = C_b(u, v) / DC_b * (DC_b / dc_ref)^exponent,  DC_b clamped to >= dc_min
    JND_b(u, v) = LC_b(u, v) * q_norm / Q(u, v)       (Q: MPEG-2 default intra matrix)
    D_b(u, v)  = |JND_ref - JND_dist|
    frame value = mean_weight * mean(D) + max_weight * max(D)

0 for identical frames; larger is worse.
"""

from __future__ import annotations

import numpy as np

# ISO/IEC 13818-2 (MPEG-2 video), 6.3.11: default intra_quantiser_matrix, rows = vertical
# frequency u, columns = horizontal frequency v (the same as MPEG-1, ISO/IEC 11172-2 2.4.3.2).
MPEG2_INTRA_QUANT = np.array([
    [8, 16, 19, 22, 26, 27, 29, 34],
    [16, 16, 22, 24, 27, 29, 34, 37],
    [19, 22, 26, 27, 29, 34, 34, 38],
    [22, 22, 26, 27, 29, 34, 37, 40],
    [22, 26, 27, 29, 32, 35, 40, 48],
    [26, 27, 29, 32, 35, 40, 48, 58],
    [26, 27, 29, 34, 38, 46, 56, 69],
    [27, 29, 35, 38, 46, 56, 69, 83],
], dtype=np.float64)

BLOCK = 8
DC_REF = 1024.0  # DC of a mid-grey (128) block in the orthonormal 8x8 DCT: 8 x 128
EXPONENT = 0.65
DC_MIN = 1.0
Q_NORM = 16.0  # MPEG-2 step = quantiser_scale * Q / 16, so Q = 16 is the neutral weight
MEAN_WEIGHT = 1000.0
MAX_WEIGHT = 0.005 * 1000.0


def dct_matrix(n: int = BLOCK) -> np.ndarray:
    """Orthonormal DCT-II matrix: ``D[k, i] = a(k) cos(pi (2i + 1) k / 2n)``,
    a(0) = sqrt(1/n), a(k) = sqrt(2/n). ``D @ X @ D.T`` is the 2-D DCT of an n x n block."""
    k = np.arange(n)[:, None]
    i = np.arange(n)[None, :]
    d = np.cos(np.pi * (2 * i + 1) * k / (2 * n)) * np.sqrt(2.0 / n)
    d[0] /= np.sqrt(2.0)
    return d


# Row-major flattened 8x8 block b times _KRON is the flattened D b D^T: both 1-D passes as
# one (blocks x 64) @ (64 x 64) matrix product, which BLAS runs far better than 8-wide ones.
_KRON = np.kron(dct_matrix(), dct_matrix()).T.astype(np.float32)


def block_dct(frame: np.ndarray) -> np.ndarray:
    """Orthonormal 8x8 DCT of every whole block: float32 array (Hb, Wb, 8, 8) indexed
    [block row, block column, u, v]. A partial block row/column at the bottom/right edge
    is ignored (frames whose sides are multiples of 8 lose nothing)."""
    h, w = frame.shape
    hb, wb = h // BLOCK, w // BLOCK
    if hb == 0 or wb == 0:
        raise ValueError(f"frame {w}x{h} is smaller than one 8x8 block")
    blocks = frame[: hb * BLOCK, : wb * BLOCK].reshape(hb, BLOCK, wb, BLOCK)
    rows = np.ascontiguousarray(blocks.transpose(0, 2, 1, 3), dtype=np.float32)
    return (rows.reshape(-1, BLOCK * BLOCK) @ _KRON).reshape(hb, wb, BLOCK, BLOCK)


def jnd(frame: np.ndarray, *, dc_ref: float = DC_REF, exponent: float = EXPONENT,
        dc_min: float = DC_MIN, qmatrix: np.ndarray = MPEG2_INTRA_QUANT,
        q_norm: float = Q_NORM) -> np.ndarray:
    """AC coefficients of ``frame`` in JND units (DC positions set to 0), shape (Hb,Wb,8,8).

    LC = C / DC * (DC / dc_ref)^exponent = C * DC^(exponent - 1) / dc_ref^exponent, then
    JND = LC * q_norm / Q(u, v).
    """
    c = block_dct(frame)
    flat = c.reshape(-1, BLOCK * BLOCK)
    dc = np.maximum(flat[:, 0].astype(np.float64), dc_min)
    scale = (dc ** (exponent - 1.0) / dc_ref ** exponent).astype(np.float32)
    weight = (q_norm / np.asarray(qmatrix, dtype=np.float64)).astype(np.float32).ravel()
    weight[0] = 0.0  # DC is not compared
    flat *= scale[:, None]
    flat *= weight[None, :]
    return c


def dct_from_jnd(jnd_ref: np.ndarray, jnd_dist: np.ndarray, *,
                 mean_weight: float = MEAN_WEIGHT, max_weight: float = MAX_WEIGHT) -> float:
    """Pool |JND_ref - JND_dist| over the AC coefficients: mean_weight*mean + max_weight*max."""
    d = np.subtract(jnd_ref, jnd_dist)
    np.abs(d, out=d)
    n_ac = d.size // (BLOCK * BLOCK) * (BLOCK * BLOCK - 1)
    mean = float(d.sum(dtype=np.float64)) / n_ac
    return mean_weight * mean + max_weight * float(d.max())


def video_dct(reference: np.ndarray, distorted: np.ndarray, **params: float) -> float:
    """Video-DCT value of one frame pair (see the module docstring and docs/metrics.md).

    Keyword arguments: dc_ref, exponent, dc_min, qmatrix, q_norm (to ``jnd``) and
    mean_weight, max_weight (to ``dct_from_jnd``).
    """
    if reference.shape != distorted.shape or reference.ndim != 2:
        raise ValueError(f"frames must be equal 2-D shapes, got {reference.shape} and "
                         f"{distorted.shape}")
    pool = {k: params.pop(k) for k in ("mean_weight", "max_weight") if k in params}
    return dct_from_jnd(jnd(reference, **params), jnd(distorted, **params), **pool)
