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
from dataclasses import dataclass
from functools import partial

import numpy as np

from renderer.metrics.mesh.correspondence import vertex_projection
from renderer.metrics.mesh.curvature import mean_curvatures
from renderer.metrics.mesh.neighbourhood import (
    chunked_sums,
    gather,
    pair_matrix,
    pairs,
    sums_by,
    symmetric_sums,
)
from renderer.metrics.mesh.surface import STAR_WIDTH, Surface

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
    max_edge = _max_edge(a)
    far = gather(a.points, a.star.other.ravel()).reshape(len(a.star.other), -1)
    # One pair list at the largest radius; the smaller scales are subsets of it.
    i, j, d2 = pairs(a.points, a.components, max(hoods))
    dm = gather(matched, i)
    dm -= gather(matched, j)
    dm2 = np.einsum("ij,ij->i", dm, dm)
    del dm
    local = np.zeros(n)
    for h, ca, cb in zip(hoods, curv_a, curv_b, strict=True):
        h2 = h * h
        if h == max(hoods):
            pi, pj, pd2, pdm2 = i, j, d2, dm2
        else:
            inside = np.flatnonzero(d2 < h2)
            pi, pj, pd2, pdm2 = i[inside], j[inside], d2[inside], dm2[inside]
        w1 = pair_matrix(pi, pj, np.exp(-2.0 / h2 * pd2), n)
        w2 = pair_matrix(pi, pj, np.exp(-2.0 / h2 * pdm2), n)
        del pdm2
        # Columns: w1, w1 C_A, w1 C_A², w2, w2 C_B, w2 C_B², w2 C_A, w2 C_A C_B.
        sums = np.hstack([symmetric_sums(w1, np.stack([np.ones(n), ca, ca * ca], 1)),
                          symmetric_sums(w2, np.stack([np.ones(n), cb, cb * cb, ca,
                                                       ca * cb], 1))])
        del w1, w2
        # Vertices within one incident edge of the sphere may start an edge leaving it:
        # (centre, inside vertex) in both orientations, and the centre itself.
        reach = np.where(max_edge < h, (h - max_edge) ** 2, 0.0)
        near_j = pd2 >= reach[pj]
        near_i = pd2 >= reach[pi]
        own = np.flatnonzero(max_edge >= h)
        centre = np.concatenate([pi[near_j], pj[near_i], own])
        inner = np.concatenate([pj[near_j], pi[near_i], own])
        del pi, pj
        du2 = np.concatenate([pd2[near_j], pd2[near_i], np.zeros(len(own))])
        del pd2, near_i, near_j
        chunked_sums(partial(_crossing_sums, a, far, matched, centre, inner, du2, h, ca,
                             cb),
                     len(centre), sums)
        local += _local(sums)
    local /= len(radii)
    value = float(np.mean(local ** MINKOWSKI) ** (1.0 / MINKOWSKI))
    return Direction(value, local)


def _crossing_sums(a: Surface, far: np.ndarray, matched: np.ndarray, centre: np.ndarray,
                   u: np.ndarray, du2: np.ndarray, h: float, ca: np.ndarray,
                   cb: np.ndarray, part: slice) -> tuple[np.ndarray, np.ndarray]:
    """The sums (as _local reads them) over the sphere-crossing points of the edges (u, w)
    leaving each centre's ball (u inside, w outside, and going outwards: u = centre or
    (w - u) . (u - centre) > 0), with curvature and matched point interpolated along the
    edge; for the (centre, u) records ``part``. ``far``: the points of ``a.star.other``,
    one row of STAR_WIDTH x 3 per star row. Returns (centres, their sums)."""
    centre, u, du2 = centre[part], u[part], du2[part]
    points, star, h2 = a.points, a.star, h * h
    which, row = star.rows(u)
    pc = gather(points, centre[which])
    # All edges of a record at once: its star row's far ends (a free slot holds u itself,
    # inside the ball, so it never counts). The distance is computed as the pair lists
    # compute it, so that "w is outside" agrees with w not being listed as inside.
    rel = gather(far, row).reshape(-1, STAR_WIDTH, 3) - pc[:, None, :]
    dw2 = np.einsum("ij,ij->i", rel.reshape(-1, 3), rel.reshape(-1, 3))
    out = np.flatnonzero(dw2 >= h2)
    at = out // STAR_WIDTH
    w = star.other.ravel()[row[at] * STAR_WIDTH + out % STAR_WIDTH]
    pw = gather(points, w)
    pc = pc[at]
    rec = which[at]
    c = centre[rec]
    uu = u[rec]
    pu = gather(points, uu)
    step = np.subtract(pw, pu, out=pw)
    b = np.einsum("ij,ij->i", step, np.subtract(pu, pc, out=pc))
    a2 = np.einsum("ij,ij->i", step, step)
    keep = np.flatnonzero(((uu == c) | (b > 0.0)) & (a2 > 0.0))
    c, uu, w, b, a2 = c[keep], uu[keep], w[keep], b[keep], a2[keep]
    d2u = du2[rec[keep]]
    t = np.clip((-b + np.sqrt(np.maximum(b * b - a2 * (d2u - h2), 0.0))) / a2, 0.0, 1.0)
    c1 = (1.0 - t) * ca[uu] + t * ca[w]
    c2 = (1.0 - t) * cb[uu] + t * cb[w]
    # On the sphere d = h, so w1 = exp(-2); the matched point moves along the matched
    # edge.
    mu = gather(matched, uu)
    m = mu + t[:, None] * (gather(matched, w) - mu) - gather(matched, c)
    w1 = np.full(len(c), np.exp(-2.0))
    w2 = np.exp(-2.0 * np.einsum("ij,ij->i", m, m) / h2)
    return sums_by(c, [w1, w1 * c1, w1 * c1 * c1, w2, w2 * c2, w2 * c2 * c2, w2 * c1,
                       w2 * c1 * c2])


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
