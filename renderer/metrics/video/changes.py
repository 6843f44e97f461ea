"""Where two frames differ: one comparison per frame pair, shared by every metric.

``find_changes`` compares the two frames once (``cv2.compare``) and derives from that map
which rows hold a differing sample (PSNR sums only those) and which whole 8x8 blocks do
(Video-DCT transforms only those); MS-SSIM reads the sample map itself. All three are
exact: a row or block marked unchanged holds only equal samples.
"""

from __future__ import annotations

from functools import cached_property

import cv2
import numpy as np

BLOCK = 8  # Video-DCT's block side, and the cell size of the block map


class Changes:
    """Where a frame pair differs. ``samples``: uint8 (H, W), 255 where the frames differ;
    ``rows``: (H,) bool, rows that hold a differing sample; ``blocks``: (H // 8, W // 8)
    bool, whole 8x8 blocks that do (a partial block row or column at the bottom or right
    edge is not a block). Rows and blocks are derived when first asked for."""

    def __init__(self, samples: np.ndarray) -> None:
        self.samples = samples

    @cached_property
    def rows(self) -> np.ndarray:
        return rows_changed(self.samples)

    @cached_property
    def blocks(self) -> np.ndarray:
        return blocks_changed(self.samples)

    def row_bands(self) -> list[tuple[int, int]]:
        """Runs [start, stop) of the rows in which a sample differs."""
        edges = np.flatnonzero(np.diff(np.concatenate(([False], self.rows, [False]))))
        return list(zip(edges[::2].tolist(), edges[1::2].tolist(), strict=True))


def rows_changed(samples: np.ndarray) -> np.ndarray:
    """Which rows of a uint8 change map hold a non-zero sample (read as 8-byte words
    where the rows allow: OpenCV's reduce to a column is far slower)."""
    if samples.shape[1] % 8 == 0 and samples.flags.c_contiguous:
        return np.bitwise_or.reduce(samples.view(np.uint64), axis=1) != 0
    return samples.any(axis=1)


def blocks_changed(samples: np.ndarray) -> np.ndarray:
    """(H // 8, W // 8) bool: the whole 8x8 blocks of a uint8 change map that hold a
    non-zero sample. Each block row is 8 rows of 8-byte words OR-ed together: ~10x faster
    than averaging the map down with ``cv2.resize``."""
    h, w = samples.shape
    hb, wb = h // BLOCK, w // BLOCK
    part = samples[: hb * BLOCK, : wb * BLOCK]
    if w % 8 == 0 and samples.flags.c_contiguous and hb:
        words = part.view(np.uint64).reshape(hb, BLOCK, wb)
        return np.bitwise_or.reduce(words, axis=1) != 0
    return part.reshape(hb, BLOCK, wb, BLOCK).any(axis=(1, 3))


def find_changes(reference: np.ndarray, distorted: np.ndarray) -> Changes:
    """The ``Changes`` of a pair of equal-shape 2-D frames (any dtype OpenCV compares)."""
    if reference.shape != distorted.shape or reference.ndim != 2:
        raise ValueError(f"frames must be equal 2-D shapes, got {reference.shape} and "
                         f"{distorted.shape}")
    return Changes(cv2.compare(reference, distorted, cv2.CMP_NE))
