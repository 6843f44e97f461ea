"""The geometry a mesh metric sees: one welded triangle surface per model.

Loaders split a vertex wherever its UV or material changes; the metrics measure the shape,
so every model is welded by exact position over all its meshes (a seam is not an edge of the
surface). Faces that repeat a welded vertex are dropped: they have no area and no normal.

Inputs: everything ``renderer.load.load_model`` reads (OBJ+MTL, glTF/GLB), and OFF and PLY
through trimesh (``process=False``, geometry only). ``Surface.file_vertex`` maps each vertex
of the file, in its own order, to its welded point, so per-vertex (local) values can be
reported in the file's order: OFF/PLY vertex records; OBJ ``v`` statements; glTF the
loader's vertices (each primitive's accessor, primitives in file order, one copy per
instance).
"""

from __future__ import annotations

import itertools
import re
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np

from renderer.core.errors import RendererError
from renderer.model import Model

GEOMETRY_SUFFIXES = (".off", ".ply")
# Squares of coordinates up to this, and of extents down to its inverse (areas, squared
# distances, summed over millions of samples), stay far inside float64's range
# (2.2e-308 to 1.8e308).
MAX_COORDINATE = 1e100
_IDS = itertools.count()


STAR_WIDTH = 8   # slots per row of a point's incident edges: the degree of most points


@dataclass(frozen=True)
class Star:
    """Every point's incident edges in rows of STAR_WIDTH slots, so that the edges of many
    (centre, point) records are one dense gather (a point of higher degree, a pole or a
    fan, takes several rows)."""

    first: np.ndarray   # (N + 1,) each point's first row
    other: np.ndarray   # (R, STAR_WIDTH) the edge's far end; the point itself in free slots
    edge: np.ndarray    # (R, STAR_WIDTH) index into Surface.edges; -1 in free slots

    def rows(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(index into ``points``, row) for every row of the stars of ``points``."""
        count = self.first[points + 1] - self.first[points]
        if len(count) and count.max() == 1:
            return np.arange(len(points)), self.first[points]
        which = np.repeat(np.arange(len(points)), count)
        row = np.repeat(self.first[points] - (np.cumsum(count) - count), count) \
            + np.arange(int(count.sum()))
        return which, row


@dataclass(eq=False)
class Surface:
    """A welded triangle mesh (float64 points, int64 faces) and where it came from."""

    source: Path
    points: np.ndarray
    faces: np.ndarray
    file_vertex: np.ndarray
    """For each vertex of the file in its order, the index of its welded point (-1: none)."""
    model: Model | None = None
    """The loaded model (OBJ/glTF inputs), for the texture metrics; None for OFF/PLY."""
    face_material: np.ndarray | None = None
    """Material index of each face of ``faces`` (OBJ/glTF inputs)."""
    face_uvs: np.ndarray | None = None
    """(F, 3, 2) UVs of each face's corners (NaN where a mesh has none)."""
    cache: dict = field(default_factory=dict, repr=False)
    uid: int = field(default_factory=lambda: next(_IDS), repr=False)
    """Never reused (unlike id()): what results about a pair of surfaces are cached by."""

    @property
    def bounds(self) -> np.ndarray:
        return np.stack([self.points.min(axis=0), self.points.max(axis=0)])

    @cached_property
    def maxdim(self) -> float:
        """Largest side of the bounding box (MEPP2's get_max_bb_size)."""
        lo, hi = self.bounds
        return float(np.max(hi - lo))

    @cached_property
    def diagonal(self) -> float:
        lo, hi = self.bounds
        return float(np.linalg.norm(hi - lo))

    @cached_property
    def face_areas(self) -> np.ndarray:
        c = self.points[self.faces]
        return 0.5 * np.linalg.norm(np.cross(c[:, 1] - c[:, 0], c[:, 2] - c[:, 0]), axis=1)

    @cached_property
    def components(self) -> np.ndarray:
        """Connected-component label of every point (through shared edges)."""
        from scipy.sparse import coo_matrix
        from scipy.sparse.csgraph import connected_components

        n = len(self.points)
        f = self.faces
        rows = np.concatenate([f[:, 0], f[:, 1], f[:, 2]])
        cols = np.concatenate([f[:, 1], f[:, 2], f[:, 0]])
        graph = coo_matrix((np.ones(len(rows), np.int8), (rows, cols)), shape=(n, n))
        return connected_components(graph, directed=False)[1].astype(np.int64)

    @cached_property
    def star(self) -> Star:
        """Each point's incident edges (of ``edges``) as rows of a fixed width."""
        edges, _ = self.edges
        n = len(self.points)
        ends = np.concatenate([edges[:, 0], edges[:, 1]])
        other = np.concatenate([edges[:, 1], edges[:, 0]])
        ids = np.concatenate([np.arange(len(edges)), np.arange(len(edges))])
        order = np.argsort(ends, kind="stable")
        ends, other, ids = ends[order], other[order], ids[order]
        degree = np.bincount(ends, minlength=n)
        start = np.cumsum(degree) - degree
        count = np.maximum(-(-degree // STAR_WIDTH), 1)
        first = np.zeros(n + 1, np.int64)
        np.cumsum(count, out=first[1:])
        owner = np.repeat(np.arange(n), count)
        k = np.arange(len(ends)) - start[ends]
        row, col = first[ends] + k // STAR_WIDTH, k % STAR_WIDTH
        table = np.repeat(owner[:, None], STAR_WIDTH, axis=1)
        table[row, col] = other
        edge = np.full(table.shape, -1, np.int64)
        edge[row, col] = ids
        return Star(first, table, edge)

    @cached_property
    def edges(self) -> tuple[np.ndarray, np.ndarray]:
        """Undirected edges (E, 2), a < b, and each one's dihedral angle beta (radians).

        beta = asin((n_left x n_right) . ê), the signed angle between the normals of the
        edge's two faces as MEPP2 computes it (positive where the surface is convex); 0 on
        border and non-manifold edges (not two faces), between faces of opposite winding
        and next to a face of zero area, where no angle is defined.
        """
        f = self.faces
        n = len(self.points)
        a = np.concatenate([f[:, 0], f[:, 1], f[:, 2]])
        b = np.concatenate([f[:, 1], f[:, 2], f[:, 0]])
        face = np.tile(np.arange(len(f)), 3)
        lo, hi = np.minimum(a, b), np.maximum(a, b)
        key = lo * n + hi
        order = np.argsort(key, kind="stable")
        key_sorted = key[order]
        starts = np.flatnonzero(np.r_[True, key_sorted[1:] != key_sorted[:-1]])
        counts = np.diff(np.r_[starts, len(key)])
        edge_lo = lo[order[starts]]
        edge_hi = hi[order[starts]]
        beta = np.zeros(len(starts))
        pair = counts == 2
        first = order[starts[pair]]
        second = order[starts[pair] + 1]
        normals = np.cross(self.points[f[:, 1]] - self.points[f[:, 0]],
                           self.points[f[:, 2]] - self.points[f[:, 0]])
        length = np.linalg.norm(normals, axis=1)
        ok_face = length > 0
        normals = normals / np.where(ok_face, length, 1.0)[:, None]
        # Left face: the one running the edge from its low to its high vertex.
        forward = a[first] == edge_lo[pair]
        left = np.where(forward, face[first], face[second])
        right = np.where(forward, face[second], face[first])
        consistent = (a[first] == edge_lo[pair]) != (a[second] == edge_lo[pair])
        direction = self.points[edge_hi[pair]] - self.points[edge_lo[pair]]
        direction /= np.maximum(np.linalg.norm(direction, axis=1), 1e-300)[:, None]
        n1, n2 = normals[left], normals[right]
        sine = np.einsum("ij,ij->i", np.cross(n1, n2), direction)
        # MEPP2 takes asin of the sine (folding angles beyond 90 degrees back below it); on
        # the MEPP2 cow pair, where 14 % of the edges fold further, the true angle
        # (atan2) gives a Spearman of 0.77 with MEPP2's output, asin 0.997.
        angle = np.arcsin(np.clip(sine, -1.0, 1.0))
        valid = consistent & ok_face[left] & ok_face[right]
        beta[np.flatnonzero(pair)] = np.where(valid, angle, 0.0)
        return np.stack([edge_lo, edge_hi], axis=1), beta


def _weld(positions: np.ndarray, faces: np.ndarray,
          source: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Welded points, faces on them, which input faces are proper, and each input
    vertex's point (-1 where no proper face uses it)."""
    if len(faces) == 0:
        raise RendererError(f"{source}: mesh has no faces")
    if not np.isfinite(positions).all():
        raise RendererError(f"{source}: vertex coordinates contain NaN or infinity")
    largest = float(np.max(np.abs(positions))) if len(positions) else 0.0
    if largest > MAX_COORDINATE:
        raise RendererError(f"{source}: a vertex coordinate is {largest:.3g}; the metrics "
                            f"square distances and areas, which overflow beyond "
                            f"{MAX_COORDINATE:g} (rescale the model)")
    if faces.min() < 0 or faces.max() >= len(positions):
        raise RendererError(f"{source}: a face refers to a vertex that does not exist")
    from renderer.model.geometry import unique_rows

    unique, inverse = unique_rows(np.asarray(positions, np.float64))
    welded = inverse[faces]
    proper = ((welded[:, 0] != welded[:, 1]) & (welded[:, 1] != welded[:, 2])
              & (welded[:, 2] != welded[:, 0]))
    if not proper.any():
        raise RendererError(f"{source}: mesh has no faces of non-zero size")
    # Only points some face uses are part of the surface; the others map to -1.
    used = np.unique(welded[proper])
    compact = np.full(len(unique), -1, np.int64)
    compact[used] = np.arange(len(used))
    points = unique[used]
    extent = float(np.max(points.max(0) - points.min(0)))
    if extent == 0.0:
        raise RendererError(f"{source}: mesh has zero size (all vertices at one point)")
    if extent < 1.0 / MAX_COORDINATE:
        raise RendererError(f"{source}: the mesh is {extent:.3g} across; the metrics square "
                            f"distances and areas, which underflow below "
                            f"{1.0 / MAX_COORDINATE:g} (rescale the model)")
    # Points in the k-d tree's leaf order: neighbours in space get nearby indices, so the
    # neighbourhood sums' gathers stay in cache (unique_rows' byte order scatters them).
    from scipy.spatial import cKDTree

    order = cKDTree(points).indices
    rank = np.empty(len(order), np.int64)
    rank[order] = np.arange(len(order))
    compact = np.where(compact >= 0, rank[np.maximum(compact, 0)], -1)
    return points[order], compact[welded], proper, compact[inverse]


def surface_from_model(model: Model) -> Surface:
    """The welded surface of a loaded model (positions in float32 as loaded, then float64)."""
    source = Path(model.source)
    if not model.meshes or model.face_count == 0:
        raise RendererError(f"{source}: mesh has no faces")
    positions = np.concatenate([m.positions for m in model.meshes]).astype(np.float64)
    offsets = np.cumsum([0] + [len(m.positions) for m in model.meshes])
    faces = np.concatenate([m.faces.astype(np.int64) + offsets[i]
                            for i, m in enumerate(model.meshes)])
    material = np.concatenate([np.full(len(m.faces), m.material, np.int64)
                               for m in model.meshes])
    uvs = np.concatenate([m.uvs.astype(np.float64) if m.uvs is not None
                          else np.full((len(m.positions), 2), np.nan)
                          for m in model.meshes])
    points, welded, proper, file_vertex = _weld(positions, faces, source)
    if source.suffix.lower() == ".obj" and source.is_file():
        pkeys = np.ascontiguousarray(points).view(np.dtype((np.void, 24))).ravel()
        file_vertex = _obj_vertex_order(source, pkeys, np.argsort(pkeys))
    return Surface(source, points, welded[proper], file_vertex, model=model,
                   face_material=material[proper], face_uvs=uvs[faces[proper]])


_V_LINE = re.compile(rb"^[ \t]*v[ \t]+([^\r\n]*)", re.MULTILINE)


def _obj_vertex_order(path: Path, pkeys: np.ndarray, order: np.ndarray) -> np.ndarray:
    """The welded point of each ``v`` statement of an OBJ file, in file order (-1 for a
    position no face uses). The loader reads positions as float64 then float32; the same
    parse gives the same bits."""
    lines = _V_LINE.findall(path.read_bytes())
    coords = np.array([[float(x) for x in line.split()[:3]] for line in lines],
                      np.float64).reshape(-1, 3)
    keys = np.ascontiguousarray(coords.astype(np.float32).astype(np.float64) + 0.0)
    keys = keys.view(np.dtype((np.void, 24))).ravel()
    at = np.minimum(np.searchsorted(pkeys[order], keys), len(order) - 1)
    found = pkeys[order][at] == keys
    return np.where(found, order[at], -1)


def load_surface(path: str | Path) -> Surface:
    """Read a model for the mesh metrics: the project's loader for OBJ/glTF/GLB, trimesh
    for OFF/PLY (geometry only). Raises RendererError naming the file."""
    path = Path(path)
    if path.suffix.lower() in GEOMETRY_SUFFIXES:
        if not path.is_file():
            what = "is a directory, not a model file" if path.is_dir() else "model file not found"
            raise RendererError(f"{path}: {what}")
        import trimesh

        try:
            # An open file, not the name: trimesh hashes the name as UTF-8, and a name
            # need not be.
            with open(path, "rb") as handle:
                mesh = trimesh.load(handle, file_type=path.suffix[1:].lower(), process=False,
                                    force="mesh")
        except Exception as exc:  # noqa: BLE001 - trimesh raises many kinds
            raise RendererError(f"{path}: cannot read {path.suffix[1:].upper()} file "
                                f"({type(exc).__name__}: {exc})") from None
        vertices = np.asarray(getattr(mesh, "vertices", np.zeros((0, 3))), np.float64)
        faces = np.asarray(getattr(mesh, "faces", np.zeros((0, 3))), np.int64).reshape(-1, 3)
        points, welded, proper, file_vertex = _weld(vertices, faces, path)
        return Surface(path, points, welded[proper], file_vertex)
    from renderer.load import load_model

    return surface_from_model(load_model(path))
