"""Scene parameters, camera, spot light and turntable motion: pure numpy, no OpenGL.

Coordinate conventions: camera space has x right, y up, z toward the viewer (OpenGL eye
space). The model turns about its vertical axis through the centre of its bounding box,
counter-clockwise seen from above, i.e. a positive rotation about +up.
"""

from __future__ import annotations

import math
import numbers
import tomllib
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from renderer.core.errors import RendererError, UsageError
from renderer.core.params import Param, ParamError
from renderer.core.resources import scene_preset_names, scene_preset_path

DEFAULT_SCENE = "guo2016"
FITS = ("sphere", "turntable")


@dataclass(frozen=True)
class LightParams:
    slant: float = 25.0
    tilt: float = 12.0
    ambient: float = 0.2
    diffuse: float = 0.8
    cone_softness: float = 5.0
    specular: bool = True


class ColourParam(Param):
    """Three sRGB 8-bit values; one number on the command line means a grey."""

    def describe(self) -> str:
        return "three sRGB values in 0-255 (R,G,B, or one value for a grey)"

    def check(self, value: Any) -> tuple[int, int, int]:
        if isinstance(value, list | tuple) and len(value) == 3 and all(
                isinstance(c, numbers.Integral) and not isinstance(c, bool) and 0 <= c <= 255
                for c in value):
            return (int(value[0]), int(value[1]), int(value[2]))
        raise ParamError(f"expected {self.describe()}")

    def parse(self, text: str) -> tuple[int, int, int]:
        parts = [p.strip() for p in text.split(",")]
        try:
            values = [int(p) for p in parts]
        except ValueError:
            raise ParamError(f"expected {self.describe()}") from None
        return self.check(values * 3 if len(values) == 1 else values)


# Every scene field a preset, a study's [render] table or a command-line option may set, in
# one place: render-turntable's options and the manifest's keys are generated from it.
# Light fields are named light_<field> ([render.light] in a manifest, --light-<field>).
SCENE_PARAMS: tuple[Param, ...] = (
    Param("width", int, 1920, "frame width in pixels", low=1),
    Param("height", int, 1080, "frame height in pixels", low=1),
    # Upper bounds: a clip is rendered and encoded frame by frame, but its frame angles are
    # planned up front: an hour at 1000 fps is 3.6 million of them, where an unbounded rate
    # asked for gigabytes before the first frame.
    Param("duration", float, 15.0, "clip length in seconds", low=0.0, open_low=True,
          high=3600.0),
    Param("fps", float, 30.0, "frames per second", low=0.0, open_low=True, high=1000.0),
    Param("degrees", float, 360.0, "rotation over the whole clip"),
    Param("up", str, "y", "the model's vertical axis", choices=("y", "z")),
    ColourParam("background", tuple, (128, 128, 128), "background colour, sRGB 0-255",
                metavar="R,G,B"),
    Param("fov_y", float, 30.0, "vertical field of view in degrees", low=0.0, high=180.0,
          open_low=True, open_high=True),
    Param("margin", float, 0.05, "fraction of the frame left free around the model",
          low=0.0, high=1.0, open_high=True),
    Param("fit", str, "sphere", "camera distance: the bounding sphere fills the frame "
          "(sphere), or the model at its largest over the turn does (turntable)",
          choices=FITS),
    Param("msaa", int, 4, "samples per pixel (1 = off)", choices=(1, 2, 4, 8, 16)),
    Param("anisotropy", float, 1.0, "anisotropic filtering (1 = off)", low=1.0),
    Param("normals", str, "computed", "vertex normals: computed (welded) or from the file",
          choices=("computed", "file")),
    Param("light_slant", float, 25.0, "degrees between the light and the view direction"),
    Param("light_tilt", float, 12.0, "degrees left of vertical the light comes from"),
    Param("light_ambient", float, 0.2, "ambient fraction of the albedo", low=0.0, high=1.0,
          aliases=("ambient",)),
    Param("light_diffuse", float, 0.8, "diffuse weight of the spot light", low=0.0),
    Param("light_cone_softness", float, 5.0, "degrees of falloff beyond the light cone",
          low=0.0),
    Param("light_specular", bool, True, "Blinn-Phong highlights where Ks > 0"),
)
SCENE_KEYS = tuple(p.name for p in SCENE_PARAMS)


def scene_param(name: str) -> Param:
    return next(p for p in SCENE_PARAMS if p.name == name)


@dataclass(frozen=True)
class Scene:
    name: str = DEFAULT_SCENE
    width: int = 1920
    height: int = 1080
    duration: float = 15.0
    fps: float = 30.0
    degrees: float = 360.0
    up: str = "y"
    background: tuple[int, int, int] = (128, 128, 128)
    fov_y: float = 30.0
    margin: float = 0.05
    fit: str = "sphere"
    msaa: int = 4
    anisotropy: float = 1.0
    normals: str = "computed"
    light: LightParams = field(default_factory=LightParams)

    @property
    def frame_count(self) -> int:
        return int(round(self.duration * self.fps))

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def value(self, key: str) -> Any:
        """A field by its SCENE_PARAMS name (``light_slant`` for ``light.slant``)."""
        if key.startswith("light_"):
            return getattr(self.light, key[len("light_"):])
        return getattr(self, key)

    def validate(self, where: str | None = None) -> Scene:
        """Every field checked by its parameter; the canonical types back (8 -> 8.0 for a
        float, a list -> a tuple for the background). ``where`` names the source in errors
        (default: the scene's name)."""
        problems = []
        checked: dict[str, Any] = {}
        for param in SCENE_PARAMS:
            value = self.value(param.name)
            try:
                checked[param.name] = param.check(value)
            except ParamError:
                problems.append(f"{param.name} must be {param.describe()}, not {value!r}")
        if not problems and checked["duration"] * checked["fps"] < 0.5:
            problems.append(f"duration x fps = {self.duration * self.fps:g} gives no frame")
        if problems:
            raise UsageError(f"{where or f'scene {self.name}'}: " + "; ".join(problems))
        light = {k[len("light_"):]: v for k, v in checked.items() if k.startswith("light_")}
        return replace(self, **{k: v for k, v in checked.items() if not k.startswith("light_")},
                       light=replace(self.light, **light))


def _from_mapping(data: dict[str, Any], source: str) -> Scene:
    data = dict(data)
    light_data = data.pop("light", {})
    if not isinstance(light_data, dict):
        raise UsageError(f"{source}: light must be a table ([light]), not {light_data!r}")
    known = {f.name for f in fields(Scene)} - {"light"}
    known_light = {f.name for f in fields(LightParams)}
    unknown = sorted(set(data) - known)
    unknown += [f"light.{k}" for k in sorted(set(light_data) - known_light)]
    if unknown:
        raise UsageError(f"{source}: unknown scene keys: {', '.join(unknown)}")
    return Scene(light=LightParams(**light_data), **data)


def load_scene(name_or_path: str | Path | None = None, **overrides: Any) -> Scene:
    """A scene preset by name (``scenes/<name>.toml``) or TOML path, with keyword overrides.

    Overrides use the scene's field names; ``light_<field>`` overrides a light parameter.
    ``None`` values are ignored so command-line defaults can be passed straight through.
    """
    spec = DEFAULT_SCENE if name_or_path is None else str(name_or_path)
    path = Path(spec)
    if not (path.suffix == ".toml" or path.exists()):
        path = scene_preset_path(spec)
        if not path.is_file():
            raise UsageError(f"unknown scene {spec!r} (presets: {', '.join(scene_preset_names())})")
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise RendererError(f"{path}: scene file not found") from None
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise RendererError(f"{path}: cannot read scene ({exc})") from None
    data.setdefault("name", path.stem)
    # The file's own values are checked before any override, so that errors name the file.
    scene = _from_mapping(data, str(path)).validate(where=str(path))
    return apply_overrides(scene, **overrides)


def apply_overrides(scene: Scene, **overrides: Any) -> Scene:
    light_changes = {k[len("light_"):]: v for k, v in overrides.items()
                     if k.startswith("light_") and v is not None}
    changes = {k: v for k, v in overrides.items() if not k.startswith("light_") and v is not None}
    try:
        if light_changes:
            changes["light"] = replace(scene.light, **light_changes)
        return replace(scene, **changes).validate()
    except TypeError as exc:
        raise UsageError(f"bad scene override: {exc}") from None


# --- geometry helpers -------------------------------------------------------------------------

def up_vector(up: str) -> np.ndarray:
    return np.array([0.0, 1.0, 0.0] if up == "y" else [0.0, 0.0, 1.0])


def front_vector(up: str) -> np.ndarray:
    """Direction from the model toward the camera at frame 0: the model's front side.

    +Z for y-up models (glTF's front), -Y for z-up models (Blender's front view).
    """
    return np.array([0.0, 0.0, 1.0] if up == "y" else [0.0, -1.0, 0.0])


def rotation_about(axis: np.ndarray, degrees: float) -> np.ndarray:
    """3x3 right-handed rotation: positive angles turn counter-clockwise seen from +axis."""
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    a = math.radians(degrees)
    x, y, z = axis
    k = np.array([[0, -z, y], [z, 0, -x], [-y, x, 0]])
    return np.eye(3) + math.sin(a) * k + (1 - math.cos(a)) * (k @ k)


def look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray) -> np.ndarray:
    """4x4 world-to-camera matrix (camera looks down its -z axis)."""
    forward = target - eye
    forward = forward / np.linalg.norm(forward)
    right = np.cross(forward, up)
    right = right / np.linalg.norm(right)
    true_up = np.cross(right, forward)
    view = np.eye(4)
    view[0, :3], view[1, :3], view[2, :3] = right, true_up, -forward
    view[:3, 3] = -view[:3, :3] @ eye
    return view


def perspective(fov_y_deg: float, aspect: float, near: float, far: float) -> np.ndarray:
    f = 1.0 / math.tan(math.radians(fov_y_deg) / 2)
    proj = np.zeros((4, 4))
    proj[0, 0] = f / aspect
    proj[1, 1] = f
    proj[2, 2] = (far + near) / (near - far)
    proj[2, 3] = 2 * far * near / (near - far)
    proj[3, 2] = -1.0
    return proj


def light_direction_camera(slant_deg: float, tilt_deg: float) -> np.ndarray:
    """Unit vector from the model centre toward the light, in camera space.

    (-sin s sin t, sin s cos t, cos s): s is the angle to the view direction, t the tilt from
    vertical toward the viewer's left (O'Shea et al. 2008, as used by Guo et al. 2016).
    """
    s, t = math.radians(slant_deg), math.radians(tilt_deg)
    return np.array([-math.sin(s) * math.sin(t), math.sin(s) * math.cos(t), math.cos(s)])


@dataclass(frozen=True)
class Framing:
    """Everything that fixes what the camera sees, reusable across a reference and its
    distorted versions (``--camera-from``)."""

    center: np.ndarray      # rotation centre (world), the reference's bounding-box centre
    radius: float           # bounding-sphere radius the camera was fitted to
    up: str
    eye: np.ndarray         # camera position at frame 0 (world)
    fov_y: float
    aspect: float
    near: float
    far: float
    light_direction: np.ndarray   # camera space, unit
    light_position: np.ndarray    # camera space
    cone_inner: float             # degrees, half-angle at full intensity
    cone_outer: float             # degrees, half-angle where the light reaches zero
    fit: str = "sphere"           # how the distance was chosen (FITS); a reused camera keeps it

    @property
    def distance(self) -> float:
        return float(np.linalg.norm(self.eye - self.center))

    def view_matrix(self) -> np.ndarray:
        return look_at(self.eye, self.center, up_vector(self.up))

    def projection_matrix(self) -> np.ndarray:
        return perspective(self.fov_y, self.aspect, self.near, self.far)

    def model_matrix(self, degrees: float) -> np.ndarray:
        """World transform of the model after turning ``degrees`` about the vertical axis."""
        rot = rotation_about(up_vector(self.up), degrees)
        m = np.eye(4)
        m[:3, :3] = rot
        m[:3, 3] = self.center - rot @ self.center
        return m

    def screen_region(self, radius: float, width: int, height: int,
                      pad: int = 2) -> tuple[int, int, int, int]:
        """Pixel rectangle ``(x, y, w, h)`` outside which nothing within ``radius`` of the
        rotation centre can appear, at any turntable angle (the turn leaves that sphere
        where it is). The camera looks at the centre, so the sphere projects to a disk
        centred in the frame, of angular radius asin(radius / distance); ``pad`` pixels are
        added for anti-aliasing. The rectangle is symmetric, so rows may be counted from
        the top or the bottom. The whole frame when the sphere reaches the camera.
        """
        if radius >= 0.999 * self.distance:
            return 0, 0, width, height
        reach = math.tan(math.asin(radius / self.distance))
        tan_y = math.tan(math.radians(self.fov_y) / 2)

        def span(size: int, extent: float) -> tuple[int, int]:
            lo = max(0, math.floor(size / 2 * (1 - extent)) - pad)
            return lo, size - 2 * lo

        x, w = span(width, reach / (tan_y * self.aspect))
        y, h = span(height, reach / tan_y)
        return x, y, w, h

    def swept_region(self, radius: float, axial_radius: float, low: float, high: float,
                     width: int, height: int, pad: int = 2) -> tuple[int, int, int, int]:
        """Pixel rectangle ``(x, y, w, h)``, y counted in rows from the top, outside which a
        turning model never appears: one whose vertices lie within ``radius`` of the rotation
        centre and within ``axial_radius`` of the turntable axis, between ``low`` and ``high``
        along it (relative to the centre). The turn sweeps such a model through that sphere
        and that cylinder; this is the intersection of ``screen_region`` (the sphere) with
        the bounding rectangle of a 16-sided prism around the cylinder, projected."""
        sx, sy, sw, sh = self.screen_region(radius, width, height, pad)
        sides = 16
        angles = 2 * math.pi * np.arange(sides) / sides
        circumscribed = axial_radius / math.cos(math.pi / sides)
        up, front = up_vector(self.up), front_vector(self.up)
        side = np.cross(up, front)
        ring = (np.outer(np.cos(angles), side) + np.outer(np.sin(angles), front)) * circumscribed
        corners = np.concatenate([ring + up * low, ring + up * high]) + self.center
        bounds = self._pixel_bounds(corners, np.eye(4), width, height, pad)
        if bounds is None:
            return sx, sy, sw, sh
        x0, y0 = max(sx, bounds[0]), max(sy, bounds[1])
        x1, y1 = min(sx + sw, bounds[2]), min(sy + sh, bounds[3])
        if x1 <= x0 or y1 <= y0:  # nothing to draw; keep a valid (empty-ish) rectangle
            return sx, sy, sw, sh
        return x0, y0, x1 - x0, y1 - y0

    def turned_bounds(self, points: np.ndarray, degrees: float, width: int, height: int,
                      pad: int = 2) -> tuple[int, int, int, int] | None:
        """Pixel bounds ``(x0, y0, x1, y1)``, rows from the top, of the projection of
        ``points`` (model space) turned by ``degrees``, with ``pad`` pixels for
        anti-aliasing; None when a point is at or behind the camera. For the vertices of
        the model's convex hull they hold the model at that angle: a projected triangle
        lies within the projection of the hull, whose extremes are at hull vertices."""
        return self._pixel_bounds(points, self.model_matrix(degrees), width, height, pad)

    def _pixel_bounds(self, points: np.ndarray, model: np.ndarray, width: int, height: int,
                      pad: int) -> tuple[int, int, int, int] | None:
        clip = np.c_[points, np.ones(len(points))] @ (
            self.projection_matrix() @ self.view_matrix() @ model).T
        if not len(clip) or np.any(clip[:, 3] <= 1e-9 * self.distance):
            return None
        ndc = clip[:, :2] / clip[:, 3:]
        cols = (ndc[:, 0] + 1) / 2 * width
        rows = (1 - ndc[:, 1]) / 2 * height
        return (math.floor(cols.min()) - pad, math.floor(rows.min()) - pad,
                math.ceil(cols.max()) + pad, math.ceil(rows.max()) + pad)

    def to_dict(self) -> dict[str, Any]:
        return {
            "camera": {
                "position": self.eye.tolist(),
                "target": self.center.tolist(),
                "up": self.up,
                "fov_y": self.fov_y,
                "aspect": self.aspect,
                "near": self.near,
                "far": self.far,
                "distance": self.distance,
                "fit": self.fit,
                "bounding_radius": self.radius,
                "view_matrix": self.view_matrix().tolist(),
                "projection_matrix": self.projection_matrix().tolist(),
            },
            "rotation": {
                "center": self.center.tolist(),
                "axis": up_vector(self.up).tolist(),
                "sense": "counter-clockwise seen from above",
            },
            "light": {
                "type": "spot, fixed to the camera",
                "direction_camera": self.light_direction.tolist(),
                "position_camera": self.light_position.tolist(),
                "cone_inner_deg": self.cone_inner,
                "cone_outer_deg": self.cone_outer,
            },
        }

    @classmethod
    def from_dict(cls, sidecar: dict[str, Any], source: str = "camera_from") -> Framing:
        """The framing a sidecar records; every number checked (finite, in range), so a
        damaged sidecar is a RendererError naming ``source`` and the field at fault."""
        value = _SidecarReader(sidecar, source)
        framing = cls(
            center=value.vector("rotation", "center"),
            radius=value.number("camera", "bounding_radius", low=0.0, open_low=True),
            up=value.choice("camera", "up", ("y", "z")),
            eye=value.vector("camera", "position"),
            fov_y=value.number("camera", "fov_y", low=0.0, high=180.0, open_low=True,
                               open_high=True),
            aspect=value.number("camera", "aspect", low=0.0, open_low=True),
            near=value.number("camera", "near", low=0.0, open_low=True),
            far=value.number("camera", "far", low=0.0, open_low=True),
            light_direction=value.vector("light", "direction_camera", nonzero=True),
            light_position=value.vector("light", "position_camera"),
            cone_inner=value.number("light", "cone_inner_deg", low=0.0, high=180.0),
            cone_outer=value.number("light", "cone_outer_deg", low=0.0, high=180.0),
            fit=value.choice("camera", "fit", FITS) if "fit" in sidecar.get("camera", {})
            else "sphere",
        )
        if framing.far <= framing.near:
            raise value.error("camera.far", framing.far,
                              f"must exceed camera.near {framing.near:g}")
        if framing.distance <= 0:
            raise value.error("camera.position", framing.eye.tolist(),
                              "is the rotation centre: the camera must be away from it")
        for key in ("width", "height"):
            if sidecar.get(key) is not None:
                try:
                    scene_param(key).check(sidecar[key])
                except ParamError as exc:
                    raise value.error(key, sidecar[key], f"is not valid: {exc}") from None
        return framing


class _SidecarReader:
    """Typed, checked access to a sidecar's fields, failing with the file and the field."""

    def __init__(self, data: dict[str, Any], source: str) -> None:
        self.data, self.source = data, source

    def error(self, name: str, value: Any, reason: str) -> RendererError:
        return RendererError(f"{self.source}: {name} {value!r} {reason}")

    def _get(self, section: str, key: str) -> Any:
        try:
            return self.data[section][key]
        except (KeyError, TypeError):
            raise RendererError(f"{self.source}: not a render-turntable sidecar "
                                f"(no {section}.{key})") from None

    def number(self, section: str, key: str, **bounds: Any) -> float:
        raw = self._get(section, key)
        try:
            return Param(f"{section}.{key}", float, **bounds).check(raw)
        except ParamError as exc:
            raise self.error(f"{section}.{key}", raw, f"is not valid: {exc}") from None

    def vector(self, section: str, key: str, nonzero: bool = False) -> np.ndarray:
        raw = self._get(section, key)
        try:
            vector = np.array(raw, float)
        except (TypeError, ValueError):
            vector = np.zeros(0)
        if vector.shape != (3,) or not np.isfinite(vector).all():
            raise self.error(f"{section}.{key}", raw, "is not three finite numbers")
        if nonzero and not vector.any():
            raise self.error(f"{section}.{key}", raw, "is not a direction (all zero)")
        return vector

    def choice(self, section: str, key: str, choices: tuple[str, ...]) -> str:
        raw = self._get(section, key)
        if raw not in choices:
            raise self.error(f"{section}.{key}", raw, f"is not one of {', '.join(choices)}")
        return str(raw)


def fit_framing(bounds: np.ndarray, scene: Scene, points: np.ndarray | None = None
                ) -> Framing:
    """Place the camera on the model's front axis, looking at the bounding-box centre.

    ``scene.fit`` sets the distance. "sphere": the bounding sphere, enlarged by the margin,
    fills the frame's shorter side, whatever the model's shape. "turntable": the closest
    distance at which each of ``points`` (the model's convex hull; the bounding box's
    corners if None) stays within the frame less its margin (|NDC x|, |NDC y| <= 1 - margin)
    at every angle of the clip, so the model is as large as the turn allows.
    """
    lo, hi = np.asarray(bounds, float)
    center = (lo + hi) / 2
    radius = float(np.linalg.norm(hi - lo) / 2) or 1.0
    aspect = scene.width / scene.height
    half_y = math.radians(scene.fov_y) / 2
    half_x = math.atan(math.tan(half_y) * aspect)
    fitted = radius / (1.0 - scene.margin)
    if scene.fit == "turntable":
        if points is None:
            points = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                               for z in (lo[2], hi[2])])
        distance, nearest = _turntable_distance(np.asarray(points, float) - center, scene,
                                                radius)
        # Distorted versions framed with this camera may reach a little nearer.
        near = min(max(distance - 2 * fitted, distance * 0.01), 0.5 * nearest)
    else:
        distance = fitted / math.sin(min(half_x, half_y))
        # Distorted versions framed with this camera may stick out of the reference's sphere
        # a little (smoothing, quantisation): keep clipping planes well clear of it.
        near = max(distance - 2 * fitted, distance * 0.01)
    eye = center + front_vector(scene.up) * distance
    far = distance + 2 * fitted
    light_dir = light_direction_camera(scene.light.slant, scene.light.tilt)
    model_center_camera = np.array([0.0, 0.0, -distance])
    light_pos = model_center_camera + light_dir * distance
    cone_inner = math.degrees(math.asin(min(fitted / distance, 1.0)))
    return Framing(
        center=center, radius=radius, up=scene.up, eye=eye, fov_y=scene.fov_y, aspect=aspect,
        near=near, far=far, light_direction=light_dir, light_position=light_pos,
        cone_inner=cone_inner, cone_outer=cone_inner + scene.light.cone_softness,
        fit=scene.fit,
    )


# The camera keeps at least this fraction of the bounding radius between itself and the
# model's nearest point over the turn: it only matters for a model whose nearest point lies
# on the view axis, which the frame's edges do not constrain.
_MIN_GAP = 0.1


def _turntable_distance(offsets: np.ndarray, scene: Scene, radius: float
                        ) -> tuple[float, float]:
    """(camera distance, nearest depth of a point over the turn) for ``fit = "turntable"``.

    A point turned to camera coordinates (a right, b up, f toward the camera) projects
    inside the frame less the margin when |a| <= kx (d - f) and |b| <= ky (d - f), with
    k = (1 - margin) tan(half field of view): linear in the distance d, so the closest d is
    the largest f + max(|a| / kx, |b| / ky) over points and angles. The hull's vertices
    suffice: every vertex projects inside the convex hull of their projections.
    """
    up, front = up_vector(scene.up), front_vector(scene.up)
    side = np.cross(up, front)
    tan_y = math.tan(math.radians(scene.fov_y) / 2)
    kx = (1.0 - scene.margin) * tan_y * scene.width / scene.height
    ky = (1.0 - scene.margin) * tan_y
    b = np.abs(offsets @ up) / ky
    need, reach = -math.inf, -math.inf
    angles = turntable_angles(scene)
    chunk = max(1, 2_000_000 // max(1, len(offsets)))
    for start in range(0, len(angles), chunk):
        turns = np.stack([rotation_about(up, float(a)) for a in angles[start:start + chunk]])
        turned = np.einsum("tij,nj->tni", turns, offsets)  # (angles, points, 3)
        a, f = np.abs(turned @ side) / kx, turned @ front
        need = max(need, float((f + np.maximum(a, b[None, :])).max()))
        reach = max(reach, float(f.max()))
    distance = max(need, reach + _MIN_GAP * radius)
    return distance, distance - reach


def model_framing(model: Any, scene: Scene, hull: np.ndarray | None = None) -> Framing:
    """The camera ``fit_framing`` gives ``model`` (a renderer.model.Model): its bounds, and
    for fit = "turntable" its convex hull (``hull`` if the caller has it)."""
    if scene.fit == "turntable" and hull is None:
        from renderer.model.geometry import hull_points

        hull = hull_points(model)
    return fit_framing(model.bounds, scene, hull)


def turntable_angles(scene: Scene) -> np.ndarray:
    """Rotation in degrees of each frame: frame k of N turns by degrees * k / N, so the
    frame after the last would repeat frame 0 and a 360-degree clip loops seamlessly."""
    n = scene.frame_count
    return scene.degrees * np.arange(n) / n
