"""SDCD, the standard deviation of curvature difference of Guo et al. 2016 (eq. 2-3).

J. Guo, V. Vidal, I. Cheng, A. Basu, A. Baskurt, G. Lavoué, "Subjective and objective
visual quality assessment of textured 3D meshes", ACM TAP 14(2), 2016, section 4.1, on
MSDM2's curvature and correspondence (msdm2.py). For each vertex j of the distorted mesh
M_d, C_j is its mean curvature and Ĉ_j the reference's at its closest point, and

    d_j = (Ĉ_j - C_j) / (max(Ĉ_j, C_j) + a)
    delta_v^h = sqrt( 1/k sum_{j in N_h(v)} (d_j - E[d])² ),  clamped to [0, 1]   (eq. 2)
    delta_M(v) = mean over h in {2 eps, 3 eps, 4 eps} of delta_v^h,  eps = 2.5 % maxdim
    SDCD = 1 - sqrt( mean_v delta_M(v)² )                                          (eq. 3)

N_h(v): the k vertices of M_d within h of v (v included) in v's connected component. The
curvature of scale h is MSDM2's at radius h / 25 (2 eps = 25 x 0.002 maxdim, and so on: the
seed's scales are exactly 25 times MSDM2's curvature radii and 5 times its neighbourhoods).
1 = identical (eq. 3 and eq. 4's similarity convention).

The neighbourhood sums run over blocks of the grid (neighbourhood.py, ``ball_moments``):
per block, one matrix of squared distances and the indicator matrices of the three balls
times (1, d, d²), i.e. three float64 matrix products, each smaller ball over the prefix of
nearest candidate cells it needs, the blocks shared by two worker threads; the d are
centred on their mean first so that the one-pass variance loses nothing.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numpy as np
from threadpoolctl import threadpool_limits

from renderer.core.parallel import cpu_count
from renderer.metrics.mesh.correspondence import vertex_projection
from renderer.metrics.mesh.curvature import mean_curvatures
from renderer.metrics.mesh.msdm2 import SCALES
from renderer.metrics.mesh.neighbourhood import blocks
from renderer.metrics.mesh.surface import Surface

EPSILON = 0.025            # of the bounding box's largest side (seed, section 4.1)
MULTIPLES = (2.0, 3.0, 4.0)
DEFAULT_A = 1.0


def sdcd(reference: Surface, distorted: Surface, a: float = DEFAULT_A,
         maxdim: float | None = None) -> dict:
    """SDCD of ``distorted`` against ``reference``; ``local`` is delta_M per distorted
    point."""
    maxdim = reference.maxdim if maxdim is None else maxdim
    radii = [maxdim * s for s in SCALES]
    hoods = [maxdim * EPSILON * m for m in MULTIPLES]
    proj = vertex_projection(distorted, reference)
    own = [c * maxdim for c in mean_curvatures(distorted, radii)]
    matched = [proj.interpolate(reference, c * maxdim)
               for c in mean_curvatures(reference, radii)]
    values = []
    for c, c_hat in zip(own, matched, strict=True):
        d = (c_hat - c) / (np.maximum(c_hat, c) + a)
        values.append(d - d.mean())
    n = len(distorted.points)
    sums = ball_moments(distorted.points, distorted.components,
                        float(distorted.face_areas.sum()), hoods, values)
    delta = np.zeros(n)
    for k in range(len(hoods)):
        count = sums[k, :, 0]
        mean = sums[k, :, 1] / count
        var = np.maximum(sums[k, :, 2] / count - mean * mean, 0.0)
        delta += np.clip(np.sqrt(var), 0.0, 1.0)
    delta /= len(hoods)
    return {"value": float(1.0 - np.sqrt(np.mean(delta * delta))), "local": delta}


def ball_moments(points: np.ndarray, labels: np.ndarray, area: float,
                 radii: list[float], fields: list[np.ndarray]) -> np.ndarray:
    """(K, N, 3): for each radius h_k and point v, the count, sum and sum of squares of
    fields[k] over the points of v's label within h_k of v (v included)."""
    # The blocks are shared out among the cores, each worker with one BLAS thread.
    workers = cpu_count()
    n = len(points)
    moments = np.concatenate([np.stack([np.ones(n), d, d * d], axis=1) for d in fields], 1)
    sums = np.zeros((len(radii), n, 3))

    def work(part: int) -> None:
        scratch, mask_scratch = np.empty(0), np.empty(0)
        for block in blocks(points, labels, max(radii), area, part=(part, workers)):
            full = block.width(max(radii))
            if len(block.rows) * full > len(scratch):
                scratch = np.empty(len(block.rows) * full)
                mask_scratch = np.empty(len(block.rows) * full)
            d2 = block.squared_distances(full, scratch)
            local = moments[block.cols]
            for k, h in enumerate(radii):
                width = block.width(h)
                # float64: the variance is a difference of two sums, and its square root
                # magnifies what float32 would leave of it (1e-9 becomes 3e-5). The mask
                # is written as 0.0/1.0 straight into a reused buffer.
                mask = mask_scratch[:len(block.rows) * width].reshape(-1, width)
                np.less(d2[:, :width], h * h, out=mask)
                sums[k, block.rows] = mask @ local[:width, 3 * k:3 * k + 3]

    with threadpool_limits(limits=1, user_api="blas"), \
            ThreadPoolExecutor(workers) as pool:
        for done in [pool.submit(work, part) for part in range(workers)]:
            done.result()
    return sums
