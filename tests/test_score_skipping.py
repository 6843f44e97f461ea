"""Skipping identical input is exact: every metric equals its full computation (bit for bit
for MS-SSIM and 8-bit PSNR, to 1e-12 for sums regrouped in float64), on pairs chosen to hit
every border, corner, tile and strip edge at every scale; and MS-SSIM is within 1e-7 of a
slow float64 implementation written from the definition, extreme cases included."""

from __future__ import annotations

import math

import numpy as np
import pytest
from _msssim_reference import msssim_definition, textured
from scipy.ndimage import gaussian_filter

from renderer.io.decode import rgb_to_luma
from renderer.metrics.video import msssim as msssim_module
from renderer.metrics.video.changes import find_changes
from renderer.metrics.video.dct import video_dct_many
from renderer.metrics.video.msssim import _STRIP, _TILE, msssim, msssim_counted
from renderer.metrics.video.psnr import mse
from renderer.metrics.video.score import _frame_scores


def _poke(a: np.ndarray, points: list[tuple[int, int]]) -> np.ndarray:
    b = a.copy()
    for i, j in points:
        b[i, j] = 255 - b[i, j] if b[i, j] != 128 else 0
    return b


def _pairs() -> list[tuple[str, np.ndarray, np.ndarray]]:
    """Frame pairs whose differences sit on every border, corner, tile and strip edge."""
    out = []
    for h, w in ((176, 192), (181, 203), (161, 161), (170, 333)):
        a = textured(h, w, seed=h + w)
        out.append((f"{h}x{w} identical", a, a.copy()))
        noisy = np.clip(a + np.random.default_rng(1).normal(0, 6, a.shape), 0, 255)
        out.append((f"{h}x{w} different everywhere", a, noisy.astype(np.uint8)))
        border = {"top-left": (0, 0), "top-right": (0, w - 1), "bottom-left": (h - 1, 0),
                  "bottom-right": (h - 1, w - 1), "top": (0, w // 2), "bottom": (h - 1, w // 2),
                  "left": (h // 2, 0), "right": (h // 2, w - 1)}
        for name, point in border.items():
            out.append((f"{h}x{w} one pixel {name}", a, _poke(a, [point])))
    # tile (_TILE output columns) and strip (_STRIP output rows) edges of every scale, in
    # frame coordinates: T 2^j - 1 and T 2^j, plus the halo's reach (k - 1 = 10 samples)
    # beyond them
    a = textured(360, 640, seed=9)
    for j in range(3):
        for offset in (-11, -10, -1, 0, 9, 10):
            p = _TILE * 2**j + offset
            out.append((f"scale {j} tile edge {offset:+d}", a, _poke(a, [(180, p % 640)])))
            p = _STRIP * 2**j + offset
            if p < 360:
                out.append((f"scale {j} strip edge {offset:+d}", a, _poke(a, [(p, 320)])))
    # the last tile and strip of every scale: the frame's far corner region
    out.append(("last tiles", a, _poke(a, [(359, 639), (358, 600), (300, 639)])))
    # a changed patch (a distorted model) on an identical background
    b = a.copy()
    b[100:220, 250:420] = np.clip(a[100:220, 250:420] * 0.9 + 12, 0, 255).astype(np.uint8)
    out.append(("patch", a, b))
    return out


PAIRS = _pairs()


@pytest.mark.parametrize("name,a,b", PAIRS, ids=[p[0] for p in PAIRS])
def test_msssim_skipping_is_the_full_computation_bit_for_bit(name, a, b) -> None:
    got = msssim(a, b)
    assert got == msssim(a, b, skip=False)
    # the RGB path: float32 luma (not integers), same pair of changes
    fa = rgb_to_luma(np.stack([a, np.roll(a, 3, axis=1), a // 2], axis=-1))
    fb = fa.copy()
    changed = a != b
    fb[changed] += np.float32(0.37)
    assert msssim(fa, fb) == msssim(fa, fb, skip=False)
    if name.endswith("identical"):
        assert got == 1.0 and msssim_counted(a, b)[1] == 0


def test_msssim_merged_strips_filter_each_position_as_alone(monkeypatch) -> None:
    """Consecutive strips with the same tiles and centres are filtered together (one halo
    fewer): every position's arithmetic is that of its strip filtered alone, so only the
    order of the float64 sums may differ."""
    a = textured(3 * _STRIP + 40, 300, seed=31)
    rng = np.random.default_rng(32)
    b = np.clip(a + rng.normal(0, 6, a.shape), 0, 255).astype(np.uint8)
    merged, computed, _ = msssim_counted(a, b)
    monkeypatch.setattr(msssim_module, "_MERGED", _STRIP)
    alone, computed_alone, _ = msssim_counted(a, b)
    assert computed == computed_alone
    assert abs(merged - alone) <= 1e-14
    assert msssim(a, b, skip=False) == alone


@pytest.mark.parametrize("name,a,b", PAIRS, ids=[p[0] for p in PAIRS])
def test_dct_and_psnr_skipping_are_the_full_computation(name, a, b) -> None:
    others = [b, a.copy(), _poke(a, [(a.shape[0] // 3, a.shape[1] // 3)])]
    skipped = video_dct_many(a, others)
    full = video_dct_many(a, others, skip=False)
    np.testing.assert_allclose(skipped, full, rtol=1e-12, atol=0)
    # several distorted frames against one reference equal each pair on its own
    assert skipped == [video_dct_many(a, [o])[0] for o in others]
    assert mse(a, b, rows=find_changes(a, b).row_bands()) == mse(a, b)  # integer sums: exact
    fa, fb = a.astype(np.float32) * np.float32(0.7), b.astype(np.float32) * np.float32(0.7)
    assert mse(fa, fb, rows=find_changes(fa, fb).row_bands()) == pytest.approx(
        mse(fa, fb), rel=1e-12, abs=0)


def _full_frame_scores(ref: np.ndarray, dist: np.ndarray, channel: str) -> dict[str, float]:
    planes = [(ref, dist)] if channel == "y" else [
        (np.ascontiguousarray(ref[..., c]), np.ascontiguousarray(dist[..., c]))
        for c in range(3)]
    values = [(mse(r, d), msssim(r, d, skip=False), video_dct_many(r, [d], skip=False)[0])
              for r, d in planes]
    return {"mse": float(np.mean([v[0] for v in values])),
            "psnr": float(np.mean([10 * math.log10(255**2 / v[0]) for v in values])),
            "msssim": float(np.mean([v[1] for v in values])),
            "dct": float(np.mean([v[2] for v in values]))}


@pytest.mark.parametrize("channel", ["y", "rgb"])
def test_frame_scores_equal_the_full_computation(channel: str) -> None:
    a = np.stack([textured(181, 203, seed=s) for s in (1, 2, 3)], axis=-1)
    b = a.copy()
    b[40:90, 100:160] //= 2
    b[180, 0] = 7  # a corner sample of the partial bottom block row
    ref = a if channel == "rgb" else a[..., 0].copy()
    dist = b if channel == "rgb" else b[..., 0].copy()
    got = _frame_scores(ref, [dist, ref.copy()], ("psnr", "msssim", "dct"), channel)
    want = _full_frame_scores(ref, dist, channel)
    assert got[0]["mse"] == want["mse"]
    assert got[0]["msssim"] == want["msssim"]
    assert got[0]["dct"] == pytest.approx(want["dct"], rel=1e-12, abs=0)
    assert got[0]["psnr"] == pytest.approx(want["psnr"], abs=1e-12)
    assert 0.0 < got[0]["skipped_msssim"] < 1.0 and 0.0 < got[0]["skipped_dct"] < 1.0
    # the identical pair: everything skipped, the identical-input values exactly
    assert got[1]["psnr"] == 100.0 and got[1]["msssim"] == 1.0 and got[1]["dct"] == 0.0
    assert got[1]["skipped_psnr"] == got[1]["skipped_msssim"] == got[1]["skipped_dct"] == 1.0


def _halves(lo: int, hi: int, sigma: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Flat ``lo`` | flat ``hi`` halves; the distorted frame adds noise to the bright side
    (clipped): float32 is at its worst where one frame is flat and the other is not."""
    a = np.full((200, 256), lo, np.uint8)
    a[:, 128:] = hi
    b = a.copy()
    noise = np.random.default_rng(seed).normal(0, sigma, (200, 118))
    b[:, 138:] = np.clip(hi + noise, 0, 255).astype(np.uint8)
    return a, b


def _extreme_pairs() -> list[tuple[str, np.ndarray, np.ndarray]]:
    t = textured(200, 240, seed=21)
    rng = np.random.default_rng(22)
    blurred = np.round(gaussian_filter(t.astype(np.float64), 1.5)).astype(np.uint8)
    bright = np.full((180, 200), 235, np.uint8)
    patch = bright.copy()
    patch[60:120, 70:130] = 230
    return [
        ("flat Y 16 against flat Y 235", np.full((170, 190), 16, np.uint8),
         np.full((170, 190), 235, np.uint8)),
        ("textured shifted by +100 levels", t, np.clip(t.astype(int) + 100, 0, 255)
         .astype(np.uint8)),
        ("textured shifted by -100 levels", t, np.clip(t.astype(int) - 100, 0, 255)
         .astype(np.uint8)),
        ("inverted", t, 255 - t),
        ("noise sigma 2", t, np.clip(t + rng.normal(0, 2, t.shape), 0, 255).astype(np.uint8)),
        ("noise sigma 30", t, np.clip(t + rng.normal(0, 30, t.shape), 0, 255)
         .astype(np.uint8)),
        ("blur", t, blurred),
        ("flat bright patch", bright, patch),
        ("black | white, noise 10 on white", *_halves(0, 255, 10, 1)),
        ("black | white, noise 60 on white", *_halves(0, 255, 60, 2)),
        ("16 | 235, noise 30", *_halves(16, 235, 30, 3)),
    ]


EXTREMES = _extreme_pairs()


@pytest.mark.parametrize("name,a,b", EXTREMES, ids=[p[0] for p in EXTREMES])
def test_msssim_within_1e7_of_the_float64_definition(name, a, b) -> None:
    assert abs(msssim(a, b) - msssim_definition(a, b)) <= 1e-7


def test_msssim_flat_black_against_flat_white_exactly() -> None:
    # the case: 0.7663138 before (1.0e-4 off); the definition gives 0.7662115
    a, b = np.full((170, 190), 16, np.uint8), np.full((170, 190), 235, np.uint8)
    assert msssim(a, b) == pytest.approx(0.76621148547, abs=1e-8)
    assert msssim_definition(a, b) == pytest.approx(0.76621148547, abs=1e-10)


@pytest.mark.parametrize("name,a,b", PAIRS[::7], ids=[p[0] for p in PAIRS[::7]])
def test_msssim_skipped_pairs_within_1e7_of_the_definition(name, a, b) -> None:
    assert abs(msssim(a, b) - msssim_definition(a, b)) <= 1e-7


@pytest.mark.parametrize("shape", [(176, 192), (181, 203), (24, 16)])
def test_change_map_rows_and_blocks(shape: tuple[int, int]) -> None:
    # rows and 8x8 blocks read as 8-byte words (widths that are multiples of 8) or sample by
    # sample (the others) against the direct definition
    h, w = shape
    a = np.random.default_rng(3).integers(0, 256, shape).astype(np.uint8)
    b = a.copy()
    for i, j in [(0, 0), (h - 1, w - 1), (h // 2, 7), (9, w // 2), (h - 1, 0)]:
        b[i, j] ^= 1
    changes = find_changes(a, b)
    differ = a != b
    assert (changes.rows == differ.any(axis=1)).all()
    hb, wb = h // 8, w // 8
    assert (changes.blocks == differ[:hb * 8, :wb * 8].reshape(hb, 8, wb, 8).any(axis=(1, 3))
            ).all()
    rows = np.flatnonzero(differ.any(axis=1))
    assert [r for a0, a1 in changes.row_bands() for r in range(a0, a1)] == rows.tolist()
