"""The job functions that run in worker processes (local pool or Dask workers).

A job spec is plain data (paths as strings, a Scene dataclass) so that it pickles to any
worker. ``execute_job`` never raises: it returns ``{"ok": False, "error": "<one line>"}``
so that one bad job cannot take its executor down, and it records success in the job's
ledger entry (with the size and SHA-256 of every output) only after every output is in
place. The ledger entry is removed before the job starts, so an output replaced by an
interrupted run is never mistaken for the old one.

The local pool's processes are started with ``init_pool_worker``: they stop when the driver
goes away (killed, crashed) and on SIGTERM, SIGINT or SIGHUP, unwinding the job in progress
(its temporaries are removed, its encoder killed) and taking no further job.
"""

from __future__ import annotations

import os
import signal
import threading
import time
from pathlib import Path
from types import FrameType
from typing import Any

from renderer.core.errors import RendererError
from renderer.core.output import write_json
from renderer.core.signals import Terminated, die_with_parent, exit_by_deadline


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split()) or type(exc).__name__
    if isinstance(exc, RendererError):
        return text
    return f"{type(exc).__name__}: {text}"


# A Dask worker started with --nthreads > 1 would run jobs in threads of one process; GL
# contexts and the encoders' pipes are only known to be safe one job per process at a time.
_ONE_JOB_PER_PROCESS = threading.Lock()


_POOL_WORKER = False   # this process is one of the local pool's (init_pool_worker ran)
_IN_JOB = False


def init_pool_worker(driver_pid: int) -> None:
    """Initializer of the local pool's processes: stop with the driver, stop on signals."""
    global _POOL_WORKER
    _POOL_WORKER = True
    for signum in (signal.SIGTERM, signal.SIGINT, signal.SIGHUP):
        signal.signal(signum, _stop)
    die_with_parent(driver_pid)


_STOPPING = False


def _stop(signum: int, frame: FrameType | None) -> None:
    global _STOPPING
    if not _IN_JOB:
        os._exit(128 + signum)  # idle: nothing to clean up, and no queued job may start
    if not _STOPPING:  # once: a second signal must not cut the unwinding short
        _STOPPING = True
        exit_by_deadline()
        raise Terminated(signum)


def execute_job(spec: dict[str, Any]) -> dict[str, Any]:
    """Run one job of the study; return {"ok", "error", "seconds", "info"}."""
    global _IN_JOB
    with _ONE_JOB_PER_PROCESS:
        _IN_JOB = True
        try:
            return _execute(spec)
        except KeyboardInterrupt:
            if _POOL_WORKER:
                # The job has unwound (temporaries removed, encoder killed). A stopped pool
                # worker must not go back for the jobs still queued for it.
                os._exit(1)
            raise
        finally:
            _IN_JOB = False


def _execute(spec: dict[str, Any]) -> dict[str, Any]:
    start = time.perf_counter()
    ledger = Path(spec["ledger"])
    try:
        ledger.unlink(missing_ok=True)
        stage = spec["stage"]
        if stage == "distort":
            info = _distort(spec)
        elif stage == "render":
            info = _render(spec)
        elif stage == "score":
            info = _score(spec)
        elif stage == "mesh":
            info = _mesh(spec)
        else:
            raise RendererError(f"unknown job stage {stage!r}")
        seconds = time.perf_counter() - start
        from renderer import __version__
        from renderer.study.ledger import record_outputs, write_entry

        entry = {"id": spec["id"], "key": spec["key"], "outputs": spec["outputs"],
                 "files": record_outputs(Path(spec["root"]), spec["outputs"]),
                 "seconds": round(seconds, 3), "version": __version__,
                 "finished": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                 "host": os.uname().nodename, "pid": os.getpid()}
        write_entry(ledger, entry)
        return {"ok": True, "error": None, "seconds": seconds, "info": info}
    except KeyboardInterrupt:
        raise
    except BaseException as exc:  # noqa: BLE001 - reported as the job's one-line error
        if os.environ.get("RENDERER_DEBUG"):
            import traceback

            traceback.print_exc()
        return {"ok": False, "error": _one_line(exc), "seconds": time.perf_counter() - start,
                "info": {}}


def _distort(spec: dict[str, Any]) -> dict[str, Any]:
    from renderer.distortions import distort

    record = distort(spec["model"], spec["out_dir"], texture=spec.get("texture"),
                     allow_missing_textures=spec.get("allow_missing_textures", False),
                     **spec["options"])
    return {"warnings": record.get("warnings", []), "vertices": record["output"]["vertices"],
            "faces": record["output"]["faces"]}


def _render(spec: dict[str, Any]) -> dict[str, Any]:
    from renderer.render.turntable import render_turntables

    encoder = spec["encoder"]
    sidecars = render_turntables(
        spec["model"], (spec["mode"],), spec["clip"], spec["scene"],
        codec=encoder.get("codec", "h264"), crf=encoder.get("crf", 18),
        preset=encoder.get("preset", "medium"), backend=encoder.get("backend", "auto"),
        camera_from=spec.get("camera_from"), texture=spec.get("texture"),
        allow_missing_textures=spec.get("allow_missing_textures", False), progress=False,
        **spec.get("overrides", {}))
    info = sidecars[0]
    return {"warnings": info.get("warnings", []), "frames": info["frames"]}


def _score(spec: dict[str, Any]) -> dict[str, Any]:
    from renderer.metrics import score_clips

    names = [name for name, _ in spec["distorted"]]
    clips = [clip for _, clip in spec["distorted"]]
    warnings: list[str] = []
    scores = score_clips(spec["reference"], clips, metrics=tuple(spec["metrics"]),
                         progress=False, warn=warnings.append)
    results = scores.get("results", [])
    if len(results) != len(clips):
        raise RendererError(f"{spec['reference']}: scoring returned {len(results)} results "
                            f"for {len(clips)} clips")
    document = {"tool": "run-study", "key": spec["key"], "reference": spec["reference"],
                "distortions": dict(zip(names, clips, strict=True)),
                "metrics": list(spec["metrics"]), "scores": scores}
    write_json(spec["out"], document, indent=1)
    return {"scored": names, "warnings": warnings}


def _mesh(spec: dict[str, Any]) -> dict[str, Any]:
    from renderer.load import load_model
    from renderer.metrics import score_meshes
    from renderer.metrics.mesh.surface import surface_from_model

    reference = surface_from_model(load_model(spec["reference"], texture=spec.get("texture")))
    scores = score_meshes(reference, spec["distorted"], metrics=tuple(spec["metrics"]))
    document = {"tool": "run-study", "key": spec["key"], "reference": spec["reference"],
                "distorted": spec["distorted"], "metrics": list(spec["metrics"]),
                "scores": scores}
    write_json(spec["out"], document, indent=1)
    return {"scored": [spec["distorted"]], "warnings": []}
