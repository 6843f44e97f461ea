"""Seconds per distortion on a 250k-vertex textured mesh, texture-aware vs plain QEM.

The mesh is generated here so the figures say exactly what was measured: a UV sphere of
about 250,000 points (a seam along one meridian, radial noise of 1 % so the quadrics have
something to keep) with one 4096x4096 RGBA texture, i.e. the size of the study's Dwarf.

Each operation runs --repeats times on a fresh copy; the table shows the median. The QEM
comparison runs pymeshlab's two filters on the same welded mesh and the same target (the
filter call alone, and our whole simplify() step including welding and reading back), and
prints texture-aware / plain ratios.

    python bench/distort.py [--repeats 3] [--points 250000] [--texture 4096]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from _distort_fixtures import checker, sphere_model  # noqa: E402

from renderer.distort import distort  # noqa: E402
from renderer.distort.quantize import quantize  # noqa: E402
from renderer.distort.simplify import MESHLAB_PARAMETERS, _mesh_set, simplify  # noqa: E402
from renderer.distort.smooth import smooth  # noqa: E402
from renderer.distort.texture import jpeg, subsample  # noqa: E402
from renderer.distort.write import write_obj  # noqa: E402
from renderer.model import Texture  # noqa: E402


def timed(fn: Callable[[], object], repeats: int) -> tuple[float, list[float]]:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), times


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--points", type=int, default=250_000)
    parser.add_argument("--texture", type=int, default=4096)
    parser.add_argument("--fraction", type=float, default=0.8,
                        help="simplification fraction (Dwarf Si1 removes 80 %%)")
    args = parser.parse_args()

    nv = int(round(np.sqrt(args.points / 2)))
    nu = 2 * nv
    model = sphere_model(nu, nv, materials=1, noise=0.01, seed=0)
    model.materials[0].texture = Texture(checker((args.texture, args.texture), cells=64),
                                         "<bench>/albedo.png")
    mesh = model.meshes[0]
    points = len(np.unique(mesh.positions, axis=0))
    print(f"mesh: {points} points ({len(mesh.positions)} after UV split), {len(mesh.faces)} "
          f"triangles, texture {args.texture}x{args.texture}; median of {args.repeats}")

    rows: list[tuple[str, float, list[float]]] = []

    def add(name: str, fn: Callable[[], object]) -> float:
        med, all_times = timed(fn, args.repeats)
        rows.append((name, med, all_times))
        print(f"  {name:<44} {med:8.3f} s", flush=True)
        return med

    add("quantize 10 bits", lambda: quantize(model, 10))
    add("smooth 10 it. laplacian uniform", lambda: smooth(model, 10))
    add("smooth 10 it. laplacian cotangent", lambda: smooth(model, 10, weights="cotangent"))
    add("smooth 10 it. taubin uniform", lambda: smooth(model, 10, method="taubin"))

    removed = int(round(args.fraction * points))
    target = len(mesh.faces) - 2 * removed

    def filter_only(texture_aware: bool) -> Callable[[], object]:
        def run() -> None:
            ms = _mesh_set(mesh, texture_aware)
            t0 = time.perf_counter()
            params = dict(MESHLAB_PARAMETERS)
            if texture_aware:
                ms.meshing_decimation_quadric_edge_collapse_with_texture(
                    targetfacenum=target, **params)
            else:
                params.pop("extratcoordw")
                ms.meshing_decimation_quadric_edge_collapse(targetfacenum=target, **params)
            run.filter_times.append(time.perf_counter() - t0)  # type: ignore[attr-defined]
        run.filter_times = []  # type: ignore[attr-defined]
        return run

    tex_run, plain_run = filter_only(True), filter_only(False)
    timed(tex_run, args.repeats)
    timed(plain_run, args.repeats)
    f_tex = statistics.median(tex_run.filter_times)  # type: ignore[attr-defined]
    f_plain = statistics.median(plain_run.filter_times)  # type: ignore[attr-defined]
    rows.append(("QEM filter only, texture-aware", f_tex, tex_run.filter_times))
    rows.append(("QEM filter only, plain", f_plain, plain_run.filter_times))
    print(f"  {'QEM filter only, texture-aware':<44} {f_tex:8.3f} s")
    print(f"  {'QEM filter only, plain':<44} {f_plain:8.3f} s")
    s_tex = add(f"simplify {args.fraction:g} texture-aware (whole step)",
                lambda: simplify(model, args.fraction))
    s_plain = add(f"simplify {args.fraction:g} plain (whole step)",
                  lambda: simplify(model, args.fraction, method="plain"))
    add(f"jpeg quality 10 ({args.texture}^2)", lambda: jpeg(model, 10))
    add("subsample 0.1 bilinear (Pillow)", lambda: subsample(model, 0.1))
    add("subsample 0.1 bilinear-point", lambda: subsample(model, 0.1, filter="bilinear-point"))
    with tempfile.TemporaryDirectory() as tmp:
        add("write OBJ+MTL+PNG", lambda: write_obj(model, Path(tmp), "bench"))
        add("distort(): simplify 0.8 + jpeg 10, written",
            lambda: distort(model, Path(tmp) / "out", simplify=args.fraction, jpeg=10))

    print()
    print(f"{'operation':<46}{'median s':>10}  all runs")
    for name, med, all_times in rows:
        print(f"{name:<46}{med:10.3f}  " + " ".join(f"{t:.3f}" for t in all_times))
    print()
    print(f"texture-aware / plain QEM, filter only : {f_tex / f_plain:5.2f}x")
    print(f"texture-aware / plain QEM, whole step  : {s_tex / s_plain:5.2f}x")


if __name__ == "__main__":
    main()
