"""Clips, experiment files and a live server for the tests of renderer.experiment."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

from renderer.io.ffmpeg import ffmpeg_exe

REPO = Path(__file__).resolve().parents[1]


def make_clip(path: Path, noise: int, *, size: str = "320x180", seconds: float = 2.0,
              fps: int = 15) -> Path:
    """A small H.264 clip a browser plays: testsrc2 with ``noise`` (0-100) of grain."""
    path.parent.mkdir(parents=True, exist_ok=True)
    filters = f"noise=alls={noise}:allf=t" if noise else "null"
    subprocess.run([ffmpeg_exe(), "-v", "error", "-y", "-f", "lavfi", "-i",
                    f"testsrc2=size={size}:rate={fps}:duration={seconds}", "-vf", filters,
                    "-c:v", "libx264", "-preset", "ultrafast", "-pix_fmt", "yuv420p",
                    "-movflags", "+faststart", str(path)], check=True, capture_output=True)
    return path


def make_clip_set(folder: Path, types: list[str], levels: int, **clip_options) -> dict:
    """reference.mp4 and one clip per type x level (more noise = stronger distortion)."""
    clips = {"reference": make_clip(folder / "reference.mp4", 0, **clip_options)}
    for t, kind in enumerate(types):
        for level in range(1, levels + 1):
            clips[f"{kind}{level}"] = make_clip(folder / f"{kind}{level}.mp4",
                                                8 * level + 3 * t, **clip_options)
    return clips


def experiment_toml(sets: dict[str, dict], *, sets_per_observer: int = 1,
                    extra: str = "") -> str:
    """An experiment file for {set name: {"reference": path, "stimuli": {id: path},
    "sort": ..., "model": ..., "mode": ...}} with paths relative to the file."""
    lines = ['title = "Test experiment"', 'instructions = "Pick the **closer** one."',
             f"sets_per_observer = {sets_per_observer}", extra]
    for name, spec in sets.items():
        lines += ["", "[[set]]", f'name = "{name}"', f'model = "{spec.get("model", name)}"',
                  f'mode = "{spec.get("mode", "shaded")}"',
                  f'reference = "{spec["reference"]}"']
        if "sort" in spec:
            lines.append(f'sort = "{spec["sort"]}"')
        for sid, path in spec["stimuli"].items():
            lines += ["", "[[set.stimulus]]", f'id = "{sid}"', f'path = "{path}"']
    return textwrap.dedent("\n".join(lines)) + "\n"


class LiveServer:
    """``run-experiment`` in a child process on a free port of 127.0.0.1."""

    def __init__(self, experiment: Path, db: Path, *args: str) -> None:
        self.experiment, self.db, self.args = experiment, db, args
        self.proc: subprocess.Popen | None = None
        self.url = self.admin = ""

    def start(self, timeout: float = 120.0) -> LiveServer:
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self.proc = subprocess.Popen(
            [sys.executable, "-c", "import sys, cli; sys.exit(cli.main_experiment())",
             str(self.experiment), "--db", str(self.db), "--port", "0", *self.args],
            cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        deadline = time.monotonic() + timeout
        assert self.proc.stdout is not None
        while time.monotonic() < deadline:
            line = self.proc.stdout.readline()
            if not line:
                raise RuntimeError(f"run-experiment exited: {self.proc.stderr.read()}")
            found = re.search(r"observers: (http://\S+)", line)
            if found:
                self.url = found.group(1)
            found = re.search(r"admin: (http://\S+)", line)
            if found:
                self.admin = found.group(1)
            if self.url and self.admin:
                return self
        raise RuntimeError("run-experiment did not announce its URLs")

    def kill(self) -> None:
        """SIGKILL: no shutdown code runs, as in a crash or a power cut of the process."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGKILL)
            self.proc.wait(10)

    def stop(self) -> str:
        """SIGTERM (uvicorn's clean stop); returns what the server wrote on stderr."""
        if self.proc is None:
            return ""
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(15)
            except subprocess.TimeoutExpired:
                self.kill()
        err = self.proc.stderr.read() if self.proc.stderr else ""
        for stream in (self.proc.stdout, self.proc.stderr):
            if stream:
                stream.close()
        self.proc = None
        return err

    def __enter__(self) -> LiveServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.kill()
        self.stop()


STUDY_MANIFEST = """\
modes = ["shaded", "albedo"]
metrics = ["psnr"]

[render]
width = {width}
height = {height}
duration = 1.5
fps = 8
msaa = 1

[[model]]
name = "ball"
path = "assets/ball.obj"

[[distortion]]
name = "Q1"
quantize = 9

[[distortion]]
name = "Q2"
quantize = 6

[[distortion]]
name = "J1"
jpeg = 40

[[distortion]]
name = "J2"
jpeg = 5

[[distortion]]
name = "coarse"          # not a Table II ID: its type and level come from its operation
quantize = 4

[[distortion]]
name = "J2+Si1"          # a compound: no type, no level
jpeg = 14
simplify = 0.3
"""
_studies: dict[tuple[int, int], Path] = {}


def tiny_study(root: Path) -> Path:
    """A real run-study output of a textured sphere (2 modes x 6 distortions, ~6 s), made
    once per test session. EXPERIMENT_SCREENSHOTS (a folder, see the browser test) renders
    it at 960x540 so that the documentation's screenshots show a realistic page."""
    size = (960, 540) if os.environ.get("EXPERIMENT_SCREENSHOTS") else (320, 180)
    if size not in _studies:
        from _distort_fixtures import write_sphere

        from renderer.study import run_study

        folder = root / f"study-{size[0]}"
        write_sphere(folder / "assets")
        manifest = folder / "study.toml"
        manifest.write_text(STUDY_MANIFEST.format(width=size[0], height=size[1]))
        result = run_study(manifest, folder / "out", workers=2, progress=False)
        assert result["ok"], result["jobs"]
        _studies[size] = folder / "out"
    return _studies[size]
