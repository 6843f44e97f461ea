"""Texture MS-SSIM: the MS-SSIM of score-clips between each reference texture and its
distorted counterpart, area-weighted over the model's textures.

Pairing: the distinct textures of a model in the order its materials first use them; the
k-th of the distorted model is compared with the k-th of the reference (distort-mesh keeps
materials and their order). Models with different numbers of textures are an error.

Samples: the texture's sRGB-encoded 8-bit values, as stored (alpha ignored). ``channel="y"``
compares luma Y = 0.299 R + 0.587 G + 0.114 B (BT.601, float, as score-clips does for RGB
clips); ``"rgb"`` averages the MS-SSIM of R, G and B.

A distorted texture of another size (the study's sub-sampling) is resized back to the
reference size in linear light: decoded from sRGB (IEC 61966-2-1) to linear float, resized
with OpenCV's bilinear interpolation (``INTER_LINEAR``, pixel centres aligned: source
x = (x' + 0.5) * w / w' - 0.5, edges replicated; ``INTER_AREA``, the box average, if it is
larger than the reference), encoded back to sRGB and kept as float in [0, 255].

Several textures: the mean of their values weighted by each texture's share of the textured
surface area of the reference (3-D area of the faces whose material uses it).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from renderer.core.errors import RendererError
from renderer.metrics.mesh.surface import Surface
from renderer.model import Texture, linear_to_srgb, srgb_to_linear

LUMA = np.array([0.299, 0.587, 0.114])
CHANNELS = ("y", "rgb")


@dataclass(frozen=True)
class TexturePair:
    reference: np.ndarray   # (H, W, 3) float, sRGB-encoded 0..255
    distorted: np.ndarray   # the same size
    weight: float
    source: str             # the distorted texture's file
    reference_source: str = ""


def textures(surface: Surface) -> tuple[list[Texture], np.ndarray]:
    """Distinct textures in first-use order and their share of the textured area."""
    model = surface.model
    if model is None:
        return [], np.zeros(0)
    found: list[Texture] = []
    index: dict[int, int] = {}
    for material in model.materials:
        if material.texture is not None and id(material.texture) not in index:
            index[id(material.texture)] = len(found)
            found.append(material.texture)
    area = np.zeros(len(found))
    if found and surface.face_material is not None:
        per_material = np.bincount(surface.face_material, surface.face_areas,
                                   minlength=len(model.materials))
        for m, material in enumerate(model.materials):
            if material.texture is not None:
                area[index[id(material.texture)]] += per_material[m]
    return found, area


def resize_linear(image: np.ndarray, width: int, height: int) -> np.ndarray:
    """An sRGB-encoded (H, W, 3) image resized in linear light; float sRGB 0..255 out."""
    import cv2

    linear = srgb_to_linear(image[..., :3].astype(np.float64) / 255.0).astype(np.float32)
    h, w = linear.shape[:2]
    method = cv2.INTER_AREA if (w > width and h > height) else cv2.INTER_LINEAR
    resized = cv2.resize(linear, (width, height), interpolation=method)
    return linear_to_srgb(resized) * 255.0


def texture_pairs(reference: Surface, distorted: Surface) -> list[TexturePair]:
    """The texture pairs of two models (errors for texture-less or mismatched models)."""
    ref_tex, area = textures(reference)
    if not ref_tex:
        raise RendererError(f"{reference.source}: model has no textures (texture metrics "
                            f"need textured OBJ or glTF models)")
    dist_tex, _ = textures(distorted)
    if not dist_tex:
        raise RendererError(f"{distorted.source}: model has no textures (texture metrics "
                            f"need textured OBJ or glTF models)")
    if len(dist_tex) != len(ref_tex):
        raise RendererError(f"{distorted.source}: model has {len(dist_tex)} texture(s) but "
                            f"the reference {reference.source} has {len(ref_tex)}")
    total = area.sum()
    weights = area / total if total > 0 else np.full(len(area), 1.0 / len(area))
    out = []
    for r, d, weight in zip(ref_tex, dist_tex, weights, strict=True):
        ref = r.image[..., :3].astype(np.float64)
        if d.size == r.size:
            dist = d.image[..., :3].astype(np.float64)
        else:
            dist = resize_linear(d.image, *r.size)
        out.append(TexturePair(ref, dist, float(weight), d.source, r.source))
    return out


def _planes(image: np.ndarray, channel: str) -> list[np.ndarray]:
    if channel == "y":
        return [(image @ LUMA).astype(np.float32)]
    return [image[..., k].astype(np.float32) for k in range(3)]


def texture_msssim(reference: Surface, distorted: Surface, channel: str = "y") -> dict:
    """Area-weighted texture MS-SSIM (1 = identical)."""
    from renderer.metrics.video.msssim import min_size, msssim

    if channel not in CHANNELS:
        raise RendererError(f"unknown texture channel {channel!r}: choose y or rgb")
    values, weights = [], []
    for pair in texture_pairs(reference, distorted):
        h, w = pair.reference.shape[:2]
        if min(h, w) < min_size():
            # The distorted texture is compared at the reference's size: the reference's
            # texture is the one too small.
            raise RendererError(f"{pair.reference_source}: MS-SSIM (5 scales, 11x11 window) "
                                f"needs textures of at least {min_size()}x{min_size()} px, "
                                f"this reference texture is {w}x{h}")
        planes = zip(_planes(pair.reference, channel), _planes(pair.distorted, channel),
                     strict=True)
        values.append(float(np.mean([msssim(r, d) for r, d in planes])))
        weights.append(pair.weight)
    value = float(np.dot(values, weights) / np.sum(weights))
    return {"value": value, "per_texture": values, "weights": weights, "channel": channel}
