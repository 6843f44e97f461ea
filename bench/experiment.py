"""Experiment server throughput: run-experiment against a floor server, in the same run.

The floor is the least any server storing answers durably can do per answer: a bare ASGI
function on uvicorn that reads the JSON body, inserts one row in SQLite (WAL,
synchronous=FULL, BEGIN IMMEDIATE, the same writer lock) from uvicorn's thread pool and
answers a small JSON. run-experiment does, on top: FastAPI's routing and strict validation,
the token lookup, the replay of the observer's sorter from their stored answers, the
409/idempotency checks, rankings and assignments, and the next trial with its preload list.

The same number of simulated observers (threads, one keep-alive connection each, no pause
between answers) send the same number of answers to both; the servers take turns, repeats
alternate which goes first, and the table shows medians.

    python bench/experiment.py [--observers 50] [--stimuli 12] [--repeats 3]
"""

from __future__ import annotations

import argparse
import http.client
import json
import os
import random
import re
import statistics
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from urllib.parse import urlsplit

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from renderer.io.ffmpeg import ffmpeg_exe  # noqa: E402

FLOOR = r'''
import json, socket, sqlite3, sys, threading
import anyio, uvicorn

path = sys.argv[1]
local = threading.local()
lock = threading.Lock()

def connection():
    conn = getattr(local, "conn", None)
    if conn is None:
        conn = sqlite3.connect(path, timeout=30, isolation_level=None, check_same_thread=False)
        conn.execute("PRAGMA synchronous=FULL")
        local.conn = conn
    return conn

setup = sqlite3.connect(path, isolation_level=None)
setup.execute("PRAGMA journal_mode=WAL")
setup.execute("CREATE TABLE IF NOT EXISTS judgments (token TEXT, trial INTEGER, choice TEXT, "
              "response_ms INTEGER, PRIMARY KEY (token, trial))")
setup.close()

def insert(body):
    conn = connection()
    with lock:
        conn.execute("BEGIN IMMEDIATE")
        conn.execute("INSERT OR IGNORE INTO judgments VALUES (?, ?, ?, ?)",
                     (body["token"], body["trial"], body["choice"], body["response_ms"]))
        conn.execute("COMMIT")

async def app(scope, receive, send):
    if scope["type"] != "http":
        return
    body, more = b"", True
    while more:
        message = await receive()
        body += message.get("body", b"")
        more = message.get("more_body", False)
    await anyio.to_thread.run_sync(insert, json.loads(body))
    payload = json.dumps({"ok": True, "trial": 0}).encode()
    await send({"type": "http.response.start", "status": 200,
                "headers": [(b"content-type", b"application/json"),
                            (b"content-length", str(len(payload)).encode())]})
    await send({"type": "http.response.body", "body": payload})

sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM, socket.IPPROTO_TCP)
sock.bind(("127.0.0.1", 0))
sock.listen(256)
print(f"observers: http://127.0.0.1:{sock.getsockname()[1]}/", flush=True)
uvicorn.Server(uvicorn.Config(app, log_level="warning", access_log=False,
                              lifespan="off")).run(sockets=[sock])
'''


def make_experiment(root: Path, stimuli: int) -> Path:
    def clip(path: Path, noise: int) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        subprocess.run([ffmpeg_exe(), "-v", "error", "-y", "-f", "lavfi", "-i",
                        "testsrc2=size=320x180:rate=10:duration=0.3", "-vf",
                        f"noise=alls={noise}:allf=t", "-c:v", "libx264", "-preset",
                        "ultrafast", "-pix_fmt", "yuv420p", str(path)], check=True)

    clip(root / "reference.mp4", 1)
    lines = ['title = "bench"']
    for name in ("s1", "s2"):
        lines += ["[[set]]", f'name = "{name}"', 'reference = "reference.mp4"',
                  'sort = "binary-insertion"']
        for i in range(stimuli):
            clip(root / name / f"d{i:02d}.mp4", 2 + 3 * i)
            lines += ["[[set.stimulus]]", f'id = "d{i:02d}"', f'path = "{name}/d{i:02d}.mp4"']
    path = root / "bench.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


def start(command: list[str]) -> tuple[subprocess.Popen, str]:
    proc = subprocess.Popen(command, cwd=REPO, stdout=subprocess.PIPE, text=True,
                            env=dict(os.environ, PYTHONUNBUFFERED="1"))
    assert proc.stdout is not None
    for line in proc.stdout:
        found = re.search(r"observers: (http://\S+)", line)
        if found:
            return proc, found.group(1)
    raise RuntimeError(f"{command[:3]} did not start")


def request(conn: http.client.HTTPConnection, method: str, path: str,
            body: dict | None = None) -> dict:
    payload = json.dumps(body).encode() if body is not None else None
    conn.request(method, path, body=payload,
                 headers={"content-type": "application/json"} if payload else {})
    response = conn.getresponse()
    data = json.loads(response.read())
    if response.status not in (200, 201):
        raise RuntimeError(f"{method} {path}: {response.status} {data}")
    return data


def observe_ours(url: str, seed: int) -> list[float]:
    parts = urlsplit(url)
    conn = http.client.HTTPConnection(parts.hostname, parts.port, timeout=60)
    rng = random.Random(seed)
    token = request(conn, "POST", "/api/observers", {"consent": True})["token"]
    trial = request(conn, "GET", f"/api/trial?token={token}")
    latencies = []
    while not trial["done"]:
        body = {"token": token, "trial": trial["trial"], "choice": rng.choice(["left", "right"]),
                "response_ms": 1000, "replays": {"left": 0, "right": 0, "reference": 0},
                # Both clips seen as long as the watch rule asks (the default: in full).
                "play_ms": trial["watch_ms"]}
        begin = time.perf_counter()
        trial = request(conn, "POST", "/api/answer", body)
        latencies.append(time.perf_counter() - begin)
    conn.close()
    return latencies


def observe_floor(url: str, seed: int, answers: int) -> list[float]:
    parts = urlsplit(url)
    conn = http.client.HTTPConnection(parts.hostname, parts.port, timeout=60)
    latencies = []
    for trial in range(1, answers + 1):
        body = {"token": f"observer-{seed}", "trial": trial, "choice": "left",
                "response_ms": 1000, "replays": {"left": 0, "right": 0, "reference": 0}}
        begin = time.perf_counter()
        request(conn, "POST", "/api/answer", body)
        latencies.append(time.perf_counter() - begin)
    conn.close()
    return latencies


def run(kind: str, experiment: Path, folder: Path, observers: int,
        per_observer: list[int]) -> tuple[dict, list[int]]:
    db = folder / f"{kind}-{time.monotonic_ns()}.sqlite"
    if kind == "ours":
        command = [sys.executable, "-c", "import sys, cli; sys.exit(cli.main_experiment())",
                   str(experiment), "--db", str(db), "--port", "0"]
    else:
        command = [sys.executable, "-c", FLOOR, str(db)]
    proc, url = start(command)
    try:
        with ThreadPoolExecutor(observers) as pool:
            begin = time.perf_counter()
            if kind == "ours":
                results = list(pool.map(lambda s: observe_ours(url, s), range(observers)))
            else:
                results = list(pool.map(lambda s: observe_floor(url, s, per_observer[s]),
                                        range(observers)))
            wall = time.perf_counter() - begin
    finally:
        proc.terminate()
        proc.wait(30)
    latencies = sorted(x for r in results for x in r)
    return ({"answers": len(latencies), "rate": len(latencies) / wall,
             "p50": statistics.median(latencies) * 1000,
             "p95": latencies[int(0.95 * (len(latencies) - 1))] * 1000},
            [len(r) for r in results])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--observers", type=int, default=50)
    parser.add_argument("--stimuli", type=int, default=12, help="per set (binary insertion)")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench-experiment-") as tmp:
        folder = Path(tmp)
        experiment = make_experiment(folder, args.stimuli)
        rows: dict[str, list[dict]] = {"ours": [], "floor": []}
        # The floor sends as many answers per observer as ours needed in the first run.
        result, per_observer = run("ours", experiment, folder, args.observers, [])
        rows["ours"].append(result)
        rows["floor"].append(run("floor", experiment, folder, args.observers,
                                 per_observer)[0])
        for repeat in range(1, args.repeats):
            for kind in (("floor", "ours") if repeat % 2 else ("ours", "floor")):
                rows[kind].append(run(kind, experiment, folder, args.observers,
                                      per_observer)[0])
    print(f"{args.observers} observers in parallel, no pause between answers, 2 sets of "
          f"{args.stimuli} stimuli (binary insertion); medians of {args.repeats} runs")
    print(f"{'server':<16}{'answers':>9}{'answers/s':>11}{'p50 ms':>9}{'p95 ms':>9}")
    medians = {}
    for kind, label in (("ours", "run-experiment"), ("floor", "floor")):
        m = {k: statistics.median(r[k] for r in rows[kind]) for k in rows[kind][0]}
        medians[kind] = m
        print(f"{label:<16}{m['answers']:>9.0f}{m['rate']:>11.0f}{m['p50']:>9.1f}"
              f"{m['p95']:>9.1f}")
    print(f"throughput ratio run-experiment / floor: "
          f"{medians['ours']['rate'] / medians['floor']['rate']:.2f}; p95 ratio: "
          f"{medians['ours']['p95'] / medians['floor']['p95']:.2f}")


if __name__ == "__main__":
    main()
