"""Seconds and peak memory per mesh metric on a 250k-vertex textured mesh, against
pymeshlab's curvature and Hausdorff filters on the same pair.

The reference is bench/_common.generated_model (a displaced UV sphere of ~250k points with
a 4096² texture: the size of the study's Dwarf). Its distorted versions come from the
project's own distortions: Laplacian smoothing (renderer.distortions.smooth, 5 iterations) and
quadric simplification to 50 % (renderer.distortions.simplify), the texture JPEG-compressed at
quality 30 so the texture metrics have something to measure.

Each measurement runs in a forked child process (nothing cached between metrics, and its
own peak RSS); ours and pymeshlab's alternate within each repeat so they share the
machine's load, and the table gives medians. The peer is what MSDM2's C++ building blocks
cost there: ``compute_curvature_principal_directions_per_vertex`` on both meshes (method
"Normal Cycles", the tensor MSDM2 uses; "Quadric Fitting", the filter's default, is timed
too) plus ``get_hausdorff_distance`` in both directions (vertex samples: the
correspondences symmetric MSDM2 needs).

Targets (issue 13): msdm2 within 3x of the peer and under 60 s, sdcd under 60 s, peak RSS
under 4 GiB. Where one is missed, the floor of the step that stops it is printed.

    python bench/mesh_metrics.py [--repeats 3] [--rings 499 --segments 502] [--texture 4096]
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import resource
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import generated_model  # noqa: E402

from renderer.metrics.mesh.surface import Surface, surface_from_model  # noqa: E402

METRICS = ("rmse", "hausdorff", "msdm2", "sdcd", "texture_msssim", "fqm", "cm1", "cm2")
GIB = 1 << 30


def _cpu() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def _child(fn: Callable[[], dict], conn) -> None:  # noqa: ANN001 - a Connection
    t0, c0 = time.perf_counter(), _cpu()
    extra = fn() or {}
    seconds, cpu = time.perf_counter() - t0, _cpu() - c0
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    conn.send({"seconds": seconds, "cpu": cpu, "rss": rss, **extra})
    conn.close()


def in_child(fn: Callable[[], dict]) -> dict:
    ctx = multiprocessing.get_context("fork")
    parent, child = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=_child, args=(fn, child))
    proc.start()
    result = parent.recv()
    proc.join()
    return result


def fresh(surface: Surface) -> Surface:
    return Surface(surface.source, surface.points, surface.faces, surface.file_vertex,
                   model=surface.model, face_material=surface.face_material,
                   face_uvs=surface.face_uvs)


def ours(ref: Surface, dist: Surface, name: str) -> Callable[[], dict]:
    def run() -> dict:
        from renderer.metrics import score_meshes

        r = score_meshes(fresh(ref), fresh(dist), metrics=[name])
        return {"value": r["results"][0]["metrics"][name]["value"]}
    return run


def all_metrics(ref: Surface, dist: Surface) -> Callable[[], dict]:
    def run() -> dict:
        from renderer.metrics import score_meshes

        score_meshes(fresh(ref), fresh(dist))
        return {}
    return run


def msdm2_steps(ref: Surface, dist: Surface, full: bool) -> Callable[[], dict]:
    """MSDM2's steps in order, each on the previous ones' cached results."""
    def run() -> dict:
        from renderer.metrics.mesh.correspondence import vertex_projection
        from renderer.metrics.mesh.curvature import mean_curvatures
        from renderer.metrics.mesh.msdm2 import NEIGHBOURHOOD, SCALES, msdm2
        from renderer.metrics.mesh.neighbourhood import pairs

        a, b = fresh(ref), fresh(dist)
        radii = [a.maxdim * s for s in SCALES]
        steps = {}
        t = time.perf_counter()
        vertex_projection(b, a)
        vertex_projection(a, b)
        steps["closest points (libigl, both ways)"] = time.perf_counter() - t
        t = time.perf_counter()
        mean_curvatures(a, radii)
        mean_curvatures(b, radii)
        steps["curvature (3 scales, both meshes)"] = time.perf_counter() - t
        t = time.perf_counter()
        for s in (a, b):
            pairs(s.points, s.components, NEIGHBOURHOOD * max(radii))
        steps["k-d tree ball pairs alone (both meshes)"] = time.perf_counter() - t
        if full:
            t = time.perf_counter()
            msdm2(a, b)
            steps["neighbourhood statistics (rest)"] = time.perf_counter() - t
        return {"steps": steps}
    return run


def sdcd_floor(ref: Surface, dist: Surface) -> Callable[[], dict]:
    """SDCD's neighbourhood sums alone (the grid blocks' distances, masks and moment
    products on both cores), and how many (row, candidate) entries they compute."""
    def run() -> dict:
        from renderer.metrics.mesh.neighbourhood import blocks
        from renderer.metrics.mesh.sdcd import EPSILON, MULTIPLES, ball_moments

        d = fresh(dist)
        hoods = [ref.maxdim * EPSILON * m for m in MULTIPLES]
        area = float(d.face_areas.sum())
        t = time.perf_counter()
        ball_moments(d.points, d.components, area, hoods, [np.zeros(len(d.points))] * 3)
        seconds = time.perf_counter() - t
        entries = sum(len(b.rows) * (b.width(max(hoods)) + sum(b.width(h) for h in hoods))
                      for b in blocks(d.points, d.components, max(hoods), area))
        return {"pairs": entries, "sums": seconds}
    return run


def peer(ref: Surface, dist: Surface, method: str) -> Callable[[], dict]:
    def run() -> dict:
        import pymeshlab

        ms = pymeshlab.MeshSet()
        ms.add_mesh(pymeshlab.Mesh(ref.points, ref.faces.astype(np.int32)))
        ms.add_mesh(pymeshlab.Mesh(dist.points, dist.faces.astype(np.int32)))
        parts = {}
        t = time.perf_counter()
        for k in (0, 1):
            ms.set_current_mesh(k)
            ms.compute_curvature_principal_directions_per_vertex(method=method)
        parts["curvature"] = time.perf_counter() - t
        t = time.perf_counter()
        ms.get_hausdorff_distance(sampledmesh=1, targetmesh=0)
        ms.get_hausdorff_distance(sampledmesh=0, targetmesh=1)
        parts["hausdorff"] = time.perf_counter() - t
        return {"parts": parts}
    return run


def median(runs: list[dict], key: str = "seconds") -> float:
    return statistics.median(r[key] for r in runs)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--rings", type=int, default=499)
    parser.add_argument("--segments", type=int, default=502)
    parser.add_argument("--texture", type=int, default=4096)
    parser.add_argument("--cases", default="smoothed,simplified",
                        help="comma-separated: smoothed, simplified")
    parser.add_argument("--all", action="store_true",
                        help="also time all metrics in one call, and MSDM2's statistics step")
    args = parser.parse_args()

    from renderer.distortions.simplify import simplify
    from renderer.distortions.smooth import smooth
    from renderer.distortions.texture import jpeg

    model = generated_model(args.rings, args.segments, args.texture)
    ref = surface_from_model(model)
    wanted = args.cases.split(",")
    cases = {}
    if "smoothed" in wanted:
        cases["smoothed x5"] = jpeg(smooth(model, 5)[0], 30)[0]
    if "simplified" in wanted:
        cases["simplified 50%"] = jpeg(simplify(model, 0.5)[0], 30)[0]
    print(f"reference: {len(ref.points)} points, {len(ref.faces)} faces, texture "
          f"{args.texture}²; {args.repeats} repeats, medians; load average "
          f"{os.getloadavg()[0]:.2f} at start")
    for label, distorted in cases.items():
        dist = surface_from_model(distorted)
        print(f"\n== {label}: {len(dist.points)} points, {len(dist.faces)} faces")
        runs: dict[str, list[dict]] = {}
        for _ in range(args.repeats):
            for method in ("Normal Cycles", "Quadric Fitting"):
                runs.setdefault(f"peer {method}", []).append(in_child(peer(ref, dist, method)))
            for name in METRICS:
                runs.setdefault(name, []).append(in_child(ours(ref, dist, name)))
            if args.all:
                runs.setdefault("all (shared work)", []).append(
                    in_child(all_metrics(ref, dist)))
            runs.setdefault("msdm2 steps", []).append(
                in_child(msdm2_steps(ref, dist, args.all)))
            runs.setdefault("sdcd floor", []).append(in_child(sdcd_floor(ref, dist)))
        nc = median(runs["peer Normal Cycles"])
        qf = median(runs["peer Quadric Fitting"])
        print(f"{'step':<36} {'s':>8} {'cpu s':>8} {'/ peer NC':>10} {'peak RSS':>10}  value")
        for name in (*METRICS, *(["all (shared work)"] if args.all else [])):
            s = median(runs[name])
            cpu = median(runs[name], "cpu")
            rss = max(r["rss"] for r in runs[name]) / GIB
            value = runs[name][0].get("value")
            shown = "" if value is None else f"{value:.6g}"
            print(f"{name:<36} {s:8.2f} {cpu:8.2f} {s / nc:9.2f}x {rss:8.2f} GiB  {shown}")
        for method, seconds in (("Normal Cycles", nc), ("Quadric Fitting", qf)):
            parts = runs[f"peer {method}"]
            curv = statistics.median(r["parts"]["curvature"] for r in parts)
            haus = statistics.median(r["parts"]["hausdorff"] for r in parts)
            rss = max(r["rss"] for r in parts) / GIB
            cpu = median(parts, "cpu")
            print(f"{'pymeshlab ' + method:<36} {seconds:8.2f} {cpu:8.2f} {'':>10} {rss:8.2f} GiB  "
                  f"(curvature x2 {curv:.2f} s + Hausdorff x2 {haus:.2f} s)")
        print("msdm2 steps (median s):")
        for step in runs["msdm2 steps"][0]["steps"]:
            s = statistics.median(r["steps"][step] for r in runs["msdm2 steps"])
            print(f"    {step:<44} {s:8.2f}")
        msdm2_s = median(runs["msdm2"])
        sdcd_s = median(runs["sdcd"])
        floor_runs = runs["sdcd floor"]
        ratio = msdm2_s / nc
        print(f"targets: msdm2 {ratio:.2f}x peer NC (<= 3) and {msdm2_s:.1f} s (< 60); "
              f"msdm2 vs peer with pymeshlab's default curvature {msdm2_s / qf:.2f}x; "
              f"sdcd {sdcd_s:.1f} s (< 60); peak RSS "
              f"{max(max(r['rss'] for r in v) for v in runs.values()) / GIB:.2f} GiB (< 4)")
        if ratio > 3 or msdm2_s >= 60:
            steps = {k: statistics.median(r["steps"][k] for r in runs["msdm2 steps"])
                     for k in runs["msdm2 steps"][0]["steps"]}
            if "neighbourhood statistics (rest)" not in steps:
                # Without --all the statistics are what the whole metric took beyond the rest.
                steps["neighbourhood statistics (rest)"] = msdm2_s - sum(steps.values())
            worst = max(steps, key=steps.get)
            floor = (steps["closest points (libigl, both ways)"]
                     + steps["k-d tree ball pairs alone (both meshes)"])
            print(f"  msdm2 target missed: slowest step {worst} ({steps[worst]:.2f} s); "
                  f"floor (closest points + ball pairs, the C++ parts): {floor:.2f} s")
        floor_s = median(floor_runs, "sums")
        entries = floor_runs[0]["pairs"] / 1e9
        if sdcd_s >= 60:
            print(f"  sdcd target missed: floor (its neighbourhood sums alone, "
                  f"{entries:.2f}e9 entries): {floor_s:.2f} s")
        else:
            print(f"  sdcd neighbourhood sums alone: {floor_s:.2f} s over {entries:.2f}e9 "
                  f"(row, candidate) entries")

    print(f"\nload average at the end: {os.getloadavg()[0]:.2f} (1 min), "
          f"{os.getloadavg()[1]:.2f} (5 min)")


if __name__ == "__main__":
    main()
