"""Laplacian smoothing (Taubin 1995) on the welded surface, uniform or cotangent weights."""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.sparse as sp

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


def _cotangent_weights(points: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per directed corner-opposite edge (i, j) the weight cot(angle)/2, summed per edge."""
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
    return np.stack([np.concatenate(rows), np.concatenate(cols)], 1), np.concatenate(vals)


class _Smoother:
    """Builds the averaging operator W (rows sum to 1) once per step's geometry."""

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
        self.uniform = self._matrix(edges, np.ones(len(edges)), border)
        self._uniform_operator: sp.csr_matrix | None = None
        self.used = np.zeros(self.n, bool)
        self.used[faces.ravel()] = True

    def _matrix(self, edges: np.ndarray, w: np.ndarray, border: np.ndarray) -> sp.csr_matrix:
        i, j = edges[:, 0], edges[:, 1]
        rows = np.concatenate([i, j])
        cols = np.concatenate([j, i])
        vals = np.concatenate([w, w])
        keep = ~self.on_border[rows]
        rows, cols, vals = rows[keep], cols[keep], vals[keep]
        bi, bj = border[:, 0], border[:, 1]
        rows = np.concatenate([rows, bi, bj])
        cols = np.concatenate([cols, bj, bi])
        vals = np.concatenate([vals, np.ones(2 * len(border))])
        m = sp.coo_matrix((vals, (rows, cols)), shape=(self.n, self.n)).tocsr()
        m.sum_duplicates()
        return m

    def operator(self, points: np.ndarray) -> sp.csr_matrix:
        if self.weights == "uniform":
            if self._uniform_operator is None:
                self._uniform_operator = self._normalised(self.uniform)
            return self._uniform_operator
        else:
            pairs, w = _cotangent_weights(points, self.faces)
            # Obtuse triangles give negative cotangents; clipping at 0 keeps each step a
            # convex average, which cannot fold the surface.
            w = np.maximum(w, 0.0)
            keep = ~self.on_border[pairs[:, 0]]
            m = sp.coo_matrix((w[keep], (pairs[keep, 0], pairs[keep, 1])),
                              shape=(self.n, self.n)).tocsr()
            border_rows = self.uniform.multiply(self.on_border[:, None]).tocsr()
            m = (m + border_rows).tocsr()
            # A vertex whose cotangents all clipped to zero falls back to uniform weights.
            empty = np.asarray(m.sum(axis=1)).ravel() <= 0
            if empty.any():
                m = (m + self.uniform.multiply(empty[:, None])).tocsr()
        return self._normalised(m)

    @staticmethod
    def _normalised(m: sp.csr_matrix) -> sp.csr_matrix:
        sums = np.asarray(m.sum(axis=1)).ravel()
        inv = np.where(sums > 0, 1.0 / np.where(sums > 0, sums, 1.0), 0.0)
        return (sp.diags(inv) @ m).tocsr()

    def step(self, points: np.ndarray, factor: float) -> np.ndarray:
        w = self.operator(points)
        delta = w @ points - points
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
