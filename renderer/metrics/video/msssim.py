"""Multi-scale structural similarity (MS-SSIM) of two luma frames.

Z. Wang, E. P. Simoncelli and A. C. Bovik, "Multi-scale structural similarity for image
quality assessment", Proc. 37th Asilomar Conference on Signals, Systems and Computers, 2003,
following the authors' reference code ``msssim.m`` / ``ssim_index_new.m``.

At scale j = 1..M, with a Gaussian window w (11x11, sigma 1.5, sum 1) applied in 'valid' mode
(no padding):

    mu_x = w * x,  sigma_x^2 = w * x^2 - mu_x^2,  sigma_xy = w * (x y) - mu_x mu_y
    cs_j = mean( (2 sigma_xy + C2) / (sigma_x^2 + sigma_y^2 + C2) )
    l    = (2 mu_x mu_y + C1) / (mu_x^2 + mu_y^2 + C1)
    ssim_M = mean( l * (2 sigma_xy + C2) / (sigma_x^2 + sigma_y^2 + C2) )

C1 = (0.01 L)^2, C2 = (0.03 L)^2, L = 255. Between scales both images are low-passed with a
2x2 average and every second sample is kept (``imfilter(img, ones(2)/4, 'symmetric', 'same')``
then ``img(1:2:end, 1:2:end)``; an odd last row/column is averaged with itself). Then

    MS-SSIM = prod_{j<M} max(cs_j, 0)^beta_j * max(ssim_M, 0)^beta_M

with beta = (0.0448, 0.2856, 0.3001, 0.2363, 0.1333). The clamp at 0 is ours: msssim.m would
return a complex number for a negative mean (anti-correlated images); 0 is the natural floor.

Implementation: the separable Gaussian is OpenCV's ``sepFilter2D`` (SIMD, float32), run on
strips of 128 output rows (consecutive strips with the same tiles and centres filtered
together) and cropped to the 'valid' region: the border OpenCV pads is exactly the part
cropped away. The formulas are evaluated on u = x + y and v = x - y
(exact algebraic rewrite, see ``_scale_terms``), which needs four filtered maps instead of
five. Only windows that see a changed sample are filtered; every other position is 1
exactly, and skipping is bit for bit the full computation (``skip=False``). u and v are
centred on local integer means so that float32 does not cancel large means: within 1e-7
of a float64 implementation of the definition on extreme pairs (tests; docs/metrics.md).
"""

from __future__ import annotations

import threading

import cv2
import numpy as np

from renderer.metrics.video.changes import rows_changed

WEIGHTS = (0.0448, 0.2856, 0.3001, 0.2363, 0.1333)
WINDOW = 11
SIGMA = 1.5
K1, K2, L = 0.01, 0.03, 255.0
# Input types OpenCV's arithmetic takes as they are (8-bit frames are exact in float32 too).
_OPENCV_INPUTS = {np.dtype(np.uint8), np.dtype(np.float32), np.dtype(np.float64)}
_STRIP = 128  # output rows per strip: half the strips and halo rows of 64 (~15 % less CPU)
_MERGED = 2 * _STRIP  # output rows at most in strips filtered together (see _scale_terms)
_TILE = 64  # output columns per tile: skipping's unit, a multiple of the SIMD width
_U_NEAR = 16.0  # a strip's u centre closer than this to the pair's mean is not applied
_V_STEP = 8.0  # v centres are multiples of this: tiles with small changes share the centre 0


def gaussian_1d(size: int = WINDOW, sigma: float = SIGMA) -> np.ndarray:
    """Normalised 1-D Gaussian; its outer product with itself is MATLAB's
    ``fspecial('gaussian', size, sigma)``."""
    x = np.arange(size, dtype=np.float64) - (size - 1) / 2
    g = np.exp(-(x * x) / (2 * sigma * sigma))
    return g / g.sum()


def min_size(scales: int = len(WEIGHTS), window: int = WINDOW) -> int:
    """Smallest frame side for which every scale still holds one 'valid' window.

    Scale sizes are n, ceil(n/2), ceil(n/4)...; for 5 scales and an 11-tap window: 161.
    """
    n = window
    for _ in range(scales - 1):
        n = 2 * n - 1
    return n


def downsample(x: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """2x2 average then keep every second sample, as msssim.m (odd edges averaged with
    themselves, i.e. MATLAB's 'symmetric' padding). float32 in and out (into ``out`` if
    given)."""
    h, w = x.shape
    if h % 2 or w % 2:
        x = cv2.copyMakeBorder(x, 0, h % 2, 0, w % 2, cv2.BORDER_REPLICATE)
    # INTER_AREA with an integer factor is the plain block mean.
    return cv2.resize(x, ((w + 1) // 2, (h + 1) // 2), dst=out, interpolation=cv2.INTER_AREA)


_scratch = threading.local()


def _scale_maps(shape: tuple[int, int], scales: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """This thread's float32 u and v maps for every scale of ``shape``, kept for the next
    frame (see ``_work``)."""
    key = (shape, scales)
    if getattr(_scratch, "key", None) != key:
        maps = []
        h, w = shape
        for _ in range(scales):
            maps.append((np.empty((h, w), np.float32), np.empty((h, w), np.float32)))
            h, w = (h + 1) // 2, (w + 1) // 2
        _scratch.key, _scratch.maps = key, maps
    return _scratch.maps


def _mask(shape: tuple[int, int]) -> np.ndarray:
    """This thread's zeroed uint8 map of ``shape`` (one per shape, kept)."""
    masks = getattr(_scratch, "masks", None)
    if masks is None:
        masks = _scratch.masks = {}
    if shape not in masks:
        masks[shape] = np.zeros(shape, np.uint8)
    mask = masks[shape]
    mask.fill(0)
    return mask


def _work(count: int, rows: int, width: int, dtype: type) -> list[np.ndarray]:
    """``count`` contiguous (rows, width) work maps of this thread, carved from buffers kept
    from span to span and frame to frame. Fresh multi-megabyte maps cost more than it seems:
    glibc hands large blocks freed by worker threads back to the kernel, and touching them
    again page-faults on every page (docs/metrics.md gives the measured cost)."""
    key = np.dtype(dtype).char
    buffers = getattr(_scratch, "buffers", None)
    if buffers is None:
        buffers = _scratch.buffers = {}
    flat = buffers.get(key)
    size = rows * width
    if flat is None or flat.shape[1] < size:
        flat = buffers[key] = np.empty((8, max(size, 1 << 16)), dtype)
    return [flat[i, :size].reshape(rows, width) for i in range(count)]


def _needed_tiles(counts: np.ndarray, wo: int, k: int) -> np.ndarray:
    """Which tiles of _TILE output columns see a changed sample, from the changed samples
    per input column: output column p's window reads input columns p .. p + k - 1, so tile
    t reads [t T, (t + 1) T + k - 1)."""
    tiles = -(-wo // _TILE)
    hit = np.zeros(tiles * _TILE + _TILE, bool)
    hit[:len(counts)] = counts > 0
    own = hit[:tiles * _TILE].reshape(tiles, _TILE).any(axis=1)
    halo = hit[_TILE:tiles * _TILE + _TILE].reshape(tiles, _TILE)[:, :k - 1].any(axis=1)
    return own | halo


def _runs(tiles: np.ndarray, centres: np.ndarray, wo: int) -> list[tuple[int, int, float]]:
    """Output column runs [a, b) of consecutive ``tiles`` sharing a v centre, with it."""
    runs = []
    t, count = 0, len(tiles)
    while t < count:
        if not tiles[t]:
            t += 1
            continue
        e = t + 1
        while e < count and tiles[e] and centres[e] == centres[t]:
            e += 1
        runs.append((t * _TILE, min(e * _TILE, wo), float(centres[t])))
        t = e
    return runs


def _centres(u: np.ndarray, v: np.ndarray, changed: np.ndarray, counts: np.ndarray,
             wo: int) -> tuple[float, np.ndarray]:
    """Centres of a strip, read from its middle row (where it holds a change; else from
    all its rows): for u, its mean over the changed samples, applied only when at least
    _U_NEAR from the pair's mean that u is already centred on; for v, per tile of _TILE
    output columns, its mean there, a multiple of _V_STEP (v is 0 where nothing changed,
    so a sparse change keeps the centre 0 for its unchanged neighbours). Integers keep the
    shifts exact; a centre only needs to be near the local level, not precise."""
    tiles = -(-wo // _TILE)
    total = counts.sum()
    if not total:
        return 0.0, np.zeros(tiles)
    mid = len(u) // 2
    weights = changed[mid] / 255.0
    if weights.any():
        centre_u = float(np.dot(u[mid], weights) / weights.sum())
    else:
        columns = cv2.reduce(u, 0, cv2.REDUCE_AVG)[0].astype(np.float64)
        centre_u = float(np.dot(columns, counts) / total)
    centre_u = float(np.rint(centre_u)) if abs(centre_u) >= _U_NEAR else 0.0
    row = v[mid, :tiles * _TILE] if weights.any() else cv2.reduce(v, 0, cv2.REDUCE_AVG)[0]
    row = np.concatenate([row[:wo], np.zeros(tiles * _TILE - min(wo, len(row)))])
    widths = np.full(tiles, float(_TILE))
    widths[-1] = wo - (tiles - 1) * _TILE
    means = row.reshape(tiles, _TILE).sum(axis=1, dtype=np.float64) / widths
    return centre_u, np.rint(means / _V_STEP) * _V_STEP


def _scale_terms(u: np.ndarray, v: np.ndarray, g: np.ndarray, c1: float, c2: float,
                 last: bool, changed: np.ndarray, rows_changed: np.ndarray, offset: float,
                 skip: bool) -> tuple[float, int, int]:
    """Sum of the cs map (ssim map at the last scale), its size and how many of its
    positions were filtered, from u = x + y and
    v = x - y. ``changed`` is uint8, 255 where v != 0, ``rows_changed`` its rows that hold
    a change; with ``skip`` only windows that see a changed sample are filtered (u and v
    are read only within 10 rows of a change), otherwise every position is (the full
    computation).

    With sigma_u^2 = sigma_x^2 + sigma_y^2 + 2 sigma_xy and sigma_v^2 = sigma_x^2 +
    sigma_y^2 - 2 sigma_xy, the cs term is exactly
    (sigma_u^2 - sigma_v^2 + 2 C2) / (sigma_u^2 + sigma_v^2 + 2 C2), and with
    mu_u = mu_x + mu_y, mu_v = mu_x - mu_y the luminance term is
    (mu_u^2 - mu_v^2 + 2 C1) / (mu_u^2 + mu_v^2 + 2 C1).

    A window that sees only v = 0 has sigma_v = mu_v = 0 and gives cs = l = 1 exactly, in
    the definition and in this arithmetic (numerator and denominator are the same
    expression), so such positions are counted, not computed. Each strip of _STRIP output
    rows filters the rows whose windows see a changed row, plus the k - 1 below them;
    within those, tiles of _TILE output columns that see a change are filtered in runs,
    each with its k - 1 columns of halo (OpenCV's padded border falls entirely in the
    part cropped away).

    Precision: u arrives centred on the pair's mean (``offset`` adds it back for the
    luminance term); a strip whose changed samples lie far from it is centred again on
    them, and v per tile on its mean there (``_centres``), so that w*u^2 - mu_u^2 and
    sigma_u^2 - sigma_v^2 do not cancel large means in float32 where it matters: where a
    window sees no change the term is 1 whatever the error. (v = 0 elsewhere, so a tile
    without changes is centred on 0 and stays exact.) Centres are integers, so the shifts
    are exact (the samples at every scale are multiples of 4^-j). The centres come from
    the data, not from what is skipped, and runs start on tile boundaries (multiples of
    the filters' SIMD width), so a position gets the same arithmetic whatever is skipped
    around it: skipping is bit for bit the full computation. Filtering -u^2 lets
    ``accumulateSquare`` form -sigma_u^2 in place.
    """
    k = len(g)
    r = k // 2
    h, w = u.shape
    ho, wo = h - k + 1, w - k + 1
    total = 0.0
    filtered = 0
    dtype = u.dtype.type
    two_c2 = 2.0 * c2
    # output rows whose window sees a changed row
    seen = np.concatenate(([0], np.cumsum(rows_changed, dtype=np.int64)))
    needed_rows = seen[k:k + ho] - seen[:ho] > 0
    plan: list[tuple[int, int, float, list[tuple[int, int, float]], object]] = []
    for s0 in range(0, ho, _STRIP):
        n_strip = min(_STRIP, ho - s0)
        hit = np.flatnonzero(needed_rows[s0:s0 + n_strip])
        a0, a1 = (s0 + int(hit[0]), s0 + int(hit[-1]) + 1) if hit.size else (s0, s0)
        # the rows that see a change, with centres from their data; in the full
        # computation also the others, whose windows see v = 0 only: centred on 0
        parts = [(a0, a1, True)] if a1 > a0 else []
        if not skip:
            parts += [(p0, p1, False) for p0, p1 in ((s0, a0), (a1, s0 + n_strip)) if p1 > p0]
        for r0, r1, data in parts:
            m = r1 - r0 + k - 1
            if data:
                counts = cv2.reduce(changed[r0:r0 + m], 0, cv2.REDUCE_SUM,
                                    dtype=cv2.CV_32F)[0] / 255.0
                tiles = _needed_tiles(counts, wo, k)
                off_u, centres_v = _centres(u[r0:r0 + m], v[r0:r0 + m], changed[r0:r0 + m],
                                            counts, wo)
                spans = _runs(tiles, centres_v, wo)
                if not skip:  # tiles that see no change have v = 0: centred on 0, exact
                    spans += _runs(~tiles, np.zeros_like(centres_v), wo)
                # (+ 0.0: a centre of -0.0 is 0.0)
                key: object = (off_u, tiles.tobytes(), (centres_v + 0.0).tobytes())
            else:
                off_u, spans, key = 0.0, [(0, wo, 0.0)], None
            last_part = plan[-1] if plan else None
            if (key is not None and last_part is not None and last_part[4] == key
                    and last_part[1] == r0 and r1 - last_part[0] <= _MERGED):
                # the strip before ends here and has the same tiles and centres: filtered
                # with it, one halo fewer (each position's arithmetic is the same; the
                # plan comes from the data, so it is the same with skipping or without)
                plan[-1] = (last_part[0], r1, off_u, last_part[3], key)
            else:
                plan.append((r0, r1, off_u, spans, key))
    for r0, r1, off_u, spans, _ in plan:
        n = r1 - r0
        m = n + k - 1
        for a, b, off_v in spans:
            width = b - a + k - 1
            uc, vc, sq, f_u, f_v, f_nu, f_nv, ratio = _work(8, m, width, dtype)
            if off_u:
                cv2.subtract(u[r0:r0 + m, a:a + width], off_u, dst=uc)
            else:  # near the pair's mean already: one pass fewer
                uc = u[r0:r0 + m, a:a + width]
            if off_v:
                cv2.subtract(v[r0:r0 + m, a:a + width], off_v, dst=vc)
            else:  # the usual case: nothing to centre, one pass fewer
                vc = v[r0:r0 + m, a:a + width]
            cv2.sepFilter2D(uc, -1, g, g, dst=f_u)
            cv2.sepFilter2D(vc, -1, g, g, dst=f_v)
            cv2.multiply(uc, uc, dst=sq, scale=-1.0)
            cv2.sepFilter2D(sq, -1, g, g, dst=f_nu)
            cv2.multiply(vc, vc, dst=sq, scale=-1.0)
            cv2.sepFilter2D(sq, -1, g, g, dst=f_nv)
            mu, mv, neg_var_u, neg_var_v = (x[r:r + n] for x in (f_u, f_v, f_nu, f_nv))
            num, den = ratio[:n], sq[:n]
            cv2.accumulateSquare(mu, neg_var_u)
            cv2.accumulateSquare(mv, neg_var_v)
            # cs itself, not its excess -2 sigma_v^2 / den over 1: rounding cs to float32
            # absorbs sigma_v^2's own float32 error where the window is flat (flat Y 16
            # against flat 235: 2e-9 from the definition, the excess 1.4e-8)
            cv2.addWeighted(neg_var_u, -1.0, neg_var_v, 1.0, two_c2, dst=num)
            cv2.addWeighted(neg_var_u, -1.0, neg_var_v, -1.0, two_c2, dst=den)
            cv2.divide(num, den, dst=num)
            if last:
                # luminance from the true means mu_u + c_u and mu_v + c_v
                # (numpy, not cv2.add: OpenCV would read a 1x1 map as a scalar)
                mu_t, mv_t = mu + dtype(off_u + offset), mv + dtype(off_v)
                mu_sq, mv_sq = cv2.multiply(mu_t, mu_t), cv2.multiply(mv_t, mv_t)
                lum = cv2.divide(cv2.addWeighted(mu_sq, 1.0, mv_sq, -1.0, 2.0 * c1),
                                 cv2.addWeighted(mu_sq, 1.0, mv_sq, 1.0, 2.0 * c1))
                cv2.multiply(num, lum, dst=num)
            # the excess over 1: near 0 where little changed, so its rounding is tiny too
            total += cv2.sumElems(num[:, r:r + b - a])[0] - n * (b - a)
            filtered += n * (b - a)
    # every position not computed is exactly 1
    return total + ho * wo, ho * wo, filtered


def msssim(reference: np.ndarray, distorted: np.ndarray, *, weights=WEIGHTS,
           window: int = WINDOW, sigma: float = SIGMA, k1: float = K1, k2: float = K2,
           peak: float = L, skip: bool = True, changed: np.ndarray | None = None) -> float:
    """MS-SSIM of two (H, W) frames (uint8 or float32), in [0, 1]; 1 for identical frames.

    ``skip=False`` filters every position instead of only the windows that see a changed
    sample; the result is the same (tested bit for bit), it only takes longer.
    ``changed``: ``cv2.compare(reference, distorted, cv2.CMP_NE)`` if the caller has it.
    Raises ValueError when the short side is below ``min_size()`` (161 px by default).
    """
    return msssim_counted(reference, distorted, weights=weights, window=window, sigma=sigma,
                          k1=k1, k2=k2, peak=peak, skip=skip, changed=changed)[0]


def msssim_counted(reference: np.ndarray, distorted: np.ndarray, *, weights=WEIGHTS,
                   window: int = WINDOW, sigma: float = SIGMA, k1: float = K1,
                   k2: float = K2, peak: float = L, skip: bool = True,
                   changed: np.ndarray | None = None) -> tuple[float, int, int]:
    """``msssim`` and how many of the maps' positions, over all scales, were filtered and
    how many there are (the rest were skipped: exactly 1)."""
    if reference.shape != distorted.shape or reference.ndim != 2:
        raise ValueError(f"frames must be equal 2-D shapes, got {reference.shape} and "
                         f"{distorted.shape}")
    need = min_size(len(weights), window)
    if min(reference.shape) < need:
        raise ValueError(f"MS-SSIM with {len(weights)} scales and a {window}x{window} window "
                         f"needs frames of at least {need}x{need} px, got "
                         f"{reference.shape[1]}x{reference.shape[0]}")
    if reference.dtype != distorted.dtype or reference.dtype not in _OPENCV_INPUTS:
        reference, distorted = (np.asarray(a, np.float32) for a in (reference, distorted))
    reference, distorted = np.ascontiguousarray(reference), np.ascontiguousarray(distorted)
    total_positions = 0
    h, w = reference.shape
    for _ in weights:
        total_positions += (h - window + 1) * (w - window + 1)
        h, w = (h + 1) // 2, (w + 1) // 2
    if changed is None:
        changed = cv2.compare(reference, distorted, cv2.CMP_NE)
    if skip and not cv2.countNonZero(changed):
        return 1.0, 0, total_positions  # identical: every window at every scale sees v = 0
    taps = gaussian_1d(window, sigma).astype(np.float32)
    c1, c2 = (k1 * peak) ** 2, (k2 * peak) ** 2
    maps = _scale_maps(reference.shape, len(weights))
    rows = rows_changed(changed)
    # Rows that no window of any scale can see from a change are never read: u and v are
    # made only for a band of rows around the changes, wide enough at every scale and
    # starting on a row every scale's 2x2 averaging starts on, so each sample in it is
    # the one the whole frame would give.
    band = (0, reference.shape[0])
    if skip:
        hit = np.flatnonzero(rows)
        align, margin = 1 << len(weights), (window + 5) << (len(weights) - 1)
        band = (max(0, (int(hit[0]) - margin) // align * align),
                min(reference.shape[0], -(-(int(hit[-1]) + 1 + margin) // align) * align))
    b0, b1 = band
    u, v = maps[0]
    # u is centred on the pair's mean (an integer: exact), which its downsampled maps keep;
    # strips whose changed samples lie far from it are centred again (``_centres``)
    # (from every 8th row: a centre needs to be near the level, not precise)
    offset = float(np.rint(0.5 * (cv2.mean(reference[::8])[0] + cv2.mean(distorted[::8])[0])))
    cv2.addWeighted(reference[b0:b1], 1.0, distorted[b0:b1], 1.0, -2.0 * offset,
                    dst=u[b0:b1], dtype=cv2.CV_32F)
    cv2.subtract(reference[b0:b1], distorted[b0:b1], dst=v[b0:b1], dtype=cv2.CV_32F)
    result = 1.0
    computed = 0
    for j, beta in enumerate(weights):
        last = j == len(weights) - 1
        total, count, filtered = _scale_terms(u, v, taps, c1, c2, last, changed, rows,
                                              2.0 * offset, skip)
        computed += filtered
        result *= max(total / count, 0.0) ** beta
        if last:
            break
        nb0, nb1 = b0 // 2, (b1 + 1) // 2
        (u_next, v_next), (b0, b1) = maps[j + 1], (nb0, nb1)
        downsample(u[2 * b0:min(2 * b1, len(u))], u_next[b0:b1])
        downsample(v[2 * b0:min(2 * b1, len(v))], v_next[b0:b1])
        u, v = u_next, v_next
        changed = _mask(v.shape)
        cv2.compare(v[b0:b1], 0.0, cv2.CMP_NE, dst=changed[b0:b1])
        rows = rows_changed(changed)
        if skip and not rows.any():
            break  # this scale and the coarser ones are 1 exactly
    return float(result), computed, total_positions
