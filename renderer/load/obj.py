"""Wavefront OBJ + MTL loading: trimesh parses the geometry, materials come from mtl.py.

How the two are joined: trimesh reads only the first ``mtllib``, splits usemtl names at the
first space-character match anywhere (comments included) and drops faces' material when it
could not load the MTL. So before trimesh sees the text (obj_text.py), every ``mtllib`` line
and comment is blanked, every ``usemtl NAME`` becomes ``usemtl m<index>`` into our own
material list, with a generated MTL defining the synthetic names, and the faces are checked
(indices, layouts). trimesh then groups faces by material, triangulates quads and polygons
(fan) and splits vertices along UV seams exactly as usual (``process=False``,
``maintain_order=False``: trimesh's maintain_order averages UVs across seams), and each
geometry's material name tells us which of our materials it is.

trimesh's own reading of the real MTL files is still done and compared with ours; its
disagreements (dropped textures, grey default Kd) are reported by inspect_model.
"""

from __future__ import annotations

import io
import logging
import os
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from renderer.core.errors import RendererError
from renderer.load.images import TextureCache, TextureError, image_size
from renderer.load.mtl import (
    MtlMaterial,
    parse_mtl,
    resolve_material,
    resolve_texture_path,
    settle_names,
    without_comment,
)
from renderer.load.obj_text import SYNTHETIC, Scan, line_by_line, scan, trimesh_text
from renderer.model import MIN_SHININESS, Material, Mesh, Model, srgb_to_linear

# Wavefront's MTL description states no defaults. The widely copied summary of the format
# (J. Burkardt, people.sc.fsu.edu/~jburkardt/data/mtl/mtl.html) gives Kd 0.8, which is also
# Blender's default diffuse; trimesh's 0.4 is its own choice. Kd 0.8 is used when a material
# has neither Kd nor map_Kd. The same summary gives Ks 1.0, but we default Ks to 0: a
# material that never mentions a highlight gets none (Blinn-Phong is drawn only where Ks > 0).
DEFAULT_KD = 0.8


@dataclass
class ObjMaterialInfo:
    """What inspect_model reports about one material beyond the Material itself."""

    mtl_file: str | None = None
    texture_file: str | None = None
    texture_size: tuple[int, int] | None = None
    texture_options: dict[str, list[str]] = field(default_factory=dict)
    defined: bool = True


def _decode(raw: bytes, path: Path) -> str:
    if b"\x00" in raw[:65536]:
        raise RendererError(f"{path}: not a text OBJ file (binary data)")
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError:
        # Old exporters write Latin-1 material and file names.
        return raw.decode("latin-1")


def _mtl_files(mtllibs: list[str], obj: Path) -> list[tuple[str, Path]]:
    """Every file the mtllib lines name, in order, deduplicated."""
    out: list[tuple[str, Path]] = []
    seen: set[Path] = set()
    for rest in mtllibs:
        # The spec allows several names per line, but exporters also write single names
        # with spaces (or a '#'): try the whole rest of the line first, then without its
        # comment.
        for candidate in (rest, without_comment(rest)):
            whole, _ = resolve_texture_path(candidate, obj.parent)
            if candidate and whole.is_file():
                names = [candidate]
                break
        else:
            names = without_comment(rest).split()
        for name in names:
            p, _ = resolve_texture_path(name, obj.parent)
            key = Path(os.path.realpath(p)) if p.exists() else p
            if key not in seen:
                seen.add(key)
                out.append((name, p))
    return out


def _check_with_trimesh(mtl_text: str, mtl_path: Path, ours: list[MtlMaterial]) -> list[str]:
    """Compare trimesh's reading of an MTL with ours; describe where it differs."""
    from trimesh.exchange.obj import parse_mtl as tm_parse_mtl
    from trimesh.resolvers import FilePathResolver

    notes: list[str] = []
    try:
        theirs = tm_parse_mtl(mtl_text, resolver=FilePathResolver(str(mtl_path)))
    except Exception as exc:  # noqa: BLE001 - any trimesh failure is just a finding
        return [f"trimesh could not parse {mtl_path}: {exc}"]
    for m in ours:
        t = theirs.get(m.name)
        if t is None:
            notes.append(f"trimesh missed material {m.name!r} in {mtl_path.name}")
            continue
        if m.map_kd is not None:
            path, _ = resolve_texture_path(m.map_kd.file, mtl_path.parent)
            has_image = "image" in t
            if path.is_file() and not has_image:
                notes.append(
                    f"trimesh dropped texture {m.map_kd.file!r} of material {m.name!r}"
                )
        if m.kd is None and "kd" not in t:
            notes.append(
                f"material {m.name!r} has no Kd: trimesh would use grey 0.4, "
                f"we use {'1.0 (textured)' if m.map_kd else DEFAULT_KD}"
            )
        elif m.kd is not None and "kd" in t:
            tk = np.atleast_1d(np.asarray(t["kd"], float))
            if tk.size >= 3 and not np.allclose(tk[:3], m.kd, atol=1e-6):
                notes.append(f"trimesh read Kd of {m.name!r} as {tk[:3].tolist()}")
    return notes


@dataclass
class _Library:
    """One material library an OBJ names, as read (``materials`` is empty if it is missing
    or unreadable, ``problem`` says why)."""

    name: str
    path: Path
    text: str | None = None
    materials: list[MtlMaterial] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    problem: str | None = None


def _libraries(path: Path, found: Scan) -> list[_Library]:
    """The material libraries of an OBJ file, read, with their materials' final names."""
    libraries = []
    for name, mtl_path in _mtl_files(found.arguments("mtllib"), path):
        library = _Library(name, mtl_path)
        libraries.append(library)
        if not mtl_path.is_file():
            library.problem = "missing"
            continue
        try:
            library.text = _decode(mtl_path.read_bytes(), mtl_path)
            library.materials, library.warnings = parse_mtl(library.text, mtl_path)
        except (OSError, ValueError, RendererError) as exc:
            library.problem = str(exc)
    settle_names([m for library in libraries for m in library.materials])
    return libraries


def input_files(path: Path) -> list[Path]:
    """The OBJ file, the material libraries it names and the textures of the materials its
    faces use, resolved exactly as ``load_obj`` resolves them; files that do not exist are
    left out (the loader reports them)."""
    try:
        text = _decode(path.read_bytes(), path)
    except (OSError, RendererError):
        return [path]
    found = scan(text)
    libraries = _libraries(path, found)
    defined = {m.name for library in libraries for m in library.materials}
    used = {resolve_material(a, defined) for a in found.arguments("usemtl")}
    files = [path]
    for library in libraries:
        if library.problem == "missing":
            continue
        files.append(library.path)
        for m in library.materials:
            if m.name in used and m.map_kd is not None:
                texture, _ = resolve_texture_path(m.map_kd.file, library.path.parent)
                if texture.is_file():
                    files.append(texture)
    return files


def load_obj(
    path: Path,
    *,
    texture: Path | None = None,
    allow_missing_textures: bool = False,
    max_texture_size: int | None = None,
) -> tuple[Model, dict[str, Any]]:
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise RendererError(f"{path}: cannot read ({exc.strerror})") from None
    if not raw.strip():
        raise RendererError(f"{path}: empty OBJ file")
    text = _decode(raw, path)
    warnings: list[str] = []
    notes: list[str] = []

    # --- materials, from our own MTL reading -------------------------------------------
    defined: dict[str, MtlMaterial] = {}
    found = scan(text)
    for library in _libraries(path, found):
        if library.problem == "missing":
            msg = f"{path}: material library {library.name!r} not found ({library.path})"
            if not allow_missing_textures:
                raise RendererError(msg)
            warnings.append(msg + f"; using Kd {DEFAULT_KD} grey")
            continue
        if library.problem is not None:
            raise RendererError(f"{library.path}: unreadable material library "
                                f"({library.problem})")
        warnings += library.warnings
        for m in library.materials:
            if m.name in defined:
                notes.append(f"material {m.name!r} defined again in {library.path.name}; "
                             "first kept")
            else:
                defined[m.name] = m
        notes += _check_with_trimesh(library.text or "", library.path, library.materials)

    usemtl = {a: resolve_material(a, defined) for a in found.arguments("usemtl")}
    used_names = list(dict.fromkeys(usemtl.values()))
    names = list(defined) + [n for n in used_names if n not in defined]
    index = {n: i for i, n in enumerate(names)}
    for n in used_names:
        if n not in defined:
            warnings.append(
                f"{path}: material {n!r} is used but not defined in any MTL; "
                f"using Kd {DEFAULT_KD} grey"
            )

    # --- geometry, from trimesh ----------------------------------------------------------
    tm_text, synthetic_names = trimesh_text(text, found, {a: index[n] for a, n in usemtl.items()},
                                            path)
    synthetic = "".join(f"newmtl {n}\n" for n in sorted(synthetic_names)).encode()
    try:
        meshes = _meshes(tm_text, synthetic, path, names)
    except RendererError:
        # Name the line at fault if one is: the fast path trusts what it did not check.
        line_by_line(tm_text, path)
        raise
    meshes.sort(key=lambda m: m.material)
    if not meshes or sum(len(m.faces) for m in meshes) == 0:
        raise RendererError(f"{path}: OBJ has no faces")

    # --- materials for the Model ----------------------------------------------------------
    used = {m.material for m in meshes}
    cache = TextureCache(max_texture_size, warnings)
    override = None
    if texture is not None:
        try:
            override = cache.get(texture)
        except TextureError as exc:
            raise RendererError(f"{path}: {exc}") from None
    builder = _MaterialBuilder(path, cache, override, texture, allow_missing_textures,
                               warnings, notes)
    built = [builder.build(defined.get(name), name, i in used) for i, name in enumerate(names)]
    materials = [mat for mat, _ in built]
    info = [inf for _, inf in built]
    _faces_without_uvs(path, meshes, materials, info, defined, override is not None, warnings)

    for mesh in meshes:
        mat = materials[mesh.material]
        mm = defined.get(mat.name)
        if mesh.colors is not None and mat.texture is not None:
            # As Blender's importer: a textured material shows its texture; the colours
            # (often the scanner's, from which the texture was made) would darken it.
            mesh.colors = None
            notes.append(f"material {mat.name!r}: vertex colours ignored, it has a texture")
        elif mesh.colors is not None and (mm is None or mm.kd is None):
            # The colours are the albedo: no default grey Kd darkens them.
            mat.base_color[:3] = 1.0
    if override is None and not defined and all(m.uvs is not None for m in meshes):
        warnings.append(
            f"{path}: has texture coordinates but no material library; "
            "give the texture explicitly (--texture) to texture it"
        )

    model = Model(source=path, meshes=meshes, materials=materials, warnings=warnings)
    return model, {"format": "obj", "materials": info, "notes": notes}


def _meshes(tm_text: str, synthetic: bytes, path: Path, names: list[str]) -> list[Mesh]:
    """trimesh's reading of the prepared text as Meshes; faces before any usemtl get a
    "default" material appended to ``names``."""
    default_index: int | None = None
    meshes: list[Mesh] = []
    for mat_idx, g in _trimesh_geometry(tm_text, synthetic, path):
        if mat_idx is None:
            if default_index is None:
                default_index = len(names)
                names.append("default")
            mat_idx = default_index
        meshes.append(_mesh(g, mat_idx, path))
    return meshes


def _faces_without_uvs(path: Path, meshes: list[Mesh], materials: list[Material],
                       info: list[ObjMaterialInfo], defined: dict[str, MtlMaterial],
                       override: bool, warnings: list[str]) -> None:
    """Faces of a textured material that have no texture coordinates render its Kd.

    When none of the material's faces have UVs the material itself loses its texture; when
    only some lack them (a file mixing ``f v/vt`` and ``f v``), those faces move to an
    untextured copy of the material and the warning says how many they are.
    """
    for index in range(len(materials)):
        mat = materials[index]
        if mat.texture is None:
            continue
        own = [m for m in meshes if m.material == index]
        bare = [m for m in own if m.uvs is None]
        if not bare:
            continue
        mm = defined.get(mat.name)
        kd = np.asarray(mm.kd, np.float32) if mm is not None and mm.kd is not None \
            else np.full(3, DEFAULT_KD, np.float32)
        if len(bare) == len(own):
            if override:
                raise RendererError(f"{path}: has no texture coordinates, cannot apply "
                                    f"{mat.texture.source}")
            warnings.append(
                f"{path}: material {mat.name!r} has a texture but its faces have no "
                "texture coordinates; rendering its Kd only"
            )
            mat.texture = None
            mat.base_color[:3] = kd
            continue
        faces = sum(len(m.faces) for m in bare)
        total = sum(len(m.faces) for m in own)
        plain = replace(mat, name=f"{mat.name} (no texture coordinates)", texture=None,
                        base_color=np.array([*kd, mat.base_color[3]], np.float32))
        materials.append(plain)
        info.append(replace(info[index], texture_file=None, texture_size=None,
                            texture_options={}))
        for m in bare:
            m.material = len(materials) - 1
        warnings.append(
            f"{path}: {faces} of the {total} faces of material {mat.name!r} have no texture "
            "coordinates; they render its Kd without the texture"
        )
    meshes.sort(key=lambda m: m.material)


def _trimesh_geometry(tm_text: str, synthetic: bytes, path: Path
                      ) -> list[tuple[int | None, dict[str, Any]]]:
    """trimesh's OBJ parser, called through its public ``load_obj``: each group of faces as
    the keyword arguments trimesh would build a mesh from. Reading those, rather than a
    built mesh, tells the file's own normals from computed ones without trimesh's cache."""
    from trimesh.exchange.obj import load_obj as trimesh_load_obj

    logging.getLogger("trimesh").setLevel(logging.ERROR)
    try:
        loaded = trimesh_load_obj(
            io.StringIO(tm_text),
            resolver={"__materials__.mtl": synthetic},
            maintain_order=False,
            group_material=True,
        )
    except IndexError:
        raise RendererError(f"{path}: a face refers to a vertex that does not exist") from None
    except Exception as exc:  # noqa: BLE001 - trimesh raises anything on malformed text
        raise RendererError(f"{path}: cannot parse OBJ ({type(exc).__name__}: {exc})") from None
    out: list[tuple[int | None, dict[str, Any]]] = []
    geometry = loaded.get("geometry", {}) if "geometry" in loaded else {"": loaded}
    for g in geometry.values():
        faces = g.get("faces")
        if faces is None or len(faces) == 0:
            continue
        mat = getattr(g.get("visual"), "material", None)
        m = SYNTHETIC.match(str(getattr(mat, "name", "") or ""))
        out.append((int(m.group(1)) if m and m.group(1) != "d" else None, g))
    return out


_FLOAT32_MAX = float(np.finfo(np.float32).max)


def _mesh(g: dict[str, Any], mat_idx: int, path: Path) -> Mesh:
    read = np.asarray(g["vertices"], dtype=np.float64)
    finite = read[np.isfinite(read)]
    if finite.size and float(np.max(np.abs(finite))) > _FLOAT32_MAX:
        # The model is single precision (the GPU's): such a coordinate would become inf.
        raise RendererError(f"{path}: a vertex coordinate is {np.max(np.abs(finite)):.3g}, "
                            f"beyond single precision ({_FLOAT32_MAX:.3g}); rescale the model")
    positions = read.astype(np.float32)
    if positions.ndim != 2 or positions.shape[1] != 3:
        raise RendererError(f"{path}: vertices do not all have three coordinates")
    faces = np.asarray(g["faces"])
    if faces.ndim == 2 and faces.shape[1] == 4:
        from trimesh.geometry import triangulate_quads

        # What trimesh's mesh constructor does with the quads its parser leaves whole.
        faces = triangulate_quads(faces)
    elif faces.ndim == 2 and faces.shape[1] > 4:
        # A group of polygons all with the same corner count reaches here untriangulated:
        # fan them, as trimesh's parser does when the counts differ.
        k = np.arange(faces.shape[1] - 2)
        faces = np.stack([np.repeat(faces[:, :1], len(k), 1), faces[:, k + 1],
                          faces[:, k + 2]], axis=2).reshape(-1, 3)
    if faces.ndim != 2 or faces.shape[1] != 3:
        raise RendererError(f"{path}: faces could not be triangulated")
    if faces.min() < 0 or faces.max() >= len(positions):
        raise RendererError(f"{path}: a face refers to a vertex that does not exist")
    if not np.isfinite(positions).all():
        raise RendererError(f"{path}: vertex coordinates contain NaN or infinity")
    uv = getattr(g.get("visual"), "uv", None)
    uvs = None
    if uv is not None and len(uv) == len(positions):
        uvs = np.asarray(uv, dtype=np.float32)[:, :2]
        if not np.isfinite(uvs).all():
            raise RendererError(f"{path}: texture coordinates contain NaN or infinity")
    normals = None
    if g.get("vertex_normals") is not None:
        n = np.asarray(g["vertex_normals"], dtype=np.float32)
        if n.shape == positions.shape and np.isfinite(n).all():
            normals = n
    return Mesh(
        positions=np.ascontiguousarray(positions),
        faces=np.ascontiguousarray(faces.astype(np.uint32)),
        material=mat_idx,
        uvs=uvs,
        normals=normals,
        colors=_vertex_colors(g.get("vertex_colors"), len(positions), path),
    )


def _vertex_colors(raw: Any, count: int, path: Path) -> np.ndarray | None:
    """The ``v x y z r g b [a]`` extension's colours as linear RGBA, or None.

    The extension (MeshLab, scanners, photogrammetry) stores display colours, i.e. sRGB, as
    Blender's importer also reads them; IEC 61966-2-1 decoding, alpha kept as is. Values
    above 1 are taken as 0-255, as some exporters write them.
    """
    if raw is None or len(raw) != count:
        return None
    c = np.asarray(raw, np.float64)
    if c.size and c.max() > 1.0:
        c = c / 255.0
    if c.ndim != 2 or c.shape[1] not in (3, 4) or not np.isfinite(c).all():
        raise RendererError(f"{path}: vertex colours are not 3 or 4 finite numbers")
    alpha = c[:, 3] if c.shape[1] == 4 else np.ones(len(c))
    return np.c_[srgb_to_linear(np.clip(c[:, :3], 0.0, 1.0)), alpha].astype(np.float32)


def _triple(values: np.ndarray) -> str:
    return " ".join(f"{float(v):g}" for v in values)


@dataclass
class _MaterialBuilder:
    """Turns MTL materials into Materials for one OBJ file; what it notices goes into the
    load's ``warnings`` (shown to the user and kept in sidecars) and ``notes`` (inspect)."""

    obj: Path
    cache: TextureCache
    override: Any                    # a Texture replacing every material's, or None
    override_path: Path | None
    allow_missing: bool
    warnings: list[str]
    notes: list[str]

    def build(self, mm: MtlMaterial | None, name: str, used: bool
              ) -> tuple[Material, ObjMaterialInfo]:
        obj, cache, override = self.obj, self.cache, self.override
        warnings, notes = self.warnings, self.notes
        inf = ObjMaterialInfo(defined=mm is not None)
        textured = override is not None or (mm is not None and mm.map_kd is not None)
        # Kd is a linear reflectance that multiplies the texture (MTL spec: "the map_Kd value
        # is multiplied by the Kd value"); with a texture and no Kd the texels pass unchanged.
        if mm is not None and mm.kd is not None:
            rgb = np.asarray(mm.kd, np.float32)
        else:
            rgb = np.full(3, 1.0 if textured else DEFAULT_KD, np.float32)
        # d is opacity; Tr is ignored because writers disagree on its sense (MeshLab writes
        # "Tr 1" for opaque materials, others write it as 1 - d).
        alpha = float(mm.d) if mm is not None and mm.d is not None else 1.0
        mat = Material(name=name, base_color=np.array([*rgb, alpha], np.float32),
                       alpha_mode="blend" if alpha < 1.0 else "opaque")
        if mm is not None:
            inf.mtl_file = str(mm.mtl_file) if mm.mtl_file else None
            if mm.ks is not None and not mm.pbr:
                mat.specular = np.asarray(mm.ks, np.float32)
            elif mm.ks is not None and mm.pbr:
                notes.append(
                    f"material {name!r} is 'bsdf pbr' (nvdiffrec): its Ks packs roughness and "
                    "metalness, not a specular colour; specular off"
                )
            if mm.ns is not None:
                mat.shininess = float(mm.ns)
            if used and np.any(mat.specular > 0) and not mat.has_highlight:
                warnings.append(
                    f"{obj}: material {name!r} has Ks {_triple(mat.specular)} with Ns "
                    f"{mat.shininess:g}: Ns below {MIN_SHININESS:g} is fully rough (as "
                    "Blender's importer reads it), so it is drawn without a highlight, like "
                    "Ks 0"
                )
        if override is not None:
            mat.texture = override
            inf.texture_file = str(self.override_path)
            inf.texture_size = override.size
            return mat, inf
        if mm is None or mm.map_kd is None:
            return mat, inf

        ref = mm.map_kd
        base = mm.mtl_file.parent if mm.mtl_file else obj.parent
        tex_path, fallback = resolve_texture_path(ref.file, base)
        if fallback:
            notes.append(fallback)
        inf.texture_file = str(tex_path)
        inf.texture_options = dict(ref.options)
        ignored = sorted(set(ref.options) - {"-o", "-s", "-clamp"})
        clamp = [a.lower() for a in ref.options.get("-clamp", [])]
        if clamp == ["on"]:
            # MTL: "-clamp on" maps one copy of the texture instead of repeating it; beyond
            # [0, 1] the edge texels continue (GL_CLAMP_TO_EDGE), as three.js and Blender do.
            mat.wrap = ("clamp", "clamp")
        elif clamp not in ([], ["off"]):
            warnings.append(f"{obj}: material {name!r}: map_Kd -clamp {' '.join(clamp)} is "
                            "neither on nor off, ignored")
        if ignored:
            notes.append(f"material {name!r}: map_Kd options {' '.join(ignored)} ignored")
        if "-t" in ref.options:
            notes.append(f"material {name!r}: map_Kd turbulence (-t) ignored")
        try:
            mat.uv_transform = ref.uv_transform()
        except ValueError:
            warnings.append(f"{obj}: material {name!r}: bad -o/-s numbers in map_Kd, ignored")
        if not used:
            # Unused materials are listed but their textures are not decoded, so a missing
            # texture of a material nothing uses is not an error.
            inf.texture_size = image_size(tex_path) if tex_path.is_file() else None
            return mat, inf
        try:
            mat.texture = cache.get(tex_path)
            inf.texture_size = mat.texture.size
        except TextureError as exc:
            what = str(exc).split(": ", 1)[-1]
            msg = f"{obj}: texture {tex_path} of material {name!r} ({what})"
            if not self.allow_missing:
                raise RendererError(msg) from None
            mat.texture_missing = str(tex_path)
            if mm.kd is None:
                mat.base_color[:3] = DEFAULT_KD
            warnings.append(msg + f"; rendering Kd {mat.base_color[:3].round(3).tolist()}")
        return mat, inf
