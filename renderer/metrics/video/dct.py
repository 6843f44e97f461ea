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

import threading
from collections.abc import Sequence
from typing import Any

import cv2
import numpy as np

from renderer.metrics.video.changes import BLOCK, blocks_changed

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


def _coefficient_matrix(qmatrix: np.ndarray, q_norm: float) -> np.ndarray:
    """(64, 64) float64 M such that a row-major flattened 8x8 block b times M is the
    flattened D b D^T with each AC coefficient already weighted by q_norm / Q(u, v), and the
    DC coefficient left as it is (it sets the block's scale). Both 1-D passes and the
    weighting are one (blocks x 64) @ (64 x 64) product, which BLAS runs far better than
    8-wide ones."""
    weight = (q_norm / np.asarray(qmatrix, dtype=np.float64)).ravel()
    weight[0] = 1.0
    return np.kron(dct_matrix(), dct_matrix()).T * weight[None, :]


_PLAIN_DCT = _coefficient_matrix(np.full((BLOCK, BLOCK), 1.0), 1.0)


def _blocks(frame: np.ndarray) -> tuple[np.ndarray, int, int]:
    h, w = frame.shape
    hb, wb = h // BLOCK, w // BLOCK
    if hb == 0 or wb == 0:
        raise ValueError(f"frame {w}x{h} is smaller than one 8x8 block")
    return frame[: hb * BLOCK, : wb * BLOCK].reshape(hb, BLOCK, wb, BLOCK), hb, wb


def block_dct(frame: np.ndarray) -> np.ndarray:
    """Orthonormal 8x8 DCT of every whole block: float64 array (Hb, Wb, 8, 8) indexed
    [block row, block column, u, v]. A partial block row/column at the bottom/right edge
    is ignored (frames whose sides are multiples of 8 lose nothing)."""
    blocks, hb, wb = _blocks(frame)
    gather, out = (np.empty((-(-hb * wb // _ROWS) * _ROWS, BLOCK * BLOCK)) for _ in range(2))
    return np.matmul(_gather(blocks, None, gather), _PLAIN_DCT, out=out)[: hb * wb].reshape(
        hb, wb, BLOCK, BLOCK)


def jnd(frame: np.ndarray, **params: Any) -> np.ndarray:
    """AC coefficients of ``frame`` in JND units (DC positions set to 0), shape (Hb,Wb,8,8).

    LC = C / DC * (DC / dc_ref)^exponent = C * DC^(exponent - 1) / dc_ref^exponent, then
    JND = LC * q_norm / Q(u, v). Keyword arguments: dc_ref, exponent, dc_min, qmatrix,
    q_norm.
    """
    blocks, hb, wb = _blocks(frame)
    gather, out = (np.empty((-(-hb * wb // _ROWS) * _ROWS, BLOCK * BLOCK)) for _ in range(2))
    matrix = _coefficient_matrix(params.pop("qmatrix", MPEG2_INTRA_QUANT),
                                 params.pop("q_norm", Q_NORM))
    return _jnd_of(_gather(blocks, None, gather), out, matrix, **params)[: hb * wb].reshape(
        hb, wb, BLOCK, BLOCK)


# OpenBLAS's float64 product computes a row the same way wherever it sits in the matrix,
# provided the row count is a multiple of 8 (measured on random subsets, 1-4096 rows, one
# thread or several); at other counts a few rows round differently, and its float32 product
# rounds rows by position whatever the count. So the changed blocks gathered out of a chunk
# are transformed in float64 with the rows padded to a multiple of _ROWS: a block's JNDs do
# not depend on which other blocks are transformed with it. A chunk in which every block
# changed is transformed whole, in float32 (half the time): with skipping or without, the
# same product of the same rows.
_ROWS = 8
_CHUNK = 1024  # blocks per chunk, at most: a chunk's coefficients (0.5 MB) stay in L2 cache
_scratch = threading.local()


def _chunk_work(blocks: int, dtype: type) -> np.ndarray:
    """This thread's three work arrays (gather, JND ref, JND dist; in uint8, the first
    holds 8-bit blocks moved as words before their cast) of ``blocks`` rows of ``dtype``,
    reused from frame to frame: fresh half-megabyte arrays would be mapped anew by glibc
    and page-fault on every chunk."""
    blocks = -(-blocks // _ROWS) * _ROWS
    key = f"work_{np.dtype(dtype).char}"
    work = getattr(_scratch, key, None)
    if work is None or work.shape[1] < blocks:
        work = np.empty((3, blocks, BLOCK * BLOCK), dtype)
        setattr(_scratch, key, work)
    return work


def _gather(blocks: np.ndarray, picked: np.ndarray | None, gather: np.ndarray) -> np.ndarray:
    """(Hb, 8, Wb, 8) ``blocks`` as rows of 64 (``gather``'s type), all of them or those ``picked``
    (a flat index into Hb x Wb), into ``gather``, then zero rows up to a multiple of _ROWS
    (see there)."""
    hb, _, wb, _ = blocks.shape
    n = hb * wb if picked is None else len(picked)
    rows = gather[: -(-n // _ROWS) * _ROWS]
    if blocks.dtype == np.uint8 and blocks.strides[2:] == (BLOCK, 1):
        # a block row of 8-bit samples is one 8-byte word: moving words moves 8x fewer
        # items than moving samples (whole chunks: the transposing copy of samples with
        # the cast took 3.4 ms per 1080p frame, words then a contiguous cast 0.6)
        words = blocks.view(np.uint64)[..., 0].transpose(0, 2, 1)
        if picked is None:
            samples = _chunk_work(n, np.uint8)[0, :n]
            np.copyto(samples.view(np.uint64).reshape(hb, wb, BLOCK), words)
        else:
            samples = words[picked // wb, picked % wb].view(np.uint8)
        np.copyto(rows[:n], samples, casting="unsafe")
    elif picked is None:
        np.copyto(rows[:n].reshape(hb, wb, BLOCK, BLOCK), blocks.transpose(0, 2, 1, 3),
                  casting="unsafe")
    else:
        chosen = blocks.transpose(0, 2, 1, 3)[picked // wb, picked % wb]
        np.copyto(rows[:n].reshape(-1, BLOCK, BLOCK), chosen, casting="unsafe")
    rows[n:] = 0.0
    return rows


def _jnd_of(rows: np.ndarray, out: np.ndarray, matrix: np.ndarray, *, dc_ref: float = DC_REF,
            exponent: float = EXPONENT, dc_min: float = DC_MIN) -> np.ndarray:
    flat = np.matmul(rows, matrix, out=out[: len(rows)])
    dc = np.maximum(flat[:, 0], dc_min)
    flat *= (dc ** (exponent - 1.0) / dc_ref ** exponent)[:, None]
    flat[:, 0] = 0.0  # DC is not compared
    return flat


def video_dct_many(reference: np.ndarray, distorted: Sequence[np.ndarray], *,
                   mean_weight: float = MEAN_WEIGHT, max_weight: float = MAX_WEIGHT,
                   changed: Sequence[np.ndarray] | None = None, skip: bool = True,
                   **jnd_params: Any) -> list[float]:
    """Video-DCT value of ``reference`` against each frame of ``distorted``.

    D = |JND_ref - JND_dist| over the AC coefficients, pooled as
    ``mean_weight * mean(D) + max_weight * max(D)``. A block identical in both frames has
    D = 0: it adds nothing to the sum and cannot raise the maximum, so with ``skip`` only
    the blocks in which a sample differs are transformed (``changed``: each pair's
    ``Changes.blocks``, computed here if not given): a chunk of whole block rows (about
    _CHUNK blocks) in which every block changed is transformed whole, the changed blocks
    of the other chunks are gathered from the whole frame (see _ROWS for the precision of
    each); the mean still divides by every AC coefficient of the frame. The reference's
    JNDs are computed once for all distorted frames.
    """
    for d in distorted:
        if d.shape != reference.shape:
            raise ValueError(f"frames must be equal 2-D shapes, got {reference.shape} and "
                             f"{d.shape}")
    ref_blocks, hb, wb = _blocks(reference)
    dist_blocks = [_blocks(d)[0] for d in distorted]
    if changed is None:  # without skipping the rule for a chunk's precision still applies
        changed = [blocks_changed(cv2.compare(reference, d, cv2.CMP_NE)) for d in distorted]
    step = max(1, _CHUNK // wb)  # chunks of whole block rows
    work = {t: _chunk_work(max(step * wb, _CHUNK), t) for t in (np.float32, np.float64)}
    matrix = _coefficient_matrix(jnd_params.pop("qmatrix", MPEG2_INTRA_QUANT),
                                 jnd_params.pop("q_norm", Q_NORM))
    matrices = {np.float32: matrix.astype(np.float32), np.float64: matrix}
    sums = [0.0] * len(distorted)
    peaks = [0.0] * len(distorted)

    def transform(blocks: np.ndarray, picked: np.ndarray | None, dtype: type,
                  slot: int) -> np.ndarray:
        rows = _gather(blocks, picked, work[dtype][0])
        n = blocks.shape[0] * blocks.shape[2] if picked is None else len(picked)
        return _jnd_of(rows, work[dtype][slot], matrices[dtype], **jnd_params)[:n]

    def pool(k: int, ref_k: np.ndarray, dist: np.ndarray) -> None:
        # sum and maximum of |ref - dist| without writing the difference out
        sums[k] += cv2.norm(ref_k, dist, cv2.NORM_L1)
        peaks[k] = max(peaks[k], cv2.norm(ref_k, dist, cv2.NORM_INF))

    starts = np.arange(0, hb, step)
    # per clip and chunk: did every block change (block rows all changed, chunk by chunk)
    whole = [np.logical_and.reduceat(c.all(axis=1), starts) for c in changed]
    for i, r0 in enumerate(starts.tolist()):
        if any(w[i] for w in whole):
            r1 = min(hb, r0 + step)
            ref32 = transform(ref_blocks[r0:r1], None, np.float32, 1)
            for k, blocks in enumerate(dist_blocks):
                if whole[k][i]:
                    pool(k, ref32, transform(blocks[r0:r1], None, np.float32, 2))
    # the other chunks' blocks, in float64: the changed ones (all without skipping), the
    # whole frame's at once in batches of _CHUNK (rows are position-independent here)
    wanted = []
    for c, w in zip(changed, whole, strict=True):
        partial = np.repeat(~w, step)[:hb, None]
        wanted.append((c & partial if skip else np.broadcast_to(partial, c.shape)).reshape(-1))
    union = np.logical_or.reduce(wanted) if len(wanted) > 1 else wanted[0]
    picked_all = np.flatnonzero(union)
    for c0 in range(0, len(picked_all), _CHUNK):
        picked = picked_all[c0:c0 + _CHUNK]
        ref64 = transform(ref_blocks, picked, np.float64, 1)
        for k, blocks in enumerate(dist_blocks):
            in_mine = wanted[k][picked]
            if in_mine.all():
                pool(k, ref64, transform(blocks, picked, np.float64, 2))
            elif in_mine.any():
                pool(k, ref64[in_mine], transform(blocks, picked[in_mine], np.float64, 2))
    n_ac = hb * wb * (BLOCK * BLOCK - 1)
    return [mean_weight * total / n_ac + max_weight * peak
            for total, peak in zip(sums, peaks, strict=True)]


def video_dct(reference: np.ndarray, distorted: np.ndarray, **params: Any) -> float:
    """Video-DCT value of one frame pair (see the module docstring and docs/metrics.md).

    Keyword arguments: dc_ref, exponent, dc_min, qmatrix, q_norm (to ``jnd``) and
    mean_weight, max_weight (the pooling).
    """
    if reference.ndim != 2:
        raise ValueError(f"frames must be 2-D, got shape {reference.shape}")
    return video_dct_many(reference, [distorted], **params)[0]
