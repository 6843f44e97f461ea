"""The experiment's web app (FastAPI on Starlette, served by uvicorn): the observers' page,
the JSON API, clip serving by id and the admin page. See docs/experiment.md for the API.

FastAPI because the API is a handful of fixed JSON bodies, each declared once as a
pydantic model that validates every field (types, ranges, no unknown keys) before any
handler runs, on the ASGI standard stack: Starlette's FileResponse answers HTTP range
requests, its TestClient drives the app in-process, and uvicorn serves it.
"""

from __future__ import annotations

import hashlib
import html
import logging
import re
import secrets
import sqlite3
import statistics
from collections.abc import Iterable
from importlib import resources
from pathlib import Path
from typing import Annotated, Any, Literal
from urllib.parse import quote

from fastapi import FastAPI, Query, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import FileResponse, HTMLResponse, JSONResponse, Response
from pydantic import BaseModel, ConfigDict, Field, field_validator
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from renderer.core.errors import RendererError
from renderer.experiment.config import PLAYABLE, REFERENCE, Experiment
from renderer.experiment.export import EXPORTS, export_text
from renderer.experiment.plan import Trial
from renderer.experiment.store import Conflict, ObserverState, Store, UnknownObserver

log = logging.getLogger("renderer.experiment")

MAX_BODY = 16 * 1024          # the largest valid request body is well under 1 KiB
MAX_RESPONSE_MS = 86_400_000  # a day
MAX_REPLAYS = 100_000
MAX_PIXELS = 100_000          # any screen, window or clip size in pixels
MAX_RANGES = 100              # more byte ranges than this in one request: served whole
PARAM_VALUE = r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,127}$"
TOKEN = Annotated[str, Field(min_length=16, max_length=128, pattern=r"^[A-Za-z0-9_-]+$")]
STATIC = {"app.js": "text/javascript; charset=utf-8", "style.css": "text/css; charset=utf-8"}
SECURITY_HEADERS = [
    (b"x-content-type-options", b"nosniff"),
    # Tokens travel in query strings (the admin link): never hand them to another site.
    (b"referrer-policy", b"no-referrer"),
    (b"x-frame-options", b"DENY"),
    (b"content-security-policy",
     b"default-src 'self'; media-src 'self' blob:; img-src 'self' data:; "
     b"base-uri 'none'; form-action 'self'; frame-ancestors 'none'"),
]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)


PIXELS = Annotated[int, Field(ge=0, le=MAX_PIXELS)]


class SignUpDisplay(_Strict):
    """The observer's screen and window when they start (CSS pixels)."""

    screen_w: PIXELS
    screen_h: PIXELS
    dpr: float = Field(gt=0, le=16)
    viewport_w: PIXELS
    viewport_h: PIXELS
    # Printable ASCII, and not starting like a spreadsheet formula (=, +, -, @): the
    # exports are opened in spreadsheets.
    user_agent: str = Field(max_length=1024, pattern=r"^([A-Za-z0-9(][\x20-\x7e]*)?$")


class NewObserver(_Strict):
    # A bool, strictly: Literal[True] alone would take 1 and 1.0, which equal True.
    consent: bool
    age: int | None = Field(default=None, ge=1, le=120)
    vision: Literal["normal", "corrected", "other"] | None = None
    display: SignUpDisplay | None = None
    params: dict[Annotated[str, Field(max_length=64)],
                 Annotated[str, Field(pattern=PARAM_VALUE)]] | None = None

    @field_validator("consent")
    @classmethod
    def consent_given(cls, value: bool) -> bool:
        if value is not True:
            raise ValueError("must be true")
        return value


class Replays(_Strict):
    left: int = Field(ge=0, le=MAX_REPLAYS)
    right: int = Field(ge=0, le=MAX_REPLAYS)
    reference: int = Field(ge=0, le=MAX_REPLAYS)


class PlayMs(_Strict):
    left: int = Field(ge=0, le=MAX_RESPONSE_MS)
    right: int = Field(ge=0, le=MAX_RESPONSE_MS)


class TrialDisplay(_Strict):
    """How the trial was shown: the smaller of the two clips' displayed sizes, in CSS and
    device pixels; full screen throughout; focus losses and hidden-tab changes."""

    displayed_w: PIXELS
    displayed_h: PIXELS
    displayed_device_w: PIXELS
    displayed_device_h: PIXELS
    fullscreen: bool
    focus_losses: int = Field(ge=0, le=MAX_REPLAYS)


class Answer(_Strict):
    token: TOKEN
    trial: int = Field(ge=1, le=10_000_000)
    choice: Literal["left", "right"]
    response_ms: int = Field(ge=0, le=MAX_RESPONSE_MS)
    replays: Replays
    play_ms: PlayMs | None = None
    display: TrialDisplay | None = None
    break_ms: int | None = Field(default=None, ge=0, le=MAX_RESPONSE_MS)

    def details(self) -> dict[str, Any]:
        """The columns of store.ANSWER_DETAILS."""
        out: dict[str, Any] = {"break_ms": self.break_ms}
        if self.play_ms is not None:
            out["play_ms_left"], out["play_ms_right"] = self.play_ms.left, self.play_ms.right
        if self.display is not None:
            out.update(self.display.model_dump())
            out["fullscreen"] = int(self.display.fullscreen)
        return out


class Refused(RendererError):
    """A well-formed answer the trial does not allow (HTTP 422)."""


def clip_id(set_name: str, stimulus: str | None, path: Path) -> str:
    """An opaque, stable id: the URL says nothing about the stimulus or the file, and a
    changed file (size or time) gets a new id, so clips can be cached as immutable."""
    stat = path.stat()
    key = f"{set_name}\0{stimulus or ''}\0{'ref' if stimulus is None else 'stim'}\0" \
          f"{stat.st_size}\0{stat.st_mtime_ns}"
    return hashlib.sha256(key.encode()).hexdigest()[:24]


class _Limits:
    """ASGI middleware: security headers on every response, the Host header checked
    against the allow-list, request bodies capped (read whole before the app sees them,
    so a chunked body over the cap gets 413 as a declared one does)."""

    def __init__(self, app: ASGIApp, allowed_hosts: frozenset[str] | None = None) -> None:
        self.app = app
        self.allowed_hosts = allowed_hosts

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return

        async def secured_send(message: Message) -> None:
            if message["type"] == "http.response.start":
                message = dict(message)
                message["headers"] = list(message.get("headers", [])) + SECURITY_HEADERS
            await send(message)

        headers = dict(scope.get("headers", []))
        if self.allowed_hosts is not None:
            host = host_name(headers.get(b"host", b"").decode("latin-1"))
            if host not in self.allowed_hosts:
                # A page on another site whose name resolves here (DNS rebinding) sends
                # its own name: refused before any handler runs.
                await _json(400, {"error": f"host {host or '(none)'!r} is not served here "
                                           f"(run-experiment --allowed-hosts)"})(
                    scope, receive, secured_send)
                return
        too_large = _json(413, {"error": f"request body over {MAX_BODY} bytes"})
        length = headers.get(b"content-length")
        if length is not None and (not length.isdigit() or int(length) > MAX_BODY):
            await too_large(scope, receive, secured_send)
            return
        chunks: list[bytes] = []
        size = 0
        while True:
            message = await receive()
            if message["type"] != "http.request":
                return                      # the client left before sending its body
            chunk = message.get("body", b"")
            size += len(chunk)
            if size > MAX_BODY:
                await too_large(scope, receive, secured_send)
                return
            chunks.append(chunk)
            if not message.get("more_body", False):
                break
        body: list[Message] = [{"type": "http.request", "body": b"".join(chunks),
                                "more_body": False}]

        async def replay() -> Message:
            return body.pop() if body else await receive()

        await self.app(scope, replay, secured_send)


def host_name(header: str) -> str:
    """The host of a Host header, without its port, lower case (IPv6 without brackets)."""
    header = header.strip().lower()
    if header.startswith("["):
        return header[1:].split("]", 1)[0]
    return header.rsplit(":", 1)[0] if header.count(":") == 1 else header


IGNORE_RANGE = "ignore"


def range_problem(header: str, size: int) -> tuple[int, str] | str | None:
    """None for a Range header the clip can serve; IGNORE_RANGE for one to ignore (another
    unit than bytes: RFC 7233 section 3.1, or too many ranges); else (status, error):
    400 for a malformed byte range, 416 for one that is invalid (last < first) or beyond
    the clip."""
    unit, equals, ranges = header.partition("=")
    if not equals:
        return 400, "malformed Range header"
    if unit.strip().lower() != "bytes":
        return IGNORE_RANGE
    parts = ranges.split(",")
    if len(parts) > MAX_RANGES:
        return IGNORE_RANGE
    for part in parts:
        found = re.fullmatch(r"\s*(\d*)-(\d*)\s*", part)
        if not found or not (found.group(1) or found.group(2)):
            return 400, f"malformed Range header (byte range {part.strip()!r})"
        first, last = found.groups()
        if first and last and int(last) < int(first):
            return 416, f"byte range {part.strip()} ends before it starts"
        if (first and int(first) >= size) or (not first and (int(last) == 0 or size == 0)):
            return 416, f"byte range {part.strip()} is beyond the clip ({size} bytes)"
    return None


class _ClipResponse(FileResponse):
    """A clip; with ``ignore_range`` the request's Range header is not looked at."""

    ignore_range = False

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if self.ignore_range:
            scope = {**scope, "headers": [(k, v) for k, v in scope.get("headers", [])
                                          if k != b"range"]}
        await super().__call__(scope, receive, send)


def _json(status: int, body: dict[str, Any],
          headers: dict[str, str] | None = None) -> JSONResponse:
    return JSONResponse(body, status_code=status,
                        headers={"cache-control": "no-store", **(headers or {})})


def _first_error(exc: RequestValidationError) -> tuple[int, str]:
    errors = exc.errors()
    if not errors:
        return 422, "invalid request"
    error = errors[0]
    if error.get("type") == "json_invalid":
        return 400, "malformed JSON body"
    where = ".".join(str(p) for p in error.get("loc", ()) if p != "body") or "body"
    if error.get("type") == "missing":
        return 422, f"{where}: required"
    if error.get("type") == "extra_forbidden":
        return 422, f"{where}: unknown field"
    message = str(error.get("msg", "invalid")).removeprefix("Value error, ")
    return 422, f"{where}: {message}"


def watch_ms(experiment: Experiment, trial: Trial) -> dict[str, int]:
    """Milliseconds of each side's clip the observer must have seen before choosing."""
    out = {}
    for side, stimulus in (("left", trial.left), ("right", trial.right)):
        clip = trial.set.clip(stimulus)
        out[side] = clip.watch_ms(experiment.watch) if clip is not None else 0
    return out


def create_app(experiment: Experiment, store: Store, admin_token: str,
               allowed_hosts: Iterable[str] | None = None) -> FastAPI:
    """The ASGI app of one experiment and its store. ``admin_token`` guards /admin;
    ``allowed_hosts`` (names and addresses, without ports) are the Host headers answered,
    None for any (another server in front checks them)."""
    from markdown_it import MarkdownIt

    app = FastAPI(title=experiment.title, docs_url=None, redoc_url=None, openapi_url=None)
    static = resources.files("renderer.experiment") / "static"
    instructions_html = MarkdownIt("commonmark", {"html": False}).render(
        experiment.instructions)
    clips: dict[str, Path] = {}
    urls: dict[tuple[str, str | None], str] = {}
    for exp_set in experiment.sets:
        entries = [(None, exp_set.reference)] + [(s.id, s.path) for s in exp_set.stimuli]
        for stimulus, path in entries:
            cid = clip_id(exp_set.name, stimulus, path)
            clips[cid] = path
            urls[(exp_set.name, stimulus)] = f"clips/{cid}"
        urls[(exp_set.name, REFERENCE)] = urls[(exp_set.name, None)]

    def done_body(state: ObserverState) -> dict[str, Any]:
        body: dict[str, Any] = {"done": True, "code": state.code}
        if experiment.completion_url is not None:
            body["redirect"] = experiment.completion_url.replace(
                "{code}", quote(state.code, safe=""))
        return body

    def trial_body(state: ObserverState) -> dict[str, Any]:
        if state.done:
            body = done_body(state)
        else:
            trial = state.current
            assert trial is not None
            name = trial.set.name
            pair = (trial.left, trial.right)
            # The clips the next trial can show, whichever clip is chosen now.
            upcoming: list[str] = []
            for winner in dict.fromkeys(pair):
                after = store.following(state, winner)
                for stimulus in (after.left, after.right) if after else ():
                    url = urls[(name, stimulus)]
                    if stimulus not in pair and url not in upcoming:
                        upcoming.append(url)
            body = {"done": False, "kind": trial.kind, "set": name, "trial": state.trial,
                    "reference": urls[(name, None)],
                    "left": {"id": trial.left, "url": urls[(name, trial.left)]},
                    "right": {"id": trial.right, "url": urls[(name, trial.right)]},
                    "watch_ms": watch_ms(experiment, trial),
                    "break": state.break_before,
                    "progress": {"answered": state.answered,
                                 "estimated_total": state.estimated_total},
                    "preload": upcoming}
        if state.feedback is not None:
            body["feedback"] = state.feedback
        return body

    def admin_allowed(token: str | None) -> bool:
        return token is not None and secrets.compare_digest(token.encode(),
                                                            admin_token.encode())

    # --- errors: one line of JSON, never a stack trace ---

    @app.exception_handler(RequestValidationError)
    async def invalid(request: Request, exc: RequestValidationError) -> JSONResponse:
        status, message = _first_error(exc)
        return _json(status, {"error": message})

    @app.exception_handler(StarletteHTTPException)
    async def http_error(request: Request, exc: StarletteHTTPException) -> Response:
        return _json(exc.status_code, {"error": str(exc.detail)})

    @app.exception_handler(UnknownObserver)
    async def unknown(request: Request, exc: UnknownObserver) -> JSONResponse:
        return _json(403, {"error": str(exc)})

    @app.exception_handler(Refused)
    async def refused(request: Request, exc: Refused) -> JSONResponse:
        return _json(422, {"error": str(exc)})

    @app.exception_handler(Conflict)
    async def conflict(request: Request, exc: Conflict) -> JSONResponse:
        return _json(409, {"error": str(exc), "current_trial": exc.current})

    @app.exception_handler(sqlite3.OperationalError)
    async def database(request: Request, exc: sqlite3.OperationalError) -> JSONResponse:
        log.error("database error on %s: %s", request.url.path, exc)
        if "locked" in str(exc) or "busy" in str(exc):
            return _json(503, {"error": "the database is busy; retry"})
        return _json(500, {"error": "internal error"})

    @app.exception_handler(Exception)
    async def internal(request: Request, exc: Exception) -> JSONResponse:
        log.error("internal error on %s", request.url.path, exc_info=exc)
        return _json(500, {"error": "internal error"})

    # --- the page ---

    @app.get("/", include_in_schema=False)
    def index() -> Response:
        return Response((static / "index.html").read_bytes(), media_type="text/html",
                        headers={"cache-control": "no-cache"})

    @app.get("/static/{name}", include_in_schema=False)
    def static_file(name: str) -> Response:
        if name not in STATIC:
            return _json(404, {"error": "not found"})
        return Response((static / name).read_bytes(), media_type=STATIC[name],
                        headers={"cache-control": "no-cache"})

    # --- the JSON API ---

    @app.get("/api/health")
    def health() -> JSONResponse:
        return _json(200, {"ok": True})

    @app.get("/api/experiment")
    def about() -> JSONResponse:
        return _json(200, {"title": experiment.title, "instructions_html": instructions_html,
                           "sets_per_observer": experiment.sets_per_observer,
                           "practice_trials": experiment.practice_trials,
                           "watch": experiment.watch,
                           "fullscreen": experiment.fullscreen,
                           "min_viewport": list(experiment.min_viewport),
                           "capture_params": list(experiment.capture_params)})

    @app.post("/api/observers", status_code=201)
    def new_observer(body: NewObserver) -> JSONResponse:
        params = body.params or {}
        for name in params:
            if name not in experiment.capture_params:
                raise Refused(f"params.{name}: not one of the experiment's capture_params "
                              f"({', '.join(experiment.capture_params) or 'none'})")
        display = body.display.model_dump() if body.display is not None else None
        observer, token, resumed = store.create_observer(True, body.age, body.vision,
                                                         display, params)
        return _json(200 if resumed else 201, {"observer": observer, "token": token,
                                               "resumed": resumed})

    @app.get("/api/trial")
    def current_trial(token: Annotated[str, Query(min_length=16, max_length=128,
                                                  pattern=r"^[A-Za-z0-9_-]+$")]
                      ) -> JSONResponse:
        return _json(200, trial_body(store.state(token)))

    @app.post("/api/answer")
    def answer(body: Answer) -> JSONResponse:
        def check(state: ObserverState) -> None:
            # The page disables the choice until both clips have played long enough; the
            # server holds the same line, against the durations it probed at start.
            assert state.current is not None
            needed = watch_ms(experiment, state.current)
            if any(needed.values()) and body.play_ms is None:
                raise Refused("play_ms: required (the experiment's watch rule needs how "
                              "long each clip played)")
            for side, ms in needed.items():
                played = getattr(body.play_ms, side) if body.play_ms is not None else 0
                if played < ms:
                    raise Refused(f"play_ms.{side}: the {side} clip played {played} ms, "
                                  f"{ms} ms are required before choosing")
                clip = state.current.set.clip(getattr(state.current, side))
                # What the page reports is the clip's time seen, at most its length (a
                # second of slack for the browser's and the container's rounding).
                if clip is not None and played > clip.duration * 1000 + 1000:
                    raise Refused(f"play_ms.{side}: {played} ms is more than the {side} "
                                  f"clip lasts ({clip.duration * 1000:.0f} ms)")
            if body.break_ms is not None and not state.break_before:
                raise Refused("break_ms: no break came before this trial")

        state = store.answer(body.token, body.trial, body.choice, body.response_ms,
                             body.replays.model_dump(), body.details(), check=check)
        return _json(200, trial_body(state))

    # --- clips, by id only ---

    @app.api_route("/clips/{cid}", methods=["GET", "HEAD"])
    def clip(cid: str, request: Request) -> Response:
        path = clips.get(cid)
        if path is None:
            return _json(404, {"error": "unknown clip id"})
        # The id changes with the file, so it is the entity tag, and the clip is immutable.
        headers = {"cache-control": "private, max-age=31536000, immutable",
                   "etag": f'"{cid}"'}
        if f'"{cid}"' in request.headers.get("if-none-match", ""):
            return Response(status_code=304, headers=headers)
        requested = request.headers.get("range")
        problem = range_problem(requested, path.stat().st_size) if requested else None
        if isinstance(problem, tuple):
            status, message = problem
            extra = {"content-range": f"bytes */{path.stat().st_size}"} if status == 416 \
                else {}
            return _json(status, {"error": message}, extra)
        response = _ClipResponse(path, media_type=PLAYABLE.get(path.suffix.lower(),
                                                               "application/octet-stream"),
                                 headers=headers)
        response.ignore_range = problem == IGNORE_RANGE
        return response

    # --- admin ---

    @app.get("/admin", include_in_schema=False)
    def admin(token: str | None = None) -> Response:
        if not admin_allowed(token):
            return _json(403, {"error": "admin token required"})
        return HTMLResponse(_admin_page(experiment, store, token or ""),
                            headers={"cache-control": "no-store"})

    @app.get("/admin/{name}", include_in_schema=False)
    def admin_export(name: str, token: str | None = None) -> Response:
        if not admin_allowed(token):
            return _json(403, {"error": "admin token required"})
        if name not in EXPORTS:
            return _json(404, {"error": "not found"})
        return Response(export_text(store, name), media_type="text/csv; charset=utf-8",
                        headers={"cache-control": "no-store",
                                 "content-disposition": f'attachment; filename="{name}"'})

    app.add_middleware(_Limits, allowed_hosts=None if allowed_hosts is None
                       else frozenset(h.lower() for h in allowed_hosts))
    return app


def set_stats(experiment: Experiment, store: Store) -> list[dict[str, Any]]:
    """Per set: observers started and finished, comparisons, median seconds per trial."""
    started: dict[str, int] = {}
    finished: dict[str, int] = {}
    for row in store.rows("SELECT set_name, COUNT(*), COUNT(finished_at) FROM assignments "
                          "GROUP BY set_name"):
        started[row[0]], finished[row[0]] = row[1], row[2]
    times: dict[str, list[int]] = {}
    for row in store.rows("SELECT set_name, response_ms FROM judgments WHERE kind='main'"):
        times.setdefault(row[0], []).append(row[1])
    catch = {row[0]: (row[1], row[2]) for row in store.rows(
        "SELECT set_name, COUNT(*), SUM(catch_correct) FROM judgments WHERE kind='catch' "
        "GROUP BY set_name")}
    out = []
    for exp_set in experiment.sets:
        values = times.get(exp_set.name, [])
        asked, right = catch.get(exp_set.name, (0, 0))
        out.append({"set": exp_set.name, "model": exp_set.model, "mode": exp_set.mode,
                    "sort": exp_set.sort, "stimuli": len(exp_set.stimuli),
                    "started": started.get(exp_set.name, 0),
                    "finished": finished.get(exp_set.name, 0),
                    "comparisons": len(values),
                    "median_s": statistics.median(values) / 1000 if values else None,
                    "catch": f"{right or 0}/{asked}" if asked else ""})
    return out


def _admin_page(experiment: Experiment, store: Store, token: str) -> str:
    esc = html.escape
    rows = []
    for s in set_stats(experiment, store):
        median = "" if s["median_s"] is None else f"{s['median_s']:.1f}"
        rows.append(f"<tr><td>{esc(s['set'])}</td><td>{esc(s['model'])}</td>"
                    f"<td>{esc(s['mode'])}</td><td>{esc(s['sort'])}</td>"
                    f"<td>{s['stimuli']}</td><td>{s['started']}</td><td>{s['finished']}</td>"
                    f"<td>{s['comparisons']}</td><td>{median}</td>"
                    f"<td>{esc(s['catch'])}</td></tr>")
    observers = store.rows("SELECT COUNT(*), COUNT(finished_at) FROM observers")[0]
    links = " · ".join(f'<a href="admin/{name}?token={esc(token)}" download>{name}</a>'
                       for name in EXPORTS)
    return f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<meta http-equiv="refresh" content="30">
<title>{esc(experiment.title)}: admin</title>
<link rel="stylesheet" href="static/style.css"></head>
<body class="admin"><main>
<h1>{esc(experiment.title)}</h1>
<p id="observers">{observers[0]} observers, {observers[1]} finished; {len(experiment.sets)}
sets, {experiment.sets_per_observer} per observer. Refreshes every 30 s.</p>
<table id="sets"><thead><tr><th>set</th><th>model</th><th>mode</th><th>sort</th>
<th>stimuli</th><th>observers started</th><th>finished</th><th>comparisons</th>
<th>median s per trial</th><th>catch trials right</th></tr></thead>
<tbody>{''.join(rows)}</tbody></table>
<p id="exports">Exports: {links}</p>
</main></body></html>
"""

