"""Mesh metrics (issue 13): rmse, hausdorff, msdm2, sdcd, texture_msssim, fqm, cm1, cm2."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from _distort_fixtures import checker, sphere_model

from renderer.core.errors import RendererError, UsageError
from renderer.metrics.mesh.surface import Surface, load_surface, surface_from_model
from renderer.metrics.registry import METRICS, metric_names
from renderer.model import Texture

SHARED = Path(__file__).resolve().parents[2] / "shared"
ASSETS = SHARED / "assets"
COW = ASSETS / "mepp2_cow"
ALL = ("rmse", "hausdorff", "msdm2", "sdcd", "texture_msssim", "fqm", "cm1", "cm2")


def textured_sphere(materials: int = 2, size: int = 176, noise: float = 0.0, seed: int = 0,
                    nu: int = 40, nv: int = 20, source: str = "sphere.obj"):
    """sphere_model with textures large enough for 5-scale MS-SSIM (>= 161 px)."""
    model = sphere_model(nu, nv, materials=materials, noise=noise, seed=seed, source=source)
    mats = [replace(m, texture=Texture(checker((size + 8 * k, size), cells=6 + k, seed=k),
                                       f"<test>/band{k}.png"))
            for k, m in enumerate(model.materials)]
    return replace(model, materials=mats)


def bumpy(model, amplitude: float, seed: int = 1):
    """The same model with every welded point moved along its radius."""
    from renderer.model.geometry import weld_rows, with_positions

    points, maps = weld_rows([m.positions for m in model.meshes])
    rng = np.random.default_rng(seed)
    scale = 1.0 + amplitude * rng.standard_normal((len(points), 1))
    return with_positions(model, [(points * scale)[idx] for idx in maps])


def score(reference, distorted, **kwargs):
    from renderer.metrics import score_meshes

    return score_meshes(reference, distorted, **kwargs)["results"][0]["metrics"]


def values(metrics: dict) -> dict[str, float]:
    return {k: v["value"] for k, v in metrics.items()}


def test_registry_lists_the_mesh_metrics():
    assert metric_names("mesh") == ALL
    for name in ALL:
        entry = METRICS[name]
        assert entry.better in ("higher", "lower") and entry.heading
        assert callable(entry.function())
    assert METRICS["sdcd"].identical == 1.0 and METRICS["msdm2"].identical == 0.0


def test_identical_models():
    ref = surface_from_model(textured_sphere())
    same = surface_from_model(textured_sphere())
    got = values(score(ref, same))
    # Sample points projected back onto their own face: zero up to rounding.
    assert got["rmse"] < 1e-12 and got["hausdorff"] < 1e-12
    assert abs(got["msdm2"]) < 1e-9
    assert abs(got["sdcd"] - 1.0) < 1e-9
    assert got["texture_msssim"] == pytest.approx(1.0, abs=1e-9)
    assert got["fqm"] == pytest.approx(0.0, abs=1e-12)
    assert got["cm1"] == pytest.approx(1.0, abs=1e-9)
    assert got["cm2"] == pytest.approx(1.0, abs=1e-9)
    for name in ALL:
        assert got[name] == pytest.approx(METRICS[name].identical, abs=1e-9)


@pytest.fixture(scope="module")
def pair():
    # A noisy reference: on a perfect polyhedral sphere, points just inside it are equally
    # close to several faces, and which one a search returns depends on the vertex order.
    ref = textured_sphere(noise=0.004, seed=3)
    dist = bumpy(ref, 0.01)
    # A distorted texture too: JPEG through the project's own distortion.
    from renderer.distortions.texture import jpeg

    dist, _ = jpeg(dist, 30)
    return ref, dist


def test_symmetric_metrics_are_symmetric(pair):
    a, b = (surface_from_model(m) for m in pair)
    ab, ba = values(score(a, b)), values(score(b, a))
    # rmse and hausdorff are divided by the reference's diagonal.
    scale = a.diagonal / b.diagonal
    assert ab["rmse"] == pytest.approx(ba["rmse"] / scale, rel=1e-12)
    assert ab["hausdorff"] == pytest.approx(ba["hausdorff"] / scale, rel=1e-12)
    from renderer.metrics.mesh.msdm2 import msdm2

    m_ab = msdm2(a, b, maxdim=1.9)
    m_ba = msdm2(b, a, maxdim=1.9)
    assert m_ab["value"] == pytest.approx(m_ba["value"], rel=1e-12)
    # Up to the float32 filtering of the project's MS-SSIM.
    assert ab["texture_msssim"] == pytest.approx(ba["texture_msssim"], rel=1e-6)


def _permuted(surface: Surface, seed: int) -> Surface:
    rng = np.random.default_rng(seed)
    order = rng.permutation(len(surface.points))
    inverse = np.argsort(order)
    faces = inverse[surface.faces][rng.permutation(len(surface.faces))]
    faces = np.roll(faces, 1, axis=1)  # corners rotated, winding kept
    return Surface(surface.source, surface.points[order], faces, inverse[surface.file_vertex])


def test_invariant_to_vertex_order(pair):
    a, b = (surface_from_model(m) for m in pair)
    geometry = ["rmse", "hausdorff", "msdm2", "sdcd"]
    base = score(a, b, metrics=geometry, local=True)
    shuffled = score(_permuted(a, 1), _permuted(b, 2), metrics=geometry, local=True)
    for name in geometry:
        assert shuffled[name]["value"] == pytest.approx(base[name]["value"], rel=1e-9), name
    for name in ("msdm2", "sdcd"):
        np.testing.assert_allclose(shuffled[name]["local"], base[name]["local"], atol=1e-8)


def test_invariant_to_a_rigid_transform(pair):
    a, b = (surface_from_model(m) for m in pair)
    angle = 0.7
    rot = np.array([[np.cos(angle), -np.sin(angle), 0], [np.sin(angle), np.cos(angle), 0],
                    [0, 0, 1]]) @ np.array([[1, 0, 0], [0, np.cos(1.1), -np.sin(1.1)],
                                            [0, np.sin(1.1), np.cos(1.1)]])
    move = np.array([3.0, -1.5, 20.0])

    def moved(s: Surface) -> Surface:
        return Surface(s.source, s.points @ rot.T + move, s.faces, s.file_vertex)

    geometry = ["rmse", "hausdorff"]
    base = score(a, b, metrics=geometry)
    got = score(moved(a), moved(b), metrics=geometry)
    # The axis-aligned box turns with the model, so its diagonal and maxdim (the scales of
    # MSDM2 and SDCD) change: compare raw distances, and give both runs one maxdim.
    from renderer.metrics.mesh.msdm2 import msdm2
    from renderer.metrics.mesh.sdcd import sdcd

    for name in geometry:
        assert got[name]["raw"] == pytest.approx(base[name]["raw"], rel=1e-9)
    for fn in (msdm2, sdcd):
        x = fn(a, b, maxdim=2.0)["value"]
        y = fn(moved(a), moved(b), maxdim=2.0)["value"]
        assert y == pytest.approx(x, rel=1e-6, abs=1e-9), fn.__name__


def test_curvature_of_a_sphere_is_one_over_its_radius():
    import trimesh

    from renderer.metrics.mesh.curvature import mean_curvatures

    sphere = trimesh.creation.icosphere(subdivisions=5, radius=2.0)  # edges ~0.04
    surface = Surface(Path("sphere"), np.asarray(sphere.vertices), np.asarray(sphere.faces),
                      np.arange(len(sphere.vertices)))
    # A ball spanning several edges: the normal cycle estimate converges to 1/R.
    for k in mean_curvatures(surface, [0.25, 0.4]):
        assert np.median(k) == pytest.approx(0.5, rel=0.05)


def test_sdcd_matches_a_direct_float64_implementation(pair):
    """Eq. 2-3 written out with an explicit distance matrix."""
    from renderer.metrics.mesh.correspondence import vertex_projection
    from renderer.metrics.mesh.curvature import mean_curvatures
    from renderer.metrics.mesh.sdcd import sdcd

    ref, dist = (surface_from_model(m) for m in pair)
    maxdim = ref.maxdim
    a = 0.7
    got = sdcd(ref, dist, a=a)
    proj = vertex_projection(dist, ref)
    d2 = ((dist.points[:, None, :] - dist.points[None, :, :]) ** 2).sum(-1)
    delta = np.zeros(len(dist.points))
    for s, m in zip((0.002, 0.003, 0.004), (2, 3, 4), strict=True):
        c = mean_curvatures(dist, [maxdim * s])[0] * maxdim
        c_hat = proj.interpolate(ref, mean_curvatures(ref, [maxdim * s])[0] * maxdim)
        d = (c_hat - c) / (np.maximum(c_hat, c) + a)
        h = 0.025 * m * maxdim
        for v in range(len(d)):
            hood = d[d2[v] < h * h]
            delta[v] += min(1.0, float(np.std(hood))) / 3
    np.testing.assert_allclose(got["local"], delta, atol=1e-6)
    assert got["value"] == pytest.approx(1 - np.sqrt(np.mean(delta**2)), abs=1e-6)


def _direct_curvature(surface: Surface, r: float) -> np.ndarray:
    """MSDM2's mean curvature written out per vertex: the normal-cycle tensor over every
    edge with an end within r (length clipped at the sphere), then (|k1| + |k2|) / 2."""
    points = surface.points
    edges, beta = surface.edges
    p0, p1 = points[edges[:, 0]], points[edges[:, 1]]
    vec = p1 - p0
    length = np.linalg.norm(vec, axis=1)
    unit = vec / length[:, None]
    out = np.zeros(len(points))
    for v in range(len(points)):
        d0 = np.linalg.norm(p0 - points[v], axis=1)
        d1 = np.linalg.norm(p1 - points[v], axis=1)
        tensor = np.zeros((3, 3))
        for e in np.flatnonzero((d0 < r) | (d1 < r)):
            if d0[e] < r and d1[e] < r:
                part = length[e]
            else:
                inner, step = (p0[e], vec[e]) if d0[e] < r else (p1[e], -vec[e])
                rel = inner - points[v]
                a, b, c = step @ step, step @ rel, rel @ rel - r * r
                part = length[e] * (-b + np.sqrt(b * b - a * c)) / a
            tensor += beta[e] * part * np.outer(unit[e], unit[e])
        magnitude = np.sort(np.abs(np.linalg.eigvalsh(tensor / (np.pi * r * r))))
        out[v] = 0.5 * (magnitude[1] + magnitude[2])
    return out


def _direct_msdm2_direction(a: Surface, b: Surface, maxdim: float, scales) -> np.ndarray:
    """MSDM2's local values written out per vertex from Lavoue 2011 with MEPP2's sphere
    clipping: the vertices within h plus, for every edge (u, w) leaving the ball outwards
    from an inside u, its point on the sphere (curvature and matched point interpolated)."""
    from renderer.metrics.mesh.correspondence import vertex_projection

    proj = vertex_projection(a, b)
    matched, points = proj.point, a.points
    edges, _ = a.edges
    directed = np.concatenate([edges, edges[:, ::-1]])
    local = np.zeros(len(points))
    for s in scales:
        r = maxdim * s
        ca = _direct_curvature(a, r) * maxdim
        cb = proj.interpolate(b, _direct_curvature(b, r) * maxdim)
        h = 5 * r
        for v in range(len(points)):
            d = np.linalg.norm(points - points[v], axis=1)
            inside = d < h
            c1, c2, m = list(ca[inside]), list(cb[inside]), list(matched[inside])
            w1 = list(np.exp(-2 * d[inside] ** 2 / h**2))
            u, w = directed[:, 0], directed[:, 1]
            leaving = inside[u] & ~inside[w]
            leaving &= (u == v) | (np.einsum("ij,ij->i", points[w] - points[u],
                                             points[u] - points[v]) > 0)
            for uu, ww in directed[leaving]:
                step, rel = points[ww] - points[uu], points[uu] - points[v]
                qa, qb, qc = step @ step, step @ rel, rel @ rel - h * h
                t = min(1.0, (-qb + np.sqrt(qb * qb - qa * qc)) / qa)
                c1.append((1 - t) * ca[uu] + t * ca[ww])
                c2.append((1 - t) * cb[uu] + t * cb[ww])
                m.append(matched[uu] + t * (matched[ww] - matched[uu]))
                w1.append(np.exp(-2.0))
            c1, c2, w1 = np.array(c1), np.array(c2), np.array(w1)
            w2 = np.exp(-2 * ((np.array(m) - matched[v]) ** 2).sum(1) / h**2)
            mu_a, mu_b = (w1 @ c1) / w1.sum(), (w2 @ c2) / w2.sum()
            sd_a = np.sqrt(max(w1 @ (c1 - mu_a) ** 2 / w1.sum(), 0.0))
            sd_b = np.sqrt(max(w2 @ (c2 - mu_b) ** 2 / w2.sum(), 0.0))
            cov = w2 @ ((c1 - mu_a) * (c2 - mu_b)) / w1.sum()
            lum = abs(mu_a - mu_b) / (max(mu_a, mu_b) + 1)
            con = abs(sd_a - sd_b) / (max(sd_a, sd_b) + 1)
            struct = abs(sd_a * sd_b - cov) / (sd_a * sd_b + 1)
            local[v] += (lum + con + 0.5 * struct) / 2.5 / len(scales)
    return local


def test_msdm2_matches_a_direct_per_vertex_implementation(pair):
    """The pair lists, CSR sums, star table and chunked sphere crossings against the
    definition evaluated vertex by vertex (float64, no neighbourhood structures), at scales
    large enough for balls of many vertices and edges (the default scales are below this
    test mesh's edge length)."""
    from renderer.metrics.mesh.curvature import mean_curvatures
    from renderer.metrics.mesh.msdm2 import msdm2_direction

    ref, dist = (surface_from_model(m) for m in pair)
    maxdim, scales = 2.0, (0.03, 0.05)
    for r in (maxdim * s for s in scales):
        np.testing.assert_allclose(mean_curvatures(dist, [r])[0], _direct_curvature(dist, r),
                                   rtol=1e-9, atol=1e-12)
    got = msdm2_direction(dist, ref, maxdim, scales)
    expected = _direct_msdm2_direction(dist, ref, maxdim, scales)
    np.testing.assert_allclose(got.local, expected, rtol=1e-9, atol=1e-12)
    assert got.value == pytest.approx(np.mean(expected ** 3) ** (1 / 3), rel=1e-9)


def test_texture_msssim_equals_score_clips_on_the_same_images(pair, tmp_path):
    from PIL import Image

    from renderer.metrics import score_clips
    from renderer.metrics.mesh.texture import texture_pairs

    ref, dist = (surface_from_model(replace(m, materials=m.materials[:1],
                                            meshes=[replace(x, material=0)
                                                    for x in m.meshes]))
                 for m in pair)
    ours = score(ref, dist, metrics=["texture_msssim"])["texture_msssim"]["value"]
    (texture,) = texture_pairs(ref, dist)
    for name, image in (("ref", texture.reference), ("dist", texture.distorted)):
        (tmp_path / name).mkdir()
        Image.fromarray(image.astype(np.uint8)).save(tmp_path / name / "frame_00000.png")
    clips = score_clips(tmp_path / "ref", [tmp_path / "dist"], metrics=["msssim"],
                        progress=False, warn=None)
    assert ours == pytest.approx(clips["results"][0]["metrics"]["msssim"]["mean"], abs=1e-6)


def test_subsampled_texture_is_resized_back_in_linear_light(pair):
    from renderer.distortions.texture import subsample
    from renderer.metrics.mesh.texture import texture_pairs

    ref = surface_from_model(pair[0])
    small, _ = subsample(pair[0], 0.5)
    pairs = texture_pairs(ref, surface_from_model(small))
    for p in pairs:
        assert p.distorted.shape == p.reference.shape
    got = score(ref, surface_from_model(small), metrics=["texture_msssim", "fqm"])
    assert 0.3 < got["texture_msssim"]["value"] < 1.0
    assert got["fqm"]["mse_geometry"] == pytest.approx(0.0, abs=1e-12)
    assert got["fqm"]["mse_texture"] > 0


def test_combined_metrics_follow_eq_4(pair):
    got = score(*(surface_from_model(m) for m in pair), alpha_cm1=0.3, alpha_cm2=0.6)
    qt = got["texture_msssim"]["value"]
    assert got["cm1"]["value"] == pytest.approx(0.3 * (1 - got["msdm2"]["value"]) + 0.7 * qt)
    assert got["cm2"]["value"] == pytest.approx(0.6 * got["sdcd"]["value"] + 0.4 * qt)
    default = score(*(surface_from_model(m) for m in pair), metrics=["cm1", "cm2"])
    assert default["cm1"]["alpha"] == pytest.approx(np.mean([0.086, 0.108, 0.103, 0.086,
                                                             0.061]))
    assert default["cm2"]["alpha"] == pytest.approx(np.mean([0.117, 0.184, 0.133, 0.132,
                                                             0.111]))


@pytest.mark.skipif(not (ASSETS / "bob").is_dir(), reason="../shared/assets not present")
def test_monotonic_with_smoothing_and_quantisation_on_a_real_asset():
    from renderer.distortions.quantize import quantize
    from renderer.distortions.smooth import smooth
    from renderer.load import load_model

    model = load_model(ASSETS / "bob" / "bob_tri.obj")
    ref = surface_from_model(model)
    geometry = ["msdm2", "sdcd"]
    series = {}
    for label, variants in (("smooth", [smooth(model, k)[0] for k in (1, 3, 8)]),
                            ("quantize", [quantize(model, b)[0] for b in (10, 8, 7)])):
        series[label] = [values(score(ref, surface_from_model(v), metrics=geometry))
                         for v in variants]
    for label, rows in series.items():
        msdm2 = [r["msdm2"] for r in rows]
        sdcd = [r["sdcd"] for r in rows]
        assert msdm2 == sorted(msdm2) and len(set(msdm2)) == 3, (label, msdm2)
        assert sdcd == sorted(sdcd, reverse=True) and len(set(sdcd)) == 3, (label, sdcd)


def _mepp2_lut_indices(path: Path) -> np.ndarray:
    """FEVV make_LUT(false): 256 colours of hue 240 down to 0 at S = V = 1."""
    rows = [line.split() for line in path.read_text().splitlines() if line.startswith("v ")]
    colours = np.array([[float(x) for x in r[4:7]] for r in rows])
    hue = 240.0 - np.arange(256) * 240.0 / 256

    def channel(n: int) -> np.ndarray:
        k = np.mod(n + hue / 60.0, 6.0)
        return 1.0 - np.maximum(np.minimum(np.minimum(k, 4.0 - k), 1.0), 0.0)

    lut = np.stack([channel(5), channel(3), channel(1)], axis=1)
    distance = ((colours[:, None, :] - lut[None]) ** 2).sum(-1)
    assert distance.min(axis=1).max() < 1e-6  # every colour is a LUT entry
    return np.argmin(distance, axis=1)


@pytest.mark.skipif(not COW.is_dir(), reason="../shared/assets/mepp2_cow not present")
def test_mepp2_cow_reference():
    from scipy.stats import spearmanr

    from renderer.metrics.mesh.msdm2 import msdm2_direction

    ref = load_surface(COW / "cow.off")
    dist = load_surface(COW / "cow_simp.off")
    expected = _mepp2_lut_indices(COW / "cow_msdm2_reference.obj")
    assert len(expected) == len(dist.file_vertex) == 148
    # MEPP2's call: the degraded mesh's box sets the scales; ours: the reference's.
    for maxdim, spearman_floor, share_floor in ((dist.maxdim, 0.995, 0.97),
                                                (ref.maxdim, 0.99, 0.96)):
        local = msdm2_direction(dist, ref, maxdim).local[dist.file_vertex]
        ours = np.floor(255 * (local - local.min()) / (local.max() - local.min()))
        spearman = spearmanr(local, expected).statistic
        share = float(np.mean(np.abs(ours - expected) <= 16))
        print(f"MEPP2 cow, maxdim {maxdim:.4f}: Spearman {spearman:.4f}, "
              f"within 16 LUT steps {share:.3f}")
        assert spearman >= spearman_floor
        assert share >= share_floor


def test_rmse_and_hausdorff_match_pymeshlab(pair):
    import pymeshlab

    a, b = (surface_from_model(m) for m in pair)
    got = score(a, b, metrics=["rmse", "hausdorff"], samples=200_000)
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(a.points, a.faces.astype(np.int32)))
    ms.add_mesh(pymeshlab.Mesh(b.points, b.faces.astype(np.int32)))
    peer = [ms.get_hausdorff_distance(sampledmesh=s, targetmesh=t, samplevert=True,
                                      sampleface=True, samplenum=400_000)
            for s, t in ((0, 1), (1, 0))]
    assert got["rmse"]["raw"] == pytest.approx(max(p["RMS"] for p in peer), rel=0.02)
    assert got["hausdorff"]["raw"] == pytest.approx(max(p["max"] for p in peer), rel=0.03)


def _off(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def test_clear_errors(tmp_path, capsys):
    from cli import main_score_meshes

    good = _off(tmp_path / "tri.off", "OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n")
    cases = {
        "no faces": (_off(tmp_path / "points.off", "OFF\n3 0 0\n0 0 0\n1 0 0\n0 1 0\n"),
                     "mesh has no faces"),
        "nan": (_off(tmp_path / "nan.off", "OFF\n3 1 0\n0 0 0\nnan 0 0\n0 1 0\n3 0 1 2\n"),
                "NaN or infinity"),
    }
    for bad, message in cases.values():
        with pytest.raises(SystemExit) as exit_info:
            main_score_meshes([str(good), str(bad)])
        err = capsys.readouterr().err.strip()
        assert exit_info.value.code == 1
        assert err.count("\n") == 0 and str(bad) in err and message in err, err
    with pytest.raises(SystemExit) as exit_info:
        main_score_meshes([str(good), str(good), "--metrics", "texture_msssim"])
    err = capsys.readouterr().err.strip()
    assert exit_info.value.code == 1 and "has no textures" in err and str(good) in err
    with pytest.raises(RendererError, match="2 texture\\(s\\) but the reference"):
        score(surface_from_model(textured_sphere(1)), surface_from_model(textured_sphere(2)),
              metrics=["texture_msssim"])
    with pytest.raises(UsageError, match="unknown metric"):
        score(good, good, metrics=["psnr"])
    with pytest.raises(SystemExit) as exit_info:
        main_score_meshes([str(good), str(good), "--alpha-cm2", "1.5"])
    assert exit_info.value.code == 2


def test_cli_json_csv_and_local_in_file_order(pair, tmp_path, capsys):
    from cli import main_score_meshes
    from renderer.distortions import distort

    distort(pair[0], tmp_path / "ref")
    distort(pair[1], tmp_path / "dist")
    ref, dist = tmp_path / "ref" / "sphere.obj", tmp_path / "dist" / "sphere.obj"
    out = tmp_path / "scores.json"
    with pytest.raises(SystemExit) as exit_info:
        main_score_meshes([str(ref), str(dist), "--json", str(out), "--csv",
                           str(tmp_path / "s.csv"), "--local", "--alpha-cm1", "0.2"])
    assert exit_info.value.code == 0
    table = capsys.readouterr().out
    assert "MSDM2" in table and "CM2" in table
    result = json.loads(out.read_text())
    assert result["reference"] == str(ref) and result["metrics"] == list(ALL)
    metrics = result["results"][0]["metrics"]
    assert set(metrics) == set(ALL) and metrics["cm1"]["alpha"] == 0.2
    v_lines = [line for line in dist.read_text().splitlines() if line.startswith("v ")]
    assert len(metrics["msdm2"]["local"]) == len(v_lines) == len(metrics["sdcd"]["local"])
    # File order: the v statement's own point, whatever the loader's order.
    surface = load_surface(dist)
    first = np.array([float(x) for x in v_lines[0].split()[1:4]], np.float32)
    k = surface.file_vertex[0]
    np.testing.assert_array_equal(surface.points[k].astype(np.float32), first)
    rows = (tmp_path / "s.csv").read_text().splitlines()
    assert rows[0].split(",") == ["distorted", *ALL] and len(rows) == 2
    with pytest.raises(SystemExit):
        main_score_meshes(["--help"])
    help_text = capsys.readouterr().out
    assert all(name in help_text for name in ALL)
