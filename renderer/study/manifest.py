"""Study manifests (TOML): models x distortions x modes, with errors that name the line
(``MANIFEST:LINE: message``, lines found by ``renderer.core.toml_lines``)."""

from __future__ import annotations

import os
import re
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from renderer.core.errors import UsageError
from renderer.core.params import Param, ParamError
from renderer.core.toml_lines import TomlLines, parse_toml
from renderer.distortions.registry import OPERATIONS, operation_names, settings
from renderer.io.encode import CODECS, ENCODER_PARAMS
from renderer.metrics.registry import metric_names
from renderer.render import MODES as RENDER_MODES
from renderer.render.gl import BACKEND_PARAM
from renderer.render.scene import SCENE_PARAMS

# The vocabulary is each owner's, read here, never restated: rendering modes and scene
# fields (renderer.render), encoder settings (renderer.io.encode), GL backends
# (renderer.render.gl), distortion operations and their settings (renderer.distortions
# .registry), metrics (renderer.metrics.registry).
MODES = RENDER_MODES
METRICS = metric_names("video")
MESH_METRICS = metric_names("mesh")
TOP_KEYS = {"scene", "modes", "metrics", "mesh_metrics", "render", "model", "distortion"}
MODEL_KEYS = {"name", "path", "up", "texture", "allow_missing_textures", "preset_model"}
# A study's clips are files; a PNG folder per clip has no place for its sidecar.
STUDY_CODECS = tuple(c for c in CODECS if c != "png")
RENDER_PARAMS: dict[str, Param] = {
    **{p.name: p for p in SCENE_PARAMS},
    **{p.name: p for p in ENCODER_PARAMS},
    BACKEND_PARAM.name: BACKEND_PARAM,
}
RENDER_PARAMS["codec"] = replace(RENDER_PARAMS["codec"], choices=STUDY_CODECS)
ENCODER_KEYS = {p.name for p in ENCODER_PARAMS} | {BACKEND_PARAM.name}
RENDER_KEYS = set(RENDER_PARAMS)
DISTORTION_KEYS = {"name", "models", "preset"} | set(operation_names()) | set(settings())
NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._+-]*$")
RESERVED_NAMES = {"reference"}


class ManifestError(UsageError):
    """A manifest that cannot describe a study; the message starts with ``FILE:LINE:``."""


@dataclass(frozen=True)
class ModelEntry:
    name: str
    path: Path
    up: str | None = None
    texture: Path | None = None
    allow_missing_textures: bool = False
    preset_model: str | None = None   # the Table II row for bare preset IDs


@dataclass(frozen=True)
class DistortionEntry:
    name: str
    options: dict[str, Any]        # renderer.distortions keyword arguments, MODEL:ID resolved
    models: tuple[str, ...] | None = None
    preset: tuple[str, ...] = ()
    per_model: dict[str, dict[str, Any]] = field(default_factory=dict)  # bare IDs resolved


@dataclass(frozen=True)
class Manifest:
    path: Path
    scene: str | Path
    modes: tuple[str, ...]
    metrics: tuple[str, ...]
    scene_overrides: dict[str, Any] = field(default_factory=dict)
    encoder: dict[str, Any] = field(default_factory=dict)
    models: tuple[ModelEntry, ...] = ()
    distortions: tuple[DistortionEntry, ...] = ()
    mesh_metrics: tuple[str, ...] = ()      # score-meshes metrics: one job per distorted model
    lines: dict[str, int] = field(default_factory=dict)
    """Line of each top-level and [render] key given ("metrics", "render.width", "render"
    for the table's header), for errors found after parsing."""

    def line(self, *keys: str) -> int:
        """The line of the first of ``keys`` the manifest sets (1 if none)."""
        return next((self.lines[k] for k in keys if k in self.lines), 1)

    def distortions_for(self, model: str) -> list[DistortionEntry]:
        return [d for d in self.distortions if d.models is None or model in d.models]

    @staticmethod
    def options_for(distortion: DistortionEntry, model: str) -> dict[str, Any]:
        """renderer.distortions options of ``distortion`` applied to ``model``."""
        return dict(distortion.per_model.get(model, distortion.options))


# --- parsing ---------------------------------------------------------------------------------

class _Parser:
    def __init__(self, path: Path, text: str) -> None:
        self.path = path
        self.loc = TomlLines(text)

    def fail(self, message: str, table: str = "", index: int = 0,
             key: str | None = None) -> ManifestError:
        return ManifestError(f"{self.path}:{self.loc.line(table, index, key)}: {message}")

    @staticmethod
    def where(table: str, entry: dict[str, Any]) -> str:
        name = entry.get("name")
        return f"[[{table}]] {name!r}" if isinstance(name, str) else f"[[{table}]]"

    def unknown_keys(self, data: dict[str, Any], allowed: set[str], table: str, index: int,
                     where: str) -> None:
        for key in data:
            if key not in allowed:
                raise self.fail(f"unknown key {key!r} in {where} (expected one of "
                                f"{', '.join(sorted(allowed))})", table, index, key)

    def string(self, data: dict[str, Any], key: str, table: str, index: int, where: str,
               *, required: bool = False) -> str | None:
        value = data.get(key)
        if value is None:
            if required:
                raise self.fail(f"{where} needs {key} = \"...\"", table, index)
            return None
        if not isinstance(value, str) or not value:
            raise self.fail(f"{key} in {where} must be a non-empty string, not {value!r}",
                            table, index, key)
        return value

    def string_list(self, value: Any, key: str, table: str, index: int, where: str,
                    choices: tuple[str, ...] | None = None) -> tuple[str, ...]:
        if isinstance(value, str):
            value = [value]
        if not isinstance(value, list) or not value or \
                not all(isinstance(v, str) for v in value):
            raise self.fail(f"{key} in {where} must be a non-empty list of strings",
                            table, index, key)
        if len(set(value)) != len(value):
            raise self.fail(f"{key} in {where} lists a value twice", table, index, key)
        if choices is not None:
            for v in value:
                if v not in choices:
                    raise self.fail(f"{key} in {where}: {v!r} is not one of "
                                    f"{', '.join(choices)}", table, index, key)
        return tuple(value)

    def resolve(self, text: str) -> Path:
        # Absolute: jobs may run in processes (Dask workers) with another working folder.
        path = Path(text).expanduser()
        return path if path.is_absolute() else Path(os.path.abspath(self.path.parent / path))

    def name(self, data: dict[str, Any], table: str, index: int, seen: set[str]) -> str:
        where = self.where(table, data)
        name = self.string(data, "name", table, index, where, required=True)
        assert name is not None
        if not NAME_RE.match(name) or name.lower() in RESERVED_NAMES:
            raise self.fail(f"name {name!r} in {where} must be letters, digits and ._+- "
                            f"(it names output files; 'reference' is taken)", table, index,
                            "name")
        if name in seen:
            raise self.fail(f"{where}: name {name!r} is used twice", table, index, "name")
        seen.add(name)
        return name

    # --- sections ---

    def render(self, data: Any) -> tuple[dict[str, Any], dict[str, Any]]:
        if data is None:
            return {}, {}
        if not isinstance(data, dict):
            raise self.fail("render must be a table: [render]", "", 0, "render")
        flat: dict[str, Any] = {}
        origin: dict[str, tuple[str, str]] = {}  # flat key -> (table, key) for line lookup
        for key, value in data.items():
            if key == "light" and isinstance(value, dict):
                for sub, subvalue in value.items():
                    flat[f"light_{sub}"] = subvalue
                    origin[f"light_{sub}"] = ("render.light", sub)
            else:
                flat[key] = value
                origin[key] = ("render", key)
        for key, value in flat.items():
            table, lookup = origin[key]
            if key not in RENDER_KEYS:
                raise self.fail(f"unknown key {lookup!r} in [{table}] (expected one of "
                                f"{', '.join(sorted(RENDER_KEYS))})", table, 0, lookup)
            try:
                flat[key] = RENDER_PARAMS[key].check(value)
            except ParamError as exc:
                raise self.fail(f"{lookup} = {value!r} in [{table}]: {exc}", table, 0,
                                lookup) from None
        encoder = {k: v for k, v in flat.items() if k in ENCODER_KEYS}
        scene = {k: v for k, v in flat.items() if k not in ENCODER_KEYS}
        return scene, encoder

    def model(self, data: Any, index: int, seen: set[str]) -> ModelEntry:
        if not isinstance(data, dict):
            raise self.fail("model must be an array of tables: [[model]]", "", 0, "model")
        name = self.name(data, "model", index, seen)
        where = self.where("model", data)
        self.unknown_keys(data, MODEL_KEYS, "model", index, where)
        path = self.string(data, "path", "model", index, where, required=True)
        up = self.string(data, "up", "model", index, where)
        if up is not None and up not in ("y", "z"):
            raise self.fail(f"up in {where} must be 'y' or 'z', not {up!r}", "model", index,
                            "up")
        texture = self.string(data, "texture", "model", index, where)
        allow = data.get("allow_missing_textures", False)
        if not isinstance(allow, bool):
            raise self.fail(f"allow_missing_textures in {where} must be true or false",
                            "model", index, "allow_missing_textures")
        preset_model = self.string(data, "preset_model", "model", index, where)
        if preset_model is not None:
            from renderer.distortions.presets import presets as table

            if preset_model.lower() not in {r.lower() for r in table()}:
                raise self.fail(f"preset_model in {where}: {preset_model!r} is not a Table II "
                                f"model ({', '.join(table())})", "model", index,
                                "preset_model")
        assert path is not None
        return ModelEntry(name, self.resolve(path), up,
                          self.resolve(texture) if texture else None, allow, preset_model)

    def parameter(self, param: Param, value: Any, where: str, index: int) -> Any:
        try:
            return param.check(value)
        except ParamError as exc:
            raise self.fail(f"{param.name} = {value!r} in {where}: {exc}", "distortion", index,
                            param.name) from None

    def distortion(self, data: Any, index: int, seen: set[str],
                   models: dict[str, ModelEntry]) -> DistortionEntry:
        if not isinstance(data, dict):
            raise self.fail("distortion must be an array of tables: [[distortion]]", "", 0,
                            "distortion")
        name = self.name(data, "distortion", index, seen)
        where = self.where("distortion", data)
        self.unknown_keys(data, DISTORTION_KEYS, "distortion", index, where)
        restrict = None
        if "models" in data:
            restrict = self.string_list(data["models"], "models", "distortion", index, where)
            for model in restrict:
                if model not in models:
                    raise self.fail(f"models in {where}: no [[model]] is named {model!r}",
                                    "distortion", index, "models")
        targets = [m for m in models.values() if restrict is None or m.name in restrict]
        common: dict[str, Any] = {}
        for operation in OPERATIONS:
            if operation.name in data:
                common[operation.name] = self.parameter(operation.strength, data[operation.name],
                                                        where, index)
        for key, (_, setting) in settings().items():
            if key in data:
                common[key] = self.parameter(setting.param, data[key], where, index)
        presets: tuple[str, ...] = ()
        if "preset" in data:
            presets = self.string_list(data["preset"], "preset", "distortion", index, where)
        if not presets and not any(op in common for op in operation_names()):
            raise self.fail(f"{where} sets no distortion (give one or more of "
                            f"{', '.join(operation_names())}, or preset = \"MODEL:ID\" or "
                            f"\"ID\")",
                            "distortion", index)
        # A qualified preset (squirrel:Q3) means the same values for every model; a bare ID
        # (Q3) means each model's own Table II row, so one entry serves the whole study.
        per_model = {m.name: self.with_presets(common, presets, m, where, index)
                     for m in targets}
        options = self.with_presets(common, [p for p in presets if ":" in p], None, where,
                                    index)
        # The rules that join settings (Taubin's mu < -lambda) are distort()'s own: ask it
        # now, so that a study fails here and not in its first distortion job.
        from renderer.distortions import check_parameters

        # Without the models' own presets (bare IDs), the options may lack the operation
        # their settings belong to; each model's resolved options have it.
        bare = any(":" not in p for p in presets)
        for resolved, complete in ((options, not bare),
                                   *((r, True) for r in per_model.values())):
            try:
                check_parameters(resolved, settings_need_operation=complete)
            except UsageError as exc:
                raise self.fail(f"{where}: {exc}", "distortion", index) from None
        return DistortionEntry(name, options, restrict, presets, per_model)

    def with_presets(self, common: dict[str, Any], presets: Sequence[str],
                     model: ModelEntry | None, where: str, index: int) -> dict[str, Any]:
        from renderer.distortions.presets import preset as lookup_preset
        from renderer.distortions.presets import presets as table

        options = dict(common)
        for name in presets:
            if ":" not in name:
                if model is None:
                    continue
                row = model.preset_model or model.name
                rows = {r.lower(): r for r in table()}
                if row.lower() not in rows:
                    raise self.fail(
                        f"preset {name!r} in {where} is a Table II ID but [[model]] "
                        f"{model.name!r} is not a Table II model (set preset_model = one of "
                        f"{', '.join(table())} in it, or write MODEL:ID)",
                        "distortion", index, "preset")
                qualified = f"{rows[row.lower()]}:{name}"
            else:
                qualified = name
            try:
                values = lookup_preset(qualified)
            except UsageError as exc:
                raise self.fail(f"{where}: {exc}", "distortion", index, "preset") from None
            for op, value in values.items():
                if op in options:
                    raise self.fail(f"{where}: {op} is set twice (by preset {name!r} and "
                                    f"another preset or key)", "distortion", index, "preset")
                options[op] = value
        return options


def parse_manifest(text: str, path: str | Path = "manifest.toml") -> Manifest:
    """Parse manifest text; relative paths resolve against ``path``'s folder."""
    path = Path(path)
    data = parse_toml(text, path, ManifestError)
    parser = _Parser(path, text)
    parser.unknown_keys(data, TOP_KEYS, "", 0, "the manifest")
    scene_value = data.get("scene", "guo2016")
    if not isinstance(scene_value, str) or not scene_value:
        raise parser.fail(f"scene must be a preset name or a .toml path, not {scene_value!r}",
                          "", 0, "scene")
    scene: str | Path = scene_value
    candidate = parser.resolve(scene_value)
    if scene_value.endswith(".toml") or "/" in scene_value or candidate.exists():
        if not candidate.is_file():
            raise parser.fail(f"scene file {candidate} not found", "", 0, "scene")
        scene = candidate
    else:
        from renderer.core.resources import scene_preset_names, scene_preset_path

        if not scene_preset_path(scene_value).is_file():
            raise parser.fail(f"unknown scene {scene_value!r} (presets: "
                              f"{', '.join(scene_preset_names())}; or a .toml path)",
                              "", 0, "scene")
    modes = parser.string_list(data.get("modes", list(MODES)), "modes", "", 0,
                               "the manifest", MODES)
    metrics = parser.string_list(data.get("metrics", list(METRICS)), "metrics", "", 0,
                                 "the manifest", METRICS)
    mesh_metrics: tuple[str, ...] = ()
    if "mesh_metrics" in data:
        mesh_metrics = parser.string_list(data["mesh_metrics"], "mesh_metrics", "", 0,
                                          "the manifest", MESH_METRICS)
        # Registry order, so the result columns do not depend on how the list was written.
        mesh_metrics = tuple(m for m in MESH_METRICS if m in mesh_metrics)
    scene_overrides, encoder = parser.render(data.get("render"))

    raw_models = data.get("model", [])
    if not isinstance(raw_models, list):
        raise parser.fail("model must be an array of tables: [[model]]", "", 0, "model")
    if not raw_models:
        raise ManifestError(f"{path}:1: the manifest has no [[model]]")
    seen: set[str] = set()
    models = [parser.model(entry, i, seen) for i, entry in enumerate(raw_models)]
    by_name = {m.name: m for m in models}
    raw_distortions = data.get("distortion", [])
    if not isinstance(raw_distortions, list):
        raise parser.fail("distortion must be an array of tables: [[distortion]]", "", 0,
                          "distortion")
    if not raw_distortions:
        raise ManifestError(f"{path}:1: the manifest has no [[distortion]]")
    seen = set()
    distortions = [parser.distortion(entry, i, seen, by_name)
                   for i, entry in enumerate(raw_distortions)]
    lines = {key: parser.loc.line("", 0, key) for key in data if key in ("scene", "modes",
                                                                       "metrics")}
    render = data.get("render") or {}
    if render:
        lines["render"] = parser.loc.line("render", 0)
    for key in render:
        if key == "light" and isinstance(render[key], dict):
            lines.update({f"render.light_{sub}": parser.loc.line("render.light", 0, sub)
                          for sub in render[key]})
        else:
            lines[f"render.{key}"] = parser.loc.line("render", 0, key)
    return Manifest(path, scene, modes, metrics, scene_overrides, encoder, tuple(models),
                    tuple(distortions), mesh_metrics, lines)


def load_manifest(path: str | Path) -> Manifest:
    path = Path(path)
    try:
        text = path.read_bytes().decode("utf-8")
    except FileNotFoundError:
        raise ManifestError(f"{path}: manifest not found") from None
    except IsADirectoryError:
        raise ManifestError(f"{path}: is a folder, not a manifest") from None
    except UnicodeDecodeError:
        raise ManifestError(f"{path}: manifest is not UTF-8 text") from None
    except OSError as exc:
        raise ManifestError(f"{path}: cannot read manifest ({exc.strerror})") from None
    return parse_manifest(text, path)
