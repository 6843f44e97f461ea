"""run-experiment as a real server on 127.0.0.1: 50 observers answering in parallel, a
SIGKILL in the middle of their sets followed by a restart that loses nothing, signals at
every moment of the start-up, a port in use, chunked bodies and Host headers."""

from __future__ import annotations

import http.client
import json
import os
import random
import signal
import socket
import sqlite3
import statistics
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from urllib.parse import urlsplit

import pytest
from _experiment_fixtures import REPO, LiveServer, experiment_toml, make_clip

OBSERVERS = 50


@pytest.fixture(scope="module")
def experiment(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two sets of 12 stimuli sorted by binary insertion (~30 answers per observer)."""
    root = tmp_path_factory.mktemp("live")
    make_clip(root / "reference.mp4", 0, seconds=0.3)
    sets = {}
    for name in ("s1", "s2"):
        stimuli = {}
        for i in range(12):
            stimuli[f"d{i:02d}"] = f"{name}/d{i:02d}.mp4"
            make_clip(root / name / f"d{i:02d}.mp4", 2 + 4 * i, seconds=0.3)
        sets[name] = {"reference": "reference.mp4", "sort": "binary-insertion",
                      "stimuli": stimuli}
    path = root / "exp.toml"
    path.write_text(experiment_toml(sets))
    return path


class Observer:
    """One simulated observer on its own keep-alive connection, choosing by a latent order."""

    def __init__(self, url: str, seed: int) -> None:
        parts = urlsplit(url)
        self.host, self.port = parts.hostname, parts.port
        self.conn = http.client.HTTPConnection(self.host, self.port, timeout=30)
        self.rng = random.Random(seed)
        self.latent = [f"d{i:02d}" for i in range(12)]
        self.rng.shuffle(self.latent)
        self.token = ""
        self.trial: dict = {}
        self.sent: list[tuple[int, str]] = []     # (trial, choice) acknowledged
        self.latencies: list[float] = []
        self.repeats = 0
        self.pending: dict | None = None          # sent, no answer received

    def request(self, method: str, path: str, body: dict | None = None) -> tuple[int, dict]:
        payload = json.dumps(body).encode() if body is not None else None
        headers = {"content-type": "application/json"} if payload else {}
        self.conn.request(method, path, body=payload, headers=headers)
        response = self.conn.getresponse()
        return response.status, json.loads(response.read())

    def join(self) -> None:
        status, body = self.request("POST", "/api/observers", {"consent": True})
        assert status == 201, body
        self.token = body["token"]
        status, self.trial = self.request("GET", f"/api/trial?token={self.token}")
        assert status == 200

    def choose(self) -> str:
        left, right = self.trial["left"]["id"], self.trial["right"]["id"]
        return "left" if self.latent.index(left) < self.latent.index(right) else "right"

    def answer(self, choice: str | None = None) -> None:
        body = self.pending or {
            "token": self.token, "trial": self.trial["trial"], "choice": choice or self.choose(),
            "response_ms": self.rng.randint(300, 9000),
            "replays": {"left": self.rng.randint(0, 2), "right": 0, "reference": 1},
            "play_ms": self.trial["watch_ms"]}
        self.pending = body
        start = time.perf_counter()
        status, reply = self.request("POST", "/api/answer", body)
        self.latencies.append(time.perf_counter() - start)
        assert status == 200, reply
        self.pending = None
        if not any(trial == body["trial"] for trial, _ in self.sent):
            self.sent.append((body["trial"], body["choice"]))
        self.trial = reply

    def finish(self, retry_every: int = 0) -> None:
        count = 0
        while not self.trial["done"]:
            before = self.trial
            self.answer()
            count += 1
            if retry_every and count % retry_every == 0:
                # The same answer again, as a client whose response was lost: same reply.
                reply = self.trial
                status, again = self.request("POST", "/api/answer", {
                    "token": self.token, "trial": before["trial"],
                    "choice": "left", "response_ms": 1,
                    "replays": {"left": 0, "right": 0, "reference": 0},
                    "play_ms": before["watch_ms"]})
                assert status == 200 and again == reply
                self.repeats += 1


def stored(db: Path) -> dict[int, list[tuple[int, str]]]:
    with sqlite3.connect(db) as conn:
        rows = conn.execute("SELECT observer, trial, choice FROM judgments "
                            "ORDER BY observer, trial").fetchall()
    out: dict[int, list[tuple[int, str]]] = {}
    for observer, trial, choice in rows:
        out.setdefault(observer, []).append((trial, choice))
    return out


def observer_ids(db: Path) -> list[int]:
    with sqlite3.connect(db) as conn:
        return [r[0] for r in conn.execute("SELECT id FROM observers ORDER BY id")]


def test_fifty_parallel_observers(experiment: Path, tmp_path: Path, capsys) -> None:
    db = tmp_path / "load.sqlite"
    with LiveServer(experiment, db) as server:
        assert server.url.startswith("http://127.0.0.1:")      # this machine only by default
        parts = urlsplit(server.admin)
        admin = http.client.HTTPConnection(parts.hostname, parts.port, timeout=30)
        for target, status in ((f"{parts.path}?{parts.query}", 200), (parts.path, 403)):
            admin.request("GET", target)
            response = admin.getresponse()
            response.read()
            assert response.status == status
        admin.close()
        alone = Observer(server.url, 999)        # the unloaded latency, for comparison
        alone.join()
        alone.finish()
        alone.conn.close()
        observers = [Observer(server.url, seed) for seed in range(OBSERVERS)]
        with ThreadPoolExecutor(OBSERVERS) as pool:
            list(pool.map(lambda o: o.join(), observers))
            start = time.perf_counter()
            list(pool.map(lambda o: o.finish(retry_every=7), observers))
            wall = time.perf_counter() - start
        for o in observers:
            o.conn.close()
        rows = stored(db)
        ids = observer_ids(db)
    assert len(ids) == OBSERVERS + 1
    del rows[ids[0]]
    total = sum(len(o.sent) for o in observers)
    assert sum(len(v) for v in rows.values()) == total       # nothing lost, nothing doubled
    # They joined in parallel, so observer ids are in no known order: compare as multisets.
    assert sorted(tuple(o.sent) for o in observers) == sorted(tuple(v) for v in rows.values())
    for answers in rows.values():
        assert [t for t, _ in answers] == list(range(1, len(answers) + 1))
    with sqlite3.connect(db) as conn:
        rankings = conn.execute("SELECT observer, COUNT(*) FROM rankings GROUP BY observer"
                                ).fetchall()
        sets = dict(conn.execute("SELECT set_name, COUNT(*) FROM assignments "
                                 "GROUP BY set_name").fetchall())
    assert len(rankings) == OBSERVERS + 1 and all(count == 12 for _, count in rankings)
    assert sorted(sets.values()) == [OBSERVERS // 2, OBSERVERS // 2 + 1]   # balanced
    latencies = sorted(x for o in observers for x in o.latencies)
    p50 = statistics.median(latencies) * 1000
    p95 = latencies[int(0.95 * (len(latencies) - 1))] * 1000
    with capsys.disabled():
        print(f"\n[experiment load] {OBSERVERS} observers in parallel, {total} answers "
              f"(+ {sum(o.repeats for o in observers)} repeated) in {wall:.2f} s = "
              f"{total / wall:.0f} answers/s; latency per answer p50 {p50:.1f} ms, "
              f"p95 {p95:.1f} ms, max {latencies[-1] * 1000:.1f} ms; one observer alone: "
              f"median {statistics.median(alone.latencies) * 1000:.1f} ms")
    assert p95 < 2000        # a generous ceiling for a loaded 2-core machine


def test_sigkill_mid_set_then_restart_loses_nothing(experiment: Path, tmp_path: Path) -> None:
    db = tmp_path / "kill.sqlite"
    server = LiveServer(experiment, db).start()
    observers = [Observer(server.url, 100 + seed) for seed in range(10)]
    try:
        for o in observers:
            o.join()
        for o in observers:
            for _ in range(3):
                o.answer()
        # Keep answering in parallel until the server dies under them.
        stop = threading.Event()

        def keep_answering(o: Observer) -> None:
            try:
                while not stop.is_set() and not o.trial["done"]:
                    o.answer()
            except (OSError, http.client.HTTPException):
                pass                               # the server was killed mid-request

        threads = [threading.Thread(target=keep_answering, args=(o,)) for o in observers]
        for t in threads:
            t.start()
        # SIGKILL once they are about a third into their sets (~30 answers each).
        deadline = time.monotonic() + 30
        while sum(len(o.sent) for o in observers) < 10 * 10 and time.monotonic() < deadline:
            time.sleep(0.005)
        server.kill()
        stop.set()
        for t in threads:
            t.join(30)
        server.stop()
        acknowledged = {id(o): list(o.sent) for o in observers}
        assert sum(not o.trial["done"] for o in observers) >= 8, "the kill came too late"

        # Every acknowledged answer survived the kill (the one in flight may or may not).
        rows = stored(db)
        ids = observer_ids(db)
        by_id = dict(zip(ids, observers, strict=True))
        for oid, o in by_id.items():
            kept = rows.get(oid, [])
            assert kept[:len(o.sent)] == o.sent
            assert len(kept) - len(o.sent) in (0, 1)

        first_admin = server.admin
        server = LiveServer(experiment, db).start()
        assert server.admin != first_admin              # a new admin token every start
        for o in observers:
            o.conn.close()
            parts = urlsplit(server.url)
            o.conn = http.client.HTTPConnection(parts.hostname, parts.port, timeout=30)
            status, trial = o.request("GET", f"/api/trial?token={o.token}")
            assert status == 200
            if o.pending is None:
                # Resumed exactly where the last acknowledged answer left them.
                assert trial == o.trial
            else:
                # The lost reply: resend; it is stored once either way.
                o.answer()
            o.finish()
            o.conn.close()
        rows = stored(db)
        for oid, o in by_id.items():
            assert rows[oid] == o.sent
            assert rows[oid][:len(acknowledged[id(o)])] == acknowledged[id(o)]
        with sqlite3.connect(db) as conn:
            assert conn.execute("SELECT COUNT(*) FROM rankings").fetchone()[0] == 10 * 12
    finally:
        server.kill()
        server.stop()


def command(experiment: Path, db: Path, *args: str) -> list[str]:
    return [sys.executable, "-c", "import sys, cli; sys.exit(cli.main_experiment())",
            str(experiment), "--db", str(db), *args]


def stop_at(experiment: Path, db: Path, when: str, delay: float,
            signum: int = signal.SIGTERM) -> tuple[int, str, bool]:
    """Start run-experiment, send ``signum`` ``delay`` s after the start (``when`` =
    "start") or after it announced its URL ("announce"); returns (exit status, stderr,
    whether it had announced)."""
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen(command(experiment, db, "--port", "0"), cwd=REPO, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    announced = False
    try:
        if when == "announce":
            assert proc.stdout is not None
            for line in proc.stdout:
                if "observers:" in line:
                    announced = True
                    break
        time.sleep(delay)      # the moment of the signal, not a wait for a result
        proc.send_signal(signum)
        # A hang is the failure looked for; the limit is far beyond a loaded machine's.
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    return proc.returncode, err, announced


def test_signals_at_any_moment_of_the_start_up_stop_it(experiment: Path,
                                                       tmp_path: Path) -> None:
    """SIGTERM while Python starts, while the file is read, and in the milliseconds when
    the socket is handed to uvicorn's event loop: the server always stops, at once, with
    one line and exit 1 (or, before Python has run any of our code, by the signal)."""
    moments = [("start", 0.002), ("start", 0.01), ("start", 0.3), ("announce", 0.0),
               ("announce", 0.002), ("announce", 0.005), ("announce", 0.01),
               ("announce", 0.05), ("announce", 0.5)]
    for index, (when, delay) in enumerate(moments):
        status, err, announced = stop_at(experiment, tmp_path / f"{index}.sqlite", when,
                                         delay)
        assert "Traceback" not in err and "never awaited" not in err, (when, delay, err)
        if status == -signal.SIGTERM:
            assert not announced and err == "", (when, delay, err)
            continue
        assert status == 1, (when, delay, status, err)
        assert err.strip().splitlines()[-1] == "run-experiment: terminated (SIGTERM)", err
    status, err, _ = stop_at(experiment, tmp_path / "int.sqlite", "announce", 0.0,
                             signal.SIGINT)
    assert status == 1 and err.strip().splitlines()[-1] == "run-experiment: interrupted"


def test_a_stop_while_serving_exits_1_and_keeps_every_answer(experiment: Path,
                                                             tmp_path: Path) -> None:
    db = tmp_path / "db.sqlite"
    server = LiveServer(experiment, db).start()
    o = Observer(server.url, 5)
    o.join()
    o.answer()
    o.conn.close()
    assert server.proc is not None
    server.proc.terminate()
    status = server.proc.wait(120)
    err = server.stop()
    assert status == 1 and err.strip() == "run-experiment: terminated (SIGTERM)", err
    assert stored(db)[1] == o.sent


def test_a_port_in_use_creates_no_database(experiment: Path, tmp_path: Path) -> None:
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen(1)
        port = taken.getsockname()[1]
        db = tmp_path / "lab.sqlite"
        done = subprocess.run(command(experiment, db, "--port", str(port)), cwd=REPO,
                              capture_output=True, text=True, timeout=120)
    assert done.returncode == 1
    assert done.stderr.strip().startswith(f"run-experiment: error: cannot listen on "
                                          f"127.0.0.1:{port}")
    assert sorted(p.name for p in tmp_path.iterdir()) == []


def test_chunked_bodies_and_host_names_on_the_real_server(experiment: Path,
                                                          tmp_path: Path) -> None:
    with LiveServer(experiment, tmp_path / "db.sqlite") as server:
        parts = urlsplit(server.url)

        def post(body_chunks: list[bytes], host: str | None = None) -> tuple[int, dict]:
            conn = http.client.HTTPConnection(parts.hostname, parts.port, timeout=60)
            conn.putrequest("POST", "/api/observers", skip_host=host is not None)
            if host is not None:
                conn.putheader("Host", host)
            conn.putheader("Content-Type", "application/json")
            conn.putheader("Transfer-Encoding", "chunked")
            conn.endheaders()
            for chunk in body_chunks:
                conn.send(f"{len(chunk):x}\r\n".encode() + chunk + b"\r\n")
            conn.send(b"0\r\n\r\n")
            response = conn.getresponse()
            status, data = response.status, json.loads(response.read())
            conn.close()
            return status, data

        padding = [b'{"consent": true, "x": "'] + [b"x" * 4096] * 5 + [b'"}']
        assert post(padding) == (413, {"error": "request body over 16384 bytes"})
        assert post([b'{"consent": ', b"true}"])[0] == 201
        assert post([b'{"consent": true}'], host=f"localhost:{parts.port}")[0] == 201
        status, data = post([b'{"consent": true}'], host="rebound.attacker.example")
        assert status == 400 and "is not served here" in data["error"]
        with sqlite3.connect(tmp_path / "db.sqlite") as conn:
            assert conn.execute("SELECT COUNT(*) FROM observers").fetchone()[0] == 2
