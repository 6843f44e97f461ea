"""Frames -> clip: ``ClipWriter`` and the codecs it writes.

Encoding (``ClipWriter``): the caller's frames go through a bounded queue to a background
thread that feeds ffmpeg's stdin, so rendering and encoding overlap and memory stays flat.
Codecs:

* ``h264``: libx264, yuv420p, limited range, BT.709 matrix. The RGB -> YUV conversion is done
  explicitly with the BT.709 matrix and the stream is tagged BT.709 (matrix, primaries,
  transfer), so players and our own RGB decoding invert it with the same matrix. BT.709 is the
  HD standard; untagged/BT.601 is the common mismatch that shifts colours.
* ``h264-lossless``: libx264rgb, ``-crf 0``, rgb24: RGB bit-exact, no chroma subsampling.
* ``ffv1``: FFV1 level 3 in Matroska, bgr0: RGB bit-exact.
* ``png``: a folder of ``frame_00000.png``, ``frame_00001.png``...
"""

from __future__ import annotations

import contextlib
import errno
import os
import queue
import signal
import subprocess
import sys
import tempfile
import threading
from fractions import Fraction
from pathlib import Path
from types import TracebackType
from typing import IO

import numpy as np

from renderer.core.atomic import FULL_ERRNOS, atomic_path
from renderer.core.errors import RendererError, UsageError
from renderer.core.params import Param
from renderer.io.ffmpeg import PNG_PATTERN, ffmpeg_exe, ffmpeg_reason, widen_pipe

CODECS = ("h264", "h264-lossless", "ffv1", "png")
# libx264's presets, fastest first (x264 --help).
X264_PRESETS = ("ultrafast", "superfast", "veryfast", "faster", "fast", "medium", "slow",
                "slower", "veryslow", "placebo")
ENCODER_PARAMS = (
    Param("codec", str, "h264", "h264 (yuv420p, the default), h264-lossless (RGB), ffv1 "
          "(lossless RGB, .mkv) or png (a folder of frames)", choices=CODECS),
    Param("crf", int, 18, "x264 constant rate factor (h264)", low=0, high=51),
    Param("preset", str, "medium", "x264 preset (h264)", choices=X264_PRESETS),
)


def clip_suffix(codec: str) -> str:
    """File suffix for a clip in ``codec``; "" for png (a folder of numbered frames)."""
    _check_codec(codec)
    return {"h264": ".mp4", "h264-lossless": ".mp4", "ffv1": ".mkv", "png": ""}[codec]


def frame_size_problem(codec: str, width: int, height: int) -> str | None:
    """Why ``codec`` cannot encode frames of this size, or None (the study checks its
    manifest with it before any job runs)."""
    if codec == "h264" and (width % 2 or height % 2):
        return "width and height must be even for h264 (yuv420p)"
    return None


def _check_codec(codec: str) -> None:
    if codec not in CODECS:
        raise UsageError(f"unknown codec {codec!r} (choose from {', '.join(CODECS)})")


def _rate(fps: float) -> str:
    frac = Fraction(fps).limit_denominator(1001000)
    return f"{frac.numerator}/{frac.denominator}"


ENCODER_NICENESS = 10  # added to our own nice value


def _lower_priority(pid: int) -> None:
    """Run the encoder below the renderer's priority.

    The encoder only consumes what rendering produces. At equal priority its threads preempt
    llvmpipe's rasteriser threads, and a frame waits for its slowest tile; niced, it runs in
    the gaps rendering leaves (llvmpipe's single-threaded vertex and setup stages, readback),
    and whenever the bounded queue is full the renderer blocks and the encoder has the CPU.
    Called right after the spawn, before ffmpeg has read a frame and started its encoder
    threads, which inherit the value. Linux nice values are per thread, hence the pid.
    """
    with contextlib.suppress(OSError, AttributeError):
        own = os.getpriority(os.PRIO_PROCESS, 0)
        os.setpriority(os.PRIO_PROCESS, pid, min(19, own + ENCODER_NICENESS))


class ClipWriter:
    """Encode (H, W, 3) uint8 RGB frames (row 0 = top) to ``path``, atomically.

    ``write`` copies the frame (the caller may reuse its buffer) and blocks while
    ``queue_frames`` frames are waiting. Without an exception, leaving the ``with`` block
    flushes, waits for ffmpeg, checks its exit status and renames the temporary output to
    ``path``; with one (KeyboardInterrupt included) ffmpeg is killed and nothing is left at
    ``path``. Failures are RendererError naming ``path`` and ffmpeg's error (its first line).
    """

    def __init__(self, path: Path, width: int, height: int, fps: float, codec: str = "h264",
                 crf: int = 18, preset: str = "medium", queue_frames: int = 8) -> None:
        _check_codec(codec)
        self.path = Path(path)
        self.width, self.height = int(width), int(height)
        self.fps = float(fps)
        self.codec = codec
        self.crf, self.preset = int(crf), str(preset)
        self.frames_written = 0
        if self.width <= 0 or self.height <= 0:
            raise UsageError(f"{self.path}: invalid frame size {width}x{height}")
        problem = frame_size_problem(codec, self.width, self.height)
        if problem is not None:
            raise UsageError(f"{self.path}: {problem}, got {self.width}x{self.height}")
        if not self.fps > 0:
            raise UsageError(f"{self.path}: fps must be positive, got {fps}")
        if codec in ("h264", "h264-lossless") and not 0 <= self.crf <= 51:
            raise UsageError(f"{self.path}: crf must be in 0..51, got {crf}")
        self._queue: queue.Queue[np.ndarray | None] = queue.Queue(maxsize=max(1, queue_frames))
        self._error: BaseException | None = None
        self._stack = contextlib.ExitStack()
        self._proc: subprocess.Popen[bytes] | None = None
        self._thread: threading.Thread | None = None
        self._stderr: IO[bytes] | None = None

    def _command(self, target: Path) -> list[str]:
        cmd = [ffmpeg_exe(), "-hide_banner", "-nostdin", "-loglevel", "error", "-y",
               "-f", "rawvideo", "-pix_fmt", "rgb24", "-s", f"{self.width}x{self.height}",
               "-r", _rate(self.fps), "-i", "pipe:0", "-an"]
        if self.codec == "h264":
            cmd += ["-vf", "scale=out_color_matrix=bt709:out_range=tv,format=yuv420p",
                    "-c:v", "libx264", "-preset", self.preset, "-crf", str(self.crf),
                    "-pix_fmt", "yuv420p", "-colorspace", "bt709", "-color_primaries", "bt709",
                    "-color_trc", "bt709", "-color_range", "tv", str(target)]
        elif self.codec == "h264-lossless":
            cmd += ["-c:v", "libx264rgb", "-preset", self.preset, "-crf", "0",
                    "-pix_fmt", "rgb24", str(target)]
        elif self.codec == "ffv1":
            cmd += ["-c:v", "ffv1", "-level", "3", "-slicecrc", "1", "-pix_fmt", "bgr0",
                    str(target)]
        else:
            cmd += ["-c:v", "png", "-pix_fmt", "rgb24", "-f", "image2", "-start_number", "0",
                    str(target / PNG_PATTERN)]
        return cmd

    def __enter__(self) -> ClipWriter:
        try:
            target = self._stack.enter_context(atomic_path(self.path,
                                                           is_dir=self.codec == "png"))
            self._stderr = self._stack.enter_context(tempfile.TemporaryFile())
            try:
                self._proc = subprocess.Popen(self._command(target), stdin=subprocess.PIPE,
                                              stdout=subprocess.DEVNULL, stderr=self._stderr)
            except OSError as exc:
                raise RendererError(f"{self.path}: cannot start ffmpeg ({exc})") from None
            _lower_priority(self._proc.pid)
            assert self._proc.stdin is not None
            widen_pipe(self._proc.stdin.fileno())
            self._thread = threading.Thread(target=self._feed, name=f"ClipWriter {self.path}",
                                            daemon=True)
            self._thread.start()
        except BaseException:
            self._abort()
            self._stack.__exit__(*sys.exc_info())
            raise
        return self

    def _feed(self) -> None:
        assert self._proc is not None and self._proc.stdin is not None
        stdin = self._proc.stdin
        while True:
            frame = self._queue.get()
            if frame is None:
                break
            if self._error is not None:
                continue  # keep draining so a blocked write() in the caller returns
            try:
                stdin.write(frame.data)
            except BaseException as exc:  # noqa: BLE001 - surfaced in the caller's thread
                self._error = exc
        try:
            stdin.close()
        except BaseException as exc:  # noqa: BLE001
            if self._error is None:
                self._error = exc

    def _failure(self, what: str = "ffmpeg failed") -> RendererError:
        assert self._stderr is not None
        reason = ffmpeg_reason(self._stderr)
        code = self._proc.poll() if self._proc is not None else None
        if code is not None and -code == signal.SIGXFSZ:
            # Killed by the file-size limit (ulimit -f), before it could say anything.
            return RendererError(f"{self.path}: {os.strerror(errno.EFBIG)} (the file-size "
                                 f"limit stopped ffmpeg)")
        for number in FULL_ERRNOS:
            if os.strerror(number) in reason:
                return RendererError(f"{self.path}: {os.strerror(number)}")
        if code is not None and code < 0 and reason == "no message":
            try:
                reason = f"killed by {signal.Signals(-code).name}"
            except ValueError:
                reason = f"killed by signal {-code}"
        return RendererError(f"{self.path}: {what} ({reason})")

    def write(self, frame: np.ndarray) -> None:
        """Queue one (H, W, 3) uint8 RGB frame, row 0 at the top."""
        if self._proc is None:
            raise RendererError(f"{self.path}: ClipWriter.write() outside its 'with' block")
        frame = np.asarray(frame)
        if frame.shape != (self.height, self.width, 3) or frame.dtype != np.uint8:
            raise RendererError(f"{self.path}: frame must be ({self.height}, {self.width}, 3)"
                                f" uint8, got {frame.shape} {frame.dtype}")
        if self._error is not None or self._proc.poll() is not None:
            raise self._failure()
        self._queue.put(np.array(frame, order="C", copy=True))
        self.frames_written += 1

    def _abort(self) -> None:
        if self._proc is not None and self._proc.poll() is None:
            self._proc.kill()
        if self._thread is not None and self._thread.is_alive():
            self._queue.put(None)
            # Bounded: an interrupt (Ctrl-C, SIGTERM) raised inside queue.put's notify can
            # lose the feeder's wake-up (CPython's Condition is not safe against
            # asynchronous exceptions); ffmpeg is dead, and the daemon thread dies with us.
            self._thread.join(timeout=2.0)
        if self._proc is not None:
            self._proc.wait()

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        if exc_type is not None:
            self._abort()
            self._stack.__exit__(exc_type, exc, tb)
            return
        try:
            assert self._proc is not None and self._thread is not None
            self._queue.put(None)
            self._thread.join()
            code = self._proc.wait()
            if code != 0 or self._error is not None:
                raise self._failure()
            if self.frames_written == 0:
                raise RendererError(f"{self.path}: no frames were written")
        except BaseException:
            self._abort()
            self._stack.__exit__(*sys.exc_info())
            raise
        self._stack.__exit__(None, None, None)
