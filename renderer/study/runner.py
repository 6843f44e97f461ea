"""Run a study's job graph on a local process pool or a Dask cluster, then tabulate scores.

The driver owns the graph: it submits a job once its dependencies have finished, so the
same loop drives both executors and a failed job blocks exactly its dependants. Workers
are separate processes started with 'spawn' (local pool; Dask's default too), so every job
creates its own GL context in a process that never inherited one through fork.
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import uuid
from collections.abc import Callable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from pathlib import Path
from typing import Any

from renderer import __version__
from renderer.core.atomic import check_writable_dir, remove_stale
from renderer.core.errors import RendererError, UsageError
from renderer.core.output import write_json, write_text
from renderer.core.parallel import cpu_count
from renderer.core.progress import Progress
from renderer.metrics.registry import METRICS, metric_names
from renderer.study.graph import STAGES, Job, Plan, build_plan, finalize, is_current
from renderer.study.manifest import load_manifest
from renderer.study.work import execute_job, init_pool_worker

# How long to wait for a Dask scheduler to answer before giving up.
CONNECT_TIMEOUT = "20s"
WORKER_TIMEOUT = "60s"
VIDEO_COLUMNS = metric_names("video")
COLUMNS = ("model", "distortion", "mode", *VIDEO_COLUMNS, "reference", "distorted", "frames",
           "status", "error")


def mesh_columns(plan: Plan) -> tuple[str, ...]:
    """The manifest's mesh metrics in registry order, each followed by its components."""
    return tuple(column for metric in plan.manifest.mesh_metrics
                 for column in (metric, *(c for c, _ in METRICS[metric].components)))


def columns(plan: Plan) -> tuple[str, ...]:
    """results.csv's columns: the mesh metrics follow the video metrics; a study without
    ``mesh_metrics`` keeps the columns it always had."""
    at = COLUMNS.index(VIDEO_COLUMNS[-1]) + 1
    return COLUMNS[:at] + mesh_columns(plan) + COLUMNS[at:]


class _LocalExecutor:
    """A spawn-started process pool, created only when the first job needs running."""

    def __init__(self, workers: int) -> None:
        self.workers = workers
        self._pool: ProcessPoolExecutor | None = None

    def submit(self, spec: dict[str, Any]) -> Any:
        if self._pool is None:
            import multiprocessing
            import os

            # Workers stop when this process goes away, even by SIGKILL (init_pool_worker).
            self._pool = ProcessPoolExecutor(max_workers=self.workers,
                                             mp_context=multiprocessing.get_context("spawn"),
                                             initializer=init_pool_worker,
                                             initargs=(os.getpid(),))
        future = self._pool.submit(execute_job, spec)
        future.study_pool = self._pool  # type: ignore[attr-defined]
        return future

    def wait_any(self, futures: list[Any]) -> list[Any]:
        done, _ = wait(futures, return_when=FIRST_COMPLETED)
        return list(done)

    def outcome(self, future: Future) -> dict[str, Any]:
        from concurrent.futures.process import BrokenProcessPool

        try:
            return future.result()
        except BrokenProcessPool:
            # A worker died (killed, crashed in a native library): every job in flight fails
            # with it and the next submission starts a fresh pool.
            # Only the pool this future ran on is dead; a fresh one may already hold retries.
            if self._pool is not None and getattr(future, "study_pool", None) is self._pool:
                self._pool.shutdown(wait=False, cancel_futures=True)
                self._pool = None
            return {"ok": False, "error": "worker process died", "seconds": 0.0, "info": {},
                    "retry": True}
        except Exception as exc:  # noqa: BLE001 - reported as this job's failure
            return {"ok": False, "error": f"worker: {type(exc).__name__}: {exc}".strip(),
                    "seconds": 0.0, "info": {}}

    def close(self, cancel: bool = False) -> None:
        if self._pool is not None:
            if cancel:
                # Interrupted: stop the jobs in flight now (each removes its temporaries),
                # rather than wait for them and for the ones already queued to each worker.
                terminate = getattr(self._pool, "terminate_workers", None)  # Python 3.14+
                if terminate is not None:
                    terminate()
                else:
                    for process in list(getattr(self._pool, "_processes", {}).values()):
                        with contextlib.suppress(OSError, ValueError):
                            process.terminate()
            self._pool.shutdown(wait=True, cancel_futures=cancel)
            self._pool = None


def check_scheduler(address: str) -> None:
    """UsageError naming --scheduler unless ``address`` is SCHEME://HOST:PORT (or
    HOST:PORT) of a protocol Dask speaks. Checked before Dask's Client is made: one made
    from an address it cannot parse waits its close timeout when collected, then prints a
    traceback."""
    problem = None
    try:
        from distributed.comm import registry
        from distributed.comm.addressing import parse_address, parse_host_port
    except ImportError as exc:
        raise RendererError(f"--scheduler {address}: dask.distributed is not installed "
                            f"({exc})") from None
    try:
        scheme, location = parse_address(address)
        remote = [name for name in registry.backends if name != "inproc"]
        if scheme == "inproc":
            problem = "an in-process address, which no other process can reach"
        elif scheme not in registry.backends:
            problem = f"unknown protocol {scheme!r} (Dask speaks {', '.join(remote)})"
        elif scheme in ("tcp", "tls", "ws", "wss"):
            host, port = parse_host_port(location)
            if not host or any(c.isspace() for c in host):
                problem = "no host name"
            elif not 0 < int(port) < 65536:
                problem = f"port {port} is not in 1-65535"
    except (ValueError, TypeError) as exc:
        problem = str(exc)
    if problem is not None:
        raise UsageError(f"--scheduler {address}: not a scheduler address, expected "
                         f"tcp://HOST:PORT ({problem})")


class _DaskExecutor:
    """Jobs as Dask futures on an existing cluster (shared filesystem assumed)."""

    def __init__(self, address: str) -> None:
        try:
            from distributed import Client
        except ImportError as exc:
            raise RendererError(f"--scheduler {address}: dask.distributed is not installed "
                                f"({exc})") from None
        # Made in two steps so that a constructor failing half-way can be marked closed:
        # collected as it is, its __del__ would wait its 40 s close timeout for a
        # connection that never was, then print a traceback.
        client = Client.__new__(Client)
        try:
            client.__init__(address, timeout=CONNECT_TIMEOUT, set_as_default=False)
        except Exception as exc:  # noqa: BLE001 - TLS without a context, UCX absent, ...
            client.status = "closed"
            raise RendererError(f"--scheduler {address}: cannot reach the Dask scheduler "
                                f"({' '.join(str(exc).split()) or type(exc).__name__})") \
                from None
        self.client = client
        try:
            # Jobs sent to a scheduler without workers would wait forever, silently.
            self.client.wait_for_workers(1, timeout=WORKER_TIMEOUT)
        except (TimeoutError, OSError) as exc:
            self.client.close()
            raise RendererError(f"--scheduler {address}: no Dask worker joined the scheduler "
                                f"within {WORKER_TIMEOUT} ({type(exc).__name__}); start some "
                                f"with 'dask worker {address} --nthreads 1'") from None
        self._run = uuid.uuid4().hex[:8]
        self._submitted: list[Any] = []

    def submit(self, spec: dict[str, Any]) -> Any:
        # pure=False and a unique key: a rerun must run again, not reuse a cached result.
        future = self.client.submit(execute_job, spec, key=f"{spec['id']}-{self._run}",
                                    pure=False, retries=0)
        self._submitted.append(future)
        return future

    def wait_any(self, futures: list[Any]) -> list[Any]:
        from distributed import wait as dask_wait

        # The client is not made the process default (a caller may have its own), so
        # make it current just for the wait.
        with self.client.as_current():
            done, _ = dask_wait(futures, return_when="FIRST_COMPLETED")
        return list(done)

    @staticmethod
    def outcome(future: Any) -> dict[str, Any]:
        try:
            return future.result()
        except Exception as exc:  # noqa: BLE001 - e.g. KilledWorker: only this job fails
            text = " ".join(str(exc).split())
            return {"ok": False, "error": f"dask: {type(exc).__name__}: {text}",
                    "seconds": 0.0, "info": {}}

    def close(self, cancel: bool = False) -> None:
        if cancel and self._submitted:
            # Interrupted: take our queued and running jobs off the shared cluster.
            self.client.cancel(self._submitted, force=True)
        self.client.close()


def _stage_counts(plan: Plan, state: dict[str, str]) -> str:
    parts = []
    for stage in STAGES:
        ids = [j.id for j in plan.jobs.values() if j.stage == stage]
        finished = sum(state[i] not in ("pending", "running") for i in ids)
        parts.append(f"{stage} {finished}/{len(ids)}")
    return " ".join(parts)


def _dry_run(plan: Plan, verify: bool) -> list[dict[str, Any]]:
    keys: dict[str, str] = {}
    to_run: set[str] = set()
    rows = []
    for job in plan.jobs.values():
        keys[job.id] = finalize(plan, job, keys, set(keys), pending=to_run)
        current = is_current(plan, job, verify=verify, refresh=False)
        if not current:
            to_run.add(job.id)
        rows.append({"id": job.id, "stage": job.stage,
                     "status": "up to date" if current else "to run",
                     "outputs": [plan.relative(p) for p in job.outputs], "error": None,
                     "seconds": 0.0})
    return rows


def _execute(plan: Plan, executor: Any, bar: Progress,
             on_event: Callable[[Job, dict[str, Any]], None] | None,
             verify: bool = False) -> dict[str, dict]:
    jobs = plan.jobs
    state = {jid: "pending" for jid in jobs}
    record: dict[str, dict[str, Any]] = {}
    keys: dict[str, str] = {}
    succeeded: set[str] = set()
    running: dict[Any, str] = {}
    retried: set[str] = set()

    def finish(job: Job, status: str, error: str | None = None, seconds: float = 0.0,
               info: dict[str, Any] | None = None) -> None:
        state[job.id] = status
        record[job.id] = {"id": job.id, "stage": job.stage, "status": status, "error": error,
                          "seconds": round(seconds, 3), "key": job.spec.get("key"),
                          "outputs": [plan.relative(p) for p in job.outputs],
                          "warnings": (info or {}).get("warnings", [])}
        if status in ("done", "skipped"):
            succeeded.add(job.id)
        bar.update(status=_stage_counts(plan, state))
        if on_event is not None:
            on_event(job, record[job.id])

    def schedule() -> None:
        changed = True
        while changed:
            changed = False
            for job in jobs.values():
                if state[job.id] != "pending":
                    continue
                upstream = job.deps + list(job.soft.values())
                if any(state[d] in ("pending", "running") for d in upstream):
                    continue
                failed = [d for d in job.deps if d not in succeeded]
                if not failed and job.soft and not any(j in succeeded
                                                       for j in job.soft.values()):
                    failed = list(job.soft.values())
                if failed:
                    finish(job, "blocked", f"blocked by {failed[0]}")
                    changed = True
                    continue
                keys[job.id] = finalize(plan, job, keys, succeeded)
                if is_current(plan, job, verify=verify):
                    finish(job, "skipped")
                    changed = True
                    continue
                state[job.id] = "running"
                running[executor.submit(job.spec)] = job.id

    schedule()
    while running:
        for future in executor.wait_any(list(running)):
            job = jobs[running.pop(future)]
            result = executor.outcome(future)
            if result.get("retry") and job.id not in retried:
                # The pool cannot say whose job killed the worker, so every job in flight
                # gets one more go in a fresh pool; one that kills it again fails.
                retried.add(job.id)
                running[executor.submit(job.spec)] = job.id
                continue
            if result["ok"]:
                finish(job, "done", seconds=result["seconds"], info=result["info"])
            else:
                finish(job, "failed", result["error"], result["seconds"])
        schedule()
    return record


def _metric_value(entry: dict[str, Any], name: str) -> float | None:
    value = entry.get("metrics", {}).get(name)
    if isinstance(value, dict):
        value = value.get("mean")
    return float(value) if isinstance(value, (int, float)) else None


def _rows(plan: Plan, record: dict[str, dict[str, Any]]) -> list[dict[str, Any]]:
    rows = []
    for model in plan.manifest.models:
        for dist in plan.manifest.distortions_for(model.name):
            for mode in plan.manifest.modes:
                ref_id = f"render/{model.name}/{mode}/reference"
                dist_id = f"render/{model.name}/{mode}/{dist.name}"
                score_id = f"score/{model.name}/{mode}"
                row: dict[str, Any] = {
                    "model": model.name, "distortion": dist.name, "mode": mode,
                    "psnr": None, "msssim": None, "dct": None,
                    "reference": plan.relative(plan.jobs[ref_id].spec["clip"]),
                    "distorted": plan.relative(plan.jobs[dist_id].spec["clip"]),
                    "frames": None, "status": "ok", "error": None}
                chain = [f"distort/{model.name}/{dist.name}", ref_id, dist_id, score_id]
                states = [record.get(j, {}) for j in chain]
                problem = next((r for r in states if r.get("status") == "failed"), None) \
                    or next((r for r in states if r.get("status") == "blocked"), None)
                if problem is not None:
                    row["status"] = problem["status"]
                    row["error"] = f"{problem['id']}: {problem['error']}"
                else:
                    entry = _score_entry(plan, score_id, dist.name)
                    if entry is None:
                        row["status"] = "failed"
                        row["error"] = f"{score_id}: no score for {dist.name}"
                    else:
                        for metric in plan.manifest.metrics:
                            row[metric] = _metric_value(entry, metric)
                        row["frames"] = entry.get("frames")
                if plan.manifest.mesh_metrics:
                    _mesh_values(plan, record, row, model.name, dist.name)
                rows.append(row)
    return rows


def _mesh_values(plan: Plan, record: dict[str, dict[str, Any]], row: dict[str, Any],
                 model: str, distortion: str) -> None:
    """The mesh metrics of a distorted model, the same in every mode's row; a failed mesh
    job fails the row but keeps its clip scores."""
    mesh_id = f"mesh/{model}/{distortion}"
    for column in mesh_columns(plan):
        row[column] = None
    state = record.get(mesh_id, {})
    error = None
    if state.get("status") in ("failed", "blocked"):
        error = (state["status"], f"{mesh_id}: {state['error']}")
    else:
        try:
            document = json.loads(Path(plan.jobs[mesh_id].spec["out"]).read_text("utf-8"))
            scored = document["scores"]["results"][0]["metrics"]
            for metric in plan.manifest.mesh_metrics:
                row[metric] = float(scored[metric]["value"])
                for column, key in METRICS[metric].components:
                    row[column] = float(scored[metric][key])
        except (OSError, ValueError, KeyError, IndexError, TypeError):
            error = ("failed", f"{mesh_id}: no mesh scores")
    if error is not None and row["status"] == "ok":
        row["status"], row["error"] = error


def _score_entry(plan: Plan, score_id: str, distortion: str) -> dict[str, Any] | None:
    path = Path(plan.jobs[score_id].spec["out"])
    try:
        document = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    names = list(document.get("distortions", {}))
    results = document.get("scores", {}).get("results", [])
    if distortion not in names or len(results) != len(names):
        return None
    return results[names.index(distortion)]


def _write_results(plan: Plan, rows: list[dict[str, Any]]) -> tuple[Path, Path]:
    csv_path = plan.out_dir / "results.csv"
    json_path = plan.out_dir / "results.json"
    buffer = io.StringIO()
    names = columns(plan)
    writer = csv.DictWriter(buffer, fieldnames=names, lineterminator="\n")
    writer.writeheader()
    for row in rows:
        writer.writerow({k: ("" if row[k] is None else repr(row[k])
                             if isinstance(row[k], float) else row[k]) for k in names})
    write_text(csv_path, buffer.getvalue())
    document = {"tool": "run-study", "version": __version__,
                "manifest": str(plan.manifest.path), "metrics": list(plan.manifest.metrics),
                "mesh_metrics": list(plan.manifest.mesh_metrics),
                "modes": list(plan.manifest.modes), "rows": rows}
    write_json(json_path, document, indent=2)
    return csv_path, json_path


def run_study(manifest_path: str | Path, out_dir: str | Path, *, scheduler: str | None = None,
              workers: int | None = None, dry_run: bool = False, verify: bool = False,
              progress: bool | None = None,
              on_event: Callable[[Job, dict[str, Any]], None] | None = None,
              ) -> dict[str, Any]:
    """Run (or with ``dry_run`` list) every job of the study in ``manifest_path``.

    Returns ``{"jobs": [...], "counts": {...}, "rows": [...], "ok": bool, "cleaned": [...],
    ...}``; job statuses are done, skipped (up to date), failed or blocked (a dependency
    failed); in a dry run, "to run" or "up to date". A finished job is trusted when its
    outputs have the recorded sizes (and contents, for small or touched files; for every
    file with ``verify``). ``cleaned`` lists the temporaries of killed runs removed from the
    folder before the first job. ``progress``: None draws a bar when stderr is a terminal.
    Raises ManifestError (a UsageError naming the manifest line) for a bad manifest; failed
    jobs do not raise, they are reported in the result.
    """
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int)
                                or workers < 1):
        raise UsageError(f"--workers {workers}: expected a positive integer")
    if workers is not None and scheduler is not None:
        raise UsageError("--workers applies to the local pool; a Dask cluster has its own "
                         "workers")
    if scheduler is not None:
        check_scheduler(scheduler)
    manifest = load_manifest(manifest_path)
    plan = build_plan(manifest, Path(out_dir))
    _refuse_inputs(plan, option="-o")
    summary: dict[str, Any] = {"manifest": str(manifest.path), "out_dir": str(plan.out_dir),
                               "dry_run": dry_run,
                               "executor": scheduler or f"local:{workers or cpu_count()}"}
    if dry_run:
        jobs = _dry_run(plan, verify)
        counts = {s: sum(j["status"] == s for j in jobs) for s in ("to run", "up to date")}
        return {**summary, "jobs": jobs, "counts": counts, "rows": [], "ok": True,
                "cleaned": []}

    if plan.out_dir.exists() and not plan.out_dir.is_dir():
        raise RendererError(f"{plan.out_dir}: output exists and is not a folder")
    check_writable_dir(plan.out_dir)
    try:
        plan.out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise RendererError(f"{plan.out_dir}: cannot create the study folder "
                            f"({exc.strerror})") from None
    with _study_lock(plan.out_dir):
        # No other run works here (the lock), and this one has started no job: every
        # temporary whose writer is gone is a leftover of a killed run.
        cleaned = [plan.relative(p) for p in remove_stale(plan.out_dir, recursive=True)]
        executor: Any = _DaskExecutor(scheduler) if scheduler else \
            _LocalExecutor(workers or cpu_count())
        cancelled = True
        try:
            with Progress(len(plan.jobs), "study", enabled=progress) as bar:
                record = _execute(plan, executor, bar, on_event, verify)
            cancelled = False
        finally:
            executor.close(cancel=cancelled)
    jobs = [record[jid] for jid in plan.jobs]
    counts = {s: sum(j["status"] == s for j in jobs)
              for s in ("done", "skipped", "failed", "blocked")}
    rows = _rows(plan, record)
    csv_path, json_path = _write_results(plan, rows)
    return {**summary, "jobs": jobs, "counts": counts, "rows": rows, "cleaned": cleaned,
            "results": {"csv": str(csv_path), "json": str(json_path)},
            "ok": counts["failed"] == 0 and counts["blocked"] == 0}


def _refuse_inputs(plan: Plan, option: str) -> None:
    """No job may write over the manifest or a file a model pulls in (a model kept inside
    the study folder where a distortion's folder will be replaced, for one)."""
    from renderer.core.output import refuse_inputs
    from renderer.load import input_files

    manifest = plan.manifest
    inputs = [manifest.path, *(f for m in manifest.models for f in input_files(m.path, m.texture))]
    if manifest.scene is not None and Path(manifest.scene).is_file():
        inputs.append(Path(manifest.scene))
    targets = [plan.out_dir / "results.csv", plan.out_dir / "results.json",
               plan.out_dir / "jobs", *(p for job in plan.jobs.values() for p in job.outputs)]
    refuse_inputs(f"{option} {plan.out_dir}", targets, inputs)


@contextlib.contextmanager
def _study_lock(out_dir: Path) -> Iterator[None]:
    """One run per study folder: two runs would race on the same outputs and ledger."""
    import fcntl

    path = out_dir / "jobs" / ".lock"
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        handle = open(path, "w")  # closed by the with below
    except OSError as exc:  # a full disk, a read-only one: named, not a traceback
        raise RendererError(f"{path}: cannot create the study's lock ({exc.strerror})") \
            from None
    with handle:
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            raise RendererError(f"{out_dir}: another run-study is working in this folder") \
                from None
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


def format_summary(result: dict[str, Any]) -> str:
    counts = result["counts"]
    return f"{len(result['jobs'])} jobs: " + ", ".join(f"{v} {k}" for k, v in counts.items())
