"""Every metric the project computes, in one table: its name, what it scores (clips or
models), its convention (which way is better, the value of identical inputs), how to print
it, its parameters and where its implementation lives.

The CLI (``score-clips --metrics``, ``score-meshes --metrics``), the study manifest
(``metrics``, ``mesh_metrics``), the study's result columns and the analysis's sign
convention are all generated from this table. Adding a metric is its module plus one entry
here (and its tests); docs/architecture.md says so.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from importlib import import_module
from typing import Any

from renderer.core.params import Param, Registry

DOMAINS = ("video", "mesh")


@dataclass(frozen=True)
class Metric:
    name: str
    domain: str                 # "video": scored on clips; "mesh": on the models themselves
    doc: str                    # one line for --help and the docs
    better: str                 # "higher" or "lower"
    identical: float            # the value for identical inputs
    heading: str                # column heading in printed tables
    fmt: str = "{:.4f}"
    implementation: str = ""    # "module:function"; imported on use, so naming a metric never
                                # pulls in its dependencies
    params: tuple[Param, ...] = ()
    # Further result columns a study writes beside the value: (column, key in the metric's
    # result), e.g. FQM's two error terms, which the analysis needs to fit FQM's weight.
    components: tuple[tuple[str, str], ...] = ()

    def function(self) -> Callable[..., Any]:
        module, _, name = self.implementation.partition(":")
        return getattr(import_module(module), name)

    def format(self, value: float) -> str:
        return self.fmt.format(value)


# Mesh-metric parameters (docs/mesh-metrics.md gives each default's source).
# The upper bound keeps the samples of both directions under 4 GiB of memory: a larger count
# is refused before any allocation, not met by a MemoryError.
_SAMPLES = Param("samples", int, 100_000, "area-uniform samples per surface for rmse and "
                 "hausdorff (at least one per face)", low=1000, high=10_000_000)
_SDCD_A = Param("sdcd_a", float, 1.0, "SDCD's stabilising constant a (eq. 2); 1 as MSDM2's "
                "+1 on the same maxdim-normalised curvature", low=0.0, open_low=True)
_CHANNEL = Param("texture_channel", str, "y", "texture MS-SSIM on luma (y) or the mean of "
                 "R, G and B (rgb)", choices=("y", "rgb"))
_FQM_WEIGHT = Param("fqm_weight", float, 0.5, "FQM's weight w of the surface error",
                    low=0.0, high=1.0)
_ALPHA_CM1 = Param("alpha_cm1", float, 0.0888, "CM1's alpha (default: mean of Table VI, "
                   "shaded)", low=0.0, high=1.0)
_ALPHA_CM2 = Param("alpha_cm2", float, 0.1354, "CM2's alpha (default: mean of Table VI, "
                   "shaded)", low=0.0, high=1.0)

METRICS: Registry[Metric] = Registry("metric", [
    Metric("psnr", "video", "Video-PSNR: mean over frames of 10 log10(255^2 / MSE), capped at "
           "100 dB", better="higher", identical=100.0, heading="PSNR dB", fmt="{:.3f}",
           implementation="renderer.metrics.video.psnr:psnr"),
    Metric("msssim", "video", "Video-MS-SSIM: mean over frames of the 5-scale MS-SSIM of Wang "
           "et al. 2003", better="higher", identical=1.0, heading="MS-SSIM", fmt="{:.5f}",
           implementation="renderer.metrics.video.msssim:msssim"),
    Metric("dct", "video", "Video-DCT: the DCT-domain metric of Xiao 2000 (0 = identical)",
           better="lower", identical=0.0, heading="Video-DCT", fmt="{:.4f}",
           implementation="renderer.metrics.video.dct:video_dct"),
    Metric("rmse", "mesh", "Geometry RMSE: symmetric (max of both directions) RMS "
           "point-to-surface distance over area-uniform samples, / reference bbox diagonal",
           better="lower", identical=0.0, heading="RMSE/diag", fmt="{:.3e}",
           implementation="renderer.metrics.mesh.score:rmse", params=(_SAMPLES,)),
    Metric("hausdorff", "mesh", "Hausdorff distance: symmetric maximum point-to-surface "
           "distance over the same samples and the vertices, / reference bbox diagonal",
           better="lower", identical=0.0, heading="Hausdorff/diag", fmt="{:.3e}",
           implementation="renderer.metrics.mesh.score:hausdorff", params=(_SAMPLES,)),
    Metric("msdm2", "mesh", "MSDM2 of Lavoue 2011 (3 scales, symmetric; 0 = identical)",
           better="lower", identical=0.0, heading="MSDM2", fmt="{:.4f}",
           implementation="renderer.metrics.mesh.score:msdm2"),
    Metric("sdcd", "mesh", "SDCD of Guo et al. 2016 eq. 2-3 (1 = identical)",
           better="higher", identical=1.0, heading="SDCD", fmt="{:.4f}",
           implementation="renderer.metrics.mesh.score:sdcd", params=(_SDCD_A,)),
    Metric("texture_msssim", "mesh", "MS-SSIM of the texture images, area-weighted "
           "(1 = identical)", better="higher", identical=1.0, heading="Tex MS-SSIM",
           fmt="{:.5f}", implementation="renderer.metrics.mesh.score:texture_msssim",
           params=(_CHANNEL,)),
    Metric("fqm", "mesh", "FQM (our reading of Tian & AlRegib): w * MSE surface (UV "
           "domain) + (1 - w) * MSE texture (0 = identical)", better="lower", identical=0.0,
           heading="FQM", fmt="{:.3e}", implementation="renderer.metrics.mesh.score:fqm",
           params=(_FQM_WEIGHT,),
           components=(("fqm_geometry", "mse_geometry"), ("fqm_texture", "mse_texture"))),
    Metric("cm1", "mesh", "CM1 of Guo et al. 2016 eq. 4: alpha (1 - MSDM2) + (1 - alpha) "
           "texture MS-SSIM", better="higher", identical=1.0, heading="CM1", fmt="{:.5f}",
           implementation="renderer.metrics.mesh.score:cm1", params=(_ALPHA_CM1, _CHANNEL)),
    Metric("cm2", "mesh", "CM2 of Guo et al. 2016 eq. 4: alpha SDCD + (1 - alpha) texture "
           "MS-SSIM", better="higher", identical=1.0, heading="CM2", fmt="{:.5f}",
           implementation="renderer.metrics.mesh.score:cm2",
           params=(_ALPHA_CM2, _SDCD_A, _CHANNEL)),
])


def metric_names(domain: str) -> tuple[str, ...]:
    """Names of the metrics of ``domain`` ("video" or "mesh"), in registry order."""
    return METRICS.names(lambda m: m.domain == domain)
