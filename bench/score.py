"""Benchmark score_clips against ffmpeg's own metric filters on 1920x1080 H.264 pairs.

    python bench/score.py [--frames 450] [--repeats 3] [--workdir DIR] [--pairs ...]
                          [--baseline-commit COMMIT] [--cases all,ffmpeg,...]

Makes (once, cached in --workdir) a reference clip from ffmpeg's testsrc2 pattern, encoded
with libx264 CRF 18, and two distorted versions: "noise" (temporal noise sigma 12, CRF 23,
a heavy-to-decode clip that differs everywhere) and "crf35" (the reference re-encoded at CRF
35); and the study's own case twice, shaded turntables at CRF 18 of a model against a
distorted copy framed identically: "render" (the built-in demo model, simplified by half,
texture at JPEG quality 30) and "bob" (../shared's bob, positions quantised to 7 bits).
Then, for each pair, in the same run and interleaved so that machine noise hits all cases
alike, it times (wall clock, median over --repeats):

* ours, all three metrics (psnr, msssim, dct) on Y, and ours, PSNR only;
* ffmpeg: the psnr and ssim filters in one graph, and the psnr filter alone (the peers of
  the targets);
* ours, decoding alone: both clips decoded in lock-step exactly as score_clips decodes
  them (same threads), nothing scored: the frames/s no metric can beat;
* ffmpeg: libvmaf's float_ms_ssim (--vmaf-pairs, one repeat);
* with --baseline-commit C: the scorer of commit C, all three metrics, run from its own
  source tree (``git archive``; its CPU includes any decoder processes it starts), on
  --baseline-pairs; printed as ours against it, per run and of the medians (e.g. 817c02a,
  the scorer before issue 12: the "noise" pair must not regress).

It prints the fraction of each metric's work skipped because the input was identical
(PSNR rows, MS-SSIM filtered positions over all scales, Video-DCT blocks).

Then a floor (``--floor-frames`` pairs, one thread): the CPU per frame of our two decoders
alone, of each metric as it runs, and of the least the definitions ask on full frames
(MS-SSIM's four Gaussian-filtered maps at five scales, Video-DCT's block transforms).

Each case runs in its own subprocess; its peak RSS is its ru_maxrss (the Python process,
which decodes in process). Peak RSS is measured for a --short (150) and a --frames (450)
pair: memory must not grow with clip length.
Targets (issue 12): "render" all metrics >= 1.0x ffmpeg psnr+ssim and PSNR >= 1.0x ffmpeg
psnr; "noise" all metrics no slower than the scorer before issue 12 (--baseline-commit
817c02a; 0.43x ffmpeg when the target was set); peak RSS < 500 MB and flat.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

import imageio_ffmpeg

FFMPEG = imageio_ffmpeg.get_ffmpeg_exe()
PY = sys.executable
REPO = Path(__file__).resolve().parents[1]

OURS = r"""
import json, resource, sys, time
sys.path.insert(0, {repo!r})
from renderer.metrics import score_clips
import renderer
assert renderer.__file__.startswith({repo!r}), renderer.__file__  # not the installed copy
t0 = time.perf_counter()
r = score_clips({ref!r}, {dist!r}, metrics={metrics!r}, progress=False)
dt = time.perf_counter() - t0
me = resource.getrusage(resource.RUSAGE_SELF)
kids = resource.getrusage(resource.RUSAGE_CHILDREN)  # decoders of a scorer that pipes
print(json.dumps({{"seconds": dt, "frames": r["results"][0]["frames"],
    "self_kb": me.ru_maxrss, "cpu": me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime,
    "skipped": r["results"][0].get("skipped", {{}}), "luma": r.get("luma"),
    "means": {{k: v["mean"] for k, v in r["results"][0]["metrics"].items()}}}}))
"""

DECODE = r"""
import json, resource, sys, threading, time
sys.path.insert(0, {repo!r})
from pathlib import Path
from renderer.io.decode import probe
from renderer.metrics.video.score import _lockstep
paths = [Path({ref!r}), Path({dist!r})]
t0 = time.perf_counter()
infos = [probe(p, count_frames=True) for p in paths]
frames = sum(1 for _ in _lockstep(paths, infos, "y", [None, None], infos[0].frames,
                                  threading.Event()))
dt = time.perf_counter() - t0
me = resource.getrusage(resource.RUSAGE_SELF)
print(json.dumps({{"seconds": dt, "frames": frames, "self_kb": me.ru_maxrss,
                  "cpu": me.ru_utime + me.ru_stime}}))
"""

PEER = r"""
import json, resource, subprocess, sys, time
t0 = time.perf_counter()
subprocess.run({cmd!r}, check=True)
dt = time.perf_counter() - t0
kids = resource.getrusage(resource.RUSAGE_CHILDREN)
print(json.dumps({{"seconds": dt, "self_kb": kids.ru_maxrss,
    "cpu": kids.ru_utime + kids.ru_stime}}))
"""


FLOOR = r"""
import json, resource, sys, time
sys.path.insert(0, {repo!r})
import cv2, numpy as np
from threadpoolctl import threadpool_limits
from renderer.metrics.video.changes import find_changes
from renderer.metrics.video.dct import _CHUNK, _PLAIN_DCT, video_dct_many
from renderer.metrics.video.msssim import WEIGHTS, downsample, gaussian_1d, msssim_counted
from renderer.metrics.video.psnr import mse
from renderer.metrics.video.score import _frame_scores
from renderer.io.decode import iter_frames

def cpu():
    me = resource.getrusage(resource.RUSAGE_SELF)
    return me.ru_utime + me.ru_stime

decode, pairs = {{}}, []
for name in ("ref", "dist"):
    start, frames = cpu(), 0
    for i, frame in enumerate(iter_frames({paths!r}[name], threads=1)):
        frames += 1
        if name == "ref" and i < {n}:
            pairs.append([frame.copy(), None])
        elif name == "dist" and i < {n}:
            pairs[i][1] = frame.copy()
    decode[name] = 1000 * (cpu() - start) / frames

changes = [find_changes(a, b) for a, b in pairs]

def per_frame(fn):
    # CPU ms per frame pair of fn(ref, dist, changes): the least of three passes (the
    # machine's noise only adds)
    best = float("inf")
    for _ in range(3):
        start = time.process_time()
        for (a, b), c in zip(pairs, changes):
            fn(a, b, c)
        best = min(best, 1000 * (time.process_time() - start) / len(pairs))
    return best

computed = np.mean([msssim_counted(a, b, changed=c.samples)[1] / msssim_counted(a, b)[2]
                    for (a, b), c in zip(pairs, changes)])
def needed(a, b):
    # fraction of all scales' positions whose 11x11 window sees a differing sample: what
    # any exact skipping must filter (the changed samples' dilation by the window)
    v, seen, total = a.astype(np.float32) - b, 0, 0
    for _ in WEIGHTS:
        h, w = v.shape
        hit = cv2.dilate((v != 0).astype(np.uint8), np.ones((11, 11), np.uint8), anchor=(0, 0))
        seen += int(np.count_nonzero(hit[:h - 10, :w - 10]))
        total += (h - 10) * (w - 10)
        v = downsample(v)
    return seen / total
needed_fraction = float(np.mean([needed(a, b) for a, b in pairs]))
g = gaussian_1d().astype(np.float32)
def filtering_floor(a, b, c):
    u = a.astype(np.float32)
    for _ in WEIGHTS:
        out = np.empty_like(u)
        for _ in range(4):  # mu_u, mu_v, w*u^2, w*v^2: the fewest maps the formulas allow
            cv2.sepFilter2D(u, -1, g, g, dst=out)
        u = downsample(u)
rows = np.zeros((pairs[0][0].size // 64, 64), np.float32)
out = np.empty_like(rows)
rows64, out64 = rows.astype(np.float64), out.astype(np.float64)
def transform_floor(a, b, c):  # every block, as a chunk whose blocks all changed: float32
    for _ in range(2):
        np.matmul(rows, _PLAIN_DCT.astype(np.float32), out=out)
def changed_transform_floor(a, b, c):
    # the products video_dct_many runs: chunks of whole block rows in which every block
    # changed, whole in float32; the changed blocks of the other chunks in float64
    blocks = c.blocks
    step = max(1, _CHUNK // blocks.shape[1])
    whole = np.repeat(np.logical_and.reduceat(blocks.all(axis=1), np.arange(0, len(blocks),
                                                                              step)), step)
    n32 = int(blocks[whole[:len(blocks)]].size)
    n64 = -(-int(blocks[~whole[:len(blocks)]].sum()) // 8) * 8
    for _ in range(2):
        np.matmul(rows[:n32], _PLAIN_DCT.astype(np.float32), out=out[:n32])
        np.matmul(rows64[:n64], _PLAIN_DCT, out=out64[:n64])

cv2.setNumThreads(1)
cv2.ipp.setUseIPP(False)  # as score_clips runs them
with threadpool_limits(1):
    result = {{"decode_ref": decode["ref"], "decode_dist": decode["dist"],
              "changes": per_frame(lambda a, b, c: find_changes(a, b).blocks),
              "psnr": per_frame(lambda a, b, c: mse(a, b, rows=c.row_bands())),
              "psnr_alone": per_frame(lambda a, b, c: mse(a, b)),
              "msssim": per_frame(lambda a, b, c: msssim_counted(a, b, changed=c.samples)),
              "dct": per_frame(lambda a, b, c: video_dct_many(a, [b], changed=[c.blocks])),
              "all": per_frame(lambda a, b, c: _frame_scores(
                  a, [b], ("psnr", "msssim", "dct"), "y")),
              "msssim_full": per_frame(lambda a, b, c: msssim_counted(a, b, skip=False)),
              "msssim_filter_floor": per_frame(filtering_floor),
              "msssim_computed": float(computed),
              "msssim_needed": needed_fraction,
              "dct_changed": float(np.mean([c.blocks.mean() for c in changes])),
              "dct_transform_floor": per_frame(transform_floor),
              "dct_changed_floor": per_frame(changed_transform_floor)}}
print(json.dumps(result))
"""


def floor(ref: Path, dist: Path, frames: int) -> dict:
    code = FLOOR.format(repo=str(REPO), paths={"ref": str(ref), "dist": str(dist)}, n=frames)
    res = subprocess.run([PY, "-c", code], check=True, capture_output=True, text=True)
    return json.loads(res.stdout.strip().splitlines()[-1])


def ffmpeg(*args: str) -> None:
    subprocess.run([FFMPEG, "-hide_banner", "-v", "error", "-y", *args], check=True)


def make_pair(work: Path, frames: int) -> dict[str, Path]:
    ref = work / f"ref_{frames}.mp4"
    out = {"ref": ref, "noise": work / f"noise_{frames}.mp4", "crf35": work / f"crf35_{frames}.mp4"}
    if not ref.exists():
        print(f"making {ref} ...", file=sys.stderr)
        ffmpeg("-f", "lavfi", "-i", "testsrc2=size=1920x1080:rate=30", "-frames:v", str(frames),
               "-c:v", "libx264", "-preset", "veryfast", "-crf", "18", "-pix_fmt", "yuv420p",
               str(ref))
    if not out["noise"].exists():
        print(f"making {out['noise']} ...", file=sys.stderr)
        ffmpeg("-i", str(ref), "-vf", "noise=alls=12:allf=t", "-c:v", "libx264", "-preset",
               "veryfast", "-crf", "23", "-pix_fmt", "yuv420p", str(out["noise"]))
    if not out["crf35"].exists():
        print(f"making {out['crf35']} ...", file=sys.stderr)
        ffmpeg("-i", str(ref), "-c:v", "libx264", "-preset", "veryfast", "-crf", "35",
               "-pix_fmt", "yuv420p", str(out["crf35"]))
    return out


RENDER_PAIR = r"""
import json, sys
from pathlib import Path
sys.path.insert(0, {repo!r})
from renderer import distort, render_turntable
from renderer.render.turntable import demo_model_path
ref, dist, work, seconds = Path({ref!r}), Path({dist!r}), Path({work!r}), {seconds!r}
model = Path({model!r}) if {model!r} else demo_model_path()
options = json.loads({options!r})
if not ref.exists():
    render_turntable(model, "shaded", ref, duration=seconds, progress=False, **options)
if not dist.exists():
    out = work / (dist.stem + "_model")
    info = distort(model, out, **json.loads({distortion!r}), **options)
    render_turntable(out / info["output"]["model"], "shaded", dist, duration=seconds,
                     camera_from=ref.with_suffix(".json"), progress=False)
"""

SHARED = REPO.parent / "shared" / "assets"
# The study's own case, twice: a shaded turntable at 1080p (CRF 18) against a distorted copy
# of the model framed identically. "render": the built-in demo model, half its vertices
# removed and its texture at JPEG quality 30; "bob": a real model (../shared) with its
# positions quantised to 7 bits, or the demo model smoothed when ../shared is absent.
RENDER_PAIRS = {
    "render": (None, {}, {"simplify": 0.5, "jpeg": 30}),
    "bob": ((SHARED / "bob" / "bob_tri.obj", {}, {"quantize": 7})
            if (SHARED / "bob" / "bob_tri.obj").is_file() else (None, {}, {"smooth": 5})),
}


def make_render_pair(work: Path, frames: int, name: str) -> dict[str, Path]:
    """Reference and distorted turntable of RENDER_PAIRS[name]. Rendered in a child process:
    Linux carries a process's peak RSS across fork and exec, so rendering here would inflate
    every later child's figure."""
    model, options, distortion = RENDER_PAIRS[name]
    ref, dist = work / f"{name}_ref_{frames}.mp4", work / f"{name}_dist_{frames}.mp4"
    if not (ref.exists() and dist.exists()):
        print(f"rendering {ref.name} and {dist.name} ...", file=sys.stderr)
        subprocess.run([PY, "-c", RENDER_PAIR.format(
            repo=str(REPO), ref=str(ref), dist=str(dist), work=str(work), seconds=frames / 30,
            model=str(model or ""), options=json.dumps(options),
            distortion=json.dumps(distortion))], check=True)
    return {"ref": ref, name: dist}


def baseline_tree(work: Path, commit: str) -> Path:
    """The project as it was at ``commit`` (``git archive``, extracted once into ``work``):
    the scorer to A/B against, run from its own source tree."""
    full = subprocess.run(["git", "-C", str(REPO), "rev-parse", "--verify", f"{commit}^{{commit}}"],
                          check=True, capture_output=True, text=True).stdout.strip()
    tree = work / f"baseline-{full[:10]}"
    if not (tree / "renderer").is_dir():
        tmp = work / f".baseline-{full[:10]}.partial"
        subprocess.run(["rm", "-rf", str(tmp)], check=True)
        tmp.mkdir()
        archive = subprocess.run(["git", "-C", str(REPO), "archive", full], check=True,
                                 capture_output=True).stdout
        subprocess.run(["tar", "-x", "-C", str(tmp)], input=archive, check=True)
        tmp.rename(tree)
    return tree


def run_case(kind: str, ref: Path, dist: Path, baseline: Path | None = None) -> dict:
    if kind in ("all", "psnr", "baseline"):
        metrics = ["psnr"] if kind == "psnr" else ["psnr", "msssim", "dct"]
        repo = baseline if kind == "baseline" else REPO
        assert repo is not None
        code = OURS.format(repo=str(repo), ref=str(ref), dist=str(dist), metrics=metrics)
    elif kind == "decode":
        code = DECODE.format(repo=str(REPO), ref=str(ref), dist=str(dist))
    else:
        graph = {"ffmpeg": "[1:v]split[r1][r2];[0:v][r1]psnr[d];[d][r2]ssim",
                 "ffmpeg_psnr": "[0:v][1:v]psnr",
                 "vmaf": "[0:v][1:v]libvmaf=feature=name=float_ms_ssim:n_threads="
                         f"{os.cpu_count()}"}[kind]
        cmd = [FFMPEG, "-hide_banner", "-v", "error", "-i", str(dist), "-i", str(ref),
               "-lavfi", graph, "-f", "null", "-"]
        code = PEER.format(cmd=cmd)
    res = subprocess.run([PY, "-c", code], check=True, capture_output=True, text=True)
    return json.loads(res.stdout.strip().splitlines()[-1])


CASES = ("all", "psnr", "ffmpeg", "ffmpeg_psnr", "decode")
NAMES = {"all": "ours: psnr+msssim+dct", "psnr": "ours: psnr", "baseline": "baseline: all three",
         "ffmpeg": "ffmpeg psnr+ssim filters", "ffmpeg_psnr": "ffmpeg psnr filter",
         "decode": "ours: decoding alone", "vmaf": "libvmaf float_ms_ssim"}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=450)
    ap.add_argument("--short", type=int, default=150, help="frames of the second RSS case")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--workdir", type=Path, default=Path("/tmp/score-bench"))
    ap.add_argument("--pairs", default="noise,crf35,render,bob")
    ap.add_argument("--floor-frames", type=int, default=30,
                    help="frame pairs timed for the floor (0: skip it)")
    ap.add_argument("--vmaf-pairs", default="noise",
                    help="pairs on which to run the slow (~1-5 frames/s) libvmaf peer, once "
                         "('' for none)")
    ap.add_argument("--baseline-commit", metavar="COMMIT",
                    help="also time the scorer of COMMIT (all three metrics, its own source "
                         "tree, interleaved with ours) and print ours against it: e.g. "
                         "817c02a, the scorer before issue 12")
    ap.add_argument("--baseline-pairs", default="noise,render",
                    help="pairs on which --baseline-commit's scorer is timed")
    ap.add_argument("--cases", default=",".join(CASES),
                    help="cases timed per pair (all and ffmpeg are always run: the ratios' "
                         "reference)")
    args = ap.parse_args()
    baseline = baseline_tree(args.workdir, args.baseline_commit) if args.baseline_commit \
        else None
    args.workdir.mkdir(parents=True, exist_ok=True)
    pairs = args.pairs.split(",")
    clips = {}
    for frames in (args.frames, args.short):
        made = make_pair(args.workdir, frames)
        for pair in pairs:
            clips[pair, frames] = (make_render_pair(args.workdir, frames, pair)
                                   if pair in RENDER_PAIRS else made)
    n = args.frames
    print(f"# score-clips bench: {n} frames 1920x1080 H.264, {os.cpu_count()} cores, "
          f"load average at start {os.getloadavg()[0]:.2f}")
    summary = {}
    for pair in pairs:
        ref, dist = clips[pair, n]["ref"], clips[pair, n][pair]
        kinds = dict.fromkeys(["all", "ffmpeg", *args.cases.split(",")])
        if unknown := set(kinds) - set(CASES):
            ap.error(f"--cases: unknown {', '.join(sorted(unknown))}")
        if baseline is not None and pair in args.baseline_pairs.split(","):
            kinds["baseline"] = None
        times: dict[str, list[float]] = {k: [] for k in kinds}
        cpu: dict[str, list[float]] = {k: [] for k in times}
        last: dict[str, dict] = {}
        for _ in range(args.repeats):
            for kind in times:
                r = run_case(kind, ref, dist, baseline)
                print(f"  {pair} {kind}: {r['seconds']:.2f} s, cpu {r['cpu']:.1f} s",
                      file=sys.stderr, flush=True)
                times[kind].append(r["seconds"])
                cpu[kind].append(r["cpu"])
                last[kind] = r
        if pair in args.vmaf_pairs.split(","):
            r = run_case("vmaf", ref, dist)
            times["vmaf"], cpu["vmaf"] = [r["seconds"]], [r["cpu"]]
        fps = {k: n / statistics.median(v) for k, v in times.items()}
        fpc = {k: n / statistics.median(v) for k, v in cpu.items()}
        nan = float("nan")
        print(f"\n## pair '{pair}' ({dist.name} vs {ref.name}); "
              f"scores: {json.dumps(last['all']['means'])}")
        print(f"luma: {last['all']['luma']}")
        skipped = last["all"]["skipped"]
        print("skipped (identical input): " + ", ".join(
            f"{k} {100 * v:.1f} %" for k, v in skipped.items())
            + " (psnr: rows; msssim: filtered positions, all scales; dct: 8x8 blocks)")
        print(f"{'case':30} {'frames/s':>9} {'vs psnr+ssim':>13} {'vs psnr':>8}"
              f" {'frames/cpu-s':>13} {'cpu vs psnr+ssim':>17} {'cpu vs psnr':>12}  runs (s)")
        for k, v in fps.items():
            runs = " ".join(f"{t:.2f}" for t in times[k])
            print(f"{NAMES[k]:30} {v:9.1f} {v / fps['ffmpeg']:12.2f}x "
                  f"{v / fps.get('ffmpeg_psnr', nan):7.2f}x {fpc[k]:13.1f} "
                  f"{fpc[k] / fpc['ffmpeg']:16.2f}x {fpc[k] / fpc.get('ffmpeg_psnr', nan):11.2f}x"
                  f"  {runs}")
        summary[pair] = {"all": fps["all"] / fps["ffmpeg"], "all_cpu": fpc["all"] / fpc["ffmpeg"],
                         "skipped": skipped}
        if "baseline" in times:
            # per run, ours against the baseline run next to it: the machine's noise hits
            # both alike; then the median of those ratios and the ratio of the medians
            wall = [b / a for a, b in zip(times["all"], times["baseline"], strict=True)]
            cpus = [b / a for a, b in zip(cpu["all"], cpu["baseline"], strict=True)]
            summary[pair]["baseline"] = (
                f"ours vs baseline {args.baseline_commit} (all three metrics, >1 = ours "
                f"faster): wall {fps['all'] / fps['baseline']:.2f}x (per-run "
                f"{' '.join(f'{x:.2f}' for x in wall)}, median {statistics.median(wall):.2f}), "
                f"CPU {fpc['all'] / fpc['baseline']:.2f}x (per-run "
                f"{' '.join(f'{x:.2f}' for x in cpus)}, median {statistics.median(cpus):.2f})")
            print(summary[pair]["baseline"])
        if not set(CASES) <= set(times):
            print(f"load average now {os.getloadavg()[0]:.2f}")
            continue
        short = run_case("all", clips[pair, args.short]["ref"], clips[pair, args.short][pair])
        mb = 1024.0
        print(f"peak RSS, ours all metrics (decoders in process): {args.short} frames "
              f"{short['self_kb'] / mb:.0f} MB, {n} frames {last['all']['self_kb'] / mb:.0f} MB;"
              f" ffmpeg psnr+ssim {last['ffmpeg']['self_kb'] / mb:.0f} MB")
        summary[pair].update({"psnr": fps["psnr"] / fps["ffmpeg_psnr"],
                              "psnr_cpu": fpc["psnr"] / fpc["ffmpeg_psnr"],
                              "decode": fps["decode"] / fps["ffmpeg"],
                              "rss": (short["self_kb"] / mb, last["all"]["self_kb"] / mb)})
        if args.floor_frames:
            f = floor(ref, dist, args.floor_frames)
            summary[pair]["floor"] = report_floor(f, fps, cpu, n, args.floor_frames)
        print(f"load average now {os.getloadavg()[0]:.2f}")
    print("\ntargets: render all >= 1.0x ffmpeg psnr+ssim, psnr >= 1.0x ffmpeg psnr; noise all "
          ">= 1.0x the scorer before issue 12 (--baseline-commit 817c02a; 0.43x ffmpeg then); "
          "peak RSS < 500 MB, flat in length")
    for pair, s in summary.items():
        line = f"  {pair}: all {s['all']:.2f}x (cpu {s['all_cpu']:.2f}x)"
        if "psnr" in s:
            line += (f", psnr {s['psnr']:.2f}x (cpu {s['psnr_cpu']:.2f}x), decoding alone (as "
                     f"run) {s['decode']:.2f}x; RSS {s['rss'][0]:.0f} / {s['rss'][1]:.0f} MB")
        print(line)
        for key in ("baseline", "floor"):
            if key in s:
                print(f"    {s[key]}")


def report_floor(f: dict, fps: dict, cpu: dict, n: int, pairs: int) -> str:
    """Print where a frame pair's CPU goes and what 1.0x would need; return the floor line.

    The budget of a case is what ffmpeg's whole run spends per frame pair, in CPU (like for
    like on a loaded machine) and in core-time on this machine's cores (its wall time
    times the cores: what a perfectly parallel run of ours could spend)."""
    cores = len(os.sched_getaffinity(0))
    decode = f["decode_ref"] + f["decode_dist"]
    filter_changed = f["msssim_computed"] * f["msssim_filter_floor"]
    filter_needed = f["msssim_needed"] * f["msssim_filter_floor"]
    transform_changed = f["dct_changed_floor"]
    print(f"CPU ms per frame pair (one thread, least of 3 passes over {pairs} pairs): decode "
          f"ref {f['decode_ref']:.1f} + dist {f['decode_dist']:.1f} = {decode:.1f}; change map "
          f"{f['changes']:.2f}; psnr {f['psnr']:.2f} (whole frame {f['psnr_alone']:.2f}); "
          f"msssim {f['msssim']:.1f} (computes {100 * f['msssim_computed']:.1f} % of the "
          f"positions; every position {f['msssim_full']:.1f}; its Gaussian filtering alone: "
          f"every position {f['msssim_filter_floor']:.1f}, the positions it computes "
          f"{filter_changed:.1f}, only the {100 * f['msssim_needed']:.1f} % whose window sees "
          f"a change {filter_needed:.1f}); dct {f['dct']:.1f} (transforms "
          f"{100 * f['dct_changed']:.1f} % of the blocks; the bare products: of every block, "
          f"float32, {f['dct_transform_floor']:.1f}; of the blocks it transforms "
          f"{transform_changed:.1f}); all three as "
          f"scored {f['all']:.1f}")
    lines = []
    for case, peer, ours, what in (("all", "ffmpeg", f["all"], "all three metrics"),
                                   ("psnr", "ffmpeg_psnr", f["psnr_alone"], "psnr")):
        cpu_budget = 1000 * statistics.median(cpu[peer]) / n
        core_budget = cores * 1000 / fps[peer]
        ours_cpu = 1000 * statistics.median(cpu[case]) / n
        name = NAMES[peer]
        print(f"{what}: {name} spends {cpu_budget:.1f} ms CPU per frame pair, decoding "
              f"included ({core_budget:.1f} ms of core-time on {cores} cores); ours "
              f"{ours_cpu:.1f} (decode {decode:.1f} + {what} {ours:.1f} + pipeline "
              f"{ours_cpu - decode - ours:.1f}). 1.0x needs {what} <= "
              f"{cpu_budget - decode:.1f} ms CPU ({core_budget - decode:.1f} of core-time)")
        if fps[case] < fps[peer]:
            if decode >= min(cpu_budget, core_budget):
                lines.append(f"{case}: the floor is decoding alone, {decode:.1f} ms CPU per "
                             f"frame pair >= {name}'s {cpu_budget:.1f} ms")
            elif case == "all":
                lines.append(f"{case}: floor = the metrics' changed-region work {ours:.1f} "
                             f"ms/frame (of which MS-SSIM's Gaussian filtering of the "
                             f"positions it computes {filter_changed:.1f} ms, Video-DCT's "
                             f"products of the changed blocks {transform_changed:.1f} ms), "
                             f"decode {decode:.1f} ms/frame; 1.0x needs the metrics <= "
                             f"{cpu_budget - decode:.1f} ms CPU, and filtering only the "
                             f"positions whose window sees a change would still take "
                             f"{filter_needed:.1f} ms")
            else:
                lines.append(f"{case}: decode {decode:.1f} + squared-error sum {ours:.2f} + "
                             f"pipeline {ours_cpu - decode - ours:.1f} ms CPU/frame against "
                             f"{name}'s {cpu_budget:.1f}: the floor is decoding plus the "
                             f"pipeline (threads, queues, frame hand-over)")
    return "; ".join(lines) or "targets met"


if __name__ == "__main__":
    main()
