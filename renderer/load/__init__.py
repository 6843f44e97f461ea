"""Load OBJ+MTL and glTF/GLB models into the shared Model contract (see renderer/model.py).

Decisions where the formats are silent (also in docs of each module):

- OBJ ``Kd`` is a linear reflectance multiplied with ``map_Kd``. A material with ``map_Kd``
  and no ``Kd`` gets 1.0 (texels reproduced exactly); one with neither gets 0.8 grey.
- ``d`` is opacity; ``Tr`` is ignored (writers disagree on its sense).
- A missing MTL file or texture is an error naming it and the model; with
  ``allow_missing_textures=True`` it becomes a warning in ``Model.warnings``, the material
  renders its Kd (0.8 grey if none) and ``Material.texture_missing`` names the file.
- ``texture=PATH`` replaces the base-colour texture of every material (meant for OBJ files
  without ``mtllib``, such as spot); it needs texture coordinates on every mesh.
"""

from __future__ import annotations

import os
import struct
from pathlib import Path
from typing import Any

import numpy as np

from renderer.core.errors import RendererError
from renderer.model import DEFAULT_FILTERS, Model

SUFFIXES = {".obj": "obj", ".gltf": "gltf", ".glb": "glb"}


def _check_path(path: Path) -> str:
    if not path.exists():
        raise RendererError(f"{path}: model file not found")
    if path.is_dir():
        raise RendererError(f"{path}: is a directory, not a model file")
    kind = SUFFIXES.get(path.suffix.lower())
    if kind is None:
        raise RendererError(
            f"{path}: unknown model format {path.suffix or '(no extension)'!r}; "
            "expected .obj, .gltf or .glb"
        )
    return kind


def _load(
    path: str | Path,
    texture: str | Path | None,
    allow_missing_textures: bool,
    max_texture_size: int | None,
) -> tuple[Model, dict[str, Any]]:
    path = Path(path)
    kind = _check_path(path)
    tex = Path(texture) if texture is not None else None
    if tex is not None and not tex.is_file():
        from renderer.load.images import why_not_a_file

        raise RendererError(f"{tex}: texture file {why_not_a_file(tex)}")
    if kind == "obj":
        from renderer.load.obj import load_obj as loader
    else:
        from renderer.load.gltf import load_gltf as loader
    try:
        model, info = loader(
            path,
            texture=tex,
            allow_missing_textures=allow_missing_textures,
            max_texture_size=max_texture_size,
        )
    except RendererError:
        raise
    except (KeyError, IndexError, TypeError, ValueError, AttributeError, struct.error) as exc:
        # Malformed files reach places no explicit check anticipated; still one line.
        raise RendererError(
            f"{path}: malformed {kind.upper()} file ({type(exc).__name__}: {exc})"
        ) from None
    _validate(model)
    return model, info


def _validate(model: Model) -> None:
    path = model.source
    if not model.meshes or model.face_count == 0:
        raise RendererError(f"{path}: model has no faces")
    for m in model.meshes:
        if not np.isfinite(m.positions).all():
            raise RendererError(f"{path}: vertex coordinates contain NaN or infinity")
        if len(m.faces) and int(m.faces.max()) >= len(m.positions):
            raise RendererError(f"{path}: a face refers to a vertex that does not exist")
    lo, hi = model.bounds
    if not np.all(hi - lo >= 0) or float(np.max(hi - lo)) == 0.0:
        raise RendererError(f"{path}: model has zero size (all vertices at one point)")
    if not any(_has_area(m.positions, m.faces) for m in model.meshes):
        raise RendererError(f"{path}: model has no faces of non-zero size (every face "
                            f"repeats or lines up its corners): nothing to render")


def _has_area(positions: np.ndarray, faces: np.ndarray, chunk: int = 4096) -> bool:
    """Whether some face has a non-zero area; chunk by chunk, since the first one settles
    it for almost every model."""
    for start in range(0, len(faces), chunk):
        c = positions[faces[start:start + chunk]].astype(np.float64)
        if np.any(np.cross(c[:, 1] - c[:, 0], c[:, 2] - c[:, 0]) != 0):
            return True
    return False


def input_files(path: str | Path, texture: str | Path | None = None) -> list[Path]:
    """Every file loading ``path`` reads: the model file, its MTL libraries, glTF buffers
    and the textures it uses (and ``texture``, which replaces them), found by the loader's
    own rules, without decoding anything. Distortion records and study job keys hash
    these, so both agree with what the renderer will read."""
    path = Path(path)
    kind = SUFFIXES.get(path.suffix.lower())
    files: list[Path] = [path]
    if path.is_file() and kind == "obj":
        from renderer.load.obj import input_files as format_files

        files = format_files(path)
    elif path.is_file() and kind is not None:
        from renderer.load.gltf import input_files as format_files

        try:
            files = format_files(path)
        except RendererError:
            files = [path]
    if texture is not None:
        files.append(Path(texture))
    unique: dict[str, Path] = {}
    for f in files:
        unique.setdefault(os.path.realpath(f), f)  # never raises, unlike resolve()
    return list(unique.values())


def load_model(
    path: str | Path,
    *,
    texture: str | Path | None = None,
    allow_missing_textures: bool = False,
    max_texture_size: int | None = None,
) -> Model:
    """Read an OBJ (+MTL) or glTF/GLB file into a Model.

    ``max_texture_size`` downscales larger textures while decoding (keeping aspect) and
    records a warning and ``Texture.original_size``; the renderer passes
    GL_MAX_TEXTURE_SIZE. Raises RendererError with a one-line message naming the file at
    fault (and the line, for OBJ statements that cannot be drawn).
    """
    model, _ = _load(path, texture, allow_missing_textures, max_texture_size)
    return model


def inspect_model(
    path: str | Path,
    *,
    texture: str | Path | None = None,
    allow_missing_textures: bool = False,
    max_texture_size: int | None = None,
) -> dict[str, Any]:
    """Describe a model: materials (texture file and size, use), counts and bounding box.

    Returns a JSON-serialisable dict. ``notes`` lists where trimesh's own reading of the file
    differs from ours and which file statements were ignored; ``warnings`` are the Model's.
    """
    model, info = _load(path, texture, allow_missing_textures, max_texture_size)
    if info.get("format") in ("gltf", "glb"):
        from renderer.load.gltf import check_with_trimesh

        info.setdefault("notes", []).extend(check_with_trimesh(model))
    faces_per = np.zeros(len(model.materials), np.int64)
    verts_per = np.zeros(len(model.materials), np.int64)
    for m in model.meshes:
        faces_per[m.material] += len(m.faces)
        verts_per[m.material] += len(m.positions)
    mats = []
    extra = info.get("materials", [])
    for i, mat in enumerate(model.materials):
        e = extra[i] if i < len(extra) else None
        tex_file = getattr(e, "texture_file", None)
        tex_size = getattr(e, "texture_size", None)
        if mat.texture is not None:
            tex_size = mat.texture.size
            tex_file = tex_file or mat.texture.source
        entry: dict[str, Any] = {
            "name": mat.name,
            "used": bool(faces_per[i] > 0),
            "faces": int(faces_per[i]),
            "vertices": int(verts_per[i]),
            "base_color": [round(float(x), 6) for x in mat.base_color],
            "texture": None
            if tex_file is None
            else {"file": tex_file, "size": list(tex_size) if tex_size else None},
            "texture_missing": mat.texture_missing,
            "specular": [round(float(x), 6) for x in mat.specular],
            "shininess": float(mat.shininess),
        }
        if mat.alpha_mode != "opaque":
            entry["alpha_mode"] = mat.alpha_mode
            if mat.alpha_mode == "mask":
                entry["alpha_cutoff"] = mat.alpha_cutoff
        if mat.texture is not None and mat.wrap != ("repeat", "repeat"):
            entry["wrap"] = list(mat.wrap)
        if mat.texture is not None and mat.filters != DEFAULT_FILTERS:
            entry["filters"] = {"min": mat.filters[0], "mag": mat.filters[1]}
        if not np.allclose(mat.uv_transform, np.eye(3)):
            entry["uv_transform"] = np.round(mat.uv_transform, 6).tolist()
        for key in ("texcoord", "mtl_file", "texture_options"):
            value = getattr(e, key, None)
            if value is not None and value != {}:
                entry[key] = value
        if getattr(e, "defined", True) is False:
            entry["defined"] = False
        mats.append(entry)
    lo, hi = model.bounds
    return {
        "file": str(model.source),
        "format": info.get("format"),
        "vertices": model.vertex_count,
        "faces": model.face_count,
        "meshes": len(model.meshes),
        "vertex_colors": any(m.colors is not None for m in model.meshes),
        "bounds": {"min": lo.tolist(), "max": hi.tolist(), "size": (hi - lo).tolist()},
        "materials": mats,
        "warnings": list(model.warnings),
        "notes": list(info.get("notes", [])),
    }


__all__ = ["SUFFIXES", "input_files", "inspect_model", "load_model"]
