"""Bad input the fault tests found: each is a one-line error naming the file and line, or the
option, before any work (or, for clips that cannot be compared raw, a conversion or a
warning instead of a silently wrong score)."""

from __future__ import annotations

import subprocess
import textwrap
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

import cli
from renderer.core.errors import RendererError, UsageError
from renderer.io.encode import ClipWriter
from renderer.io.ffmpeg import ffmpeg_exe
from renderer.load import load_model
from renderer.metrics import score_clips, score_meshes

TINY = ["--width", "32", "--height", "18", "--duration", "0.2", "--fps", "5", "--msaa", "1",
        "--quiet"]


def _run(main, argv: list, capsys) -> tuple[int, str, str]:
    with pytest.raises(SystemExit) as info:
        main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return int(info.value.code or 0), out, err


def _line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err and "internal error" not in err, err
    return lines[0]


def _textured(folder: Path, size: tuple[int, int] = (64, 32), texture: str = "tex.png") -> Path:
    """A unit square of two triangles, OBJ + MTL + a PNG texture of ``size``."""
    folder.mkdir(parents=True, exist_ok=True)
    if not (folder / texture).is_symlink():
        rng = np.random.default_rng(5)
        Image.fromarray(rng.integers(0, 256, (size[1], size[0], 3), dtype=np.uint8)).save(
            folder / texture)
    (folder / "sq.mtl").write_text(f"newmtl skin\nmap_Kd {texture}\n")
    (folder / "sq.obj").write_text("mtllib sq.mtl\nv 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\n"
                                   "vt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\nusemtl skin\n"
                                   "f 1/1 2/2 3/3\nf 1/1 3/3 4/4\n")
    return folder / "sq.obj"


# --- luma range and frame rate ---------------------------------------------------------------

W, H, N = 48, 32, 4


def _ffmpeg(*args: object) -> None:
    subprocess.run([ffmpeg_exe(), "-hide_banner", "-loglevel", "error", "-y",
                    *map(str, args)], check=True)


def _y(path: Path, vf: str | None = None, fmt: str = "yuv420p") -> np.ndarray:
    """The Y plane of every frame as ffmpeg gives it: through the filter ``vf`` to ``fmt``,
    or without ``vf`` as stored (``fmt`` the stored format)."""
    filters = ["-vf", f"{vf},format={fmt}"] if vf else ["-pix_fmt", fmt]
    data = subprocess.run([ffmpeg_exe(), "-hide_banner", "-loglevel", "error", "-i",
                           str(path), *filters, "-f", "rawvideo", "-"],
                          check=True, capture_output=True).stdout
    frame = W * H if fmt == "gray" else W * H * 3 // 2
    return np.frombuffer(data, np.uint8).reshape(-1, frame)[:, :W * H].reshape(-1, H, W)


def _psnr(a: np.ndarray, b: np.ndarray) -> float:
    """10 log10(255^2 / MSE) in float64, capped at 100 dB as Video-PSNR is."""
    mse = float(np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2))
    return 100.0 if mse == 0 else min(100.0, 10 * np.log10(255.0 ** 2 / mse))


@pytest.fixture(scope="module")
def ranges(tmp_path_factory) -> dict[str, Path]:
    """One content in limited-range yuv420p, full-range yuvj420p and gray, and at 25 fps."""
    d = tmp_path_factory.mktemp("ranges")
    rng = np.random.default_rng(2)
    yy, xx = np.mgrid[0:H, 0:W]
    with ClipWriter(d / "frames", W, H, 10, "png") as writer:
        for i in range(N):
            base = np.stack([(xx * 5 + i * 9) % 256, (yy * 7 + i) % 256, (xx + yy) % 256], -1)
            noisy = base + rng.normal(0, 25, base.shape)
            writer.write(np.clip(noisy, 0, 255).astype(np.uint8))
    source = ["-framerate", "10", "-i", d / "frames" / "frame_%05d.png", "-c:v", "ffv1"]
    _ffmpeg(*source, "-pix_fmt", "yuv420p", d / "limited.mkv")
    # FFV1 has no yuvj420p (ffmpeg would convert to limited range): lossless x264 has.
    _ffmpeg(*source[:-1], "libx264", "-qp", "0", "-preset", "ultrafast", "-pix_fmt",
            "yuvj420p", d / "full.mkv")
    _ffmpeg(*source, "-pix_fmt", "gray", d / "gray.mkv")
    _ffmpeg(*["-framerate", "25", *source[2:]], "-pix_fmt", "yuv420p", d / "limited25.mkv")
    clips = {p.stem: p for p in d.glob("*.mkv")}
    from renderer.io.decode import probe

    assert probe(clips["full"]).pix_fmt == "yuvj420p" and probe(clips["gray"]).full_range
    return clips


def test_full_range_clips_are_converted_to_the_references_range(ranges):
    """Against the limited-range reference, a full-range clip's Y is first converted as
    ffmpeg's scale=out_range=tv converts it: the score is PSNR of those planes."""
    result = score_clips(ranges["limited"], [ranges["full"], ranges["gray"]],
                         metrics=["psnr"], progress=False)
    reference = _y(ranges["limited"])
    for res, name, stored in zip(result["results"], ("full", "gray"), ("yuvj420p", "gray"),
                                 strict=True):
        converted = _y(ranges[name], "scale=out_range=tv")
        expected = [_psnr(r, c) for r, c in zip(reference, converted, strict=True)]
        np.testing.assert_allclose(res["metrics"]["psnr"]["per_frame"], expected, rtol=1e-12)
        raw = _psnr(reference, _y(ranges[name], fmt=stored))
        assert min(expected) > raw + 15, (expected, raw)  # the raw comparison it replaces
    assert "full-range clips (full.mkv, gray.mkv) converted to limited range" in result["luma"]
    # The other way round: the full-range reference's range wins.
    back = score_clips(ranges["full"], ranges["limited"], metrics=["psnr"], progress=False)
    full = _y(ranges["full"], fmt="yuvj420p")
    up = _y(ranges["limited"], "scale=out_range=pc", fmt="yuvj420p")
    np.testing.assert_allclose(back["results"][0]["metrics"]["psnr"]["per_frame"],
                               [_psnr(r, c) for r, c in zip(full, up, strict=True)], rtol=1e-12)


def test_a_frame_rate_mismatch_is_a_warning_in_the_output(ranges, capsys, tmp_path):
    code, _, err = _run(cli.main_score, [ranges["limited"], ranges["limited25"], "--metrics",
                                         "psnr", "--json", tmp_path / "s.json"], capsys)
    assert code == 0, err
    warning = (f"{ranges['limited25']}: 25 fps but the reference {ranges['limited']} has 10 "
               f"fps; scored frame by frame, as if the rates were equal")
    assert f"score-clips: warning: {warning}" in err
    import json

    assert json.loads((tmp_path / "s.json").read_text())["warnings"] == [warning]


# --- bounds before allocation ----------------------------------------------------------------

@pytest.mark.parametrize("option, value, words", [
    ("--fps", "1e7", "--fps 1e7: expected a number in (0, 1000]"),
    ("--fps", "1e9", "--fps 1e9: expected a number in (0, 1000]"),
    ("--duration", "1e6", "--duration 1e6: expected a number in (0, 3600]"),
])
def test_render_bounds_are_usage_errors_before_any_work(option, value, words, tmp_path, capsys,
                                                        monkeypatch):
    import renderer.render.turntable as turntable

    def never(*args, **kwargs):
        raise AssertionError("rendering started")

    monkeypatch.setattr(turntable, "render_turntables", never)
    model = _textured(tmp_path / "m")
    code, _, err = _run(cli.main_render, [model, "-o", tmp_path / "c.mp4", *TINY, option,
                                          value], capsys)
    assert code == 2 and words in _line(err)
    assert not (tmp_path / "c.mp4").exists()


def test_score_meshes_samples_are_bounded(tmp_path, capsys, monkeypatch):
    import renderer.metrics.mesh.score as score

    off = tmp_path / "t.off"
    off.write_text("OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n")
    with monkeypatch.context() as patch:
        patch.setattr(score, "score_meshes", lambda *a, **k: pytest.fail("scored"))
        code, _, err = _run(cli.main_score_meshes, [off, off, "--samples", "1e9"], capsys)
    assert code == 2
    assert "--samples: 1e9: expected an integer in [1000, 10000000]" in err
    # The API checks the same range, before loading anything.
    with pytest.raises(UsageError, match=r"--samples 1000000000: expected an integer in "
                                         r"\[1000, 10000000\]"):
        score_meshes(tmp_path / "missing.off", off, metrics=["rmse"], samples=10**9)


# --- OBJ -------------------------------------------------------------------------------------

CUT = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 2 3\nf 2 3 4\nf 1/"


@pytest.mark.parametrize("text, words", [
    (CUT, "t.obj:7: face 'f 1/' has 1 corner; a face needs at least 3 (a file cut short?)"),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\nf 1 2\n",
     "t.obj:5: face 'f 1 2' has 2 corners; a face needs at least 3"),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\nf\n", "t.obj:5: face 'f' has 0 corners"),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nf 1/1 2/1 3/", "t.obj:5: face corner '3/'"),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nf 1/1/ 2/1 3/1", "t.obj:5: face corner '1/1/'"),
])
def test_an_obj_cut_inside_a_face_is_an_error_naming_the_line(text, words, tmp_path):
    (tmp_path / "t.obj").write_text(text)
    with pytest.raises(RendererError) as info:
        load_model(tmp_path / "t.obj")
    assert words in str(info.value)


def test_a_model_of_degenerate_faces_has_nothing_to_render(tmp_path, capsys):
    (tmp_path / "d.obj").write_text("v 0 0 0\nv 1 0 0\nv 2 0 0\nv 0 1 0\n"
                                    "f 1 1 2\nf 1 2 3\nf 4 4 4\n")  # repeated, collinear
    code, _, err = _run(cli.main_render, [tmp_path / "d.obj", "-o", tmp_path / "d.mp4", *TINY],
                        capsys)
    assert code == 1
    assert f"{tmp_path / 'd.obj'}: model has no faces of non-zero size" in _line(err)
    assert "nothing to render" in err and not (tmp_path / "d.mp4").exists()


# --- messages that said "internal error" -----------------------------------------------------

def test_a_texture_that_is_a_symlink_loop_is_named(tmp_path, capsys):
    folder = tmp_path / "m"
    folder.mkdir()
    (folder / "a.png").symlink_to("b.png")
    (folder / "b.png").symlink_to("a.png")
    model = _textured(folder, texture="a.png")
    for main, argv in ((cli.main_render, [model, "-o", tmp_path / "c.mp4", *TINY]),
                       (cli.main_score_meshes, [model, model]),
                       (cli.main_distort, [model, "-o", tmp_path / "d", "--quantize", "8"])):
        code, _, err = _run(main, argv, capsys)
        assert code == 1
        assert "a.png of material 'skin' (texture file is a symbolic-link loop)" in _line(err)


@pytest.mark.parametrize("scale, words", [
    ("1e200", "a vertex coordinate is 1e+200; the metrics square distances and areas, which "
              "overflow beyond 1e+100"),
    ("1e-200", "the mesh is 1e-200 across; the metrics square distances and areas, which "
               "underflow below 1e-100"),
])
def test_coordinates_the_metrics_cannot_square_are_named(scale, words, tmp_path, capsys):
    off = tmp_path / "huge.off"
    off.write_text(f"OFF\n4 2 0\n0 0 0\n{scale} 0 0\n0 {scale} 0\n0 0 {scale}\n"
                   "3 0 1 2\n3 0 2 3\n")
    plain = tmp_path / "plain.off"
    plain.write_text("OFF\n4 2 0\n0 0 0\n1 0 0\n0 1 0\n0 0 1\n3 0 1 2\n3 0 2 3\n")
    for argv in ([off, plain], [plain, off]):
        code, _, err = _run(cli.main_score_meshes, argv, capsys)
        assert code == 1 and f"{off}: {words}" in _line(err)


def test_a_coordinate_beyond_single_precision_is_named_when_rendering(tmp_path, capsys):
    (tmp_path / "big.obj").write_text("v 0 0 0\nv 1e200 0 0\nv 0 1e200 0\nf 1 2 3\n")
    code, _, err = _run(cli.main_render, [tmp_path / "big.obj", "-o", tmp_path / "b.mp4",
                                          *TINY], capsys)
    assert code == 1
    assert "big.obj: a vertex coordinate is 1e+200, beyond single precision" in _line(err)


def test_a_png_folder_frame_of_another_size_is_named(tmp_path):
    rng = np.random.default_rng(0)
    for name in ("ref", "dist"):
        with ClipWriter(tmp_path / name, 32, 24, 10, "png") as writer:
            for _ in range(7):
                writer.write(rng.integers(0, 256, (24, 32, 3), dtype=np.uint8))
    Image.new("RGB", (16, 12)).save(tmp_path / "dist" / "frame_00005.png")
    with pytest.raises(RendererError) as info:
        score_clips(tmp_path / "ref", tmp_path / "dist", metrics=["psnr"], progress=False)
    assert str(info.value) == (f"{tmp_path / 'dist' / 'frame_00005.png'}: 16x12, but the "
                               f"clip's frames are 32x24 (every frame of a clip must have one "
                               f"size)")


def test_a_reference_texture_too_small_for_ms_ssim_is_the_one_named(tmp_path):
    reference = _textured(tmp_path / "ref", size=(64, 64))
    distorted = _textured(tmp_path / "dist", size=(200, 200))
    with pytest.raises(RendererError) as info:
        score_meshes(reference, distorted, metrics=["texture_msssim"])
    message = str(info.value)
    assert message.startswith(f"{tmp_path / 'ref' / 'tex.png'}: MS-SSIM"), message
    assert "this reference texture is 64x64" in message and "dist" not in message


# --- distort-mesh settings without their operation -------------------------------------------

def test_a_setting_without_its_operation_is_a_usage_error(tmp_path, capsys):
    model = _textured(tmp_path / "m")
    code, _, err = _run(cli.main_distort, [model, "-o", tmp_path / "out", "--smooth-lambda",
                                           "0.3"], capsys)
    assert code == 2
    assert ("--smooth-lambda 0.3: a setting of --smooth, which is not given (it would change "
            "nothing)") in _line(err)
    assert not (tmp_path / "out").exists()
    # With its operation, or a preset that applies it, the setting is taken.
    code, _, err = _run(cli.main_distort, [model, "-o", tmp_path / "out", "--smooth", "1",
                                           "--smooth-lambda", "0.3"], capsys)
    assert code == 0, err


def test_a_manifest_setting_without_its_operation_is_named_but_a_models_preset_counts(
        tmp_path):
    from renderer.study.manifest import ManifestError, load_manifest

    model = _textured(tmp_path / "m")
    head = (f'modes = ["albedo"]\nmetrics = ["psnr"]\n[[model]]\nname = "squirrel"\n'
            f'path = "{model}"\n')
    (tmp_path / "bad.toml").write_text(head + '[[distortion]]\nname = "L"\nsmooth_lambda = 0.3\n'
                                       'quantize = 8\n')
    with pytest.raises(ManifestError, match="bad.toml:.*--smooth-lambda 0.3: a setting of "
                                            "--smooth, which is not given"):
        load_manifest(tmp_path / "bad.toml")
    (tmp_path / "ok.toml").write_text(head + '[[distortion]]\nname = "L1"\npreset = "L1"\n'
                                      'smooth_lambda = 0.3\n')
    load_manifest(tmp_path / "ok.toml")


# --- run-study --scheduler -------------------------------------------------------------------

@pytest.mark.parametrize("address, problem", [
    ("not a url", "missing port number"),
    ("tcp://host", "missing port number"),
    ("foo://host:1", "unknown protocol 'foo'"),
    ("tcp://host:99999", "port 99999 is not in 1-65535"),
    ("inproc://x", "an in-process address"),
])
def test_a_scheduler_address_that_is_not_one_fails_at_once(address, problem, tmp_path, capsys,
                                                           monkeypatch):
    import distributed

    monkeypatch.setattr(distributed, "Client",
                        lambda *a, **k: pytest.fail("a Client was made from a bad address"))
    manifest = tmp_path / "s.toml"
    manifest.write_text(textwrap.dedent(f"""\
        modes = ["albedo"]
        metrics = ["psnr"]
        [[model]]
        name = "m"
        path = "{_textured(tmp_path / 'm')}"
        [[distortion]]
        name = "Q"
        quantize = 8
        """))
    code, _, err = _run(cli.main_study, [manifest, "-o", tmp_path / "st", "--scheduler",
                                         address], capsys)
    assert code == 2
    line = _line(err)
    assert f"--scheduler {address}: not a scheduler address, expected tcp://HOST:PORT" in line
    assert problem in line
    assert not (tmp_path / "st").exists()


def test_a_scheduler_dask_cannot_connect_to_leaves_one_line_and_no_collected_client(tmp_path):
    """TLS without a security context: Dask's Client fails half-way through its constructor.
    Collected as it was, it waited its close timeout, then printed a traceback."""
    import sys

    from conftest import REPO

    manifest = tmp_path / "s.toml"
    manifest.write_text(textwrap.dedent(f"""\
        modes = ["albedo"]
        metrics = ["psnr"]
        [[model]]
        name = "m"
        path = "{_textured(tmp_path / 'm')}"
        [[distortion]]
        name = "Q"
        quantize = 8
        """))
    result = subprocess.run([sys.executable, "-c", "import cli; cli.main_study()", manifest,
                             "-o", tmp_path / "st", "--scheduler", "tls://127.0.0.1:1"],
                            cwd=REPO, capture_output=True, text=True, timeout=300)
    assert result.returncode == 1
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("run-study: error: --scheduler tls://127.0.0.1:1: cannot reach "
                               "the Dask scheduler ("), lines
