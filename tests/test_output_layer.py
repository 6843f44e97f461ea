"""The commands' shared output layer (renderer.core.output): an output is never one of the
inputs, every output is checked before any work, '-' is standard output, any file name can
be written, and a full disk or a file-size limit names the output and leaves nothing."""

from __future__ import annotations

import csv
import errno
import io
import json
import os
import resource
import shlex
import shutil
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from conftest import REPO
from PIL import Image

import cli
from renderer.core.atomic import atomic_path
from renderer.core.errors import RendererError
from renderer.io.encode import ClipWriter

# Frames small enough for PSNR (MS-SSIM needs 161 px): scoring runs in milliseconds.
W, H, FRAMES = 32, 24, 3
TINY = ["--width", "32", "--height", "18", "--duration", "0.2", "--fps", "5", "--msaa", "1",
        "--quiet"]


def _run(main, argv: list, capsys) -> tuple[int, str, str]:
    with pytest.raises(SystemExit) as info:
        main([os.fsdecode(a) if isinstance(a, bytes) else str(a) for a in argv])
    out, err = capsys.readouterr()
    return int(info.value.code or 0), out, err


def _one_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err and "internal error" not in err, err
    return lines[0]


def _cube(folder: Path, texture: str = "tex.png") -> Path:
    """A unit cube, OBJ + MTL + a PNG texture (``texture`` relative to the model)."""
    folder.mkdir(parents=True, exist_ok=True)
    tex = folder / texture
    tex.parent.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(3)
    Image.fromarray(rng.integers(0, 256, (32, 64, 3), dtype=np.uint8)).save(tex)
    (folder / "cube.mtl").write_text(f"newmtl skin\nKd 1 1 1\nmap_Kd {texture}\n")
    corners = [(x, y, z) for x in (-.5, .5) for y in (-.5, .5) for z in (-.5, .5)]
    lines = ["mtllib cube.mtl", *(f"v {x} {y} {z}" for x, y, z in corners),
             "vt 0 0", "vt 1 0", "vt 1 1", "vt 0 1", "usemtl skin"]
    quads = [(1, 3, 7, 5), (2, 6, 8, 4), (1, 5, 6, 2), (3, 4, 8, 7), (5, 7, 8, 6), (1, 2, 4, 3)]
    lines += [f"f {a}/1 {b}/2 {c}/3 {d}/4" for a, b, c, d in quads]
    path = folder / "cube.obj"
    path.write_text("\n".join(lines) + "\n")
    return path


def _off(path: Path | bytes, scale: float = 1.0) -> Path | bytes:
    """A tetrahedron as OFF (the geometry metrics' simplest input)."""
    text = (f"OFF\n4 4 0\n0 0 0\n{scale} 0 0\n0 {scale} 0\n0 0 {scale}\n"
            "3 0 2 1\n3 0 1 3\n3 0 3 2\n3 1 2 3\n")
    with open(path, "w") as handle:
        handle.write(text)
    return path


def _clip(path: Path | bytes, seed: int) -> Path | bytes:
    rng = np.random.default_rng(seed)
    with ClipWriter(Path(os.fsdecode(path)), W, H, 10, "ffv1") as writer:
        for _ in range(FRAMES):
            writer.write(rng.integers(0, 256, (H, W, 3), dtype=np.uint8))
    return path


@pytest.fixture(scope="module")
def clips(tmp_path_factory) -> dict[str, Path]:
    folder = tmp_path_factory.mktemp("clips")
    return {"ref": _clip(folder / "ref.mkv", 0), "dist": _clip(folder / "dist.mkv", 1)}


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file()}


# --- an output that is an input --------------------------------------------------------------

def _study_manifest(folder: Path, model: Path) -> Path:
    path = folder / "study.toml"
    path.write_text(textwrap.dedent(f"""\
        modes = ["albedo"]
        metrics = ["psnr"]
        [render]
        width = 32
        height = 18
        duration = 0.2
        fps = 5
        [[model]]
        name = "cube"
        path = "{model}"
        [[distortion]]
        name = "Q"
        quantize = 6
        """))
    return path


def _case(name: str, root: Path, clips: dict[str, Path]) -> tuple:
    """(main, argv, the input that must survive, words of the one-line error)."""
    if name == "score-clips --json is the reference":
        ref = root / "ref.mkv"
        shutil.copy(clips["ref"], ref)
        return cli.main_score, [ref, clips["dist"], "--json", ref, "--metrics", "psnr"], ref, \
            f"--json {ref}: is the input {ref}"
    if name == "score-clips --csv is a hard link of a distorted clip":
        dist = root / "dist.mkv"
        shutil.copy(clips["dist"], dist)
        link = root / "link.mkv"
        os.link(dist, link)
        return cli.main_score, [clips["ref"], dist, "--csv", link, "--metrics", "psnr"], dist, \
            f"--csv {link}: is the same file as the input {dist}"
    if name == "score-meshes --csv is the reference":
        ref = _off(root / "cow.off")
        dist = _off(root / "cow_simp.off", 1.1)
        return cli.main_score_meshes, [ref, dist, "--csv", ref], ref, f"--csv {ref}: is the input"
    if name == "score-meshes --json is a texture a model pulls in":
        model = _cube(root / "m")
        return cli.main_score_meshes, [_cube(root / "r"), model, "--json",
                                       root / "m" / "tex.png"], root / "m" / "tex.png", \
            f"--json {root / 'm' / 'tex.png'}: is the input"
    if name == "score-meshes --json is a symbolic link to the reference":
        ref = _off(root / "a.off")
        (root / "out.json").symlink_to(ref)
        return cli.main_score_meshes, [ref, _off(root / "b.off", 1.1), "--json",
                                       root / "out.json"], ref, f"--json {root / 'out.json'}: is"
    if name == "render-turntable -o is the model":
        model = _cube(root / "m")
        return cli.main_render, [model, "-o", model, *TINY], model, f"-o {model}: is the input"
    if name == "render-turntable's sidecar is --camera-from":
        model = _cube(root / "m")
        sidecar = root / "ref.json"
        sidecar.write_text("{}\n")
        return cli.main_render, [model, "--camera-from", sidecar, "-o", root / "ref.mp4",
                                 *TINY], sidecar, f"would overwrite the input {sidecar}"
    if name == "render-turntable's default output is --camera-from":
        model = _cube(root / "m")
        sidecar = root / "cube_shaded.json"  # what a render of cube.obj writes by default
        sidecar.write_text("{}\n")
        return cli.main_render, [model, "--camera-from", sidecar, *TINY], sidecar, \
            f"the output (no -o): would overwrite the input {sidecar} (writing " \
            "cube_shaded.json)"
    if name == "render-turntable --codec png replaces a folder holding the texture":
        # -o DIR/ with the png codec: the clip is the folder DIR/cube_shaded, replaced.
        model = _cube(root / "m", texture="../out/cube_shaded/tex.png")
        texture = root / "out" / "cube_shaded" / "tex.png"
        return cli.main_render, [model, "--codec", "png", "-o", f"{root / 'out'}/", *TINY], \
            texture, f"cube_shaded/tex.png (writing {root / 'out' / 'cube_shaded'})"
    if name == "distort-mesh -o replaces a folder holding the texture":
        model = _cube(root / "m", texture="../out/tex.png")
        (root / "out" / "distortion.json").write_text("{}\n")  # a previous output
        return cli.main_distort, [model, "-o", root / "out", "--quantize", "6"], \
            root / "out" / "tex.png", f"-o {root / 'out'}: holds the input"
    if name == "run-study replaces a folder holding a model":
        out = root / "study"
        model = _cube(out / "models" / "cube" / "Q")
        return cli.main_study, [_study_manifest(root, model), "-o", out, "--quiet"], model, \
            "would overwrite the input"
    if name == "run-experiment --db is the experiment file":
        experiment = root / "e.toml"
        experiment.write_text("[[set]]\n")
        return cli.main_experiment, [experiment, "--db", experiment], experiment, \
            f"--db {experiment}: is the input"
    if name == "analyze-study -o replaces a report holding the rankings":
        report = root / "report"
        report.mkdir()
        (report / "report.md").write_text("# a previous report\n")
        rankings = report / "rankings.csv"
        rankings.write_text("observer,set,stimulus,rank\n")
        (root / "results.csv").write_text("model,distortion,mode\n")
        return cli.main_analyze, ["--rankings", rankings, "--objective", root / "results.csv",
                                  "-o", report], rankings, f"-o {report}: holds the input"
    raise KeyError(name)


CASES = ["score-clips --json is the reference",
         "score-clips --csv is a hard link of a distorted clip",
         "score-meshes --csv is the reference",
         "score-meshes --json is a texture a model pulls in",
         "score-meshes --json is a symbolic link to the reference",
         "render-turntable -o is the model",
         "render-turntable's sidecar is --camera-from",
         "render-turntable's default output is --camera-from",
         "render-turntable --codec png replaces a folder holding the texture",
         "distort-mesh -o replaces a folder holding the texture",
         "run-study replaces a folder holding a model",
         "run-experiment --db is the experiment file",
         "analyze-study -o replaces a report holding the rankings"]


@pytest.mark.parametrize("name", CASES)
def test_an_output_that_is_an_input_is_refused_before_any_work(name, tmp_path, clips, capsys,
                                                               monkeypatch):
    monkeypatch.chdir(tmp_path)
    main, argv, kept, words = _case(name, tmp_path, clips)
    before = _snapshot(tmp_path)
    assert kept.is_file()
    code, _, err = _run(main, argv, capsys)
    line = _one_line(err)
    assert code == 2, err
    assert words in line, line
    # Nothing was written, and no temporary left behind: the check came before any work.
    assert _snapshot(tmp_path) == before
    assert not [p for p in tmp_path.rglob(".*") if p.is_file()]


def test_two_options_naming_one_file_or_both_taking_stdout_are_usage_errors(tmp_path, clips,
                                                                            capsys):
    out = tmp_path / "x.txt"
    base = [clips["ref"], clips["dist"], "--metrics", "psnr"]
    code, _, err = _run(cli.main_score, [*base, "--json", out, "--csv", out], capsys)
    assert code == 2 and f"--csv {out}: is also --json {out}" in _one_line(err)
    code, _, err = _run(cli.main_score, [*base, "--json", "-", "--csv", "-"], capsys)
    assert code == 2 and "--json - and --csv -: only one output can go to standard output" \
        in _one_line(err)
    code, _, err = _run(cli.main_distort, [_cube(tmp_path / "m"), "-o", "-", "--quantize", "6"],
                        capsys)
    assert code == 2 and "-o -: this output cannot go to standard output" in _one_line(err)
    # A clip named like its own sidecar.
    clip = tmp_path / "clip.json"
    code, _, err = _run(cli.main_render, [_cube(tmp_path / "m"), "-o", clip, *TINY], capsys)
    assert code == 2 and f"-o {clip}: would write two files as {clip}" in _one_line(err)
    assert not clip.exists()
    assert not out.exists() and not (tmp_path / "-").exists()


# --- score-meshes checks its outputs first ---------------------------------------------------

def test_score_meshes_checks_its_outputs_before_scoring(tmp_path, capsys, monkeypatch):
    import renderer.metrics.mesh.score as score

    def not_now(*args, **kwargs):
        raise AssertionError("scored before the outputs were checked")

    monkeypatch.setattr(score, "score_meshes", not_now)
    a, b = _off(tmp_path / "a.off"), _off(tmp_path / "b.off", 1.1)
    blocker = tmp_path / "file.txt"
    blocker.write_text("x")
    for option in ("--csv", "--json"):
        code, _, err = _run(cli.main_score_meshes, [a, b, option, blocker / "scores"], capsys)
        assert code == 1, err
        assert f"{option} {blocker / 'scores'}: " in _one_line(err) and "is a file" in err


# --- '-' is standard output ------------------------------------------------------------------

def test_csv_dash_writes_csv_to_stdout_instead_of_the_table(tmp_path, clips, capsys,
                                                           monkeypatch):
    monkeypatch.chdir(tmp_path)
    a, b = _off(tmp_path / "a.off"), _off(tmp_path / "b.off", 1.1)
    code, out, err = _run(cli.main_score_meshes, [a, b, "--csv", "-", "--metrics", "rmse"],
                          capsys)
    assert code == 0, err
    rows = list(csv.reader(io.StringIO(out)))
    assert rows[0] == ["distorted", "rmse"] and rows[1][0] == str(b) and len(rows) == 2
    assert float(rows[1][1]) > 0
    code, out, err = _run(cli.main_score, [clips["ref"], clips["dist"], "--csv", "-",
                                           "--metrics", "psnr"], capsys)
    assert code == 0, err
    rows = list(csv.reader(io.StringIO(out)))
    assert rows[0] == ["distorted", "frame", "psnr"] and len(rows) == 1 + FRAMES
    assert not (tmp_path / "-").exists()


# --- any file name ---------------------------------------------------------------------------

def test_the_escape_rule():
    from renderer.core.output import csv_text, json_text, safe_text

    name = os.fsdecode(b"d\xff\xfe-\xc3\xa9.mp4")  # two bytes that are not UTF-8, then an e-acute
    assert safe_text(name) == "d\\xff\\xfe-\u00e9.mp4"
    assert safe_text("plain \u00e9") == "plain \u00e9"
    text = json_text({"distorted": name, name: [name]})
    assert json.loads(text) == {"distorted": "d\\xff\\xfe-\u00e9.mp4",
                                "d\\xff\\xfe-\u00e9.mp4": ["d\\xff\\xfe-\u00e9.mp4"]}
    assert csv_text(["distorted"], [[name]]).encode("utf-8") == \
        b"distorted\nd\\xff\\xfe-\xc3\xa9.mp4\n"


@pytest.fixture
def byte_folder(tmp_path) -> bytes:
    folder = os.fsencode(tmp_path)
    probe = folder + b"/\xff"
    try:
        open(probe, "w").close()
    except OSError as exc:  # a file system that insists on UTF-8 names
        pytest.skip(f"this file system refuses a non-UTF-8 file name ({exc})")
    os.remove(probe)
    return folder


def test_scores_of_a_file_whose_name_is_not_utf8_are_written(byte_folder, clips, capsys):
    dist = _clip(byte_folder + b"/dist\xff.mkv", 1)
    shown = os.fsdecode(byte_folder) + "/dist\\xff.mkv"
    out = Path(os.fsdecode(byte_folder))
    code, table, err = _run(cli.main_score, [clips["ref"], dist, "--metrics", "psnr", "--csv",
                                             out / "s.csv", "--json", out / "s.json"], capsys)
    assert code == 0, err
    assert shown in table
    rows = list(csv.reader(io.StringIO((out / "s.csv").read_bytes().decode("utf-8"))))
    assert [r[0] for r in rows[1:]] == [shown] * FRAMES
    assert json.loads((out / "s.json").read_bytes().decode("utf-8"))["results"][0][
        "distorted"] == shown
    ref = _off(byte_folder + b"/ref.off")
    mesh = _off(byte_folder + b"/m\xfe.off", 1.1)
    code, table, err = _run(cli.main_score_meshes, [ref, mesh, "--metrics", "rmse", "--csv",
                                                    out / "m.csv"], capsys)
    assert code == 0, err
    rows = list(csv.reader(io.StringIO((out / "m.csv").read_bytes().decode("utf-8"))))
    assert rows[1][0] == os.fsdecode(byte_folder) + "/m\\xfe.off"
    assert "m\\xfe.off" in table


# --- a full disk, a file-size limit ----------------------------------------------------------

def test_a_full_disk_inside_any_writer_names_the_output_and_leaves_nothing(tmp_path):
    final = tmp_path / "report"
    for is_dir in (False, True):
        with pytest.raises(RendererError) as info, atomic_path(final, is_dir=is_dir) as tmp:
            if is_dir:
                (tmp / "partial.png").write_bytes(b"x")
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        assert str(info.value) == f"{final}: No space left on device"
        assert list(tmp_path.iterdir()) == []


def test_a_full_device_is_named(clips, capsys):
    code, _, err = _run(cli.main_score, [clips["ref"], clips["dist"], "--metrics", "psnr",
                                         "--json", "/dev/full"], capsys)
    assert code == 1 and _one_line(err) == "score-clips: error: /dev/full: No space left on device"
    assert Path("/dev/full").is_char_device()


PROGS = {"main_score": "score-clips", "main_score_meshes": "score-meshes",
         "main_render": "render-turntable", "main_distort": "distort-mesh",
         "main_study": "run-study", "main_analyze": "analyze-study"}


def _argv(main: str, *args: object) -> list[str]:
    return [sys.executable, "-c", f"import cli; cli.{main}()", *map(str, args)]


def _command(main: str, *args: object, limit: int | None = None,
             stdout: int | io.IOBase = subprocess.PIPE) -> subprocess.CompletedProcess:
    """A console script in a child process, with RLIMIT_FSIZE ``limit`` bytes."""

    def limited() -> None:
        if limit is not None:
            resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # the write fails with EFBIG

    return subprocess.run(_argv(main, *args), cwd=REPO, preexec_fn=limited, stdout=stdout,
                          stderr=subprocess.PIPE, text=True, timeout=300)


def test_standard_output_on_a_full_disk_is_named(clips):
    with open("/dev/full", "w") as full:
        result = _command("main_score", clips["ref"], clips["dist"], "--metrics", "psnr",
                          "--json", "-", stdout=full)
    assert result.returncode == 1, result.stderr
    assert result.stderr.strip().splitlines() == [
        "score-clips: error: standard output: No space left on device"]


def test_a_file_size_limit_names_the_output_and_leaves_nothing(tmp_path, clips):
    """RLIMIT_FSIZE, as `ulimit -f` sets it: --json, --csv, a clip (ffmpeg), a distortion
    folder and an analysis report."""
    from _analysis_synthetic import make_study

    model = _cube(tmp_path / "m")
    a, b = _off(tmp_path / "a.off"), _off(tmp_path / "b.off", 1.1)
    study = tmp_path / "study"
    make_study(study, models=("squirrel", "hulk"), observers=3, seed=4,
               columns=("model", "distortion", "mode", "psnr", "status", "error"))
    out = tmp_path / "out"
    out.mkdir()
    cases = [
        (["main_score", clips["ref"], clips["dist"], "--metrics", "psnr", "--json",
          out / "s.json"], 200, out / "s.json", ""),
        (["main_score_meshes", a, b, "--metrics", "rmse", "--csv", out / "m.csv"], 20,
         out / "m.csv", ""),
        (["main_render", model, "-o", out / "clip.mp4", *TINY], 300, out / "clip.mp4",
         " (the file-size limit stopped ffmpeg)"),
        (["main_distort", model, "-o", out / "d", "--quantize", "6"], 500, out / "d", ""),
        (["main_analyze", "--rankings", study / "rankings.csv", "--objective",
          study / "results.csv", "-o", out / "report", "--bootstrap", "0", "-q"], 4000,
         out / "report", ""),
    ]
    for argv, limit, final, tail in cases:
        result = _command(*argv, limit=limit)
        assert result.returncode == 1, result.stderr
        assert result.stderr.strip().splitlines() == [
            f"{PROGS[argv[0]]}: error: {final}: File too large{tail}"], result.stderr
        assert list(out.iterdir()) == [], argv[0]


def _no_tmpfs() -> str | None:
    """Why a small tmpfs cannot be mounted here, or None."""
    if os.geteuid() != 0 or shutil.which("unshare") is None:
        return "needs root and unshare(1) to mount a small tmpfs in a private mount namespace"
    probe = subprocess.run(["unshare", "--mount", "--propagation", "private", "sh", "-c",
                            "mount -t tmpfs -o size=64k tmpfs /mnt"], capture_output=True)
    return None if probe.returncode == 0 else "this container cannot mount a tmpfs"


NO_TMPFS = _no_tmpfs()


@pytest.mark.skipif(NO_TMPFS is not None, reason=str(NO_TMPFS))
def test_a_really_full_disk_names_the_output(tmp_path, clips):
    """The commands the fault tests found, writing to a tmpfs that is full. The tmpfs is
    mounted in a private mount namespace (unshare), so it cannot outlive the test."""
    from _analysis_synthetic import make_study

    model = _cube(tmp_path / "m")
    a, b = _off(tmp_path / "a.off"), _off(tmp_path / "b.off", 1.1)
    manifest = _study_manifest(tmp_path, model)
    study = tmp_path / "study"
    make_study(study, models=("squirrel", "hulk"), observers=3, seed=4,
               columns=("model", "distortion", "mode", "psnr", "status", "error"))
    disk = tmp_path / "disk"
    disk.mkdir()
    commands = [
        (["main_score", clips["ref"], clips["dist"], "--metrics", "psnr", "--json",
          disk / "s.json"], disk / "s.json"),
        (["main_score_meshes", a, b, "--metrics", "rmse", "--csv", disk / "m.csv"],
         disk / "m.csv"),
        (["main_distort", model, "-o", disk / "d", "--quantize", "6"], disk / "d"),
        (["main_study", manifest, "-o", disk / "st", "--quiet"], disk / "st" / "results.csv"),
        (["main_analyze", "--rankings", study / "rankings.csv", "--objective",
          study / "results.csv", "-o", disk / "report", "--bootstrap", "0", "-q"],
         disk / "report"),
    ]
    lines = [f"mount -t tmpfs -o size=32k tmpfs {disk}", f"head -c 32k /dev/zero > {disk}/fill"]
    for k, (argv, _) in enumerate(commands):
        lines.append(f"{shlex.join(_argv(*argv))} 2> {tmp_path}/err{k}; echo $? > "
                     f"{tmp_path}/rc{k}; ls -A {disk} > {tmp_path}/ls{k}")
    script = tmp_path / "full.sh"
    script.write_text("\n".join(lines) + "\n")
    result = subprocess.run(["unshare", "--mount", "--propagation", "private", "sh",
                             str(script)], cwd=REPO, capture_output=True, text=True,
                            timeout=600)
    assert result.returncode == 0, result.stderr
    for k, (argv, final) in enumerate(commands):
        err = (tmp_path / f"err{k}").read_text()
        assert (tmp_path / f"rc{k}").read_text().strip() == "1", err
        assert err.strip().splitlines() == [
            f"{PROGS[argv[0]]}: error: {final}: No space left on device"], err
        left = set((tmp_path / f"ls{k}").read_text().split()) - {"fill", "st"}
        assert not left, left  # nothing partial, no temporary


def test_a_folder_written_into_may_be_an_input_folder_but_not_hold_a_file_it_replaces(tmp_path):
    """run-experiment STUDYDIR --export STUDYDIR writes three CSV files into the study
    folder it reads: allowed, unless one of them is an input."""
    from renderer.core.errors import UsageError
    from renderer.core.output import Output, check_outputs

    exports = tuple(tmp_path / name for name in ("judgments.csv", "rankings.csv"))
    out = Output("--export", tmp_path, folder=True, files=exports)
    check_outputs([out], inputs=[tmp_path, tmp_path / "experiment.sqlite"])
    with pytest.raises(UsageError, match=r"--export .*: would overwrite the input .*rankings"):
        check_outputs([out], inputs=[tmp_path / "rankings.csv"])
    # Replaced as a whole, the same folder is refused.
    with pytest.raises(UsageError, match=r"-o .*: is the input"):
        check_outputs([Output("-o", tmp_path, folder=True, replaces=True)], inputs=[tmp_path])
