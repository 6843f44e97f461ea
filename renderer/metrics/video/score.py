"""Streaming, parallel scoring of distorted clips against one reference clip."""

from __future__ import annotations

import contextlib
import queue
import sys
import threading
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from threadpoolctl import threadpool_limits

from renderer.core.errors import RendererError, UsageError
from renderer.core.parallel import cpu_count
from renderer.core.progress import Progress
from renderer.io.decode import VideoInfo, clip_bytes, iter_frames, probe
from renderer.metrics.registry import metric_names
from renderer.metrics.video.changes import find_changes
from renderer.metrics.video.dct import video_dct_many
from renderer.metrics.video.msssim import min_size, msssim_counted
from renderer.metrics.video.psnr import PSNR_CAP_DB, mse, psnr_from_mse

METRICS = metric_names("video")
CHANNELS = ("y", "rgb")
_READ_AHEAD = 4  # decoded frames buffered per clip
# A decoded pixel costs as much decoding time as this many bytes of stream (H.264).
_BYTES_PER_PIXEL = 0.013


def _check_complete(path: Path, info: VideoInfo) -> None:
    """A clip whose header promises more frames than can be read is truncated or corrupt."""
    assert info.frames is not None
    expected = info.header_frames
    if expected is not None and info.frames < expected - 1:
        raise RendererError(f"{path}: only {info.frames} frames readable but its header says "
                            f"{info.duration:.2f} s ({expected} frames): truncated or "
                            f"corrupt file")


def decoder_threads(infos: Sequence[VideoInfo], cores: int) -> list[int]:
    """Decoder threads for clips decoded at once on ``cores``: shares of the cores in
    proportion to each clip's estimated decoding cost, at least one thread each.

    H.264 decoding costs a part that grows with the pixels and a part that grows with the
    bits (docs/metrics.md gives the measured split); a clip that dominates gets more than
    one thread, and like clips share the cores evenly.
    """
    costs = []
    for info in infos:
        per_frame = clip_bytes(info.path) / max(1, info.frames or 1)
        costs.append(_BYTES_PER_PIXEL * info.width * info.height + per_frame)
    total = sum(costs) or 1.0
    return [max(1, round(cores * c / total)) for c in costs]


def _reader(path: Path, kind: str, info: VideoInfo, threads: int,
            encode_as: VideoInfo | None, out: queue.Queue[Any], stop: threading.Event) -> None:
    """Decode ``path`` into ``out``; an exception or None marks the end."""
    try:
        for frame in iter_frames(path, kind, info=info, threads=threads, encode_as=encode_as):
            while not stop.is_set():
                try:
                    out.put(frame, timeout=0.1)
                    break
                except queue.Full:
                    continue
            if stop.is_set():
                return
        out.put(None)
    except BaseException as exc:  # noqa: BLE001 - handed to the consumer thread
        out.put(exc)


def _lockstep(paths: Sequence[Path], infos: Sequence[VideoInfo], kind: str,
              encode_as: Sequence[VideoInfo | None], n: int,
              stop: threading.Event) -> Iterator[list[np.ndarray]]:
    """Yield lists of the i-th frame of every clip, for i < n; each clip decoded once, all
    in parallel (one decoder and one reader thread each)."""
    queues: list[queue.Queue[Any]] = [queue.Queue(maxsize=_READ_AHEAD) for _ in paths]
    decoding = decoder_threads(infos, cpu_count())
    threads = [threading.Thread(target=_reader, args=(p, kind, info, k, e, q, stop),
                                daemon=True, name=f"decode {p}")
               for p, info, k, e, q in zip(paths, infos, decoding, encode_as, queues,
                                           strict=True)]
    for t in threads:
        t.start()
    try:
        for index in range(n):
            frames = []
            for path, q in zip(paths, queues, strict=True):
                item = q.get()
                if isinstance(item, BaseException):
                    raise item
                if item is None:
                    raise RendererError(f"{path}: decoding stopped at frame {index} of {n} "
                                        f"(truncated or corrupt file)")
                frames.append(item)
            yield frames
    finally:
        stop.set()
        for q in queues:  # unblock readers waiting on a full queue
            while True:
                try:
                    q.get_nowait()
                except queue.Empty:
                    break
        for t in threads:
            t.join(timeout=10)


def _planes(frame: np.ndarray, channel: str) -> list[np.ndarray]:
    return [frame] if channel == "y" else list(cv2.split(frame))


def _frame_scores(ref: np.ndarray, dists: list[np.ndarray], metrics: Sequence[str],
                  channel: str) -> list[dict[str, float]]:
    """All metrics of one frame index for every distorted clip; rgb = mean over channels.

    Each pair's differing samples are found once (one comparison) and shared: PSNR sums
    only the rows that differ, MS-SSIM filters only the tiles whose windows see a
    difference, Video-DCT transforms only the blocks that differ. The ``skipped_*`` values
    count what was left out (identical input, exactly accounted for).
    """
    # PSNR alone compares nothing first: the comparison costs as much as its sum does
    skipping = "msssim" in metrics or "dct" in metrics
    per_plane: list[list[dict[str, float]]] = [[] for _ in dists]
    dist_planes = [_planes(d, channel) for d in dists]
    for c, rplane in enumerate(_planes(ref, channel)):
        dplanes = [planes[c] for planes in dist_planes]
        changes = [find_changes(rplane, d) if skipping else None for d in dplanes]
        dct_values = None
        if "dct" in metrics:
            dct_values = video_dct_many(rplane, dplanes,
                                        changed=[c.blocks for c in changes if c is not None])
        for k, (dplane, change) in enumerate(zip(dplanes, changes, strict=True)):
            vals: dict[str, float] = {}
            if "psnr" in metrics:
                bands = change.row_bands() if change is not None else None
                vals["mse"] = m = mse(rplane, dplane, rows=bands)
                vals["psnr"] = psnr_from_mse(m)
                if bands is not None:
                    vals["skipped_psnr"] = 1.0 - sum(b - a for a, b in bands) / rplane.shape[0]
            if "msssim" in metrics:
                assert change is not None
                value, computed, total = msssim_counted(rplane, dplane, changed=change.samples)
                vals["msssim"] = value
                vals["skipped_msssim"] = 1.0 - computed / total
            if dct_values is not None and change is not None:
                vals["dct"] = dct_values[k]
                vals["skipped_dct"] = 1.0 - float(change.blocks.mean())
            per_plane[k].append(vals)
    return [{key: float(np.mean([v[key] for v in planes])) for key in planes[0]}
            for planes in per_plane]


def _worker_settings() -> None:
    """OpenCV's IPP switch is per thread: each pool worker turns it off for itself."""
    cv2.ipp.setUseIPP(False)


@contextlib.contextmanager
def _opencv_settings() -> Iterator[None]:
    """One OpenCV thread (the pool runs frames in parallel; OpenCV's own threads would only
    contend with it) and OpenCV's plain code instead of Intel IPP's, whose L2 norm takes a
    square root and squares it back (an 8-bit sum of squares then comes out 1 ulp off)
    and whose separable filter is slower (docs/metrics.md). The thread count is
    process-wide, the IPP switch per thread (the pool's workers set their own, see
    ``_worker_settings``): set for the block, then restored."""
    threads, ipp = cv2.getNumThreads(), cv2.ipp.useIPP()
    cv2.setNumThreads(1)
    cv2.ipp.setUseIPP(False)
    try:
        yield
    finally:
        cv2.setNumThreads(threads)
        cv2.ipp.setUseIPP(ipp)


def _summary(values: list[float]) -> dict[str, Any]:
    return {"mean": float(np.mean(values)), "min": float(np.min(values)),
            "max": float(np.max(values)), "per_frame": [float(v) for v in values]}


def _luma_plan(paths: Sequence[Path], infos: Sequence[VideoInfo],
               channel: str) -> tuple[list[VideoInfo | None], str | None]:
    """Per clip, the YUV clip whose Y its frames are converted to (or None: as stored), and
    the luma used, in words (None for channel rgb).

    Luma is compared like for like: when every clip stores YUV of one range, each one's Y
    plane as stored; when every clip stores RGB, BT.601 luma of each; a YUV clip of the
    other range (full against limited: yuvj420p, gray) is converted to the reference's
    range by FFmpeg's swscale, as ``scale=out_range`` converts it; when RGB clips meet YUV
    clips, the RGB frames are converted to the YUV clips' matrix and range and rounded to
    8 bits by swscale, exactly as our H.264 encoder converts them, so a render scores the
    same against its lossless RGB master as against its own YUV encoding.
    """
    if channel != "y":
        return [None] * len(infos), None
    yuv = [(p, i) for p, i in zip(paths, infos, strict=True) if not i.is_rgb]
    rgb = [p for p, i in zip(paths, infos, strict=True) if i.is_rgb]
    if not yuv:
        return [None] * len(infos), infos[0].luma
    target = yuv[0][1]  # the reference, when it is YUV
    if rgb:
        for p, i in yuv[1:]:
            if i.matrix != target.matrix:
                raise RendererError(f"{p}: stored as {i.yuv_name} YUV but {yuv[0][0]} as "
                                    f"{target.yuv_name}: with RGB clips among them, score "
                                    f"the two kinds separately")
    plan = [target if i.is_rgb or i.full_range != target.full_range else None
            for i in infos]
    kept = sorted({i.yuv_name for _, i in yuv if i.full_range == target.full_range})
    luma = f"Y plane as stored ({', '.join(kept)})"
    other = [p.name for p, i in yuv if i.full_range != target.full_range]
    if other:
        luma += (f"; {'full' if not target.full_range else 'limited'}-range clips "
                 f"({', '.join(other)}) converted to {'full' if target.full_range else 'limited'}"
                 f" range as ffmpeg's scale=out_range does")
    if rgb:
        luma += (f"; RGB clips ({', '.join(p.name for p in rgb)}) converted to "
                 f"{target.yuv_name} Y, rounded to 8 bits as the H.264 encoder does")
    return plan, luma


def _warn_stderr(message: str) -> None:
    print(f"warning: {message}", file=sys.stderr)


def score_clips(reference: Path | str, distorted: Path | str | Sequence[Path | str],
                metrics: Sequence[str] = METRICS, channel: str = "y", truncate: bool = False,
                progress: bool | None = None, workers: int | None = None,
                warn: Callable[[str], None] | None = _warn_stderr) -> dict[str, Any]:
    """Score each distorted clip against ``reference`` frame by frame.

    Clips are video files or folders of ``frame_%05d.png``. All clips are decoded once, in
    lock-step, by one ffmpeg process each; frame metrics run on a pool of ``workers`` threads
    (default: all cores) while decoding goes on. Only a few frames per clip are in memory.

    ``channel="y"``: luma, like for like (see ``_luma_plan``: the stored Y plane of YUV
    clips, BT.601 luma when all clips are RGB, RGB clips converted to the YUV clips' Y
    when both kinds meet); ``"rgb"``: each metric is the mean of its values on R, G and B.

    Returns ``{"reference", "channel", "luma", "metrics", "results": [{"distorted",
    "frames", "metrics": {name: {"mean", "min", "max", "per_frame"}}, "skipped"}]}``; psnr
    also has ``"psnr_of_mean_mse"`` and ``"capped_frames"`` (frames at the 100 dB cap).
    ``"luma"`` says which luma was compared; ``"skipped"`` gives, per metric, the mean
    fraction of its work left out because the input there was identical (PSNR: rows,
    MS-SSIM: filtered positions over all scales, Video-DCT: 8x8 blocks).
    Clips of different sizes, or (unless ``truncate``) of different lengths, are errors.
    """
    dist_list = [distorted] if isinstance(distorted, str | Path) else list(distorted)
    if not dist_list:
        raise UsageError("no distorted clip given")
    metrics = tuple(dict.fromkeys(metrics))
    bad = [m for m in metrics if m not in METRICS]
    if bad or not metrics:
        raise UsageError(f"unknown metric {', '.join(bad) or '(none)'}: choose from "
                         f"{', '.join(METRICS)}")
    if channel not in CHANNELS:
        raise UsageError(f"unknown channel {channel!r}: choose y or rgb")
    ref_path = Path(reference)
    dist_paths = [Path(p) for p in dist_list]
    # Each probe is two short ffmpeg runs; overlapping them saves their start-up latency.
    with ThreadPoolExecutor(max_workers=min(8, len(dist_paths) + 1)) as pool:
        ref_info, *infos = pool.map(lambda p: probe(p, count_frames=True),
                                    [ref_path, *dist_paths])
    warnings: list[str] = []
    for p, info in zip(dist_paths, infos, strict=True):
        if (info.width, info.height) != (ref_info.width, ref_info.height):
            raise RendererError(f"{p}: frame size {info.width}x{info.height} differs from the "
                                f"reference {ref_path} ({ref_info.width}x{ref_info.height})")
    _check_complete(ref_path, ref_info)
    n = ref_info.frames
    for p, info in zip(dist_paths, infos, strict=True):
        _check_complete(p, info)
        if info.frames != ref_info.frames:
            if not truncate:
                raise RendererError(f"{p}: {info.frames} frames but the reference {ref_path} "
                                    f"has {ref_info.frames} (--truncate scores the common "
                                    f"prefix)")
            n = min(n, info.frames)
    if n == 0:
        raise RendererError(f"{ref_path if ref_info.frames == 0 else dist_paths[0]}: "
                            f"the video has no frames")
    for p, info in zip(dist_paths, infos, strict=True):
        # A PNG folder has no rate of its own (the demuxer's default stands in for one).
        if not (p.is_dir() or ref_path.is_dir()) and info.fps and ref_info.fps and \
                abs(info.fps - ref_info.fps) > 1e-3 * ref_info.fps:
            warnings.append(f"{p}: {info.fps:g} fps but the reference {ref_path} has "
                            f"{ref_info.fps:g} fps; scored frame by frame, as if the rates "
                            f"were equal")
    if truncate and any(info.frames != ref_info.frames for info in infos):
        counts = ", ".join(f"{p}: {i.frames}" for p, i in zip(dist_paths, infos, strict=True))
        warnings.append(f"frame counts differ ({ref_path}: {ref_info.frames}, {counts}); "
                        f"scoring the first {n} frames")
    if "msssim" in metrics and min(ref_info.width, ref_info.height) < min_size():
        raise RendererError(f"{ref_path}: MS-SSIM (5 scales, 11x11 window) needs frames of at "
                            f"least {min_size()}x{min_size()} px, got "
                            f"{ref_info.width}x{ref_info.height}")
    if "dct" in metrics and min(ref_info.width, ref_info.height) < 8:
        raise RendererError(f"{ref_path}: Video-DCT needs frames of at least 8x8 px")
    if warn is not None:
        for w in warnings:
            warn(w)

    kind = "y" if channel == "y" else "rgb"
    all_infos = [ref_info, *infos]
    encode_as, luma = _luma_plan([ref_path, *dist_paths], all_infos, channel)
    workers = max(1, workers or cpu_count())
    per_frame: list[list[dict[str, float]]] = [[] for _ in dist_paths]
    stop = threading.Event()
    label = "score-clips" if len(dist_paths) == 1 else f"score-clips ({len(dist_paths)} clips)"
    # Frames are scored in parallel by the pool; OpenBLAS's own threads would only contend
    # with it.
    with threadpool_limits(limits=1, user_api="blas"), _opencv_settings(), \
            ThreadPoolExecutor(workers, initializer=_worker_settings) as pool, \
            Progress(n, label, enabled=progress) as bar:
        pending: deque[Future[list[dict[str, float]]]] = deque()

        def record(scores: list[dict[str, float]]) -> None:
            for k, vals in enumerate(scores):
                per_frame[k].append(vals)
            bar.update()

        def collect(keep: int) -> None:
            """Take finished work in order until at most ``keep`` frames are in flight
            (bounded work in flight keeps memory flat whatever the clip length)."""
            while pending and (len(pending) > keep or pending[0].done()):
                record(pending.popleft().result())

        # PSNR alone costs a fraction of a millisecond per frame, less than handing the frame
        # to a worker thread and its result back: it runs here, between the decoders' frames
        inline = set(metrics) <= {"psnr"}
        try:
            for frames in _lockstep([ref_path, *dist_paths], all_infos, kind, encode_as, n,
                                    stop):
                if inline:  # IPP is off in this thread too (_opencv_settings)
                    record(_frame_scores(frames[0], frames[1:], metrics, channel))
                    continue
                pending.append(pool.submit(_frame_scores, frames[0], frames[1:], metrics,
                                           channel))
                collect(keep=2 * workers - 1)
            collect(keep=0)
        except BaseException:
            stop.set()
            for f in pending:
                f.cancel()
            raise

    results = []
    for path, frames in zip(dist_paths, per_frame, strict=True):
        scores: dict[str, Any] = {}
        if "psnr" in metrics:
            values = [f["psnr"] for f in frames]
            scores["psnr"] = _summary(values)
            scores["psnr"]["psnr_of_mean_mse"] = psnr_from_mse(
                float(np.mean([f["mse"] for f in frames])))
            scores["psnr"]["capped_frames"] = sum(1 for v in values if v >= PSNR_CAP_DB)
        for name in ("msssim", "dct"):
            if name in metrics:
                scores[name] = _summary([f[name] for f in frames])
        skipped = {name: float(np.mean([f[f"skipped_{name}"] for f in frames]))
                   for name in metrics if f"skipped_{name}" in frames[0]}
        results.append({"distorted": str(path), "frames": len(frames), "metrics": scores,
                        "skipped": skipped})
    out: dict[str, Any] = {"reference": str(ref_path), "channel": channel, "luma": luma,
                           "metrics": list(metrics), "results": results}
    if warnings:
        out["warnings"] = warnings
    return out
