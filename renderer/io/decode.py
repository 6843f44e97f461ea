"""Clip -> frames: ``probe`` and ``iter_frames``, decoded in this process by FFmpeg's own
libraries through PyAV.

In-process decoding hands each decoded plane to numpy where the decoder wrote it: no pipe,
no copy into a pipe and out of it, and no filter copying the plane out first (an ffmpeg
process writing raw frames to a pipe cost more CPU per frame: docs/metrics.md). The
decoding releases the GIL, so clips decode in parallel threads.

``kind="y"`` yields luma. For YUV clips it is the Y plane exactly as stored (uint8): no
range or matrix conversion (tested bit for bit against ffmpeg's raw output), unless
``encode_as`` asks for another range: then FFmpeg's swscale converts the frame to that
range, as ffmpeg's ``scale=out_range=...`` filter does (tested bit for bit against it).
For RGB clips (libx264rgb, FFV1 RGB, PNG) it is ``0.299 R + 0.587 G + 0.114 B`` (ITU-R
BT.601 luma weights) as float32 without rounding, unless ``encode_as`` asks for the Y an
encoder would store: then the frame goes through swscale to 8-bit YUV with that matrix and
range, as our H.264 encoder converts (tested bit for bit against it), and its Y plane is
yielded. A gray clip whose range is not tagged is full range, as swscale takes it.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import av
import numpy as np

from renderer.core.errors import RendererError
from renderer.core.parallel import cpu_count
from renderer.io.ffmpeg import PNG_PATTERN, PNG_RE

# BT.601 luma weights (ITU-R BT.601-7, section 2.5.1) for clips stored as RGB.
BT601_WEIGHTS = (0.299, 0.587, 0.114)

# 8-bit formats whose first plane is the stored Y.
_YUV8_FMTS = {"yuv420p", "yuvj420p", "nv12", "nv21", "yuv422p", "yuvj422p", "yuv440p",
              "yuvj440p", "yuv444p", "yuvj444p", "yuv411p", "yuv410p", "gray"}
# Formats that store R, G, B (any order or packing); decoded to rgb24 losslessly.
_RGB_FMTS = {"rgb24", "bgr24", "rgba", "bgra", "argb", "abgr", "rgb0", "bgr0", "0rgb", "0bgr",
             "gbrp", "gbrap", "pal8", "rgb48be", "rgb48le", "rgba64be", "rgba64le", "gbrp16le",
             "gbrp10le", "gbrp12le", "ya8", "monob", "monow"}
# FFmpeg's matrix and range names (AVColorSpace, AVColorRange) as swscale takes them.
_MATRICES = {1: "ITU709", 5: "ITU601", 6: "ITU601", 7: "SMPTE240M", 9: "BT2020"}
_RANGES = {1: "MPEG", 2: "JPEG"}


def clip_bytes(path: Path) -> int:
    """Size of a clip on disk: the file, or every frame of a PNG folder."""
    if path.is_dir():
        return sum(f.stat().st_size for f in path.glob("*.png"))
    return path.stat().st_size


@dataclass(frozen=True)
class VideoInfo:
    path: Path
    width: int
    height: int
    frames: int | None  # None unless counted (probe(..., count_frames=True))
    fps: float | None
    pix_fmt: str
    codec: str
    duration: float | None = None  # seconds, as the container header says
    matrix: str = "ITU601"  # YUV matrix as swscale names it (untagged: FFmpeg's BT.601)
    full_range: bool = False  # YUV range: full (JPEG) or limited (MPEG, 16-235)

    @property
    def header_frames(self) -> int | None:
        """Frame count implied by the header's duration and rate, if both are known."""
        if self.duration is None or not self.fps:
            return None
        return round(self.duration * self.fps)

    @property
    def is_rgb(self) -> bool:
        return self.pix_fmt in _RGB_FMTS or self.pix_fmt.startswith(("gbr", "rgb", "bgr"))

    @property
    def luma(self) -> str:
        """What ``kind="y"`` yields for this clip, in words."""
        if self.is_rgb:
            return "BT.601 luma 0.299 R + 0.587 G + 0.114 B of the stored RGB (float)"
        return f"Y plane as stored ({self.yuv_name})"

    @property
    def yuv_name(self) -> str:
        matrix = {"ITU709": "BT.709", "ITU601": "BT.601", "SMPTE240M": "SMPTE 240M",
                  "BT2020": "BT.2020"}[self.matrix]
        return f"{matrix} {'full' if self.full_range else 'limited'} range"


def _png_frames(folder: Path) -> int:
    numbers = sorted(int(m.group(1)) for name in os.listdir(folder)
                     if (m := PNG_RE.match(name)))
    if not numbers:
        raise RendererError(f"{folder}: no frame_00000.png... frames in this folder")
    for expected, got in enumerate(numbers):
        if got != expected:
            raise RendererError(f"{folder}: frame {PNG_PATTERN % expected} is missing")
    return len(numbers)


def _open(path: Path) -> av.container.InputContainer:
    try:
        if path.is_dir():
            return av.open(str(path / PNG_PATTERN), format="image2",
                           options={"framerate": "30", "start_number": "0"})
        return av.open(str(path))
    except av.FFmpegError as exc:
        raise RendererError(f"{path}: not a readable video ({_reason(exc)})") from None


def _reason(exc: BaseException) -> str:
    return getattr(exc, "strerror", None) or str(exc) or type(exc).__name__


def _check_input(path: Path) -> None:
    if not path.exists():
        raise RendererError(f"{path}: no such file or folder")
    if path.is_file() and not os.access(path, os.R_OK):
        raise RendererError(f"{path}: file is not readable")
    if path.is_file() and path.stat().st_size == 0:
        raise RendererError(f"{path}: empty file")


def probe(path: Path | str, *, count_frames: bool = False) -> VideoInfo:
    """Size, pixel format, rate, YUV matrix and range and optionally frame count of the
    first video stream.

    ``path`` is a video file or a folder of ``frame_%05d.png``. Counting reads every packet
    of the stream but decodes nothing.
    """
    path = Path(path)
    _check_input(path)
    png_count = _png_frames(path) if path.is_dir() else None
    with _open(path) as container:
        if not container.streams.video:
            raise RendererError(f"{path}: not a readable video (no video stream)")
        stream = container.streams.video[0]
        ctx = stream.codec_context
        pix_fmt = ctx.pix_fmt or ""
        if ctx.width <= 0 or ctx.height <= 0 or not pix_fmt:
            raise RendererError(f"{path}: cannot read the video size or pixel format")
        rate = stream.average_rate or stream.guessed_rate
        fps = float(rate) if rate else None
        frames = png_count
        if count_frames and frames is None:
            try:
                frames = sum(1 for packet in container.demux(stream) if packet.size)
            except av.FFmpegError as exc:
                raise RendererError(f"{path}: cannot read the video stream "
                                    f"({_reason(exc)})") from None
        duration = None
        if png_count is None and container.duration is not None:
            duration = container.duration / av.time_base
        tagged = _RANGES.get(int(ctx.color_range))
        full = tagged == "JPEG" or pix_fmt.startswith("yuvj") or (
            pix_fmt == "gray" and tagged is None)
        return VideoInfo(path, ctx.width, ctx.height, frames, fps, pix_fmt, ctx.codec.name,
                         duration, _MATRICES.get(int(ctx.colorspace), "ITU601"), full)


def playable(path: Path | str) -> VideoInfo:
    """``probe`` with the packets counted and the first frame decoded: a clip a player can
    start and play to its end, with its duration.

    A file that opens but holds no decodable frame (a mislabelled file), or fewer packets
    than its header announces (a truncated copy), fails here rather than in an observer's
    browser. The duration is the header's, or, without one, the packets counted at the
    stream's rate; a clip without either fails. Nothing but the first frame is decoded.
    """
    path = Path(path)
    info = probe(path, count_frames=True)
    expected = info.header_frames
    if expected is not None and info.frames is not None and info.frames < expected - 1:
        raise RendererError(f"{path}: not a playable video (truncated: {info.frames} of "
                            f"the {expected} frames its header announces)")
    if info.duration is None or info.duration <= 0:
        if not info.frames or not info.fps:
            raise RendererError(f"{path}: cannot tell the video's duration")
        info = VideoInfo(**{**info.__dict__, "duration": info.frames / info.fps})
    with _open(path) as container:
        stream = container.streams.video[0]
        try:
            frame = next(container.decode(stream), None)
        except av.FFmpegError as exc:
            raise RendererError(f"{path}: not a playable video ({_reason(exc)})") from None
    if frame is None:
        raise RendererError(f"{path}: not a playable video (no frame decodes)")
    return info


def iter_frames(path: Path | str, kind: str = "y", *, info: VideoInfo | None = None,
                threads: int | None = None,
                encode_as: VideoInfo | None = None) -> Iterator[np.ndarray]:
    """Yield the frames of a clip one at a time, each its own array (the decoder reuses a
    frame's memory only once every array referring to it is gone).

    ``kind="y"``: (H, W) luma — uint8 Y plane as stored for YUV clips, float32 BT.601 luma
    for RGB clips, or with ``encode_as`` (a YUV clip's info) the uint8 Y that clip's matrix
    and range give, rounded as the encoder rounds (for a YUV clip: its own Y converted to
    ``encode_as``'s range). ``kind="rgb"``: (H, W, 3) uint8 (YUV clips
    are converted with the matrix and range they are tagged with). Decoding errors,
    including corruption, raise RendererError naming the file and the frame where decoding
    broke. ``threads``: the decoder's threads, by default one per core.
    """
    if kind not in ("y", "rgb"):
        raise ValueError(f"kind must be 'y' or 'rgb', got {kind!r}")
    path = Path(path)
    info = info or probe(path)
    w, h = info.width, info.height
    stored_y = kind == "y" and not info.is_rgb and encode_as is None
    if kind == "y" and not info.is_rgb and info.pix_fmt not in _YUV8_FMTS:
        raise RendererError(f"{path}: pixel format {info.pix_fmt} is not supported for "
                            f"luma scoring (8-bit YUV or RGB only)")
    _check_input(path)
    index = 0
    with _open(path) as container:
        stream = container.streams.video[0]
        ctx = stream.codec_context
        ctx.thread_type = "AUTO"
        ctx.thread_count = threads or cpu_count()
        # Every error the decoder detects fails the decoding, rather than being concealed
        # (with frame threads the h264 decoder may otherwise hide a damaged slice).
        ctx.options = {"err_detect": "explode"}
        try:
            for frame in container.decode(stream):
                if (frame.width, frame.height) != (w, h):
                    raise RendererError(_size_change(path, index, frame, w, h))
                if stored_y:
                    plane = frame.planes[0]
                    yield np.frombuffer(plane, np.uint8).reshape(h, plane.line_size)[:, :w]
                elif kind == "y" and encode_as is not None:
                    # A YUV clip keeps its own matrix (only its range changes); the
                    # source range is the one probe reports, as swscale would take it.
                    yuv = frame.reformat(
                        format="yuv420p",
                        src_colorspace=None if info.is_rgb else info.matrix,
                        src_color_range=None if info.is_rgb else _range(info),
                        dst_colorspace=encode_as.matrix if info.is_rgb else info.matrix,
                        dst_color_range=_range(encode_as))
                    plane = yuv.planes[0]
                    yield np.frombuffer(plane, np.uint8).reshape(h, plane.line_size)[:, :w]
                else:
                    rgb = _to_rgb(frame, info)
                    yield rgb_to_luma(rgb) if kind == "y" else rgb
                index += 1
        except av.FFmpegError as exc:
            raise RendererError(f"{path}: decoding broke at frame {index} "
                                f"({_reason(exc)})") from None
    if index == 0:
        raise RendererError(f"{path}: the video has no frames")


def _size_change(path: Path, index: int, frame: av.VideoFrame, w: int, h: int) -> str:
    """A frame of another size than the clip's first: its file in a PNG folder."""
    where = path / (PNG_PATTERN % index) if path.is_dir() else f"{path}: frame {index}"
    return (f"{where}: {frame.width}x{frame.height}, but the clip's frames are {w}x{h} "
            f"(every frame of a clip must have one size)")


def _range(info: VideoInfo) -> str:
    return "JPEG" if info.full_range else "MPEG"


def _to_rgb(frame: av.VideoFrame, info: VideoInfo) -> np.ndarray:
    if info.is_rgb:
        return frame.to_ndarray(format="rgb24")
    return frame.reformat(format="rgb24", src_colorspace=info.matrix,
                          src_color_range="JPEG" if info.full_range else "MPEG").to_ndarray()


def rgb_to_luma(rgb: np.ndarray) -> np.ndarray:
    """BT.601 luma ``0.299 R + 0.587 G + 0.114 B`` of an (H, W, 3) array, as float32."""
    r, g, b = (rgb[..., i].astype(np.float32) for i in range(3))
    wr, wg, wb = (np.float32(v) for v in BT601_WEIGHTS)
    out = r * wr
    out += g * wg
    out += b * wb
    return out
