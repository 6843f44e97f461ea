"""The experiment's HTTP API through Starlette's TestClient: every answer path and error path,
clips by id with ranges, admin, exports, storage against a changed experiment, the CLI."""

from __future__ import annotations

import csv
import io
import json
import random
import sqlite3
from pathlib import Path

import pytest
from _experiment_fixtures import experiment_toml, make_clip, make_clip_set
from fastapi.testclient import TestClient

from renderer.core.errors import RendererError
from renderer.experiment import load_experiment
from renderer.experiment.app import create_app
from renderer.experiment.export import (
    JUDGMENT_COLUMNS,
    OBSERVER_COLUMNS,
    RANKING_COLUMNS,
    write_exports,
)
from renderer.experiment.store import Store

ADMIN = "admin-token-for-the-tests-0123456789"
PAGE_IDS = ("consent", "start", "video-left", "video-right", "choose-left", "choose-right",
            "next", "see-original", "close-original", "progress", "done-code",
            "small-screen", "break", "break-continue", "feedback", "continue",
            "practice-note", "fullscreen", "done-redirect")
# The clips of the fixture last 0.5 s: an observer who watched both to the end.
WATCHED = {"left": 500, "right": 500}


@pytest.fixture(scope="module")
def folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("experiment")
    make_clip_set(root / "a", ["Q", "J"], 2, seconds=0.5)
    make_clip_set(root / "b", ["S"], 3, seconds=0.5)
    sets = {
        "a-shaded": {"model": "a", "reference": "a/reference.mp4",
                     "stimuli": {k: f"a/{k}.mp4" for k in ("Q1", "Q2", "J1", "J2")}},
        "b-albedo": {"model": "b", "mode": "albedo", "reference": "b/reference.mp4",
                     "sort": "binary-insertion",
                     "stimuli": {k: f"b/{k}.mp4" for k in ("S1", "S2", "S3")}},
    }
    (root / "one.toml").write_text(experiment_toml(sets))
    (root / "two.toml").write_text(experiment_toml(sets, sets_per_observer=2))
    return root


def make_client(folder: Path, db: Path, name: str = "one.toml") -> tuple[TestClient, Store]:
    experiment = load_experiment(folder / name)
    store = Store(db, experiment)
    return TestClient(create_app(experiment, store, ADMIN), raise_server_exceptions=False), \
        store


@pytest.fixture
def client(folder: Path, tmp_path: Path):
    client, store = make_client(folder, tmp_path / "db.sqlite")
    yield client
    store.close()


def register(client: TestClient, **extra) -> str:
    response = client.post("/api/observers", json={"consent": True, **extra})
    assert response.status_code == 201, response.text
    return response.json()["token"]


def answer(client: TestClient, token: str, trial: int, choice: str = "left", **extra):
    body = {"token": token, "trial": trial, "choice": choice, "response_ms": 1234,
            "replays": {"left": 1, "right": 0, "reference": 2}, "play_ms": WATCHED, **extra}
    return client.post("/api/answer", json=body)


def latent_choice(trial: dict, latent: list[str]) -> str:
    left, right = trial["left"]["id"], trial["right"]["id"]
    return "left" if latent.index(left) < latent.index(right) else "right"


LATENT = ["Q1", "J1", "J2", "Q2", "S1", "S2", "S3"]   # best first, within each set's stimuli


def complete_set(client: TestClient, token: str) -> dict:
    trial = client.get("/api/trial", params={"token": token}).json()
    first_set = trial["set"]
    while not trial["done"] and trial["set"] == first_set:
        response = answer(client, token, trial["trial"], latent_choice(trial, LATENT))
        assert response.status_code == 200, response.text
        trial = response.json()
    return trial


def db_rows(db: Path, query: str) -> list[tuple]:
    with sqlite3.connect(db) as conn:
        return conn.execute(query).fetchall()


# --- health, page, static --------------------------------------------------------------------

def test_health_page_and_static(client: TestClient) -> None:
    assert client.get("/api/health").json() == {"ok": True}
    page = client.get("/")
    assert page.status_code == 200 and page.headers["content-type"].startswith("text/html")
    for element in PAGE_IDS:
        assert f'id="{element}"' in page.text
    assert client.get("/static/app.js").headers["content-type"].startswith("text/javascript")
    assert client.get("/static/style.css").status_code == 200
    for bad in ("/static/index.html", "/static/..%2fapp.py", "/static/nope.js"):
        response = client.get(bad)
        assert response.status_code == 404 and "error" in response.json()
    about = client.get("/api/experiment").json()
    assert about["title"] == "Test experiment"
    assert about["instructions_html"] == "<p>Pick the <strong>closer</strong> one.</p>\n"
    headers = page.headers
    assert headers["x-content-type-options"] == "nosniff"
    assert headers["referrer-policy"] == "no-referrer"
    assert "default-src 'self'" in headers["content-security-policy"]


def test_only_the_allowed_host_names_are_answered(folder: Path, tmp_path: Path) -> None:
    experiment = load_experiment(folder / "one.toml")
    store = Store(tmp_path / "db.sqlite", experiment)
    app = create_app(experiment, store, ADMIN, allowed_hosts={"127.0.0.1", "localhost",
                                                               "::1", "Lab-PC.local"})
    for base, status in (("http://127.0.0.1:8080", 200), ("http://localhost", 200),
                         ("http://[::1]:8080", 200), ("http://lab-pc.local:80", 200),
                         ("http://attacker.example", 400), ("http://127.0.0.2:8080", 400),
                         ("http://localhost.attacker.example", 400)):
        client = TestClient(app, base_url=base, raise_server_exceptions=False)
        for path in ("/", "/api/observers"):
            response = client.get(path) if path == "/" else \
                client.post(path, json={"consent": True})
            assert response.status_code in ((status,) if status == 400 else (200, 201)), \
                (base, path, response.status_code)
            if status == 400:
                assert "is not served here" in response.json()["error"]
                assert response.headers["x-frame-options"] == "DENY"
    # A DNS-rebinding page never signed anyone up.
    assert db_rows(tmp_path / "db.sqlite", "SELECT COUNT(*) FROM observers")[0][0] == 4
    store.close()


def test_instructions_markdown_escapes_raw_html(folder: Path, tmp_path: Path) -> None:
    text = (folder / "one.toml").read_text().replace(
        'instructions = "Pick the **closer** one."',
        'instructions = "<script>alert(1)</script> [x](javascript:alert(1))"')
    (folder / "html.toml").write_text(text)
    client, store = make_client(folder, tmp_path / "db.sqlite", "html.toml")
    html = client.get("/api/experiment").json()["instructions_html"]
    store.close()
    assert "<script>" not in html and "&lt;script&gt;" in html
    assert 'href="javascript' not in html


# --- observers -------------------------------------------------------------------------------

def test_new_observer_and_its_validation(client: TestClient, tmp_path: Path) -> None:
    response = client.post("/api/observers", json={"consent": True, "age": 31,
                                                   "vision": "normal"})
    assert response.status_code == 201
    body = response.json()
    assert set(body) == {"observer", "token", "resumed"} and isinstance(body["observer"], int)
    assert body["resumed"] is False
    assert len(body["token"]) >= 32
    assert client.post("/api/observers", json={"consent": True}).json()["observer"] == \
        body["observer"] + 1
    bad = [
        ({}, 422, "consent: required"),
        ({"consent": False}, 422, "consent"),
        ({"consent": "yes"}, 422, "consent"),
        ({"consent": 1}, 422, "consent"),
        ({"consent": 1.0}, 422, "consent"),
        ({"consent": "true"}, 422, "consent"),
        ({"consent": None}, 422, "consent"),
        ({"consent": True, "age": "31"}, 422, "age"),
        ({"consent": True, "age": 0}, 422, "age"),
        ({"consent": True, "age": 31.5}, 422, "age"),
        ({"consent": True, "vision": "perfect"}, 422, "vision"),
        ({"consent": True, "name": "Ann"}, 422, "name: unknown field"),
        ([True], 422, ""),
    ]
    for payload, status, words in bad:
        response = client.post("/api/observers", json=payload)
        assert response.status_code == status, (payload, response.text)
        assert words in response.json()["error"]
    response = client.post("/api/observers", content=b'{"consent": tru',
                           headers={"content-type": "application/json"})
    assert response.status_code == 400 and response.json() == {"error": "malformed JSON body"}
    response = client.post("/api/observers", content=b"x" * 20000,
                           headers={"content-type": "application/json"})
    assert response.status_code == 413 and response.headers["x-frame-options"] == "DENY"

    def chunks(size: int):
        yield b'{"consent": true, "age": 31, "pad": "'
        for _ in range(size // 1000):
            yield b"x" * 1000
        yield b'"}'

    # Sent chunked (no Content-Length): over 16 KiB is 413 too, whatever the JSON says.
    response = client.post("/api/observers", content=chunks(20_000),
                           headers={"content-type": "application/json"})
    assert response.status_code == 413, response.text
    assert response.json() == {"error": "request body over 16384 bytes"}
    response = client.post("/api/observers", content=chunks(2_000),
                           headers={"content-type": "application/json"})
    assert response.status_code == 422 and response.json()["error"] == "pad: unknown field"
    assert client.get("/api/observers").status_code == 405


# --- trials and answers ----------------------------------------------------------------------

def test_a_whole_set_answers_rankings_and_done(client: TestClient, folder: Path,
                                               tmp_path: Path) -> None:
    token = register(client, age=40)
    trial = client.get("/api/trial", params={"token": token}).json()
    assert trial["done"] is False and trial["trial"] == 1 and trial["set"] == "a-shaded"
    assert set(trial) == {"done", "kind", "set", "trial", "reference", "left", "right",
                          "watch_ms", "break", "progress", "preload"}
    assert trial["kind"] == "main" and trial["break"] is False
    assert trial["progress"] == {"answered": 0, "estimated_total": 3}
    assert {trial["left"]["id"], trial["right"]["id"]} == {"Q2", "J2"}   # the level-4s (2)
    assert all(url.startswith("clips/") for url in
               [trial["reference"], trial["left"]["url"], trial["right"]["url"],
                *trial["preload"]])
    seen = 0
    while not trial["done"]:
        # Reloading the page shows the same trial.
        assert client.get("/api/trial", params={"token": token}).json() == trial
        choice = latent_choice(trial, LATENT)
        response = answer(client, token, trial["trial"], choice)
        assert response.status_code == 200
        nxt = response.json()
        seen += 1
        assert nxt.get("trial", seen + 1) == seen + 1
        if not nxt["done"]:
            # The next pair is among those announced for preloading.
            urls = {nxt["left"]["url"], nxt["right"]["url"]}
            assert urls - {trial["left"]["url"], trial["right"]["url"]} <= \
                set(trial["preload"])
            assert nxt["progress"]["answered"] == seen
        trial = nxt
    assert set(trial) == {"done", "code"} and len(trial["code"]) == 10
    db = tmp_path / "db.sqlite"
    ranking = [r[0] for r in db_rows(db, "SELECT stimulus FROM rankings ORDER BY rank")]
    assert ranking == ["Q1", "J1", "J2", "Q2"]
    assert db_rows(db, "SELECT COUNT(*) FROM judgments")[0][0] == seen
    assert client.get("/api/trial", params={"token": token}).json() == trial


def test_repeated_answer_is_idempotent_and_others_conflict(folder: Path,
                                                           tmp_path: Path) -> None:
    db = tmp_path / "db.sqlite"
    client, store = make_client(folder, db, "two.toml")   # two sets: trial 3 exists
    token = register(client)
    first = answer(client, token, 1, "left")
    assert first.status_code == 200
    again = answer(client, token, 1, "right", response_ms=9999)
    assert again.status_code == 200 and again.json() == first.json()
    assert db_rows(db, "SELECT trial, choice, response_ms FROM judgments") == \
        [(1, "left", 1234)]
    for trial in (3, 7, 0 + 1_000):
        response = answer(client, token, trial)
        assert response.status_code == 409
        assert response.json()["current_trial"] == 2
        assert "trial" in response.json()["error"]
    second = answer(client, token, 2, "left")
    assert second.status_code == 200
    # An older trial than the last answered one is not a retry: refused.
    stale = answer(client, token, 1, "left")
    assert stale.status_code == 409 and stale.json()["current_trial"] == 3
    assert db_rows(db, "SELECT COUNT(*) FROM judgments")[0][0] == 2
    while not (last := complete_set(client, token))["done"]:
        pass
    final = db_rows(db, "SELECT MAX(trial) FROM judgments")[0][0]
    assert answer(client, token, final).json() == last == {"done": True,
                                                           "code": last["code"]}
    after = answer(client, token, final + 1)
    assert after.status_code == 409 and after.json()["current_trial"] is None
    store.close()


def test_answer_validation_and_bad_tokens(client: TestClient) -> None:
    token = register(client)
    good = {"token": token, "trial": 1, "choice": "left", "response_ms": 10,
            "replays": {"left": 0, "right": 0, "reference": 0}, "play_ms": WATCHED}
    bad = [
        ({"choice": "middle"}, "choice"),
        ({"response_ms": -1}, "response_ms"),
        ({"response_ms": 12.5}, "response_ms"),
        ({"response_ms": "12"}, "response_ms"),
        ({"trial": 0}, "trial"),
        ({"trial": True}, "trial"),
        ({"replays": {"left": 0, "right": 0}}, "replays.reference: required"),
        ({"replays": {"left": -1, "right": 0, "reference": 0}}, "replays.left"),
        ({"replays": {"left": 0, "right": 0, "reference": 0, "x": 1}}, "replays.x"),
        ({"token": "short"}, "token"),
        ({"token": "x" * 40 + "/.."}, "token"),
        ({"extra": 1}, "extra: unknown field"),
    ]
    for change, words in bad:
        response = client.post("/api/answer", json={**good, **change})
        assert response.status_code == 422, (change, response.text)
        assert words in response.json()["error"], response.json()
    missing = {k: v for k, v in good.items() if k != "response_ms"}
    assert client.post("/api/answer", json=missing).json()["error"] == \
        "response_ms: required"
    response = client.post("/api/answer", content=b"{not json",
                           headers={"content-type": "application/json"})
    assert response.status_code == 400
    unknown = "A" * 32
    assert client.post("/api/answer", json={**good, "token": unknown}).status_code == 403
    response = client.get("/api/trial", params={"token": unknown})
    assert response.status_code == 403 and response.json() == {
        "error": "unknown observer token"}
    assert client.get("/api/trial").status_code == 422
    assert client.get("/api/trial", params={"token": "bad token!"}).status_code == 422
    # Answers go through POST only.
    assert client.get("/api/answer", params=good).status_code == 405
    assert client.post("/api/answer", json=good).status_code == 200


def test_assignment_balances_sets_and_never_repeats_one(folder: Path, tmp_path: Path) -> None:
    client, store = make_client(folder, tmp_path / "one.sqlite")
    tokens = [register(client) for _ in range(4)]
    sets = [client.get("/api/trial", params={"token": t}).json()["set"] for t in tokens]
    # Nobody has finished: the fewest observers in progress decides, so they alternate.
    assert sets == ["a-shaded", "b-albedo", "a-shaded", "b-albedo"]
    complete_set(client, tokens[0])                 # a-shaded: 1 finished, 1 at work
    fifth = register(client)
    assert client.get("/api/trial", params={"token": fifth}).json()["set"] == "b-albedo"
    store.close()

    # Observers who left (no answer for ABANDONED_AFTER) no longer hold their set.
    db = tmp_path / "left.sqlite"
    client, store = make_client(folder, db)
    for _ in range(3):                                         # a, b, a
        register(client)
    with sqlite3.connect(db) as conn:
        conn.execute("UPDATE assignments SET started_at = '2000-01-01T00:00:00.000Z' "
                     "WHERE set_name = 'a-shaded'")
    late = register(client)
    assert client.get("/api/trial", params={"token": late}).json()["set"] == "a-shaded"
    store.close()

    client, store = make_client(folder, tmp_path / "two.sqlite", "two.toml")
    token = register(client)
    trial = client.get("/api/trial", params={"token": token}).json()
    # Progress counts the second set too (its expected comparisons).
    assert trial["progress"]["estimated_total"] == 3 + 3
    after_first = complete_set(client, token)
    assert after_first["done"] is False and after_first["set"] == "b-albedo"
    assert after_first["trial"] == after_first["progress"]["answered"] + 1
    done = complete_set(client, token)
    assert done["done"] is True
    rows = db_rows(tmp_path / "two.sqlite", "SELECT set_name, COUNT(*) FROM rankings "
                                            "GROUP BY set_name ORDER BY set_name")
    assert rows == [("a-shaded", 4), ("b-albedo", 3)]
    store.close()


def test_resume_after_restart_from_the_database(folder: Path, tmp_path: Path) -> None:
    db = tmp_path / "db.sqlite"
    client, store = make_client(folder, db)
    token = register(client)
    answer(client, token, 1, "right")
    trial = client.get("/api/trial", params={"token": token}).json()
    store.close()
    client, store = make_client(folder, db)       # a new process would do exactly this
    assert client.get("/api/trial", params={"token": token}).json() == trial
    assert answer(client, token, 1, "left").json() == trial   # still idempotent
    store.close()


# --- clips -----------------------------------------------------------------------------------

def test_clips_by_id_with_ranges_and_cache_headers(client: TestClient, folder: Path) -> None:
    token = register(client)
    trial = client.get("/api/trial", params={"token": token}).json()
    url = "/" + trial["left"]["url"]
    data = (folder / "a" / f"{trial['left']['id']}.mp4").read_bytes()
    full = client.get(url)
    assert full.status_code == 200 and full.content == data
    assert full.headers["content-type"] == "video/mp4"
    assert full.headers["accept-ranges"] == "bytes"
    assert "max-age" in full.headers["cache-control"] and full.headers["etag"]
    part = client.get(url, headers={"range": "bytes=100-199"})
    assert part.status_code == 206 and part.content == data[100:200]
    assert part.headers["content-range"] == f"bytes 100-199/{len(data)}"
    tail = client.get(url, headers={"range": "bytes=-50"})
    assert tail.status_code == 206 and tail.content == data[-50:]
    beyond = client.get(url, headers={"range": f"bytes={len(data) + 10}-"})
    assert beyond.status_code == 416
    assert beyond.headers["content-range"] == f"bytes */{len(data)}"
    head = client.head(url)
    assert head.status_code == 200 and head.headers["content-length"] == str(len(data))
    assert client.get(url, headers={"if-none-match": full.headers["etag"]}).status_code == 304
    # Range errors are JSON like every error; a unit other than bytes is ignored (RFC 7233
    # section 3.1: the whole clip); last < first is an invalid range (416).
    for header, status in (("bytes=abc", 400), ("bytes=5-x", 400), ("bytes=", 400),
                           ("bytes=50-10", 416), (f"bytes={len(data)}-", 416),
                           ("bytes=-0", 416), ("bytes=0-1,abc", 400), ("nonsense", 400)):
        response = client.get(url, headers={"range": header})
        assert response.status_code == status, (header, response.text)
        assert response.headers["content-type"] == "application/json", header
        assert set(response.json()) == {"error"} and "range" in response.json()["error"].lower()
        if status == 416:
            assert response.headers["content-range"] == f"bytes */{len(data)}"
    for header in ("items=0-5", "Lines=1-2", "x-bytes=0-10"):
        response = client.get(url, headers={"range": header})
        assert response.status_code == 200 and response.content == data, header
    two = client.get(url, headers={"range": "bytes=0-9, 20-29"})
    assert two.status_code == 206 and two.headers["content-type"].startswith("multipart/")
    for bad in ("/clips/0123456789abcdef01234567", "/clips/..%2F..%2Fetc%2Fpasswd",
                "/clips/a%2Fa.mp4", "/clips/" + str(folder / "a" / "Q1.mp4"),
                "/clips/Q1"):
        response = client.get(bad)
        assert response.status_code == 404, bad
        assert response.json()["error"] in ("unknown clip id", "Not Found")
    assert client.post(url).status_code == 405


# --- admin and exports -----------------------------------------------------------------------

def test_admin_needs_its_token_and_shows_counts(client: TestClient) -> None:
    for params in ({}, {"token": "wrong"}, {"token": ADMIN[:-1]}):
        response = client.get("/admin", params=params)
        assert response.status_code == 403 and response.json()["error"]
        assert client.get("/admin/judgments.csv", params=params).status_code == 403
    finished = register(client)
    complete_set(client, finished)
    started = register(client)
    answer(client, started, 1)
    page = client.get("/admin", params={"token": ADMIN})
    assert page.status_code == 200 and "a-shaded" in page.text
    row = page.text.split("<td>a-shaded</td>")[1].split("</tr>")[0]
    cells = [c.split("</td>")[0] for c in row.split("<td>")[1:]]
    # model, mode, sort, stimuli, started, finished, comparisons, median s per trial
    assert cells[:3] == ["a", "shaded", "guo2016"] and cells[3] == "4"
    assert (cells[4], cells[5]) == ("1", "1")
    assert int(cells[6]) >= 2 and cells[7] == "1.2"
    for name, columns in (("judgments.csv", JUDGMENT_COLUMNS),
                          ("rankings.csv", RANKING_COLUMNS),
                          ("observers.csv", OBSERVER_COLUMNS)):
        response = client.get(f"/admin/{name}", params={"token": ADMIN})
        assert response.status_code == 200
        assert response.headers["content-disposition"] == f'attachment; filename="{name}"'
        assert response.text.splitlines()[0] == ",".join(columns)
    assert client.get("/admin/secrets.txt", params={"token": ADMIN}).status_code == 404


def test_exports_feed_the_analysis(folder: Path, tmp_path: Path) -> None:
    client, store = make_client(folder, tmp_path / "db.sqlite", "two.toml")
    first = register(client, age=31, vision="corrected")
    complete_set(client, first)
    complete_set(client, first)
    second = register(client)
    answer(client, second, 1, "right")
    paths = write_exports(store, tmp_path / "out")
    store.close()
    assert [p.name for p in paths] == ["judgments.csv", "rankings.csv", "observers.csv"]

    def read(name):
        text = (tmp_path / "out" / name).read_text()
        return list(csv.DictReader(io.StringIO(text))), text.splitlines()[0]

    judgments, header = read("judgments.csv")
    assert header == ("observer,set,model,mode,trial,left,right,choice,winner,response_ms,"
                      "replays_left,replays_right,replays_reference,answered_at,"
                      "kind,catch_correct,play_ms_left,play_ms_right,fullscreen,"
                      "focus_losses,displayed_w,displayed_h,"
                      "displayed_device_w,displayed_device_h,downscaled,break_ms")
    assert [int(j["trial"]) for j in judgments if j["observer"] == "1"] == \
        list(range(1, 1 + sum(j["observer"] == "1" for j in judgments)))
    for j in judgments:
        assert j["winner"] == j[j["choice"]]
        assert (j["response_ms"], j["replays_left"], j["replays_reference"]) == \
            ("1234", "1", "2")
        assert j["answered_at"].endswith("Z") and "T" in j["answered_at"]
        assert (j["model"], j["mode"]) == {"a-shaded": ("a", "shaded"),
                                           "b-albedo": ("b", "albedo")}[j["set"]]
        assert (j["kind"], j["catch_correct"]) == ("main", "")
        assert (j["play_ms_left"], j["play_ms_right"]) == ("500", "500")
        assert j["displayed_w"] == j["fullscreen"] == j["downscaled"] == j["break_ms"] == ""
    rankings, header = read("rankings.csv")
    assert header == "observer,set,model,mode,stimulus,rank,type,level"
    by_set = {}
    for r in rankings:
        assert r["observer"] == "1"             # the second observer has not finished
        by_set.setdefault(r["set"], []).append((int(r["rank"]), r["stimulus"]))
    assert [s for _, s in sorted(by_set["a-shaded"])] == ["Q1", "J1", "J2", "Q2"]
    assert [s for _, s in sorted(by_set["b-albedo"])] == ["S1", "S2", "S3"]
    assert {(r["stimulus"], r["type"], r["level"]) for r in rankings if r["set"] == "a-shaded"} \
        == {("Q1", "Q", "1"), ("Q2", "Q", "2"), ("J1", "J", "1"), ("J2", "J", "2")}
    assert {(r["type"], r["level"]) for r in rankings if r["set"] == "b-albedo"} == {("", "")}
    observers, header = read("observers.csv")
    assert header == ",".join(OBSERVER_COLUMNS)
    assert (observers[0]["age"], observers[0]["vision"], observers[0]["sets_finished"]) == \
        ("31", "corrected", "2")
    assert (observers[1]["age"], observers[1]["sets_assigned"], observers[1]["finished_at"]) \
        == ("", "1", "")


# --- safety ----------------------------------------------------------------------------------

def test_internal_errors_never_reach_the_client(client: TestClient, monkeypatch) -> None:
    token = register(client)

    def broken(*args, **kwargs):
        raise RuntimeError("secret detail /home/lab/db.sqlite line 42")

    monkeypatch.setattr(Store, "state", broken)
    response = client.get("/api/trial", params={"token": token})
    assert response.status_code == 500
    assert response.json() == {"error": "internal error"}
    assert "secret" not in response.text and "Traceback" not in response.text
    response = client.get("/no/such/route")
    assert response.status_code == 404 and set(response.json()) == {"error"}


def test_database_refuses_a_changed_experiment(folder: Path, tmp_path: Path) -> None:
    db = tmp_path / "db.sqlite"
    client, store = make_client(folder, db)
    token = register(client)
    answer(client, token, 1)
    store.close()
    assert db_rows(db, "PRAGMA journal_mode")[0][0] == "wal"
    changed = (folder / "one.toml").read_text().replace('id = "J2"', 'id = "J3"')
    (folder / "changed.toml").write_text(changed)
    with pytest.raises(RendererError, match="set 'a-shaded' has answers for other stimuli"):
        Store(db, load_experiment(folder / "changed.toml"))
    # A set nobody has started may change; one with observers in it may not disappear.
    text = (folder / "one.toml").read_text()
    only_b = "\n[[set]]".join(part for part in text.split("\n[[set]]")
                              if "a-shaded" not in part)
    (folder / "only_b.toml").write_text(only_b)
    with pytest.raises(RendererError, match="'a-shaded' is not in .* 1 observer"):
        Store(db, load_experiment(folder / "only_b.toml"))
    (tmp_path / "not.sqlite").write_text("this is not a database" * 100)
    with pytest.raises(RendererError, match="cannot open the experiment database"):
        Store(tmp_path / "not.sqlite", load_experiment(folder / "one.toml"))


# --- the command line ------------------------------------------------------------------------

def test_cli_export_and_errors(folder: Path, tmp_path: Path, capsys) -> None:
    import cli

    def run(*args: str) -> int:
        with pytest.raises(SystemExit) as stop:
            cli.main_experiment(list(args))
        return int(stop.value.code)

    db = tmp_path / "db.sqlite"
    assert run(str(folder / "one.toml"), "--db", str(db), "--export", str(tmp_path / "x")) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no experiment database here" in err
    client, store = make_client(folder, db)
    complete_set(client, register(client))
    store.close()
    assert run(str(folder / "one.toml"), "--db", str(db), "--export",
               str(tmp_path / "out")) == 0
    assert len((tmp_path / "out" / "rankings.csv").read_text().splitlines()) == 5
    bad = tmp_path / "bad.toml"
    bad.write_text('title = "x"\n[[set]]\nname = "s"\nreference = "nope.mp4"\n')
    assert run(str(bad)) == 2
    err = capsys.readouterr().err
    assert err.strip() == (f"run-experiment: error: {bad}:4: reference of [[set]] 's': "
                           f"{tmp_path / 'nope.mp4'} not found")
    assert run(str(folder / "one.toml"), "--db", str(db), "--port", "http") == 2
    assert run(str(folder / "one.toml"), "--db", str(db), "--port", "70000") == 2
    capsys.readouterr()
    assert run(str(folder / "one.toml"), "--db", str(tmp_path / "h.sqlite"),
               "--allowed-hosts", "lab.example,bad name") == 2
    assert capsys.readouterr().err.strip() == ("run-experiment: error: --allowed-hosts: "
                                               "'bad name' is not a host name or address")
    assert not (tmp_path / "h.sqlite").exists()


def test_the_default_host_names() -> None:
    from renderer.experiment.server import allowed_hosts

    assert allowed_hosts("127.0.0.1") == {"127.0.0.1", "localhost", "::1"}
    assert allowed_hosts("192.168.1.20", ["Lab.Example"]) == \
        {"127.0.0.1", "localhost", "::1", "192.168.1.20", "lab.example"}
    assert allowed_hosts("127.0.0.1", ["*"]) is None
    import socket

    every = allowed_hosts("0.0.0.0")
    assert every is not None and socket.gethostname().lower() in every
    assert {"127.0.0.1", "localhost", "::1"} <= every


def test_clip_ids_change_with_the_file(folder: Path, tmp_path: Path) -> None:
    from renderer.experiment.app import clip_id

    clip = make_clip(tmp_path / "c.mp4", 3, seconds=0.3)
    first = clip_id("s", "Q1", clip)
    assert first == clip_id("s", "Q1", clip) and first != clip_id("s", "Q2", clip)
    assert first != clip_id("s", None, clip)
    make_clip(clip, 30, seconds=0.3)
    assert clip_id("s", "Q1", clip) != first


def test_many_random_observers_through_the_test_client(folder: Path, tmp_path: Path) -> None:
    """Random answers, retries and stale answers mixed: every accepted answer is stored
    once, in trial order, and every finished set has a complete ranking."""
    client, store = make_client(folder, tmp_path / "db.sqlite", "two.toml")
    rng = random.Random(4)
    tokens = [register(client) for _ in range(6)]
    trials = {t: client.get("/api/trial", params={"token": t}).json() for t in tokens}
    accepted = dict.fromkeys(tokens, 0)
    while any(not trial["done"] for trial in trials.values()):
        token = rng.choice([t for t in tokens if not trials[t]["done"]])
        trial = trials[token]
        response = answer(client, token, trial["trial"], rng.choice(["left", "right"]))
        assert response.status_code == 200
        accepted[token] += 1
        if rng.random() < 0.3:                  # a retry after a lost response
            assert answer(client, token, trial["trial"]).json() == response.json()
        if rng.random() < 0.2 and trial["trial"] > 1:
            assert answer(client, token, trial["trial"] - 1).status_code == 409
        trials[token] = response.json()
    rows = db_rows(tmp_path / "db.sqlite", "SELECT observer, COUNT(*), MAX(trial) FROM "
                                           "judgments GROUP BY observer ORDER BY observer")
    assert [(count, top) for _, count, top in rows] == \
        [(accepted[t], accepted[t]) for t in tokens]
    counts = db_rows(tmp_path / "db.sqlite", "SELECT COUNT(*) FROM rankings")[0][0]
    assert counts == 6 * (4 + 3)
    store.close()
    json.dumps(trials)
