"""Seconds to load models: renderer.load_model vs a bare trimesh.load of the same file.

The large case is generated here so the figure says exactly what was measured: a 500x500
vertex grid (250,000 positions, ~498k triangles) written as OBJ with v, vt and vn and
``f v/vt/vn``, one material with a 4096x4096 PNG texture. The peer, ``trimesh.load(path,
process=False)``, parses the same OBJ but reads the MTL its own way and decodes the texture
lazily, so a second peer figure adds a full Pillow decode of the texture. Every shared asset
in ../shared/assets is timed the same way. Medians over --repeats runs.

    python bench/load.py [--repeats 5] [--grid 500]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from PIL import Image

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from renderer.load import load_model  # noqa: E402

ASSETS = Path(__file__).resolve().parents[2] / "shared" / "assets"


def write_grid_obj(folder: Path, n: int, texture: int) -> Path:
    g = np.linspace(0.0, 1.0, n)
    u, v = np.meshgrid(g, g)
    pos = np.c_[u.ravel(), v.ravel(), 0.05 * np.sin(20 * u.ravel())]
    idx = np.arange(n * n).reshape(n, n)
    a, b = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel()
    c, d = idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    faces = np.r_[np.c_[a, b, c], np.c_[a, c, d]] + 1
    obj = folder / "grid.obj"
    with open(obj, "w") as f:
        f.write("mtllib grid.mtl\nusemtl m\n")
        np.savetxt(f, pos, fmt="v %.6f %.6f %.6f")
        np.savetxt(f, pos[:, :2], fmt="vt %.6f %.6f")
        np.savetxt(f, np.tile([0.0, 0.0, 1.0], (len(pos), 1)), fmt="vn %.1f %.1f %.1f")
        np.savetxt(f, np.repeat(faces, 3, axis=1), fmt="f %d/%d/%d %d/%d/%d %d/%d/%d")
    rng = np.random.default_rng(1)
    Image.fromarray(rng.integers(0, 256, (texture, texture, 3), dtype=np.uint8)).save(
        folder / "grid.png", compress_level=1
    )
    (folder / "grid.mtl").write_text("newmtl m\nKd 1 1 1\nmap_Kd grid.png\n")
    return obj


def timed(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def trimesh_with_decode(path: Path) -> None:
    import trimesh

    scene = trimesh.load(str(path), process=False, force="scene")
    for g in scene.geometry.values():
        img = getattr(getattr(g.visual, "material", None), "image", None)
        if img is None:
            img = getattr(getattr(g.visual, "material", None), "baseColorTexture", None)
        if img is not None:
            np.asarray(img.convert("RGBA"))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--grid", type=int, default=500)
    ap.add_argument("--texture", type=int, default=4096)
    args = ap.parse_args()
    import trimesh

    cases: list[tuple[str, Path, dict]] = []
    with tempfile.TemporaryDirectory() as tmp:
        big = write_grid_obj(Path(tmp), args.grid, args.texture)
        cases.append((f"grid {args.grid}x{args.grid} + {args.texture}^2", big, {}))
        if ASSETS.is_dir():
            for obj in sorted(ASSETS.glob("*/*.obj")) + sorted(ASSETS.glob("*/*.gl*")):
                kw = {}
                if obj.parent.name == "spot":
                    kw = {"texture": obj.parent / "spot_texture.png"}
                cases.append((f"{obj.parent.name}/{obj.name}", obj, kw))
        print(f"{'model':42s} {'verts':>8s} {'ours s':>8s} {'trimesh s':>10s} "
              f"{'+decode s':>10s} {'ours/+decode':>13s}")
        for name, path, kw in cases:
            model = load_model(path, **kw)
            ours = timed(lambda p=path, k=kw: load_model(p, **k), args.repeats)
            peer = timed(lambda p=path: trimesh.load(str(p), process=False, force="scene"),
                         args.repeats)
            peer_dec = timed(lambda p=path: trimesh_with_decode(p), args.repeats)
            print(f"{name:42s} {model.vertex_count:8d} {ours:8.3f} {peer:10.3f} "
                  f"{peer_dec:10.3f} {ours / peer_dec:13.2f}")


if __name__ == "__main__":
    main()
