"""Turntable clips: model -> scene -> GPU frames -> encoder -> clip + JSON sidecar."""

from __future__ import annotations

import contextlib
import json
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from renderer import __version__
from renderer.core.errors import RendererError, UsageError
from renderer.core.hashing import file_sha256
from renderer.core.output import Output, write_json
from renderer.core.progress import Progress
from renderer.model import Model
from renderer.model.geometry import (
    closed_parts,
    file_normals,
    hull_points,
    weld,
    welded_vertex_normals,
)
from renderer.render import MODES
from renderer.render.scene import (
    Framing,
    Scene,
    apply_overrides,
    load_scene,
    model_framing,
    turntable_angles,
)

if TYPE_CHECKING:  # moderngl is imported only when a frame is drawn
    from renderer.render.gl.context import GLContext


@dataclass
class _Prepared:
    model: Model
    scene: Scene
    framing: Framing
    hull: np.ndarray | None = None
    """The model's convex hull points, when computed already (fit = "turntable")."""


def _as_model(model_or_path: Model | str | Path, texture: str | Path | None,
              allow_missing_textures: bool, max_texture_size: int | None) -> Model:
    if isinstance(model_or_path, Model):
        return _fitted(model_or_path, max_texture_size)
    from renderer.load import load_model

    return load_model(model_or_path, texture=texture,
                      allow_missing_textures=allow_missing_textures,
                      max_texture_size=max_texture_size)


def _fitted(model: Model, max_texture_size: int | None) -> Model:
    """A Model given through the API with textures beyond the GL limit, fitted the way the
    loader fits them (a copy: the caller's Model is left as it is)."""
    if max_texture_size is None:
        return model
    from renderer.load.images import fit_texture

    warnings: list[str] = []
    fitted = {id(m.texture): fit_texture(m.texture, max_texture_size, warnings)
              for m in model.materials if m.texture is not None}
    if all(fitted[key] is texture for key, texture in
           ((id(m.texture), m.texture) for m in model.materials if m.texture is not None)):
        return model
    materials = [replace(m, texture=fitted[id(m.texture)]) if m.texture is not None else m
                 for m in model.materials]
    return replace(model, materials=materials, warnings=[*model.warnings, *warnings])


def _as_scene(scene: Scene | str | Path | None, overrides: dict[str, Any]) -> Scene:
    if isinstance(scene, Scene):
        return apply_overrides(scene, **overrides)
    return load_scene(scene, **overrides)


def read_sidecar(path: str | Path) -> dict[str, Any]:
    """A sidecar's contents, its framing checked (RendererError naming the file)."""
    path = Path(path)
    try:
        # Python's reader accepts NaN and Infinity, which JSON lacks: from_dict refuses them.
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise RendererError(f"{path}: sidecar not found") from None
    except (OSError, ValueError) as exc:
        raise RendererError(f"{path}: not a render-turntable sidecar ({exc})") from None
    if not isinstance(data, dict):
        raise RendererError(f"{path}: not a render-turntable sidecar (not a JSON object)")
    Framing.from_dict(data, str(path))
    return data


def _prepare(model_or_path: Model | str | Path, scene: Scene | str | Path | None,
             camera_from: str | Path | dict[str, Any] | None, texture: str | Path | None,
             allow_missing_textures: bool, overrides: dict[str, Any],
             gl: GLContext | None = None) -> _Prepared:
    """The model, the scene and the camera of a render. With ``gl``, the frame is checked
    against its limits before the model is read, and textures are fitted to it at load."""
    framing: Framing | None = None
    if camera_from is not None:
        sidecar = camera_from if isinstance(camera_from, dict) else read_sidecar(camera_from)
        framing = Framing.from_dict(sidecar, "camera_from" if isinstance(camera_from, dict)
                                    else str(camera_from))
        # Stimuli of one study share a scene: width and height follow the reference unless
        # the caller asks otherwise, and the vertical axis always does.
        overrides = {"width": sidecar.get("width"), "height": sidecar.get("height"),
                     **{k: v for k, v in overrides.items() if v is not None}, "up": framing.up}
        scene_obj = _as_scene(scene, overrides)
        if abs(scene_obj.width / scene_obj.height - framing.aspect) > 1e-6:
            raise UsageError(f"{scene_obj.width}x{scene_obj.height} has another aspect ratio "
                             f"than the clip whose camera is reused ({framing.aspect:.4f})")
    else:
        scene_obj = _as_scene(scene, overrides)
    if gl is not None:
        gl.check_frame(scene_obj.width, scene_obj.height, scene_obj.msaa)
    model = _as_model(model_or_path, texture, allow_missing_textures,
                      gl.max_texture_size if gl is not None else None)
    hull = None
    if framing is None:
        if scene_obj.fit == "turntable":
            hull = hull_points(model)
        framing = model_framing(model, scene_obj, hull)
    return _Prepared(model, scene_obj, framing, hull)


@contextlib.contextmanager
def _frame_renderer(prepared: _Prepared, backend: str | GLContext) -> Iterator[Any]:
    """A FrameRenderer on ``backend``'s context, or on the given one (left open)."""
    from renderer.render.gl.context import create_context
    from renderer.render.gl.draw import FrameRenderer

    gl = create_context(backend) if isinstance(backend, str) else backend
    try:
        prepared.model = model = _fitted(prepared.model, gl.max_texture_size)
        welded = weld(model)  # once, for the normals and for the culling decision
        normals = (welded_vertex_normals(model, welded) if prepared.scene.normals == "computed"
                   else file_normals(model, welded))
        renderer = FrameRenderer(gl, model, prepared.scene, normals,
                                 closed_parts(model, welded), hull=prepared.hull)
        try:
            yield renderer
        finally:
            renderer.release()
    finally:
        if isinstance(backend, str):
            gl.release()


@contextlib.contextmanager
def _session(model_or_path: Model | str | Path, scene: Scene | str | Path | None,
             camera_from: str | Path | dict[str, Any] | None, texture: str | Path | None,
             allow_missing_textures: bool, overrides: dict[str, Any], backend: str
             ) -> Iterator[tuple[_Prepared, Any]]:
    """GL context first, so that the frame is checked against its limits before anything
    is loaded and textures are fitted to GL_MAX_TEXTURE_SIZE as they are decoded."""
    from renderer.render.gl.context import create_context

    gl = create_context(backend)
    try:
        prepared = _prepare(model_or_path, scene, camera_from, texture,
                            allow_missing_textures, overrides, gl)
        with _frame_renderer(prepared, gl) as renderer:
            yield prepared, renderer
    finally:
        gl.release()


def turntable_frames(model_or_path: Model | str | Path, mode: str = "shaded",
                     scene: Scene | str | Path | None = None, *,
                     camera_from: str | Path | dict[str, Any] | None = None,
                     backend: str = "auto", texture: str | Path | None = None,
                     allow_missing_textures: bool = False, **overrides: Any,
                     ) -> Iterator[np.ndarray]:
    """Yield the clip's frames as (height, width, 3) uint8 sRGB arrays, top row first.

    ``overrides`` are scene fields (width, height, duration, fps, degrees, up, msaa, normals,
    light_slant, ...). No file is written.
    """
    if mode not in MODES:
        raise UsageError(f"mode must be one of {MODES}, not {mode!r}")
    with _session(model_or_path, scene, camera_from, texture, allow_missing_textures,
                  overrides, backend) as (prepared, renderer):
        for degrees in turntable_angles(prepared.scene):
            yield renderer.render(prepared.framing, float(degrees), mode)


def sidecar_path(clip: Path) -> Path:
    return clip.with_suffix(".json") if clip.suffix else clip.with_name(clip.name + ".json")


def default_output(source: str | Path, mode: str, out: str | Path | None, codec: str,
                   several_modes: bool) -> Path:
    """The clip of ``mode`` for the model file ``source``: ``out`` itself, ``out`` with the
    mode added (several modes), ``<stem>_<mode>.<suffix>`` inside a folder ``out`` (or in
    the current folder without ``out``)."""
    from renderer.io.encode import clip_suffix

    suffix = clip_suffix(codec)
    stem = f"{Path(source).stem}_{mode}"
    if out is None:
        return Path(stem + suffix)
    # Path() drops a trailing slash, which is how the user says "a folder, maybe new".
    wants_folder = str(out).endswith(("/", "\\"))
    out = Path(out)
    if wants_folder or out.is_dir():
        return out / (stem + suffix)
    if several_modes:
        return out.with_name(f"{out.stem}_{mode}{out.suffix or suffix}")
    return out if out.suffix or codec == "png" else out.with_suffix(suffix)


def render_output(source: str | Path, modes: Sequence[str], out: str | Path | None,
                  codec: str, option: str = "-o") -> Output:
    """What a render of the model file ``source`` writes, for ``core.output``'s checks
    before any work: each mode's clip (a file, or a folder of PNG frames replaced as a
    whole) and its sidecar."""
    several = len(modes) > 1
    clips = [default_output(source, m, out, codec, several) for m in modes]
    # "-o DIR/" (or an existing folder) is written into; "-o NAME" with the png codec is the
    # clip's own folder, replaced as a whole.
    into = out is not None and (str(out).endswith(("/", "\\")) or Path(out).is_dir())
    png = codec == "png"
    return Output(option, out, folder=into or (png and not several),
                  replaces=png and not into and not several,
                  files=tuple([sidecar_path(c) for c in clips] + ([] if png else clips)),
                  folders=tuple(clips if png else ()))


def render_inputs(source: str | Path, texture: str | Path | None = None,
                  camera_from: str | Path | None = None,
                  scene: str | Path | None = None) -> list[Path]:
    """Every file a render of ``source`` reads: the model's own (``load.input_files``),
    the reused sidecar and a scene file."""
    from renderer.load import input_files

    files = input_files(source, texture)
    files += [Path(p) for p in (camera_from, scene) if p is not None and Path(p).is_file()]
    return files


def _sidecar(prepared: _Prepared, renderer: Any, mode: str, clip: Path, codec: str,
             crf: int, frames: int) -> dict[str, Any]:
    scene = prepared.scene
    model = prepared.model
    info = {
        "tool": "render-turntable",
        "version": __version__,
        "clip": str(clip),
        "mode": mode,
        "frames": frames,
        "fps": scene.fps,
        "width": scene.width,
        "height": scene.height,
        "duration": scene.duration,
        "degrees": scene.degrees,
        "codec": {"name": codec, "crf": crf if codec == "h264" else 0},
        "msaa": renderer.samples,
        "scene": scene.to_dict(),
        "model": {
            "file": str(model.source),
            "sha256": file_sha256(model.source) if model.source.is_file() else None,
            "vertices": model.vertex_count,
            "faces": model.face_count,
            "materials": [m.name for m in model.materials],
            "textures": [t.to_dict() for t in renderer.textures],
            "bounds": model.bounds.tolist(),
        },
        "normals": scene.normals,
        "back_faces_culled": round(renderer.culled_fraction, 6),
        "gl": renderer.gl.describe(),
        "warnings": list(model.warnings) + list(renderer.warnings),
    }
    info.update(prepared.framing.to_dict())
    info["rotation"]["degrees"] = scene.degrees
    info["light"].update({"slant_deg": scene.light.slant, "tilt_deg": scene.light.tilt,
                          "ambient": scene.light.ambient, "diffuse": scene.light.diffuse,
                          "specular": scene.light.specular})
    return info


def render_turntables(model_or_path: Model | str | Path, modes: Sequence[str] = ("shaded",),
                      out: str | Path | None = None, scene: Scene | str | Path | None = None, *,
                      codec: str = "h264", crf: int = 18, preset: str = "medium",
                      camera_from: str | Path | dict[str, Any] | None = None,
                      backend: str = "auto", texture: str | Path | None = None,
                      allow_missing_textures: bool = False, progress: bool | None = None,
                      **overrides: Any) -> list[dict[str, Any]]:
    """Render one clip per mode with one framing and one GPU upload; return the sidecars.

    Each clip is encoded while it renders; the clip and then its sidecar (clip path with
    suffix ``.json``) are moved into place only once complete.
    """
    from renderer.io.encode import CODECS, ClipWriter

    for mode in modes:
        if mode not in MODES:
            raise UsageError(f"mode must be one of {MODES} or 'both', not {mode!r}")
    if codec not in CODECS:
        raise UsageError(f"codec must be one of {CODECS}, not {codec!r}")
    if not 0 <= crf <= 51:
        raise UsageError(f"crf {crf} must be in 0-51")
    sidecars = []
    with _session(model_or_path, scene, camera_from, texture, allow_missing_textures,
                  overrides, backend) as (prepared, renderer):
        outputs = [default_output(prepared.model.source, m, out, codec, len(modes) > 1)
                   for m in modes]
        angles = turntable_angles(prepared.scene)
        with Progress(len(angles) * len(modes), "rendering", enabled=progress) as bar:
            # ClipWriter copies each frame into its queue, so one readback buffer serves
            # them all.
            frame = np.empty((prepared.scene.height, prepared.scene.width, 3), np.uint8)
            for mode, clip in zip(modes, outputs, strict=True):
                with ClipWriter(clip, prepared.scene.width, prepared.scene.height,
                                prepared.scene.fps, codec=codec, crf=crf,
                                preset=preset) as writer:
                    for degrees in angles:
                        writer.write(renderer.render(prepared.framing, float(degrees), mode,
                                                     frame))
                        bar.update(status=mode)
                info = _sidecar(prepared, renderer, mode, clip, codec, crf,
                                writer.frames_written)
                write_json(sidecar_path(clip), info, indent=2)
                sidecars.append(info)
    return sidecars


def render_turntable(model_or_path: Model | str | Path, mode: str = "shaded",
                     out: str | Path | None = None, scene: Scene | str | Path | None = None,
                     **options: Any) -> dict[str, Any]:
    """Render one turntable clip (``mode`` 'shaded' or 'albedo') and return its sidecar.

    See ``render_turntables`` for the options; ``mode='both'`` is accepted there as
    ``modes=('shaded', 'albedo')``.
    """
    return render_turntables(model_or_path, (mode,), out, scene, **options)[0]


def demo_model_path() -> Path:
    """The built-in demo model, generated on first use into the user's cache folder."""
    import os

    from renderer.load.demo import DEMO_REVISION, write_demo_model

    cache = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    folder = cache / "mesh-turntable" / f"demo-{__version__}-r{DEMO_REVISION}"
    marker = folder / "complete"
    if not marker.is_file():
        from renderer.core.atomic import atomic_path

        with atomic_path(folder, is_dir=True) as tmp:
            write_demo_model(tmp)
            (tmp / "complete").write_text("ok\n")
    objs = sorted(folder.glob("*.obj"))
    if not objs:
        raise RendererError(f"{folder}: demo model cache holds no .obj file; delete the folder")
    return objs[0]
