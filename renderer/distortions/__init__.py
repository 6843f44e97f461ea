"""Stimulus generation: the study's five distortions, alone or compounded.

``distort(model_or_path, out_dir, quantize=..., simplify=..., smooth=..., jpeg=...,
subsample=..., preset=...)`` writes ``out_dir/<input stem>.obj`` (+ .mtl + textures) for OBJ
input or ``out_dir/<input stem>.glb`` for glTF input, and ``out_dir/distortion.json``.

The operations, their settings and the order a compound distortion applies them in are the
table in ``renderer.distortions.registry`` (docs/distortions.md).
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from renderer.core.atomic import atomic_path, check_writable_dir
from renderer.core.errors import RendererError, UsageError
from renderer.core.hashing import file_sha256
from renderer.core.output import json_text
from renderer.core.params import ParamError
from renderer.distortions import presets as _presets
from renderer.distortions.presets import preset_lines, presets
from renderer.distortions.registry import OPERATIONS, settings
from renderer.distortions.texture import has_textures
from renderer.distortions.write import same_layout, write_glb, write_obj
from renderer.model import Model

__all__ = ["check_parameters", "distort", "preset_lines", "presets"]

RECORD = "distortion.json"


def check_parameters(parameters: Mapping[str, Any],
                     preset: str | Sequence[str] | None = None, *,
                     settings_need_operation: bool = True,
                     ) -> tuple[dict[str, Any], dict[str, Any], list[str]]:
    """Validate distortion parameters against the registry, before any file is touched.

    ``parameters`` maps operation names (``quantize``) to strengths and setting names
    (``smooth_method``) to values; None means not given. Presets (``MODEL:ID``) add their
    operations; the same operation twice is a usage error, and so is a setting whose
    operation is not applied (it would change nothing; ``settings_need_operation=False``
    for a caller whose operations come later, from per-model presets). Returns (operations
    in application order, every setting with its default filled in, preset names).
    """
    known = set(OPERATIONS.names()) | set(settings())
    unknown = sorted(set(parameters) - known)
    if unknown:
        raise UsageError(f"unknown distortion parameter {unknown[0]!r} (expected one of "
                         f"{', '.join(sorted(known))})")
    given = {k: v for k, v in parameters.items() if v is not None}
    names = [preset] if isinstance(preset, str) else list(preset or [])
    strengths = {k: v for k, v in given.items() if k in OPERATIONS}
    for name in names:
        for op, value in _presets.preset(name).items():
            if op in strengths:
                raise UsageError(f"preset {name!r} sets --{op}, which is already given")
            strengths[op] = value
    ops: dict[str, Any] = {}
    for operation in OPERATIONS:
        if operation.name in strengths:
            ops[operation.name] = _checked(operation.strength, strengths[operation.name])
    for name, (operation, setting) in settings().items():
        if settings_need_operation and name in given and operation.name not in ops:
            raise UsageError(f"{setting.param.flag} {given[name]}: a setting of "
                             f"{operation.strength.flag}, which is not given (it would "
                             f"change nothing)")
    chosen: dict[str, Any] = {}
    for name, (_, setting) in settings().items():
        value = given.get(name, setting.param.default)
        chosen[name] = _checked(setting.param, value)
    for operation in OPERATIONS:
        try:
            operation.check_settings(chosen)
        except ParamError as exc:
            raise UsageError(str(exc)) from None
    return ops, chosen, names


def _checked(param: Any, value: Any) -> Any:
    try:
        return param.check(value)
    except ParamError as exc:
        raise UsageError(f"{param.flag} {value}: {exc}") from None


def input_hash(model: Model) -> dict[str, Any]:
    """sha256 of each input file and one combined digest over (name, digest) pairs."""
    from renderer.load import input_files

    files = [f for f in input_files(model.source) if f.is_file()] if Path(model.source).is_file() \
        else []
    # A texture given in place of the file's own (--texture) is read too.
    for material in model.materials:
        if material.texture is not None and Path(material.texture.source).is_file():
            files.append(Path(material.texture.source))
    files = list({os.path.realpath(f): f for f in files}.values())
    base = Path(model.source).parent
    per_file = {}
    for f in files:
        try:
            name = os.path.relpath(f, base)
        except ValueError:
            name = str(f)
        per_file[name.replace(os.sep, "/")] = file_sha256(f)
    if not per_file:
        return {"sha256": _memory_hash(model), "files": {}, "hashed": "in-memory arrays"}
    combined = hashlib.sha256(
        "".join(f"{k}\0{v}\n" for k, v in sorted(per_file.items())).encode()).hexdigest()
    return {"sha256": combined, "files": per_file}


def _memory_hash(model: Model) -> str:
    """For a Model built in code with no files behind it: digest of its arrays."""
    digest = hashlib.sha256()
    for mesh in model.meshes:
        for array in (mesh.positions, mesh.faces, mesh.uvs):
            if array is not None:
                digest.update(np.ascontiguousarray(array).tobytes())
    for material in model.materials:
        digest.update(np.ascontiguousarray(material.base_color, np.float32).tobytes())
        if material.texture is not None:
            digest.update(np.ascontiguousarray(material.texture.image).tobytes())
    return digest.hexdigest()


def _check_out_dir(out_dir: Path, inputs: Sequence[Path]) -> None:
    """OUTDIR is replaced as a whole, so refuse folders that are not our own output, and
    folders that hold a file the model pulls in."""
    from renderer.core.output import refuse_inputs

    if out_dir.exists():
        if not out_dir.is_dir():
            raise RendererError(f"{out_dir}: output exists and is not a folder")
        if any(out_dir.iterdir()) and not (out_dir / RECORD).is_file():
            raise UsageError(f"{out_dir}: folder exists and is not a distort-mesh output "
                             f"(no {RECORD}); refusing to replace it")
    refuse_inputs(f"output folder {out_dir}", [out_dir], inputs)
    parent = out_dir.parent if str(out_dir.parent) else Path(".")
    if parent.exists() and not parent.is_dir():
        raise RendererError(f"{out_dir}: cannot create output folder ({parent} is a file)")
    check_writable_dir(parent)


def _load(model_or_path: Model | str | Path, texture: str | Path | None,
          allow_missing_textures: bool) -> Model:
    if isinstance(model_or_path, Model):
        return model_or_path
    from renderer.load import load_model

    return load_model(model_or_path, texture=texture,
                      allow_missing_textures=allow_missing_textures)


def _texture_sizes(model: Model, names: dict[int, str] | None = None) -> list[dict[str, Any]]:
    out, seen = [], set()
    for material in model.materials:
        tex = material.texture
        if tex is None or id(tex) in seen:
            continue
        seen.add(id(tex))
        users = [m.name for m in model.materials if m.texture is tex]
        w, h = tex.size
        entry: dict[str, Any] = {"source": tex.source} if names is None \
            else {"file": names.get(id(tex), tex.source)}
        out.append({**entry, "width": w, "height": h, "materials": users})
    return out


def _counts(model: Model) -> dict[str, Any]:
    from renderer.model.geometry import unique_point_count

    return {"vertices": unique_point_count(model), "render_vertices": model.vertex_count,
            "faces": model.face_count}


def distort(
    model_or_path: Model | str | Path,
    out_dir: str | Path,
    *,
    preset: str | Sequence[str] | None = None,
    texture: str | Path | None = None,
    allow_missing_textures: bool = False,
    **parameters: Any,
) -> dict[str, Any]:
    """Apply the requested distortions and write the result; return distortion.json's content.

    ``parameters`` are the operations of ``renderer.distortions.registry`` with their
    strengths (``quantize=8``, ``simplify=0.5``, ``smooth=3``, ``jpeg=14``,
    ``subsample=0.3``) and their settings (``smooth_method``, ``smooth_weights``,
    ``smooth_lambda``, ``smooth_mu``, ``simplify_method``, ``subsample_filter``).
    ``preset`` is ``MODEL:ID`` from Table II (or a list of them for a compound distortion);
    it combines with explicit operations as long as no operation is given twice. With no
    operation at all the model is re-exported unchanged (a reference written the same way).
    Raises UsageError for out-of-range parameters and RendererError for unusable input.
    """
    ops, chosen, preset_names = check_parameters(parameters, preset)

    from renderer.load import input_files

    out_dir = Path(out_dir)
    _check_out_dir(out_dir, [] if isinstance(model_or_path, Model)
                   else input_files(model_or_path, texture))
    model = _load(model_or_path, texture, allow_missing_textures)
    source = Path(model.source)
    if not model.meshes or model.face_count == 0:
        raise RendererError(f"{source}: model has no faces to distort")
    texture_ops = [op for op in ops if OPERATIONS[op].changes == "texture"]
    if texture_ops and not has_textures(model):
        raise RendererError(
            f"{source}: --{texture_ops[0]} needs a textured model, but it has no textures")
    if isinstance(model_or_path, Model) and Path(source).exists():
        _check_out_dir(out_dir, input_files(source))

    record: dict[str, Any] = {
        "tool": "distort-mesh",
        "input": {"path": str(source), **input_hash(model), **_counts(model),
                  "textures": _texture_sizes(model)},
        "preset": preset_names or None,
        "order": list(OPERATIONS.names()),
        "operations": [],
    }
    pristine = {id(m.texture) for m in model.materials if m.texture is not None}
    warnings = list(model.warnings)
    # Which vertices are one point is decided before vertices move: by the input, or by
    # the last operation that made new vertices (simplify). The writers keep those points
    # one for one, so a quantised or smoothed model corresponds vertex for vertex to its
    # input, which the mesh metrics rely on.
    identity = record_input_model = model
    for name, strength in ops.items():
        operation = OPERATIONS[name]
        keywords = {s.keyword: chosen[s.param.name] for s in operation.settings}
        before = model
        model, info = operation.function()(model, strength, **keywords)
        if not same_layout(before, model):
            identity = model
        if "warning" in info:
            warnings.append(info["warning"])
        warnings.extend(info.get("warnings", []))
        record["operations"].append(info)

    geometry_changed = any(OPERATIONS[op].changes == "geometry" for op in ops)
    stem = source.stem
    is_gltf = source.suffix.lower() in (".gltf", ".glb")
    model_name = f"{stem}.glb" if is_gltf else f"{stem}.obj"
    with atomic_path(out_dir, is_dir=True) as tmp:
        if is_gltf:
            files, names = write_glb(model, tmp / model_name, pristine=pristine,
                                     write_normals=not geometry_changed)
        else:
            files, names = write_obj(model, tmp, stem, pristine=pristine,
                                     write_normals=not geometry_changed, identity=identity)
        record["output"] = {"model": model_name, "files": sorted(files), **_counts(model),
                            "corresponds_to_input": identity is record_input_model,
                            "textures": _texture_sizes(model, names)}
        record["warnings"] = warnings
        (tmp / RECORD).write_text(json_text(record, indent=2), encoding="utf-8")
        os.chmod(tmp, 0o755)
    return record
