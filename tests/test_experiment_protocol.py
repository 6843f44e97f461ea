"""Experiments outside the lab, through the HTTP API: practice and catch trials, the watch
rule held by the server, breaks, the display record, URL parameters, one participation
per id, the completion redirect, and a database of the previous schema."""

from __future__ import annotations

import csv
import io
import sqlite3
from pathlib import Path

import pytest
from _experiment_fixtures import experiment_toml, make_clip_set
from fastapi.testclient import TestClient

from renderer.experiment import load_experiment
from renderer.experiment.app import create_app
from renderer.experiment.export import export_text
from renderer.experiment.store import Store

ADMIN = "admin-token-for-the-tests-0123456789"
# Clips of 9 frames at 15 fps: 0.6 s; "full" asks for all but the last frame's time.
SECONDS, FPS = 0.6, 15
FULL_MS = int((SECONDS - 1 / FPS) * 1000)
WATCHED = {"left": 600, "right": 600}
LATENT = ["reference", "Q1", "J1", "J2", "Q2", "L1", "L2", "L3"]    # best first
STRONGEST = {"a-shaded": {"Q2", "J2"}, "b-albedo": {"L3"}}


@pytest.fixture(scope="module")
def folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("protocol")
    make_clip_set(root / "a", ["Q", "J"], 2, seconds=SECONDS, fps=FPS)
    make_clip_set(root / "b", ["L"], 3, seconds=SECONDS, fps=FPS)
    return root


SETS = {
    "a-shaded": {"model": "a", "reference": "a/reference.mp4",
                 "stimuli": {k: f"a/{k}.mp4" for k in ("Q1", "Q2", "J1", "J2")}},
    "b-albedo": {"model": "b", "mode": "albedo", "reference": "b/reference.mp4",
                 "sort": "binary-insertion",
                 "stimuli": {k: f"b/{k}.mp4" for k in ("L1", "L2", "L3")}},
}


def make(folder: Path, db: Path, extra: str = "", sets_per_observer: int = 2
         ) -> tuple[TestClient, Store]:
    path = db.with_suffix(".toml")
    path.write_text(experiment_toml(SETS, sets_per_observer=sets_per_observer, extra=extra)
                    .replace('reference = "', f'reference = "{folder}/')
                    .replace('path = "', f'path = "{folder}/'))
    experiment = load_experiment(path)
    store = Store(db, experiment)
    return TestClient(create_app(experiment, store, ADMIN),
                      raise_server_exceptions=False), store


def register(client: TestClient, **body) -> dict:
    response = client.post("/api/observers", json={"consent": True, **body})
    assert response.status_code in (200, 201), response.text
    return response.json()


def send(client: TestClient, token: str, trial: dict, choice: str, **extra):
    return client.post("/api/answer", json={
        "token": token, "trial": trial["trial"], "choice": choice, "response_ms": 900,
        "replays": {"left": 0, "right": 0, "reference": 0}, "play_ms": WATCHED, **extra})


def better(trial: dict) -> str:
    left, right = trial["left"]["id"], trial["right"]["id"]
    return "left" if LATENT.index(left) < LATENT.index(right) else "right"


def take_part(client: TestClient, token: str) -> list[dict]:
    """The latent observer answers everything; returns the trials shown, in order."""
    shown = []
    trial = client.get("/api/trial", params={"token": token}).json()
    while not trial["done"]:
        shown.append(trial)
        response = send(client, token, trial, better(trial),
                        **({"break_ms": 1500} if trial["break"] else {}))
        assert response.status_code == 200, response.text
        trial = response.json()
    shown.append(trial)
    return shown


def rows(text: str) -> list[dict[str, str]]:
    return list(csv.DictReader(io.StringIO(text)))


def fixed_seed(monkeypatch, seed: int) -> None:
    import renderer.experiment.store as store_module

    monkeypatch.setattr(store_module.secrets, "randbits", lambda bits: seed)


# --- practice and catch trials ----------------------------------------------------------

@pytest.mark.parametrize("seed", [3, 17, 2024, 99991, 123456789])
def test_practice_and_catch_trials_leave_the_main_trials_unchanged(folder: Path,
                                                                  tmp_path: Path,
                                                                  monkeypatch, seed) -> None:
    fixed_seed(monkeypatch, seed)
    plain, plain_store = make(folder, tmp_path / "plain.sqlite")
    extra, extra_store = make(folder, tmp_path / "extra.sqlite",
                              "practice_trials = 2\ncatch_trials = 3")
    alone = take_part(plain, register(plain)["token"])
    both = take_part(extra, register(extra)["token"])
    plain_rankings = export_text(plain_store, "rankings.csv")
    extra_rankings = export_text(extra_store, "rankings.csv")
    judgments = rows(export_text(extra_store, "judgments.csv"))
    plain_store.close()
    extra_store.close()

    def main(trials):
        return [(t["set"], t["left"]["id"], t["right"]["id"]) for t in trials[:-1]
                if t["kind"] == "main"]

    # The same pairs on the same sides in the same order, the same rankings: the catch and
    # practice trials come on top (the guo2016 set's comparison count is unchanged).
    assert main(both) == main(alone)
    assert [t["kind"] for t in alone[:-1]] == ["main"] * len(main(alone))
    assert extra_rankings == plain_rankings
    kinds = [t["kind"] for t in both[:-1]]
    assert kinds[:2] == ["practice", "practice"] and kinds.count("practice") == 2
    for name in SETS:
        of_set = [t for t in both[:-1] if t["set"] == name]
        assert sum(t["kind"] == "catch" for t in of_set) == 3
    assert [t["trial"] for t in both[:-1]] == list(range(1, len(both)))
    for t in both[:-1]:
        pair = {t["left"]["id"], t["right"]["id"]}
        if t["kind"] == "main":
            assert "reference" not in pair
        else:
            # The reference against one of the set's strongest distortions, its clip the
            # reference's own.
            assert "reference" in pair and (pair - {"reference"}) <= STRONGEST[t["set"]]
            side = "left" if t["left"]["id"] == "reference" else "right"
            assert t[side]["url"] == t["reference"]
        if t["kind"] == "practice":
            assert t["set"] == both[0]["set"]
    # Exported with their kind; catch_correct 1 (the latent observer picks the reference).
    assert [j["kind"] for j in judgments] == kinds
    assert [j["catch_correct"] for j in judgments] == ["1" if k == "catch" else ""
                                                       for k in kinds]
    assert all(j["winner"] == "reference" for j in judgments if j["kind"] != "main")


def test_catch_trials_fall_at_random_positions(folder: Path, tmp_path: Path,
                                               monkeypatch) -> None:
    positions = set()
    for seed in range(8):
        fixed_seed(monkeypatch, 1000 + seed)
        client, store = make(folder, tmp_path / f"{seed}.sqlite", "catch_trials = 1",
                             sets_per_observer=1)
        trials = take_part(client, register(client)["token"])[:-1]
        store.close()
        positions.add([t["kind"] for t in trials].index("catch"))
    # Among the set's 3 or 4 trials: anywhere, including before the first main trial.
    assert len(positions) >= 3 and 0 in positions


def test_a_wrong_catch_answer_and_practice_feedback(folder: Path, tmp_path: Path) -> None:
    client, store = make(folder, tmp_path / "db.sqlite",
                         "practice_trials = 1\ncatch_trials = 1", sets_per_observer=1)
    token = register(client)["token"]
    trial = client.get("/api/trial", params={"token": token}).json()
    assert trial["kind"] == "practice" and "feedback" not in trial
    wrong = "right" if trial["left"]["id"] == "reference" else "left"
    first = send(client, token, trial, wrong)
    assert first.status_code == 200
    body = first.json()
    assert body["feedback"] == {"correct": False,
                                "reference": "left" if wrong == "right" else "right"}
    # A retry after a lost response gets the same answer, feedback included.
    assert send(client, token, trial, "left").json() == body
    assert "feedback" not in client.get("/api/trial", params={"token": token}).json()
    trial = body
    while trial["kind"] != "catch":
        trial = send(client, token, trial, better(trial)).json()
    reference = "left" if trial["left"]["id"] == "reference" else "right"
    answered = send(client, token, trial, "right" if reference == "left" else "left")
    assert "feedback" not in answered.json()          # a catch trial says nothing
    judgments = rows(export_text(store, "judgments.csv"))
    store.close()
    (catch,) = [j for j in judgments if j["kind"] == "catch"]
    assert catch["catch_correct"] == "0" and catch["winner"] != "reference"
    (practice,) = [j for j in judgments if j["kind"] == "practice"]
    assert practice["catch_correct"] == "" and practice["choice"] == wrong


# --- watch before choosing --------------------------------------------------------------

def test_the_server_refuses_answers_before_the_clips_played(folder: Path,
                                                            tmp_path: Path) -> None:
    client, store = make(folder, tmp_path / "full.sqlite")     # watch = "full": the default
    token = register(client)["token"]
    trial = client.get("/api/trial", params={"token": token}).json()
    assert trial["watch_ms"] == {"left": FULL_MS, "right": FULL_MS}
    cases = [
        ({"play_ms": {"left": FULL_MS - 1, "right": 600}}, "play_ms.left: the left clip played"),
        ({"play_ms": {"left": 600, "right": 30}}, "play_ms.right"),
        ({"play_ms": None}, "play_ms: required"),
        ({"play_ms": {"left": 600, "right": 5000}}, "more than the right clip lasts"),
        ({"play_ms": {"left": 600}}, "play_ms.right: required"),
    ]
    for change, words in cases:
        response = send(client, token, trial, "left", **change)
        assert response.status_code == 422, (change, response.text)
        assert words in response.json()["error"], response.json()
    assert client.get("/api/trial", params={"token": token}).json()["trial"] == 1
    exact = send(client, token, trial, "left", play_ms={"left": FULL_MS, "right": FULL_MS})
    assert exact.status_code == 200
    store.close()

    client, store = make(folder, tmp_path / "short.sqlite", "watch = 0.3")
    token = register(client)["token"]
    trial = client.get("/api/trial", params={"token": token}).json()
    assert trial["watch_ms"] == {"left": 300, "right": 300}
    assert send(client, token, trial, "left", play_ms={"left": 299, "right": 300}
                ).status_code == 422
    assert send(client, token, trial, "left", play_ms={"left": 300, "right": 300}
                ).status_code == 200
    store.close()

    # Longer than the clips: the whole clip. "none": as before, no play time needed.
    client, store = make(folder, tmp_path / "long.sqlite", "watch = 30")
    token = register(client)["token"]
    assert client.get("/api/trial", params={"token": token}).json()["watch_ms"] == \
        {"left": FULL_MS, "right": FULL_MS}
    store.close()
    client, store = make(folder, tmp_path / "none.sqlite", 'watch = "none"')
    token = register(client)["token"]
    trial = client.get("/api/trial", params={"token": token}).json()
    assert trial["watch_ms"] == {"left": 0, "right": 0}
    assert send(client, token, trial, "left", play_ms=None).status_code == 200
    store.close()


# --- breaks -----------------------------------------------------------------------------

def test_breaks_every_n_trials_and_their_time(folder: Path, tmp_path: Path) -> None:
    client, store = make(folder, tmp_path / "db.sqlite",
                         "break_every = 2\npractice_trials = 1")
    token = register(client)["token"]
    trial = client.get("/api/trial", params={"token": token}).json()
    flags = []
    while not trial["done"]:
        flags.append(trial["break"])
        if not trial["break"]:
            refused = send(client, token, trial, better(trial), break_ms=10)
            assert refused.status_code == 422
            assert "break_ms: no break came before" in refused.json()["error"]
        trial = send(client, token, trial, better(trial),
                     **({"break_ms": 4321} if trial["break"] else {})).json()
    # Not after the practice trial; after every 2 trials of the sets, never at the end.
    judged = len(flags) - 1
    assert flags == [False] + [i > 0 and i % 2 == 0 for i in range(judged)]
    judgments = rows(export_text(store, "judgments.csv"))
    store.close()
    assert [j["break_ms"] for j in judgments] == ["4321" if f else "" for f in flags]


# --- the display record -----------------------------------------------------------------

DISPLAY = {"screen_w": 2560, "screen_h": 1440, "dpr": 2.0, "viewport_w": 1280,
           "viewport_h": 650, "user_agent": "Mozilla/5.0 (X11; Linux x86_64) Chrome/120"}


def shown_at(css: tuple[int, int], device: tuple[int, int], **extra) -> dict:
    return {"displayed_w": css[0], "displayed_h": css[1], "displayed_device_w": device[0],
            "displayed_device_h": device[1], "fullscreen": False, "focus_losses": 0, **extra}


def test_the_display_record_is_stored_and_exported(folder: Path, tmp_path: Path) -> None:
    client, store = make(folder, tmp_path / "db.sqlite", sets_per_observer=1)
    token = register(client, display=DISPLAY)["token"]
    trial = client.get("/api/trial", params={"token": token}).json()
    # The clips are 320x180: shown on fewer device pixels is downscaled, whatever the CSS.
    displays = [shown_at((300, 169), (300, 169)),
                shown_at((160, 90), (320, 180), fullscreen=True, focus_losses=2),
                shown_at((320, 180), (640, 360))]
    for display in displays:
        if trial["done"]:
            break
        response = send(client, token, trial, better(trial), display=display)
        assert response.status_code == 200, response.text
        trial = response.json()
    judgments = rows(export_text(store, "judgments.csv"))
    observers = rows(export_text(store, "observers.csv"))
    store.close()
    expected = [("300", "169", "300", "169", "1", "0", "0"),
                ("160", "90", "320", "180", "0", "1", "2"),
                ("320", "180", "640", "360", "0", "0", "0")]
    got = [(j["displayed_w"], j["displayed_h"], j["displayed_device_w"],
            j["displayed_device_h"], j["downscaled"], j["fullscreen"], j["focus_losses"])
           for j in judgments]
    assert got == expected[:len(got)] and len(got) >= 2
    (observer,) = observers
    assert {k: observer[k] for k in DISPLAY} == {k: str(v) for k, v in DISPLAY.items()}


def test_bad_display_records_are_refused(folder: Path, tmp_path: Path) -> None:
    client, store = make(folder, tmp_path / "db.sqlite")
    bad = [({"dpr": 0}, "display.dpr"), ({"screen_w": -1}, "display.screen_w"),
           ({"viewport_h": 10**9}, "display.viewport_h"), ({"dpr": "2"}, "display.dpr"),
           ({"user_agent": "=HYPERLINK(\"http://x\")"}, "display.user_agent"),
           ({"user_agent": "Mozilla\n"}, "display.user_agent")]
    for change, words in bad:
        response = client.post("/api/observers", json={"consent": True,
                                                       "display": {**DISPLAY, **change}})
        assert response.status_code == 422 and words in response.json()["error"], change
    token = register(client)["token"]
    trial = client.get("/api/trial", params={"token": token}).json()
    for change in ({"focus_losses": -1}, {"displayed_w": 1.5}, {"fullscreen": 1},
                   {"extra": 1}):
        response = send(client, token, trial, "left",
                        display={**shown_at((1, 1), (1, 1)), **change})
        assert response.status_code == 422, change
    store.close()


# --- crowdsourcing hand-off -------------------------------------------------------------

HAND_OFF = """capture_params = ["PROLIFIC_PID", "STUDY_ID", "SESSION_ID"]
one_participation_per = "PROLIFIC_PID"
completion_url = "https://app.example.org/submissions/complete?cc={code}&src=lab"
completion_code = "C0DE-42"
"""


def test_url_parameters_one_participation_and_the_redirect(folder: Path,
                                                           tmp_path: Path) -> None:
    client, store = make(folder, tmp_path / "db.sqlite", HAND_OFF, sets_per_observer=1)
    params = {"PROLIFIC_PID": "5f3e9a1b2c4d5e6f7a8b9c0d", "STUDY_ID": "s-1",
              "SESSION_ID": "x.9"}
    first = register(client, params=params)
    assert first["resumed"] is False
    token = first["token"]
    trial = client.get("/api/trial", params={"token": token}).json()
    trial = send(client, token, trial, better(trial)).json()
    # The same participant signs up again (another browser): the first participation goes
    # on at the same trial, under a new token; the old one is no longer valid.
    again = client.post("/api/observers", json={"consent": True, "params": {
        "PROLIFIC_PID": params["PROLIFIC_PID"], "SESSION_ID": "other"}})
    assert again.status_code == 200
    assert again.json()["resumed"] is True and again.json()["observer"] == first["observer"]
    assert client.get("/api/trial", params={"token": again.json()["token"]}).json() == trial
    assert client.get("/api/trial", params={"token": token}).status_code == 403
    other = register(client, params={"PROLIFIC_PID": "another-id"})
    assert other["resumed"] is False and other["observer"] != first["observer"]
    nobody = register(client)                      # no id: not held to one participation
    assert nobody["resumed"] is False

    token = again.json()["token"]
    while not trial["done"]:
        trial = send(client, token, trial, better(trial)).json()
    assert trial == {"done": True, "code": "C0DE-42", "redirect":
                     "https://app.example.org/submissions/complete?cc=C0DE-42&src=lab"}
    observers = rows(export_text(store, "observers.csv"))
    header = export_text(store, "observers.csv").splitlines()[0].split(",")
    store.close()
    assert header[-3:] == ["PROLIFIC_PID", "STUDY_ID", "SESSION_ID"]
    assert [(o["PROLIFIC_PID"], o["STUDY_ID"], o["SESSION_ID"]) for o in observers] == \
        [(params["PROLIFIC_PID"], "s-1", "x.9"), ("another-id", "", ""), ("", "", "")]
    for bad, words in (({"WORKER_ID": "a"}, "params.WORKER_ID: not one of"),
                       ({"STUDY_ID": "a b"}, "params.STUDY_ID"),
                       ({"STUDY_ID": "=1+2"}, "params.STUDY_ID"),
                       ({"STUDY_ID": "x" * 200}, "params.STUDY_ID")):
        client, store = make(folder, tmp_path / "bad.sqlite", HAND_OFF)
        response = client.post("/api/observers", json={"consent": True, "params": bad})
        store.close()
        assert response.status_code == 422 and words in response.json()["error"], bad


def test_a_random_completion_code_goes_into_the_url_encoded(folder: Path,
                                                             tmp_path: Path) -> None:
    client, store = make(folder, tmp_path / "db.sqlite",
                         'completion_url = "http://lab.example/done?code={code}"',
                         sets_per_observer=1)
    token = register(client)["token"]
    trial = take_part(client, token)[-1]
    store.close()
    assert trial["redirect"] == f"http://lab.example/done?code={trial['code']}"


# --- a database of the previous version -------------------------------------------------

SCHEMA_1 = """
CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE sets (name TEXT PRIMARY KEY, fingerprint TEXT NOT NULL, definition TEXT NOT NULL);
CREATE TABLE observers (id INTEGER PRIMARY KEY AUTOINCREMENT, token_sha256 TEXT NOT NULL
    UNIQUE, seed INTEGER NOT NULL, code TEXT NOT NULL, consent INTEGER NOT NULL, age INTEGER,
    vision TEXT, created_at TEXT NOT NULL, finished_at TEXT);
CREATE TABLE assignments (observer INTEGER NOT NULL REFERENCES observers(id), position
    INTEGER NOT NULL, set_name TEXT NOT NULL REFERENCES sets(name), started_at TEXT NOT NULL,
    finished_at TEXT, PRIMARY KEY (observer, position), UNIQUE (observer, set_name));
CREATE TABLE judgments (observer INTEGER NOT NULL REFERENCES observers(id), trial INTEGER
    NOT NULL, set_name TEXT NOT NULL REFERENCES sets(name), left TEXT NOT NULL, right TEXT
    NOT NULL, choice TEXT NOT NULL CHECK (choice IN ('left', 'right')), winner TEXT NOT NULL,
    response_ms INTEGER NOT NULL, replays_left INTEGER NOT NULL, replays_right INTEGER NOT
    NULL, replays_reference INTEGER NOT NULL, answered_at TEXT NOT NULL,
    PRIMARY KEY (observer, trial)) WITHOUT ROWID;
CREATE TABLE rankings (observer INTEGER NOT NULL REFERENCES observers(id), set_name TEXT NOT
    NULL REFERENCES sets(name), stimulus TEXT NOT NULL, rank INTEGER NOT NULL,
    PRIMARY KEY (observer, set_name, stimulus)) WITHOUT ROWID;
INSERT INTO meta VALUES ('schema', '1');
"""


def test_a_database_of_the_previous_schema_goes_on(folder: Path, tmp_path: Path) -> None:
    db = tmp_path / "old.sqlite"
    client, store = make(folder, tmp_path / "new.sqlite", sets_per_observer=1)
    token = register(client)["token"]
    trial = client.get("/api/trial", params={"token": token}).json()
    trial = send(client, token, trial, better(trial)).json()
    store.close()
    # The same observer, set and first answer, as the previous version stored them.
    with sqlite3.connect(tmp_path / "new.sqlite") as new, sqlite3.connect(db) as old:
        old.executescript(SCHEMA_1)
        old.executemany("INSERT INTO sets VALUES (?, ?, ?)",
                        new.execute("SELECT * FROM sets").fetchall())
        old.executemany("INSERT INTO observers VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
                        new.execute("SELECT id, token_sha256, seed, code, consent, age, "
                                    "vision, created_at, finished_at FROM observers"))
        old.executemany("INSERT INTO assignments VALUES (?, ?, ?, ?, ?)",
                        new.execute("SELECT * FROM assignments"))
        old.executemany("INSERT INTO judgments VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                        new.execute("SELECT observer, trial, set_name, left, right, choice, "
                                    "winner, response_ms, replays_left, replays_right, "
                                    "replays_reference, answered_at FROM judgments"))
    old.close()
    client, store = make(folder, db, sets_per_observer=1)
    assert client.get("/api/trial", params={"token": token}).json() == trial
    while not trial["done"]:
        trial = send(client, token, trial, better(trial)).json()
    judgments = rows(export_text(store, "judgments.csv"))
    store.close()
    assert [j["kind"] for j in judgments] == ["main"] * len(judgments)
    assert judgments[0]["play_ms_left"] == "" and judgments[1]["play_ms_left"] == "600"
    with sqlite3.connect(db) as conn:
        assert conn.execute("SELECT value FROM meta WHERE key='schema'").fetchone()[0] == "2"


def test_the_analysis_reads_the_main_trials_only(folder: Path, tmp_path: Path) -> None:
    from renderer.analysis.inputs import read_judgments, read_rankings
    from renderer.experiment.export import write_exports

    client, store = make(folder, tmp_path / "db.sqlite",
                         "practice_trials = 1\ncatch_trials = 2")
    for _ in range(2):
        take_part(client, register(client)["token"])
    write_exports(store, tmp_path / "out")
    store.close()
    text = (tmp_path / "out" / "judgments.csv").read_text()
    exported = rows(text)
    main = [j for j in exported if j["kind"] == "main"]
    sets = read_rankings(tmp_path / "out" / "rankings.csv")
    problems: list[str] = []
    judged = read_judgments(tmp_path / "out" / "judgments.csv", sets, problems)
    assert problems == [] and len(judged) == len(main) < len(exported)
    assert all(j.winner != "reference" for j in judged)
    # An export without the kind column (the previous version's): every row is main.
    lines = text.splitlines()
    header = lines[0].split(",")
    keep = [i for i, c in enumerate(header) if c in header[:14]]
    old = [",".join(line.split(",")[i] for i in keep) for line in lines
           if line == lines[0] or ",main," in line]
    (tmp_path / "old.csv").write_text("\n".join(old) + "\n")
    assert len(read_judgments(tmp_path / "old.csv", sets, problems)) == len(main)
    # A kind it does not know is a problem naming the line, not a silent drop.
    lines[1] = lines[1].replace(f",{exported[0]['kind']},", ",warmup,", 1)
    (tmp_path / "odd.csv").write_text("\n".join(lines) + "\n")
    read_judgments(tmp_path / "odd.csv", sets, problems)
    assert problems == ["odd.csv:2: kind 'warmup' is not main, practice or catch; judgment "
                        "not analysed"]
