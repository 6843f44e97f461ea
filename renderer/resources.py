"""Locate the GLSL shaders and TOML scene presets shipped inside the package."""

from __future__ import annotations

from importlib import resources
from pathlib import Path


def shader_source(name: str) -> str:
    return resources.files("renderer.shaders").joinpath(name).read_text(encoding="utf-8")


def scene_preset_path(name: str) -> Path:
    """Path of ``scenes/<name>.toml`` as installed with the package."""
    return Path(str(resources.files("renderer.scenes").joinpath(f"{name}.toml")))


def scene_preset_names() -> list[str]:
    folder = resources.files("renderer.scenes")
    return sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".toml"))
