"""Laplacian smoothing (Taubin 1995) on the welded surface, uniform or cotangent weights."""

from __future__ import annotations

from typing import Any

import numpy as np

from ..model import Model
from ._geometry import boundary_edges, edge_keys, welded_faces, with_positions

METHODS = ("laplacian", "taubin")
WEIGHTS = ("uniform", "cotangent")
DEFAULT_LAMBDA = 0.5
# Taubin's pass-band choice k_PB = 1/lambda + 1/mu = 0.1 with lambda = 0.5.
DEFAULT_MU = 1.0 / (0.1 - 1.0 / DEFAULT_LAMBDA)


def _edges(faces: np.ndarray, n: int) -> np.ndarray:
    keys = np.unique(edge_keys(faces, n))
    return np.stack([keys // n, keys % n], axis=1)


def _cotangent_pairs(points: np.ndarray, faces: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Directed pairs (i, j) with weight cot(angle opposite edge ij) / 2, one per corner.

    An interior edge gets two entries (one per adjacent triangle) which the averaging sums,
    giving the usual (cot a + cot b) / 2.
    """
    rows, cols, vals = [], [], []
    for k in range(3):
        a, b, c = faces[:, k], faces[:, (k + 1) % 3], faces[:, (k + 2) % 3]
        u = points[b] - points[a]
        v = points[c] - points[a]
        cross = np.linalg.norm(np.cross(u, v), axis=1)
        dot = np.einsum("ij,ij->i", u, v)
        cot = np.where(cross > 1e-30, dot / np.maximum(cross, 1e-30), 0.0)
        rows += [b, c]
        cols += [c, b]
        vals += [0.5 * cot, 0.5 * cot]
    return np.concatenate(rows), np.concatenate(cols), np.concatenate(vals)


class _Smoother:
    """Weighted one-ring averages on a fixed connectivity, via bincount (no sparse matrix)."""

    def __init__(self, points: np.ndarray, faces: np.ndarray, weights: str) -> None:
        self.n = len(points)
        self.faces = faces
        self.weights = weights
        edges = _edges(faces, self.n)
        border = boundary_edges(faces)
        self.on_border = np.zeros(self.n, bool)
        self.on_border[border.ravel()] = True
        # Vertices on an open border average only their border neighbours (1-D smoothing of
        # the border curve, as in Taubin's paper): otherwise open borders shrink inward fast.
        rows = np.concatenate([edges[:, 0], edges[:, 1]])
        cols = np.concatenate([edges[:, 1], edges[:, 0]])
        inner = ~self.on_border[rows]
        self.border_rows = np.concatenate([border[:, 0], border[:, 1]])
        self.border_cols = np.concatenate([border[:, 1], border[:, 0]])
        self.uniform_rows = np.concatenate([rows[inner], self.border_rows])
        self.uniform_cols = np.concatenate([cols[inner], self.border_cols])
        self.uniform_den = np.bincount(self.uniform_rows, minlength=self.n).astype(np.float64)
        self.used = np.zeros(self.n, bool)
        self.used[faces.ravel()] = True

    def _average(self, points: np.ndarray, rows: np.ndarray, cols: np.ndarray,
                 w: np.ndarray | None, den: np.ndarray) -> np.ndarray:
        out = np.empty_like(points)
        for k in range(3):
            values = points[cols, k] if w is None else w * points[cols, k]
            out[:, k] = np.bincount(rows, values, minlength=self.n)
        ok = den > 0
        out[ok] /= den[ok, None]
        out[~ok] = points[~ok]
        return out

    def average(self, points: np.ndarray) -> np.ndarray:
        uniform = self._average(points, self.uniform_rows, self.uniform_cols, None,
                                self.uniform_den)
        if self.weights == "uniform":
            return uniform
        rows, cols, w = _cotangent_pairs(points, self.faces)
        # Obtuse triangles give negative cotangents; clipping at 0 keeps each step a
        # convex average, which cannot fold the surface.
        keep = ~self.on_border[rows] & (w > 0)
        rows = np.concatenate([rows[keep], self.border_rows])
        cols = np.concatenate([cols[keep], self.border_cols])
        w = np.concatenate([w[keep], np.ones(len(self.border_rows))])
        den = np.bincount(rows, w, minlength=self.n)
        cot = self._average(points, rows, cols, w, den)
        # A vertex whose cotangents all clipped to zero falls back to uniform weights.
        fallback = den <= 0
        cot[fallback] = uniform[fallback]
        return cot

    def step(self, points: np.ndarray, factor: float) -> np.ndarray:
        delta = self.average(points) - points
        # Unreferenced points have no neighbours; they stay where they are.
        delta[~self.used] = 0.0
        return points + factor * delta


def smooth(
    model: Model,
    iterations: int,
    *,
    method: str = "laplacian",
    weights: str = "uniform",
    lam: float = DEFAULT_LAMBDA,
    mu: float = DEFAULT_MU,
) -> tuple[Model, dict[str, Any]]:
    """Move every point towards the weighted mean of its neighbours, ``iterations`` times.

    ``laplacian``: x <- x + lam * L(x) per iteration (the plain "lambda only" smoothing).
    ``taubin``: each iteration is the pair x <- x + lam * L(x); x <- x + mu * L(x) with
    mu < -lam, which smooths without the shrinkage of the plain version.
    L(x) = sum_j w_ij x_j / sum_j w_ij - x_i over the one-ring of the welded surface, so
    copies of a point split at UV seams or material boundaries move together.
    """
    points, faces, maps = welded_faces(model)
    smoother = _Smoother(points, faces, weights)
    for _ in range(iterations):
        points = smoother.step(points, lam)
        if method == "taubin":
            points = smoother.step(points, mu)
    info: dict[str, Any] = {
        "op": "smooth",
        "iterations": int(iterations),
        "method": method,
        "weights": weights,
        "lambda": float(lam),
    }
    if method == "taubin":
        info["mu"] = float(mu)
    return with_positions(model, [points[idx] for idx in maps]), info
