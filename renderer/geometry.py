"""Geometry preparation shared by every renderer path: normals welded across seams."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .model import Model


class Weld(NamedTuple):
    """All positions (float32), all faces (indices into them), the welded vertex index of
    each position, and each mesh's offset into the positions."""

    positions: np.ndarray
    faces: np.ndarray
    index: np.ndarray
    offsets: np.ndarray


def weld(model: Model) -> Weld:
    """Merge vertices by exact position over the whole model (seams, material boundaries)."""
    positions = np.concatenate([m.positions for m in model.meshes]).astype(np.float32)
    offsets = np.cumsum([0] + [len(m.positions) for m in model.meshes])
    faces = np.concatenate([m.faces.astype(np.int64) + offsets[i]
                            for i, m in enumerate(model.meshes)])
    # Weld on the exact float32 bits (+0.0 folds -0.0 into 0.0): sorting 12-byte records is
    # several times faster than np.unique(axis=0).
    keys = np.ascontiguousarray(positions + np.float32(0.0)).view(np.dtype((np.void, 12)))
    _, index = np.unique(keys.ravel(), return_inverse=True)
    return Weld(positions, faces, index.reshape(-1), offsets)


def closed_and_outward(model: Model, welded: Weld | None = None) -> bool:
    """True when no back face can ever be the nearest surface seen from outside the model.

    That holds when the welded mesh (positions merged across seams and materials) is closed
    and consistently oriented, i.e. every edge joins exactly two faces that run along it in
    opposite directions, and every connected part encloses positive volume (its faces wind
    counter-clockwise seen from outside). A ray from a camera outside the model then meets
    a front face first, so culling back faces changes no pixel; it halves the triangles
    llvmpipe sets up and rasterises. Degenerate faces (a repeated vertex) are ignored.
    ``welded`` is ``weld(model)`` if the caller has it already.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    if not model.meshes or not sum(len(m.faces) for m in model.meshes):
        return False
    positions, faces, index, _ = welded or weld(model)
    corner = index[faces]
    keep = ((corner[:, 0] != corner[:, 1]) & (corner[:, 1] != corner[:, 2])
            & (corner[:, 2] != corner[:, 0]))
    corner, faces = corner[keep], faces[keep]
    if not len(corner):
        return False
    start, end = corner.ravel(), np.roll(corner, -1, axis=1).ravel()
    n = int(index.max()) + 1
    edges = np.sort(start * n + end)
    if np.any(edges[1:] == edges[:-1]):  # an edge run twice the same way, or shared by >2
        return False
    if not np.array_equal(edges, np.sort(end * n + start)):  # an edge without its twin
        return False
    graph = coo_matrix((np.ones(len(start), np.int8), (start, end)), shape=(n, n))
    parts, label = connected_components(graph, directed=False)
    corners = positions.astype(np.float64)[faces]
    six_volume = np.einsum("ij,ij->i", corners[:, 0], np.cross(corners[:, 1], corners[:, 2]))
    volume = np.bincount(label[corner[:, 0]], weights=six_volume, minlength=parts)
    used = np.bincount(label[corner[:, 0]], minlength=parts) > 0
    return bool(np.all(volume[used] > 0))


def welded_vertex_normals(model: Model, welded: Weld | None = None) -> list[np.ndarray]:
    """Area-weighted vertex normals computed from positions only, per mesh of ``model``.

    Vertices are welded by exact position over the whole model before accumulating face
    normals, so copies of a vertex split by a UV seam or a material boundary receive the same
    normal and the seam leaves no shading crease. Using positions only (never the file's
    normals) treats a reference and its distorted versions alike. ``welded`` is
    ``weld(model)`` if the caller has it already.
    """
    positions, faces, index, offsets = welded or weld(model)
    corners = positions.astype(np.float64)[faces]
    # The cross product's length is twice the triangle area: the weighting comes for free.
    face_normals = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    corner_vertices = index[faces].ravel()
    corner_normals = np.repeat(face_normals, 3, axis=0)
    count = int(index.max()) + 1
    accumulated = np.stack([np.bincount(corner_vertices, corner_normals[:, axis], count)
                            for axis in range(3)], axis=1)
    length = np.linalg.norm(accumulated, axis=1, keepdims=True)
    # Isolated or degenerate vertices get an arbitrary but finite normal.
    accumulated = np.where(length > 0, accumulated / np.maximum(length, 1e-300), [0.0, 0.0, 1.0])
    normals = accumulated[index].astype(np.float32)
    return [normals[offsets[i]:offsets[i + 1]] for i in range(len(model.meshes))]


def file_normals(model: Model, welded: Weld | None = None) -> list[np.ndarray]:
    """The file's normals where every mesh has them; computed ones for meshes without."""
    computed: list[np.ndarray] | None = None
    result = []
    for i, mesh in enumerate(model.meshes):
        if mesh.normals is not None and len(mesh.normals) == len(mesh.positions):
            result.append(mesh.normals.astype(np.float32))
        else:
            computed = computed or welded_vertex_normals(model, welded)
            result.append(computed[i])
    return result
