"""Video quality metrics: pure per-frame functions on luma arrays and the clip scorer.

* ``psnr`` / ``mse``: Video-PSNR per frame (``renderer.metrics.psnr``).
* ``msssim``: MS-SSIM of Wang, Simoncelli and Bovik 2003 (``renderer.metrics.msssim``).
* ``video_dct``: the DCT-based metric of Xiao 2000 (``renderer.metrics.dct``).
* ``score_clips``: streaming, parallel scoring of clips (``renderer.metrics.score``).

See docs/metrics.md for the definitions, constants and their sources.
"""

from __future__ import annotations

from .dct import video_dct
from .msssim import msssim
from .psnr import mse, psnr
from .score import METRICS, score_clips

__all__ = ["METRICS", "mse", "msssim", "psnr", "score_clips", "video_dct"]
