"""MSDM2, the multi-scale mesh structural distortion measure of Lavoué 2011.

G. Lavoué, "A multiscale metric for 3D mesh visual quality assessment", Computer Graphics
Forum 30(5) (SGP 2011), with the constants of MEPP2's ``process_msdm2_multires``
(FEVV/Filters/CGAL/Surface_mesh/msdm2.h), the reference implementation; see
docs/mesh-metrics.md for every step. One direction, A (whose vertices are scored) against B:

1. Each vertex v of A is matched to its closest point v' on B (correspondence.py).
2. At scale i, curvature radius r_i = maxdim * (0.002, 0.003, 0.004)[i]: C_A is A's mean
   curvature (curvature.py, times maxdim), C_B(v') B's, interpolated at v'.
3. Neighbourhood of v: the points of A within h_i = 5 r_i (same connected component),
   plus, for every edge (u, w) leaving that ball from an inside vertex u outwards
   (u = v, or (w - u) . (u - v) > 0), its point on the sphere, where curvature and the
   matched point are interpolated linearly along the edge (MEPP2's sphere clipping).
   Weights: w1 = exp(-d² / (2 sigma²)), d the distance to v, and w2 the same with the
   distance between matched points and v'; sigma = h_i / 2.
4. mu_A, sigma_A with w1; mu_B, sigma_B with w2; sigma_AB = sum w2 (C_A - mu_A)(C_B - mu_B)
   / sum w1 (as MEPP2 writes it), and

       L = |mu_A - mu_B| / (max(mu_A, mu_B) + 1)
       C = |sigma_A - sigma_B| / (max(sigma_A, sigma_B) + 1)
       S = |sigma_A sigma_B - sigma_AB| / (sigma_A sigma_B + 1)
       local_i(v) = (L + C + 0.5 S) / 2.5

5. local(v) = mean over the 3 scales; MSDM2(A, B) = (mean_v local(v)³)^(1/3).

The metric is MSDM2 = (MSDM2(D, R) + MSDM2(R, D)) / 2, in [0, 1], 0 for identical meshes.
"""

from __future__ import annotations

from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from itertools import repeat

import numpy as np

from renderer.metrics.mesh.correspondence import vertex_projection
from renderer.metrics.mesh.curvature import mean_curvatures
from renderer.metrics.mesh.neighbourhood import pair_matrix, pairs, symmetric_sums
from renderer.metrics.mesh.surface import Surface

SCALES = (0.002, 0.003, 0.004)     # curvature radius / maxdim (MEPP2: 0.002 + 0.001 i)
NEIGHBOURHOOD = 5.0                # neighbourhood radius / curvature radius (MEPP2)
STRUCTURE_WEIGHT = 0.5             # weight of S against L and C (MEPP2's "param")
MINKOWSKI = 3.0                    # pooling exponent (Lavoué 2011)


@dataclass(frozen=True)
class Direction:
    value: float
    local: np.ndarray     # per point of A


def _max_edge(surface: Surface) -> np.ndarray:
    edges, _ = surface.edges
    length = np.linalg.norm(surface.points[edges[:, 1]] - surface.points[edges[:, 0]], axis=1)
    out = np.zeros(len(surface.points))
    np.maximum.at(out, edges[:, 0], length)
    np.maximum.at(out, edges[:, 1], length)
    return out


def msdm2_direction(a: Surface, b: Surface, maxdim: float,
                    scales: Sequence[float] = SCALES) -> Direction:
    """MSDM2 of A's vertices against B (one direction), with ``maxdim`` the bounding-box
    side that sets the scales and normalises curvature."""
    radii = [maxdim * s for s in scales]
    proj = vertex_projection(a, b)
    curv_a = [c * maxdim for c in mean_curvatures(a, radii)]
    curv_b = [proj.interpolate(b, c * maxdim) for c in mean_curvatures(b, radii)]
    matched = proj.point
    n = len(a.points)
    hoods = [NEIGHBOURHOOD * r for r in radii]
    star = _Star(a, matched)
    # One pair list at the largest radius; the smaller scales are subsets of it.
    i, j, d2 = pairs(a.points, a.components, max(hoods))
    dm = matched[i] - matched[j]
    dm2 = np.einsum("ij,ij->i", dm, dm)
    del dm
    local = np.zeros(n)
    for h, ca, cb in zip(hoods, curv_a, curv_b, strict=True):
        h2 = h * h
        inside = d2 < h2
        pi, pj, pd2 = i[inside], j[inside], d2[inside]
        w1 = pair_matrix(pi, pj, np.exp(-2.0 * pd2 / h2), n)
        w2 = pair_matrix(pi, pj, np.exp(-2.0 * dm2[inside] / h2), n)
        # Columns: w1, w1 C_A, w1 C_A², w2, w2 C_B, w2 C_B², w2 C_A, w2 C_A C_B.
        sums = np.hstack([symmetric_sums(w1, np.stack([np.ones(n), ca, ca * ca], 1)),
                          symmetric_sums(w2, np.stack([np.ones(n), cb, cb * cb, ca,
                                                       ca * cb], 1))])
        del w1, w2
        # Vertices within one incident edge of the sphere may start an edge leaving it:
        # (centre, inside vertex) in both orientations, and the centre itself.
        reach = np.where(star.max_edge < h, (h - star.max_edge) ** 2, 0.0)
        near_j = pd2 >= reach[pj]
        near_i = pd2 >= reach[pi]
        own = np.flatnonzero(star.max_edge >= h)
        centre = np.concatenate([pi[near_j], pj[near_i], own])
        inner = np.concatenate([pj[near_j], pi[near_i], own])
        del pi, pj
        du2 = np.concatenate([pd2[near_j], pd2[near_i], np.zeros(len(own))])
        del pd2, near_i, near_j
        parts = [slice(lo, lo + _CHUNK) for lo in range(0, len(centre), _CHUNK)]
        # numpy releases the GIL in its loops: the chunks run on both cores.
        with ThreadPoolExecutor(WORKERS) as pool:
            for extra in pool.map(star.crossings, [centre[p] for p in parts],
                                  [inner[p] for p in parts], [du2[p] for p in parts],
                                  repeat(h), repeat(ca), repeat(cb)):
                sums += extra
        local += _local(sums)
    local /= len(radii)
    value = float(np.mean(local ** MINKOWSKI) ** (1.0 / MINKOWSKI))
    return Direction(value, local)


_CHUNK = 1 << 18  # (centre, vertex) records per step: bounds the edge records' memory
WORKERS = 2       # the machine's cores


class _Star:
    """Each vertex's outgoing edges: the far ends' points in one (N, PADDED, 3) table
    (padded with the vertex itself, whose edge of length 0 never leaves a ball), so that
    testing every edge of a (centre, vertex) record is one dense gather; vertices of higher
    degree (poles, fans) go through the CSR adjacency."""

    PADDED = 8

    def __init__(self, surface: Surface, matched: np.ndarray) -> None:
        self.points = surface.points
        self.matched = matched
        self.indptr, self.neighbours = surface.adjacency
        self.degree = np.diff(self.indptr)
        self.max_edge = _max_edge(surface)
        n, width = len(self.points), self.PADDED
        column = np.arange(len(self.neighbours)) - np.repeat(self.indptr[:-1], self.degree)
        fits = column < width
        self.table = np.repeat(np.arange(n), width).reshape(n, width)
        self.table[np.repeat(np.arange(n), self.degree)[fits], column[fits]] = \
            self.neighbours[fits]
        self.far = self.points[self.table]

    def _outgoing(self, centre: np.ndarray, u: np.ndarray,
                  h2: float) -> tuple[np.ndarray, np.ndarray]:
        """(record, far end w) of every edge (u, w) whose far end is outside the centre's
        ball. The distance is computed as the pair lists compute it, so that "w is outside"
        agrees with w not being listed as inside."""
        small = self.degree[u] <= self.PADDED
        rows = np.flatnonzero(small)
        rel = self.far[u[rows]] - self.points[centre[rows]][:, None, :]
        at, col = np.nonzero(np.einsum("ijk,ijk->ij", rel, rel) >= h2)
        del rel
        rec, w = [rows[at]], [self.table[u[rows[at]], col]]
        big = np.flatnonzero(~small)
        if len(big):
            reps = self.degree[u[big]]
            row = np.repeat(big, reps)
            slot = np.repeat(self.indptr[u[big]] - (np.cumsum(reps) - reps), reps) \
                + np.arange(int(reps.sum()))
            far = self.neighbours[slot]
            rel = self.points[far] - self.points[centre[row]]
            out = np.einsum("ij,ij->i", rel, rel) >= h2
            rec.append(row[out])
            w.append(far[out])
        return np.concatenate(rec), np.concatenate(w)

    def crossings(self, centre: np.ndarray, u: np.ndarray, du2: np.ndarray, h: float,
                  ca: np.ndarray, cb: np.ndarray) -> np.ndarray:
        """The sums (as _local reads them) over the sphere-crossing points of the edges
        (u, w) leaving each centre's ball (u inside, w outside, and going outwards: u =
        centre or (w - u) . (u - centre) > 0), with curvature and matched point
        interpolated along the edge."""
        n = len(self.points)
        sums = np.zeros((n, 8))
        if not len(u):
            return sums
        points, matched = self.points, self.matched
        rec, w = self._outgoing(centre, u, h * h)
        c, uu = centre[rec], u[rec]
        pu = points[uu]
        step = points[w] - pu
        b = np.einsum("ij,ij->i", step, pu - points[c])
        a = np.einsum("ij,ij->i", step, step)
        keep = ((uu == c) | (b > 0.0)) & (a > 0.0)
        if not keep.any():
            return sums
        c, uu, w, b, a = c[keep], uu[keep], w[keep], b[keep], a[keep]
        d2u = du2[rec[keep]]
        h2 = h * h
        t = np.clip((-b + np.sqrt(np.maximum(b * b - a * (d2u - h2), 0.0))) / a, 0.0, 1.0)
        c1 = (1.0 - t) * ca[uu] + t * ca[w]
        c2 = (1.0 - t) * cb[uu] + t * cb[w]
        # On the sphere d = h, so w1 = exp(-2); the matched point moves along the matched
        # edge.
        m = matched[uu] + t[:, None] * (matched[w] - matched[uu]) - matched[c]
        w1 = np.exp(-2.0)
        w2 = np.exp(-2.0 * np.einsum("ij,ij->i", m, m) / h2)
        terms = (None, c1, c1 * c1)
        for col, term in enumerate(terms):
            sums[:, col] += w1 * (np.bincount(c, minlength=n) if term is None
                                  else np.bincount(c, term, minlength=n))
        for col, term in enumerate((w2, w2 * c2, w2 * c2 * c2, w2 * c1, w2 * c1 * c2), 3):
            sums[:, col] += np.bincount(c, term, minlength=n)
        return sums


def _local(s: np.ndarray) -> np.ndarray:
    """MSDM2's local distortion from the weighted sums of one scale."""
    s1, s2 = s[:, 0], s[:, 3]
    mu_a = s[:, 1] / s1
    mu_b = s[:, 4] / s2
    sigma_a = np.sqrt(np.maximum(s[:, 2] / s1 - mu_a * mu_a, 0.0))
    sigma_b = np.sqrt(np.maximum(s[:, 5] / s2 - mu_b * mu_b, 0.0))
    cov = (s[:, 7] - mu_b * s[:, 6] - mu_a * s[:, 4] + mu_a * mu_b * s2) / s1
    lum = np.abs(mu_a - mu_b) / (np.maximum(mu_a, mu_b) + 1.0)
    con = np.abs(sigma_a - sigma_b) / (np.maximum(sigma_a, sigma_b) + 1.0)
    struct = np.abs(sigma_a * sigma_b - cov) / (sigma_a * sigma_b + 1.0)
    return (lum + con + STRUCTURE_WEIGHT * struct) / (2.0 + STRUCTURE_WEIGHT)


def msdm2(reference: Surface, distorted: Surface, maxdim: float | None = None) -> dict:
    """Symmetric MSDM2 (mean of both directions); ``local`` is the distorted-to-reference
    direction's value per distorted point."""
    maxdim = reference.maxdim if maxdim is None else maxdim
    forward = msdm2_direction(distorted, reference, maxdim)
    backward = msdm2_direction(reference, distorted, maxdim)
    return {"value": 0.5 * (forward.value + backward.value),
            "distorted_to_reference": forward.value,
            "reference_to_distorted": backward.value,
            "local": forward.local}
