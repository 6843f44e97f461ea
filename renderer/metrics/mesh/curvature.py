"""Mean curvature from the normal-cycle curvature tensor over a ball (MSDM2's curvature).

D. Cohen-Steiner and J.-M. Morvan, "Restricted Delaunay triangulations and normal cycle",
SoCG 2003: the curvature tensor of a triangle mesh over a region B is

    T(B) = 1/|B| * sum over edges e of  beta(e) * |e ∩ B| * ê êᵀ

with beta(e) the signed angle between the normals of e's two faces and ê its unit vector.
The eigenvector of T with the eigenvalue of smallest magnitude is the normal; the two other
eigenvalues are the principal curvatures (with swapped directions). As MEPP2's
``calculate_curvature`` (the implementation behind Lavoué 2011's MSDM2), B is the ball of
radius r around each vertex restricted to the surface reached from it, |B| = pi r², and
the mean curvature of MSDM2 is the mean of the two principal curvatures' magnitudes,
normalised by the bounding box (``kmax_kmean``): ``(|k1| + |k2|) / 2 * maxdim``.

Which edges: every edge with at least one end inside the ball (counted once, its length
clipped at the sphere). The ball's points are those of the vertex's connected component
within r (see neighbourhood.py). Edges with both ends outside are left out, as in MEPP2.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from renderer.metrics.mesh.neighbourhood import chunked_sums, gather, pairs, sums_by
from renderer.metrics.mesh.surface import STAR_WIDTH, Surface


def curvature_tensors(surface: Surface, radii: Sequence[float]) -> list[np.ndarray]:
    """(N, 3, 3) curvature tensor of every point for each radius."""
    points = surface.points
    n = len(points)
    edges, beta = surface.edges
    vec = points[edges[:, 1]] - points[edges[:, 0]]
    length = np.linalg.norm(vec, axis=1)
    unit = vec / np.maximum(length, 1e-300)[:, None]
    # The six distinct entries of beta * ê êᵀ per edge (xx, yy, zz, xy, xz, yz).
    outer = np.stack([unit[:, 0] ** 2, unit[:, 1] ** 2, unit[:, 2] ** 2,
                      unit[:, 0] * unit[:, 1], unit[:, 0] * unit[:, 2],
                      unit[:, 1] * unit[:, 2]], axis=1) * beta[:, None]
    star = surface.star
    # One pair list at the largest radius; the smaller ones are subsets of it.
    i, j, d2 = pairs(points, surface.components, max(radii))
    # Ordered (centre, inside vertex) pairs, the centre itself included, then each one
    # with the row(s) of the inside vertex's incident edges.
    everyone = np.arange(n)
    centre = np.concatenate([everyone, i, j])
    u = np.concatenate([everyone, j, i])
    du2 = np.concatenate([np.zeros(n), d2, d2])
    which, row = star.rows(u)
    radii2 = [r * r for r in radii]

    def work(part: slice) -> tuple[np.ndarray, np.ndarray]:
        # Flat (record, incident edge) slots, free slots dropped.
        slot = np.flatnonzero(star.edge[row[part]] >= 0)
        w = star.other[row[part]].ravel()[slot]
        e = star.edge[row[part]].ravel()[slot]
        rows = which[part][slot // STAR_WIDTH]
        c, uu, du2c = centre[rows], u[rows], du2[rows]
        pc, pu, pw = gather(points, c), gather(points, uu), gather(points, w)
        # Computed as the k-d tree pairs' distances are, so that "w is inside" agrees
        # with w being listed as inside (each edge counted exactly once).
        rel = pw - pc
        dw2 = np.einsum("ij,ij->i", rel, rel)
        step = np.subtract(pw, pu, out=pw)
        b = np.einsum("ij,ij->i", step, np.subtract(pu, pc, out=rel))
        a = np.einsum("ij,ij->i", step, step)
        # An edge with both ends inside is met from both ends: count it from one.
        once = uu < w
        sums = np.zeros((len(c), len(radii2), 6))
        for k, r2 in enumerate(radii2):
            inside_w = dw2 < r2
            keep = (du2c < r2) & (~inside_w | once)
            t = np.where(keep, 1.0, 0.0)
            out = np.flatnonzero(keep & ~inside_w)
            bo, ao = b[out], a[out]
            disc = np.maximum(bo * bo - ao * (du2c[out] - r2), 0.0)
            t[out] = np.clip((-bo + np.sqrt(disc)) / np.maximum(ao, 1e-300), 0.0, 1.0)
            sums[:, k] = outer[e] * (length[e] * t)[:, None]
        return sums_by(c, sums.reshape(len(c), -1).T)

    del i, j, d2
    total = chunked_sums(work, len(which), np.zeros((n, len(radii) * 6)))
    sums = [total[:, 6 * k:6 * k + 6] for k in range(len(radii))]
    tensors = []
    for k, r in enumerate(radii):
        s = sums[k] / (np.pi * r * r)
        t = np.empty((n, 3, 3))
        t[:, 0, 0], t[:, 1, 1], t[:, 2, 2] = s[:, 0], s[:, 1], s[:, 2]
        t[:, 0, 1] = t[:, 1, 0] = s[:, 3]
        t[:, 0, 2] = t[:, 2, 0] = s[:, 4]
        t[:, 1, 2] = t[:, 2, 1] = s[:, 5]
        tensors.append(t)
    return tensors


def mean_curvatures(surface: Surface, radii: Sequence[float]) -> list[np.ndarray]:
    """MSDM2's mean curvature (|k1| + |k2|) / 2 of every point for each radius (not yet
    multiplied by maxdim). Cached on the surface per radius."""
    missing = [r for r in radii if ("curvature", r) not in surface.cache]
    if missing:
        for r, tensor in zip(missing, curvature_tensors(surface, missing), strict=True):
            magnitude = np.sort(np.abs(np.linalg.eigvalsh(tensor)), axis=1)
            surface.cache[("curvature", r)] = 0.5 * (magnitude[:, 1] + magnitude[:, 2])
    return [surface.cache[("curvature", r)] for r in radii]
