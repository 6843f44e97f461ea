"""The job graph of a study and the keys that make it resumable.

Five stages: distort (model x distortion), render the reference (model x mode), render each
distorted version with the reference's framing (model x distortion x mode), score (model x
mode: one reference decode against all its distorted clips), and, when the manifest asks
for ``mesh_metrics``, mesh (model x distortion: score-meshes on the distorted model against
its reference; the same for every mode).

A job's key is the sha256 of what determines its output: the bytes of the model file and
every file it pulls in (MTL, textures, glTF buffers), its parameters, the resolved scene,
the package version, and for each job it depends on, that job's key and the digest of the
files it wrote (from its ledger entry, renderer.study.ledger). Paths do not enter the key,
so a study folder can move and still resume; a dependency redone with different bytes
changes the key of everything made from it.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from renderer import __version__
from renderer.core.errors import UsageError
from renderer.core.hashing import file_sha256
from renderer.render.scene import Scene, apply_overrides, load_scene
from renderer.study.ledger import files_match, outputs_digest, read_entry, write_entry
from renderer.study.manifest import Manifest, ManifestError

STAGES = ("distort", "render", "score", "mesh")


@dataclass
class Job:
    id: str
    stage: str
    spec: dict[str, Any]
    base: dict[str, Any]                      # key material apart from the dependencies
    deps: list[str] = field(default_factory=list)        # must all succeed
    soft: dict[str, str] = field(default_factory=dict)   # distortion name -> render job id
    outputs: list[Path] = field(default_factory=list)
    model: str = ""
    distortion: str | None = None
    mode: str | None = None


def canonical(value: Any) -> str:
    return json.dumps(value, sort_keys=True, separators=(",", ":"), default=str)


def job_key(base: dict[str, Any], deps: dict[str, str]) -> str:
    return hashlib.sha256(canonical({"job": base, "deps": deps}).encode()).hexdigest()


class FileHasher:
    """sha256 of files, each read once per run."""

    def __init__(self) -> None:
        self._cache: dict[str, str] = {}

    def __call__(self, path: Path) -> str:
        resolved = os.path.realpath(path)  # never raises, unlike resolve()
        if resolved not in self._cache:
            try:
                self._cache[resolved] = file_sha256(resolved)
            except OSError as exc:
                # The job that reads it will fail with the loader's message; the key only
                # has to differ from any key of a readable file.
                self._cache[resolved] = f"unreadable:{type(exc).__name__}"
        return self._cache[resolved]


def model_digest(path: Path, texture: Path | None, hasher: FileHasher) -> dict[str, str]:
    """{file name relative to the model's folder: sha256}; 'missing' for absent files."""
    digest = {}
    from renderer.load import input_files

    for f in input_files(path, texture):
        try:
            name = Path(os.path.realpath(f)).relative_to(
                os.path.realpath(path.parent)).as_posix()
        except ValueError:
            name = f.name
        digest[name] = hasher(f) if f.is_file() else "missing"
    return digest


@dataclass
class Plan:
    manifest: Manifest
    out_dir: Path
    scene: Scene
    jobs: dict[str, Job]                       # in dependency order

    def ledger(self, job: Job) -> Path:
        return self.out_dir / "jobs" / f"{job.id}.json"

    def relative(self, path: Path | str) -> str:
        try:
            return Path(path).relative_to(self.out_dir).as_posix()
        except ValueError:
            return str(path)


def resolve_scene(manifest: Manifest) -> Scene:
    """The scene every clip is rendered with, checked against the study's codec and metrics
    (so a study that could not be scored fails now, not after rendering everything)."""
    try:
        scene = load_scene(manifest.scene, **manifest.scene_overrides)
    except UsageError as exc:
        raise ManifestError(f"{manifest.path}:{manifest.line('render', 'scene')}: {exc}") \
            from None
    check_frame_size(manifest, scene)
    return scene


def check_frame_size(manifest: Manifest, scene: Scene) -> None:
    """The rules between the frame size and the codec or the metrics, each error naming the
    manifest key that set the size (or the codec, metrics or scene line)."""
    from renderer.io.encode import frame_size_problem
    from renderer.metrics.video.dct import BLOCK
    from renderer.metrics.video.msssim import min_size

    width, height = scene.width, scene.height
    short = "height" if height <= width else "width"
    needs = {"msssim": ("MS-SSIM", min_size()), "dct": ("Video-DCT", BLOCK)}
    for metric in manifest.metrics:
        if metric in needs and min(width, height) < needs[metric][1]:
            label, need = needs[metric]
            raise _size_error(manifest, scene, (short,), "metrics",
                              f"{label} (in metrics) needs at least {need} px on the short "
                              f"side")
    codec = manifest.encoder.get("codec", "h264")
    problem = frame_size_problem(codec, width, height)
    if problem is not None:
        odd = [k for k, v in (("width", width), ("height", height)) if v % 2]
        raise _size_error(manifest, scene, tuple(odd), "render.codec", problem)


def _size_error(manifest: Manifest, scene: Scene, keys: tuple[str, ...], other: str,
                problem: str) -> ManifestError:
    size = f"{scene.width}x{scene.height}"
    given = [k for k in keys if f"render.{k}" in manifest.lines]
    if given:
        key = given[0]
        return ManifestError(f"{manifest.path}:{manifest.line(f'render.{key}')}: {key} = "
                             f"{getattr(scene, key)} in [render]: {problem}; the clips would "
                             f"be {size}")
    origin = "[render]" if "render" in manifest.lines else f"scene {manifest.scene}"
    return ManifestError(f"{manifest.path}:{manifest.line(other, 'render', 'scene')}: "
                         f"{origin} gives {size} frames, but {problem}")


def build_plan(manifest: Manifest, out_dir: Path) -> Plan:
    from renderer.io.encode import clip_suffix

    out_dir = Path(out_dir).resolve()
    scene = resolve_scene(manifest)
    encoder = {"codec": "h264", "crf": 18, "preset": "medium", "backend": "auto",
               **manifest.encoder}
    suffix = clip_suffix(encoder["codec"])
    hasher = FileHasher()
    jobs: dict[str, Job] = {}
    distort_jobs: list[Job] = []
    reference_jobs: list[Job] = []
    distorted_jobs: list[Job] = []
    score_jobs: list[Job] = []
    mesh_jobs: list[Job] = []
    # The backend picks the GL implementation, not the pixels' definition; keep it out of
    # the key so a study rendered with EGL resumes under OSMesa.
    encoder_key = {k: v for k, v in encoder.items() if k != "backend"}
    for model in manifest.models:
        inputs = model_digest(model.path, model.texture, hasher)
        model_scene = apply_overrides(scene, up=model.up) if model.up else scene
        stem = model.path.stem
        distorted_name = f"{stem}.glb" if model.path.suffix.lower() in (".gltf", ".glb") \
            else f"{stem}.obj"
        distortions = manifest.distortions_for(model.name)
        for dist in distortions:
            out = out_dir / "models" / model.name / dist.name
            job = Job(
                id=f"distort/{model.name}/{dist.name}", stage="distort",
                spec={"model": str(model.path),
                      "texture": str(model.texture) if model.texture else None,
                      "allow_missing_textures": model.allow_missing_textures,
                      "options": manifest.options_for(dist, model.name),
                      "out_dir": str(out)},
                base={"stage": "distort", "version": __version__, "inputs": inputs,
                      "options": manifest.options_for(dist, model.name),
                      "stem": distorted_name,
                      "allow_missing_textures": model.allow_missing_textures},
                outputs=[out], model=model.name, distortion=dist.name)
            distort_jobs.append(job)
            if manifest.mesh_metrics:
                scores = out_dir / "scores" / model.name / "mesh" / f"{dist.name}.json"
                mesh_jobs.append(Job(
                    id=f"mesh/{model.name}/{dist.name}", stage="mesh",
                    spec={"reference": str(model.path),
                          "texture": str(model.texture) if model.texture else None,
                          "distorted": str(out / distorted_name),
                          "metrics": list(manifest.mesh_metrics), "out": str(scores)},
                    base={"stage": "mesh", "version": __version__, "inputs": inputs,
                          "metrics": list(manifest.mesh_metrics)},
                    deps=[job.id], outputs=[scores], model=model.name,
                    distortion=dist.name))
        for mode in manifest.modes:
            clips = out_dir / "clips" / model.name / mode
            ref_clip = clips / f"reference{suffix}"
            ref = Job(
                id=f"render/{model.name}/{mode}/reference", stage="render",
                spec={"model": str(model.path),
                      "texture": str(model.texture) if model.texture else None,
                      "allow_missing_textures": model.allow_missing_textures,
                      "mode": mode, "clip": str(ref_clip), "scene": model_scene,
                      "encoder": encoder},
                base={"stage": "render", "version": __version__, "inputs": inputs,
                      "mode": mode, "scene": model_scene.to_dict(), "encoder": encoder_key,
                      "allow_missing_textures": model.allow_missing_textures},
                outputs=[ref_clip, ref_clip.with_suffix(".json")],
                model=model.name, mode=mode)
            reference_jobs.append(ref)
            soft: dict[str, str] = {}
            for dist in distortions:
                clip = clips / f"{dist.name}{suffix}"
                source = out_dir / "models" / model.name / dist.name / distorted_name
                job = Job(
                    id=f"render/{model.name}/{mode}/{dist.name}", stage="render",
                    spec={"model": str(source), "mode": mode, "clip": str(clip),
                          "scene": model_scene, "encoder": encoder,
                          "camera_from": str(ref_clip.with_suffix(".json"))},
                    base={"stage": "render", "version": __version__, "mode": mode,
                          "scene": model_scene.to_dict(), "encoder": encoder_key,
                          "camera_from": "reference"},
                    deps=[f"distort/{model.name}/{dist.name}", ref.id],
                    outputs=[clip, clip.with_suffix(".json")],
                    model=model.name, distortion=dist.name, mode=mode)
                distorted_jobs.append(job)
                soft[dist.name] = job.id
            if distortions:
                out = out_dir / "scores" / model.name / f"{mode}.json"
                score_jobs.append(Job(
                    id=f"score/{model.name}/{mode}", stage="score",
                    spec={"reference": str(ref_clip), "metrics": list(manifest.metrics),
                          "out": str(out)},
                    base={"stage": "score", "version": __version__,
                          "metrics": list(manifest.metrics)},
                    deps=[ref.id], soft=soft, outputs=[out], model=model.name, mode=mode))
    for job in distort_jobs + reference_jobs + distorted_jobs + score_jobs + mesh_jobs:
        jobs[job.id] = job
    plan = Plan(manifest, out_dir, scene, jobs)
    for job in jobs.values():
        job.spec["id"] = job.id
        job.spec["stage"] = job.stage
        job.spec["ledger"] = str(plan.ledger(job))
        job.spec["root"] = str(plan.out_dir)
        job.spec["outputs"] = [plan.relative(p) for p in job.outputs]
    return plan


def _made_from(plan: Plan, dep: str, key: str, pending: set[str]) -> str:
    """What a dependant's key records of one dependency: its key and the digest of the bytes
    it wrote (from its ledger), or 'pending' when it has yet to run."""
    entry = None if dep in pending else read_entry(plan.ledger(plan.jobs[dep]))
    if entry is None or entry.get("key") != key or not isinstance(entry.get("files"), dict):
        return f"{key}:pending"
    return f"{key}:{outputs_digest(entry['files'])}"


def finalize(plan: Plan, job: Job, keys: dict[str, str], succeeded: set[str],
             pending: set[str] | None = None) -> str:
    """Fix the job's key from what its dependencies are and wrote; a score job scores what
    rendered. ``pending``: dependencies that have not run yet (a dry run's "to run")."""
    pending = pending or set()
    deps = {dep: _made_from(plan, dep, keys[dep], pending) for dep in job.deps}
    if job.soft:
        scored = [(name, jid) for name, jid in job.soft.items() if jid in succeeded]
        for name, jid in scored:
            deps[f"{name}={jid}"] = _made_from(plan, jid, keys[jid], pending)
        job.spec["distorted"] = [(name, plan.jobs[jid].spec["clip"]) for name, jid in scored]
    job.spec["key"] = job_key(job.base, deps)
    return job.spec["key"]


def is_current(plan: Plan, job: Job, *, verify: bool = False, refresh: bool = True) -> bool:
    """True when the ledger holds this job's key and its outputs are still what it wrote:
    sizes always, contents when cheap, touched or ``verify`` (renderer.study.ledger).
    ``refresh`` records new modification times of files whose contents matched (a copied
    study folder), so that the next check need not hash them again."""
    path = plan.ledger(job)
    entry = read_entry(path)
    if entry is None or entry.get("key") != job.spec.get("key"):
        return False
    if not all(p.exists() for p in job.outputs):
        return False
    ok, touched = files_match(plan.out_dir, entry, verify=verify)
    if ok and touched and refresh:
        write_entry(path, entry)
    return ok
