"""Decoding texture images into the contract's (H, W, 4) uint8 sRGB arrays."""

from __future__ import annotations

import errno
import io
import os
import warnings
from pathlib import Path

import numpy as np
from PIL import Image, UnidentifiedImageError

from renderer.core.errors import RendererError
from renderer.model import Texture

# Stimulus textures can legitimately be huge (photogrammetry, 16k); the decompression-bomb
# guard exists for untrusted web input and would reject them with a confusing message.
Image.MAX_IMAGE_PIXELS = None


class TextureError(RendererError):
    """A texture that a model names cannot be read or decoded."""


_BAND_ROWS = 512  # rows converted at a time: a few MB of temporaries, whatever the size
_SPECIAL_MODES = ("I;16", "I;16B", "I;16L", "I", "F")


def _to_rgba(img: Image.Image) -> np.ndarray:
    """The decoded image as a new (H, W, 4) uint8 array, filled band by band so that only
    one full-size copy exists beside Pillow's own (whose RGB pixels take 4 bytes too)."""
    width, height = img.size
    # 16-bit and float images are rescaled to 8 bits here because Pillow's own convert()
    # clips 'I;16' values at 255 instead of scaling them; the scale is the whole image's.
    scale = 255.0
    if img.mode.startswith("I;16") or (img.mode == "I" and img.getextrema()[1] > 255):
        scale = 65535.0
    elif img.mode == "F":
        scale = 1.0
    out = np.empty((height, width, 4), np.uint8)
    for top in range(0, height, _BAND_ROWS):
        band = img.crop((0, top, width, min(height, top + _BAND_ROWS)))
        out[top:top + band.height] = _band_to_rgba(band, scale)
    return out


def _band_to_rgba(img: Image.Image, scale: float) -> np.ndarray:
    if img.mode in _SPECIAL_MODES:
        arr = np.asarray(img, dtype=np.float64)
        grey = np.clip(np.round(arr / scale * 255.0), 0, 255).astype(np.uint8)
        return np.dstack([grey, grey, grey, np.full_like(grey, 255)])
    if img.mode != "RGBA":
        img = img.convert("RGBA")
    return np.asarray(img, dtype=np.uint8)


def fitted_size(size: tuple[int, int], max_size: int | None) -> tuple[int, int]:
    """(width, height) scaled to fit ``max_size`` texels on the long side, aspect kept."""
    width, height = size
    if max_size is None or max(width, height) <= max_size:
        return width, height
    f = max_size / max(width, height)
    return max(1, int(round(width * f))), max(1, int(round(height * f)))


def decode_image(
    data: bytes | Path, source: str, max_size: int | None, warn: list[str]
) -> Texture:
    """Decode an image file or bytes; beyond ``max_size`` texels on a side, downscale it
    (Lanczos, keeping aspect) while decoding and say so in ``warn`` and the Texture.

    This is the one place textures are fitted to a limit: the renderer loads models with
    GL_MAX_TEXTURE_SIZE as ``max_size``. The peak memory is Pillow's decoded image plus the
    one RGBA copy returned: a downscaled JPEG is decoded at the nearest larger 1/2^k scale
    (libjpeg's own), and anything else is resized before it is copied out.
    """
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            fh = io.BytesIO(data) if isinstance(data, bytes) else open(data, "rb")  # noqa: SIM115
            with fh, Image.open(fh) as img:
                size = (int(img.size[0]), int(img.size[1]))
                target = fitted_size(size, max_size)
                if target != size and img.format == "JPEG":
                    img.draft(img.mode, target)
                img.load()
                if target != img.size:
                    if img.mode in _SPECIAL_MODES:  # rescaled to 8 bits first, as below
                        img = Image.fromarray(_to_rgba(img), "RGBA")
                    img = img.resize(target, Image.Resampling.LANCZOS)
                arr = _to_rgba(img)
    except FileNotFoundError:
        raise TextureError(f"{source}: texture file not found") from None
    except UnidentifiedImageError:
        raise TextureError(f"{source}: not a readable image") from None
    except (OSError, ValueError, SyntaxError) as exc:
        raise TextureError(f"{source}: cannot decode image ({exc})") from None
    if arr.ndim != 3 or arr.shape[0] == 0 or arr.shape[1] == 0:
        raise TextureError(f"{source}: image has no pixels")
    if target == size:
        return Texture(image=arr, source=source)
    warn.append(f"{source}: texture {size[0]}x{size[1]} exceeds the maximum texture size "
                f"{max_size}; downscaled to {target[0]}x{target[1]}")
    return Texture(image=arr, source=source, original_size=size)


def fit_texture(texture: Texture, max_size: int, warn: list[str]) -> Texture:
    """``texture`` fitted to ``max_size`` as ``decode_image`` fits it, for a Model built
    without the limit (the Python API); the same texture when it fits already."""
    target = fitted_size(texture.size, max_size)
    if target == texture.size:
        return texture
    image = Image.fromarray(texture.image, "RGBA").resize(target, Image.Resampling.LANCZOS)
    original = texture.original_size or texture.size
    warn.append(f"{texture.source}: texture {original[0]}x{original[1]} exceeds the maximum "
                f"texture size {max_size}; downscaled to {target[0]}x{target[1]}")
    return Texture(image=_to_rgba(image), source=texture.source, original_size=original)


def image_size(path: Path) -> tuple[int, int] | None:
    """(width, height) from the file header without decoding, or None if unreadable."""
    try:
        with Image.open(path) as img:
            return int(img.size[0]), int(img.size[1])
    except (OSError, ValueError, SyntaxError):
        return None


def why_not_a_file(path: Path) -> str:
    """Why ``path`` cannot be read as a file, in words (after ``is_file()`` said no)."""
    if path.is_dir():
        return "is a directory"
    try:
        os.stat(path)
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            return "is a symbolic-link loop"
        if path.is_symlink():
            return f"is a symbolic link to a missing file ({os.readlink(path)})"
        return "not found"
    return "is not a regular file"


class TextureCache:
    """Decode each file once even when several materials share it."""

    def __init__(self, max_size: int | None, warn: list[str]) -> None:
        self.max_size = max_size
        self.warn = warn
        self._cache: dict[Path, Texture] = {}

    def get(self, path: Path) -> Texture:
        # realpath, not Path.resolve: that raises on a symbolic-link loop.
        key = Path(os.path.realpath(path))
        if key not in self._cache:
            if not path.is_file():
                raise TextureError(f"{path}: texture file {why_not_a_file(path)}")
            self._cache[key] = decode_image(path, str(path), self.max_size, self.warn)
        return self._cache[key]
