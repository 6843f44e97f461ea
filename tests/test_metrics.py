"""Per-frame metrics against independent computations: ffmpeg's psnr filter, libvmaf's
float_ms_ssim, a direct float64 MS-SSIM and hand-worked Video-DCT values."""

from __future__ import annotations

import json
import math
import re
import subprocess
from pathlib import Path

import numpy as np
import pytest
from _msssim_reference import msssim_definition, textured
from scipy.ndimage import gaussian_filter

from renderer.io.decode import iter_frames
from renderer.io.ffmpeg import ffmpeg_exe
from renderer.metrics import mse, msssim, psnr, score_clips, video_dct
from renderer.metrics.video.dct import MPEG2_INTRA_QUANT, block_dct, dct_matrix, jnd, video_dct_many
from renderer.metrics.video.msssim import min_size


def _ffmpeg(*args: str) -> None:
    subprocess.run([ffmpeg_exe(), "-hide_banner", "-v", "error", "-y", *args], check=True)


@pytest.fixture(scope="module")
def real_pair(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """A 320x240 H.264 reference and a noisy re-encode of it (8 frames)."""
    d = tmp_path_factory.mktemp("pair")
    ref, dist = d / "ref.mp4", d / "dist.mp4"
    _ffmpeg("-f", "lavfi", "-i", "testsrc2=size=320x240:rate=30", "-frames:v", "8",
            "-c:v", "libx264", "-crf", "10", "-pix_fmt", "yuv420p", str(ref))
    _ffmpeg("-i", str(ref), "-vf", "noise=alls=10:allf=t", "-c:v", "libx264", "-crf", "23",
            "-pix_fmt", "yuv420p", str(dist))
    return ref, dist


# ----------------------------------------------------------------------------- PSNR


def test_psnr_analytic() -> None:
    a = np.full((10, 12), 100, np.uint8)
    b = a + np.uint8(5)
    assert psnr(a, b) == pytest.approx(10 * math.log10(255**2 / 25), abs=1e-12)
    assert psnr(a, a) == 100.0  # the cap for identical frames
    c = a.copy()
    c[0, 0] = 0  # one pixel off by 100: MSE = 100^2 / 120
    assert psnr(a, c) == pytest.approx(10 * math.log10(255**2 * 120 / 1e4), abs=1e-12)


def test_psnr_matches_ffmpeg_filter(real_pair: tuple[Path, Path], tmp_path: Path) -> None:
    ref, dist = real_pair
    stats = tmp_path / "psnr.txt"
    _ffmpeg("-i", str(dist), "-i", str(ref), "-lavfi",
            f"[0:v][1:v]psnr=stats_file={stats}", "-f", "null", "-")
    want = [float(m) for m in re.findall(r"psnr_y:([\d.]+)", stats.read_text())]
    # PSNR alone, and PSNR sharing MS-SSIM's squared differences
    for metrics in (["psnr"], ["psnr", "msssim"]):
        got = score_clips(ref, dist, metrics=metrics, progress=False)
        per_frame = got["results"][0]["metrics"]["psnr"]["per_frame"]
        assert len(want) == len(per_frame) == 8
        np.testing.assert_allclose(per_frame, want, atol=0.01)


# --------------------------------------------------------------------------- MS-SSIM


@pytest.mark.parametrize("shape", [(176, 176), (181, 203), (240, 320)])
def test_msssim_matches_direct_float64(shape: tuple[int, int]) -> None:
    a = textured(*shape, seed=1)
    rng = np.random.default_rng(2)
    for sigma in (2.0, 15.0):
        b = np.clip(a + rng.normal(0, sigma, a.shape), 0, 255).astype(np.uint8)
        assert msssim(a, b) == pytest.approx(msssim_definition(a, b), abs=1e-6)
    blurred = gaussian_filter(a.astype(np.float64), 1.5)
    assert msssim(a, blurred) == pytest.approx(msssim_definition(a, blurred), abs=1e-6)


def test_msssim_flat_bright_frames_precise() -> None:
    # float32 cancellation is worst for flat, bright content: w*x^2 - mu^2 with mu ~ 230
    a = np.full((170, 190), 230, np.uint8)
    b = a.copy()
    b[::3, ::2] += 2
    assert msssim(a, b) == pytest.approx(msssim_definition(a, b), abs=1e-6)


def test_msssim_identical_and_anticorrelated() -> None:
    a = textured(200, 200, seed=4)
    assert msssim(a, a) == pytest.approx(1.0, abs=1e-7)
    # an inverted image has negative structure correlation: clamped to 0, not NaN
    assert msssim(a, 255 - a) == 0.0


def test_msssim_min_size() -> None:
    assert min_size() == 161  # 11 -> 21 -> 41 -> 81 -> 161 with ceil(n/2) subsampling
    ok = textured(161, 161, seed=5)
    assert 0.0 < msssim(ok, np.roll(ok, 1, axis=0)) < 1.0
    with pytest.raises(ValueError, match="at least 161x161"):
        msssim(ok[:160], ok[:160])


def test_msssim_close_to_libvmaf(real_pair: tuple[Path, Path], tmp_path: Path) -> None:
    ref, dist = real_pair
    log = tmp_path / "vmaf.json"
    _ffmpeg("-i", str(dist), "-i", str(ref), "-lavfi",
            f"[0:v][1:v]libvmaf=feature=name=float_ms_ssim:log_fmt=json:log_path={log}",
            "-f", "null", "-")
    want = [f["metrics"]["float_ms_ssim"] for f in json.loads(log.read_text())["frames"]]
    got = [msssim(r, d) for r, d in zip(iter_frames(ref), iter_frames(dist), strict=True)]
    assert len(got) == len(want) == 8
    # libvmaf low-passes between scales with a 9/7 wavelet filter instead of a 2x2 mean
    np.testing.assert_allclose(got, want, atol=0.003)


# ------------------------------------------------------------------------------- DCT


def test_dct_matrix_is_orthonormal_dct2() -> None:
    d = dct_matrix()
    np.testing.assert_allclose(d @ d.T, np.eye(8), atol=1e-12)
    rng = np.random.default_rng(0)
    block = rng.uniform(0, 255, (8, 8))
    from scipy.fft import dctn
    np.testing.assert_allclose(block_dct(block)[0, 0], dctn(block, norm="ortho"),
                               atol=2e-3)
    assert block_dct(np.full((8, 8), 128.0))[0, 0, 0, 0] == pytest.approx(1024.0)
    # block order: [block row, block column, u, v]
    two = np.concatenate([block, 2 * block], axis=1)
    np.testing.assert_allclose(block_dct(two)[0, 1], 2 * dctn(block, norm="ortho"), atol=4e-3)


def _basis(u: int, v: int) -> np.ndarray:
    """Orthonormal 8x8 DCT basis image: its DCT is 1 at (u, v) and 0 elsewhere."""
    a = [math.sqrt(1 / 8)] + [math.sqrt(2 / 8)] * 7
    return np.array([[a[u] * a[v] * math.cos((2 * i + 1) * u * math.pi / 16)
                      * math.cos((2 * j + 1) * v * math.pi / 16) for j in range(8)]
                     for i in range(8)])


def test_dct_hand_worked_8x8() -> None:
    # Reference: flat grey 128 (DC = 8 * 128 = 1024, all AC 0). Distorted: plus 64 times the
    # (0, 1) basis image, so only C(0, 1) = 64 changes; the DC, hence the masking, stays.
    #   LC   = 64 / 1024 * (1024 / 1024)^0.65 = 0.0625
    #   JND  = LC * 16 / Q(0, 1) = 0.0625 * 16 / 16 = 0.0625  (all other AC: 0)
    #   mean = 0.0625 / 63, max = 0.0625
    #   frame = 1000 * 0.0625 / 63 + 5 * 0.0625 = 0.99206... + 0.3125
    ref = np.full((8, 8), 128.0)
    assert video_dct(ref, ref + 64 * _basis(0, 1)) == pytest.approx(
        1000 * 0.0625 / 63 + 5 * 0.0625, rel=1e-5)
    # Dark block (mean 32, DC 256) and a change at (2, 3), where Q = 27:
    #   LC = 10 / 256 * (256 / 1024)^0.65 = 10 / 256 * 0.25^0.65
    #   JND = LC * 16 / 27
    dark = np.full((8, 8), 32.0)
    lc = 10 / 256 * 0.25**0.65
    jnd = lc * 16 / 27
    assert video_dct(dark, dark + 10 * _basis(2, 3)) == pytest.approx(
        1000 * jnd / 63 + 5 * jnd, rel=1e-5)
    # a black block: DC clamped to 1, LC = C / 1 * (1 / 1024)^0.65
    black = np.zeros((8, 8))
    jnd_black = 3 * (1 / 1024) ** 0.65 * 16 / MPEG2_INTRA_QUANT[1, 0]
    assert video_dct(black, black + 3 * _basis(1, 0)) == pytest.approx(
        1000 * jnd_black / 63 + 5 * jnd_black, rel=1e-4)


def test_dct_identical_is_zero_and_symmetric() -> None:
    a = textured(64, 80, seed=7).astype(np.float64)
    assert video_dct(a, a) == 0.0
    b = np.clip(a + np.random.default_rng(1).normal(0, 5, a.shape), 0, 255)
    assert video_dct(a, b) == pytest.approx(video_dct(b, a), rel=1e-6)


def test_dct_monotone_in_noise_and_blur() -> None:
    a = textured(128, 160, seed=8).astype(np.float64)
    noise = np.random.default_rng(9).normal(0, 1, a.shape)
    noisy = [video_dct(a, a + s * noise) for s in (1, 3, 6, 12, 24)]
    assert all(x < y for x, y in zip(noisy, noisy[1:], strict=False)), noisy
    blurred = [video_dct(a, gaussian_filter(a, s)) for s in (0.5, 1.0, 2.0, 3.0)]
    assert all(x < y for x, y in zip(blurred, blurred[1:], strict=False)), blurred


def test_dct_many_equals_whole_frame_pooling() -> None:
    # Strip-wise pooling against several distorted frames must equal the definition applied
    # to whole frames: D = |JND_ref - JND_dist| over all AC coefficients, 1000 mean + 5 max.
    # 157 rows = 19 whole block rows, not a multiple of the strip height.
    a = textured(157, 110, seed=11).astype(np.float64)
    rng = np.random.default_rng(12)
    dists = [np.clip(a + rng.normal(0, s, a.shape), 0, 255) for s in (2.0, 9.0, 30.0)]
    want = []
    for d in dists:
        diff = np.abs(jnd(a).astype(np.float64) - jnd(d)).reshape(-1, 64)
        assert not diff[:, 0].any()
        want.append(1000 * diff.sum() / (diff.shape[0] * 63) + 5 * diff.max())
    np.testing.assert_allclose(video_dct_many(a, dists), want, rtol=1e-6)
    assert video_dct_many(a, dists)[1] == pytest.approx(video_dct(a, dists[1]), rel=1e-12)


def test_dct_ignores_partial_edge_blocks() -> None:
    a = textured(20, 27, seed=10).astype(np.float64)  # 2x3 whole blocks
    b = a.copy()
    b[16:, :] += 40  # only the partial block row changes
    b[:, 24:] += 40
    assert video_dct(a, b) == 0.0
    with pytest.raises(ValueError, match="smaller than one 8x8 block"):
        video_dct(a[:7], a[:7])


def test_mixed_input_types_are_promoted_not_truncated() -> None:
    rng = np.random.default_rng(13)
    a = rng.integers(0, 256, (170, 180)).astype(np.uint8)
    b = a.astype(np.float32) + 0.5
    assert mse(a, b) == pytest.approx(0.25)
    wide = a.astype(np.int64)
    assert mse(wide, wide + 3) == pytest.approx(9.0)
    assert msssim(a, b) == pytest.approx(msssim(a.astype(np.float32), b), abs=1e-9)
