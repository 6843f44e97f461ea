"""Euclidean neighbourhoods of every vertex: pair lists for small balls, grid blocks for
large ones.

Small balls (MSDM2's curvature and neighbourhoods, up to 2 % of the bounding box: ~150
vertices each on 250k) are listed as pairs by scipy's k-d tree (``query_pairs``, each
unordered pair once, C++), sorted by their first point, and reduced as sparse CSR
matrices of weights times dense columns (scipy, C++): one pass per scale and weight for
all the statistics of both orientations.

MSDM2 and SDCD sum functions of the vertices within a radius h of each vertex. SDCD's
largest radius (10 % of the bounding box) holds thousands of vertices on a 250k-vertex mesh,
about 10^9 pairs per scale, so pairs are never listed: the points are bucketed in a grid of
cubic cells (sorted so that each cell's points are contiguous), and each block of query
points (one cell) is compared with the points of the cells that can lie within h of it,
giving one dense |block| x |candidates| matrix of squared distances (a matrix product,
centred on the block so it loses nothing to cancellation). Candidate cells come nearest
first, so each smaller radius reads only a prefix of the columns. Consumers reduce each
block at once (masked matrix products), so memory stays at one block per worker.

"Connected" neighbourhoods: points are bucketed by (connected component, cell), so a block
only meets points of its own connected component of the welded mesh. Two sheets of one
component that come closer than h (the two faces of a thin plate, touching limbs) are both
in the ball; resolving connectivity inside every ball would be a graph search over each of
the ~10^9 pairs. See docs/mesh-metrics.md.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from renderer.core.parallel import cpu_count

# Points per query block a cell should hold: enough for matrix products to pay, few enough
# that the candidate region stays close to the ball.
_BLOCK_POINTS = 48


@dataclass(frozen=True)
class Block:
    rows: np.ndarray    # (Q,) query point indices
    cols: np.ndarray    # (C,) candidate point indices, nearest cells first
    centred_rows: np.ndarray    # (Q, 3) the rows' points minus the block's centre
    centred_cols: np.ndarray    # (C, 3) the candidates' points minus the block's centre
    cell_gap2: np.ndarray       # squared gap to each candidate cell, ascending
    cell_end: np.ndarray        # end of each candidate cell's columns

    def width(self, radius: float) -> int:
        """How many leading columns hold every candidate within ``radius`` of a row."""
        cells = int(np.searchsorted(self.cell_gap2, radius * radius, side="left"))
        return int(self.cell_end[cells - 1]) if cells else 0

    def squared_distances(self, width: int, out: np.ndarray) -> np.ndarray:
        """(Q, width) squared distances to the first ``width`` columns, written to ``out``
        (a flat scratch buffer, reused so that no block pays for fresh pages)."""
        q, c = self.centred_rows, self.centred_cols[:width]
        d2 = out[:len(q) * width].reshape(len(q), width)
        np.matmul(-2.0 * q, c.T, out=d2)
        d2 += np.einsum("ij,ij->i", q, q)[:, None]
        d2 += np.einsum("ij,ij->i", c, c)[None, :]
        return np.maximum(d2, 0.0, out=d2)


def _cell_size(points: np.ndarray, radius: float, area: float) -> float:
    # A cell of side s meets about 1.5 s^2 of surface; aim for _BLOCK_POINTS per cell.
    density = len(points) / max(area, 1e-300)
    target = np.sqrt(_BLOCK_POINTS / (1.5 * density))
    return float(max(target, radius / 8))


def blocks(points: np.ndarray, labels: np.ndarray, radius: float, area: float,
           part: tuple[int, int] = (0, 1)) -> Iterator[Block]:
    """Every point of ``points`` as a row of exactly one block; each block's columns hold
    all points of the same label within ``radius`` of any of its rows (and some more),
    cell by cell in order of their gap to the block's cell, so that a smaller radius needs
    only a prefix of them (``Block.width``). ``part`` = (k, parts): only every parts-th
    block from the k-th, for workers that share the blocks."""
    n = len(points)
    if n == 0:
        return
    size = _cell_size(points, radius, area)
    lo = points.min(axis=0)
    grid = np.floor((points - lo) / size).astype(np.int64)
    dims = grid.max(axis=0) + 1
    reach = int(np.ceil(radius / size))
    span = dims + 2 * reach + 1
    # Cell code: label, then x, y, z shifted so that neighbour offsets never wrap.
    code = (((labels * span[0] + grid[:, 0] + reach) * span[1] + grid[:, 1] + reach)
            * span[2] + grid[:, 2] + reach)
    order = np.argsort(code, kind="stable")
    sorted_code = code[order]
    starts = np.flatnonzero(np.r_[True, sorted_code[1:] != sorted_code[:-1]])
    ends = np.r_[starts[1:], n]
    cell_code = sorted_code[starts]
    # Offsets whose cells can hold a point within radius of a point of the centre cell,
    # nearest first.
    r = np.arange(-reach, reach + 1)
    off = np.stack(np.meshgrid(r, r, r, indexing="ij"), -1).reshape(-1, 3)
    gap = np.maximum(np.abs(off) - 1, 0) * size
    gap2 = np.einsum("ij,ij->i", gap, gap)
    near = np.flatnonzero(gap2 < radius * radius)
    near = near[np.argsort(gap2[near], kind="stable")]
    off, gap2 = off[near], gap2[near]
    delta = (off[:, 0] * span[1] + off[:, 1]) * span[2] + off[:, 2]
    sorted_points = points[order]
    k, parts = part
    for cell in range(k, len(starts), parts):
        want = cell_code[cell] + delta
        at = np.minimum(np.searchsorted(cell_code, want), len(cell_code) - 1)
        found = cell_code[at] == want
        at = at[found]
        lengths = ends[at] - starts[at]
        cell_end = np.cumsum(lengths)
        cols_sorted = np.repeat(starts[at] - (cell_end - lengths), lengths) \
            + np.arange(int(cell_end[-1]))
        q = sorted_points[starts[cell]:ends[cell]]
        centre = q.mean(axis=0)
        yield Block(order[starts[cell]:ends[cell]], order[cols_sorted], q - centre,
                    sorted_points[cols_sorted] - centre, gap2[found], cell_end)


def pairs(points: np.ndarray, labels: np.ndarray, radius: float,
          tree: object | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every unordered pair (i < j) of points of the same label closer than ``radius``:
    (i, j, squared distance), sorted by i (the rows of a CSR matrix). The point itself is
    not listed."""
    from scipy.spatial import cKDTree

    tree = cKDTree(points) if tree is None else tree
    found = tree.query_pairs(radius, output_type="ndarray")
    # Sorted by the first index so that weighted sums over the pairs are sparse CSR
    # products (one pass per scale for all statistics) rather than a bincount per term.
    order = np.argsort(found[:, 0])
    i, j = found[order, 0], found[order, 1]
    del found, order
    if labels.min() != labels.max():
        keep = np.flatnonzero(labels[i] == labels[j])
        i, j = i[keep], j[keep]
    d = gather(points, i)
    d -= gather(points, j)
    d2 = np.einsum("ij,ij->i", d, d)
    del d
    inside = d2 < radius * radius
    if inside.all():
        return i, j, d2
    inside = np.flatnonzero(inside)
    return i[inside], j[inside], d2[inside]


def pair_matrix(i: np.ndarray, j: np.ndarray, weight: np.ndarray, n: int):  # noqa: ANN201
    """The (n, n) CSR matrix of weights on pairs (i, j) sorted by i (from ``pairs``)."""
    from scipy.sparse import csr_matrix

    indptr = np.zeros(n + 1, np.int64)
    np.cumsum(np.bincount(i, minlength=n), out=indptr[1:])
    return csr_matrix((weight, j, indptr), shape=(n, n))


def symmetric_sums(matrix, x: np.ndarray) -> np.ndarray:  # noqa: ANN001 - a csr_matrix
    """sum over the pairs of both orientations and the point itself (weight 1) of weight *
    x[other end], per point: (I + M + Mᵀ) x for the upper-triangular M of ``pair_matrix``."""
    return x + matrix @ x + matrix.T @ x


# Records per chunk of the record-wise work (MSDM2's sphere crossings, curvature's edges):
# every temporary stays a few MB, which glibc's allocator recycles; fresh large arrays
# would each pay a page fault per 4 kB.
CHUNK = 1 << 15


def chunked_sums(work: Callable[[slice], tuple[np.ndarray, np.ndarray]], total: int,
                 out: np.ndarray) -> np.ndarray:
    """Add ``work(part)`` = (points, rows) for parts of range(total), CHUNK at a time on
    ``cpu_count()`` threads (numpy releases the GIL in its loops), into ``out[points]``
    (points distinct within a part)."""
    parts = [slice(lo, lo + CHUNK) for lo in range(0, total, CHUNK)]
    with ThreadPoolExecutor(cpu_count()) as pool:
        for where, rows in pool.map(work, parts):
            out[where] += rows
    return out


def sums_by(index: np.ndarray, terms: Sequence[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """(distinct indices, their sums of each term): bincounts over the indices a chunk
    meets, not over every point."""
    where, inverse = np.unique(index, return_inverse=True)
    rows = np.empty((len(where), len(terms)))
    for col, term in enumerate(terms):
        rows[:, col] = np.bincount(inverse, term, minlength=len(where))
    return where, rows


def gather(rows: np.ndarray, index: np.ndarray) -> np.ndarray:
    """rows[index] for a C-contiguous (N, K) array, through a view of each row as one
    record: numpy's fast 1-D path, about twice as fast as its row-wise fancy indexing."""
    record = np.dtype((np.void, rows.dtype.itemsize * rows.shape[1]))
    return rows.view(record).ravel()[index].view(rows.dtype).reshape(len(index), rows.shape[1])
