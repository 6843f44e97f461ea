"""The experiment's storage: SQLite in WAL mode, one transaction per answer.

Nothing but the answers is state. An observer's next trial (practice, catch or the
sorter's: renderer.experiment.plan) is derived from their seed and stored answers on every
request (sorters are deterministic given the observer's seed), so a reload, a second
server process or a restart after a crash all continue from exactly the same trial, and an
answer the server acknowledged has been committed to disk first (``synchronous=FULL``:
durable across a power cut too, not only a killed process).
"""

from __future__ import annotations

import hashlib
import json
import secrets
import sqlite3
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

from renderer.core.errors import RendererError
from renderer.experiment.config import REFERENCE, Experiment, ExperimentSet
from renderer.experiment.plan import SetProgress, Trial, catch_slots, practice_trial
from renderer.experiment.sorting import Sorter, make_sorter, replay

SCHEMA_VERSION = "2"
# An observer with no answer for this long has left: their set is open to others again.
ABANDONED_AFTER = timedelta(minutes=30)
SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS sets (
    name TEXT PRIMARY KEY,
    fingerprint TEXT NOT NULL,
    definition TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS observers (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    token_sha256 TEXT NOT NULL UNIQUE,
    seed INTEGER NOT NULL,
    code TEXT NOT NULL,
    consent INTEGER NOT NULL,
    age INTEGER,
    vision TEXT,
    created_at TEXT NOT NULL,
    finished_at TEXT,
    screen_w INTEGER,
    screen_h INTEGER,
    dpr REAL,
    viewport_w INTEGER,
    viewport_h INTEGER,
    user_agent TEXT,
    params TEXT
);
CREATE TABLE IF NOT EXISTS assignments (
    observer INTEGER NOT NULL REFERENCES observers(id),
    position INTEGER NOT NULL,
    set_name TEXT NOT NULL REFERENCES sets(name),
    started_at TEXT NOT NULL,
    finished_at TEXT,
    PRIMARY KEY (observer, position),
    UNIQUE (observer, set_name)
);
CREATE INDEX IF NOT EXISTS assignments_by_set ON assignments (set_name, finished_at);
CREATE TABLE IF NOT EXISTS judgments (
    observer INTEGER NOT NULL REFERENCES observers(id),
    trial INTEGER NOT NULL,
    set_name TEXT NOT NULL REFERENCES sets(name),
    left TEXT NOT NULL,
    right TEXT NOT NULL,
    choice TEXT NOT NULL CHECK (choice IN ('left', 'right')),
    winner TEXT NOT NULL,
    response_ms INTEGER NOT NULL,
    replays_left INTEGER NOT NULL,
    replays_right INTEGER NOT NULL,
    replays_reference INTEGER NOT NULL,
    answered_at TEXT NOT NULL,
    kind TEXT NOT NULL DEFAULT 'main' CHECK (kind IN ('main', 'practice', 'catch')),
    catch_correct INTEGER,
    play_ms_left INTEGER,
    play_ms_right INTEGER,
    fullscreen INTEGER,
    focus_losses INTEGER,
    displayed_w INTEGER,
    displayed_h INTEGER,
    displayed_device_w INTEGER,
    displayed_device_h INTEGER,
    downscaled INTEGER,
    break_ms INTEGER,
    PRIMARY KEY (observer, trial)
) WITHOUT ROWID;
CREATE TABLE IF NOT EXISTS rankings (
    observer INTEGER NOT NULL REFERENCES observers(id),
    set_name TEXT NOT NULL REFERENCES sets(name),
    stimulus TEXT NOT NULL,
    rank INTEGER NOT NULL,
    PRIMARY KEY (observer, set_name, stimulus)
) WITHOUT ROWID;
"""
# Schema 1 (before practice, catch trials and the display record) gains these columns, in
# this order, which is also their order in a new database.
ADDED_IN_2 = {
    "observers": ["screen_w INTEGER", "screen_h INTEGER", "dpr REAL", "viewport_w INTEGER",
                  "viewport_h INTEGER", "user_agent TEXT", "params TEXT"],
    "judgments": ["kind TEXT NOT NULL DEFAULT 'main' CHECK (kind IN ('main', 'practice', "
                  "'catch'))", "catch_correct INTEGER", "play_ms_left INTEGER",
                  "play_ms_right INTEGER", "fullscreen INTEGER", "focus_losses INTEGER",
                  "displayed_w INTEGER", "displayed_h INTEGER", "displayed_device_w INTEGER",
                  "displayed_device_h INTEGER", "downscaled INTEGER", "break_ms INTEGER"],
}
JUDGMENT_FIELDS = ("observer", "trial", "set_name", "left", "right", "choice", "winner",
                   "response_ms", "replays_left", "replays_right", "replays_reference",
                   "answered_at", "kind", "catch_correct", "play_ms_left", "play_ms_right",
                   "fullscreen", "focus_losses", "displayed_w", "displayed_h",
                   "displayed_device_w", "displayed_device_h", "downscaled", "break_ms")
# What the page reports with an answer beside the choice (all optional in the API).
ANSWER_DETAILS = ("play_ms_left", "play_ms_right", "fullscreen", "focus_losses",
                  "displayed_w", "displayed_h", "displayed_device_w", "displayed_device_h",
                  "break_ms")
DISPLAY_FIELDS = ("screen_w", "screen_h", "dpr", "viewport_w", "viewport_h", "user_agent")
# (set, kind, left, right, winner) of each stored answer, in trial order.
Answer = tuple[str, str, str, str, str]


class Conflict(RendererError):
    """An answer to a trial that is not the observer's current one (HTTP 409)."""

    def __init__(self, message: str, current: int | None) -> None:
        super().__init__(message)
        self.current = current


class UnknownObserver(RendererError):
    """No observer has this token (HTTP 403)."""


@dataclass
class ObserverState:
    observer: int
    code: str
    answered: int                    # answers over all of the observer's sets
    estimated_total: int
    set: ExperimentSet | None = None  # None when done
    sorter: Sorter | None = None
    later: int = 0                    # expected answers in sets not assigned yet
    current: Trial | None = None      # the trial to show (None when done)
    progress: SetProgress | None = None
    break_before: bool = False        # a pause page comes before the current trial
    seed: int = 0
    answers: list[Answer] = field(default_factory=list)
    assignments: list[tuple[str, bool]] = field(default_factory=list)  # (set, finished)
    feedback: dict[str, Any] | None = None   # of the practice trial just answered

    @property
    def done(self) -> bool:
        return self.set is None

    @property
    def trial(self) -> int:
        return self.answered + 1


def stamp(moment: datetime) -> str:
    """ISO 8601 UTC to the millisecond; strings of this form sort as their times do."""
    return moment.astimezone(UTC).isoformat(timespec="milliseconds").replace("+00:00", "Z")


def now() -> str:
    return stamp(datetime.now(UTC))


def token_hash(token: str) -> str:
    # Only a hash is stored: a copy of the database does not let anyone answer as an observer.
    return hashlib.sha256(token.encode()).hexdigest()


def set_seed(observer_seed: int, set_name: str) -> int:
    digest = hashlib.sha256(f"{observer_seed}:{set_name}".encode()).digest()
    return int.from_bytes(digest[:8], "big")


def feedback(trial: Trial, winner: str) -> dict[str, Any] | None:
    """What a practice answer tells the observer: right or not, and the reference's side."""
    if trial.kind != "practice":
        return None
    return {"correct": winner == REFERENCE,
            "reference": "left" if trial.left == REFERENCE else "right"}


class Store:
    """One experiment's database; safe to use from many threads (one connection each)."""

    def __init__(self, path: str | Path, experiment: Experiment, *,
                 create: bool = True) -> None:
        self.path = Path(path)
        self.experiment = experiment
        self._sets = {s.name: s for s in experiment.sets}
        self._order = {s.name: i for i, s in enumerate(experiment.sets)}
        self._local = threading.local()
        self._connections: list[sqlite3.Connection] = []
        self._lock = threading.Lock()
        self._write_lock = threading.Lock()
        self._stimuli = {s.name: s.sorter_stimuli() for s in experiment.sets}
        # Expected comparisons of a set not started yet, for the progress of later sets.
        self._fresh_estimate = {s.name: make_sorter(s.sort, s.sorter_stimuli(), 0)
                                .estimated_total() for s in experiment.sets}
        if not create and not self.path.is_file():
            raise RendererError(f"{self.path}: no experiment database here")
        if self.path.exists() and not self.path.is_file():
            raise RendererError(f"{self.path}: not a database file")
        try:
            self._open()
        except BaseException:
            self.close()
            raise

    def _open(self) -> None:
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            conn = self._conn()
            mode = conn.execute("PRAGMA journal_mode=WAL").fetchone()[0]
            if mode != "wal":
                raise RendererError(f"{self.path}: SQLite cannot use WAL mode here "
                                    f"(journal mode {mode}); put the database on a local disk")
            conn.executescript(SCHEMA)
        except sqlite3.DatabaseError as exc:
            raise RendererError(f"{self.path}: cannot open the experiment database "
                                f"({exc})") from None
        except OSError as exc:
            raise RendererError(f"{self.path}: cannot create the experiment database "
                                f"({exc.strerror})") from None
        self._check_sets()

    # --- connections and transactions ---

    def _conn(self) -> sqlite3.Connection:
        conn = getattr(self._local, "conn", None)
        if conn is None:
            # isolation_level=None: transactions are begun explicitly, as BEGIN IMMEDIATE
            # for writes, so two writers never deadlock upgrading a read lock.
            conn = sqlite3.connect(self.path, timeout=30, isolation_level=None,
                                   check_same_thread=False)
            conn.row_factory = sqlite3.Row
            conn.execute("PRAGMA synchronous=FULL")
            conn.execute("PRAGMA foreign_keys=ON")
            conn.execute("PRAGMA busy_timeout=30000")
            self._local.conn = conn
            with self._lock:
                self._connections.append(conn)
        return conn

    @contextmanager
    def _write(self) -> Iterator[sqlite3.Connection]:
        conn = self._conn()
        # Writers of this process queue on a lock rather than in SQLite's busy handler,
        # whose sleep-and-retry backoff gives a few unlucky requests seconds of latency
        # under load; BEGIN IMMEDIATE still serialises writers of other processes.
        with self._write_lock:
            conn.execute("BEGIN IMMEDIATE")
            try:
                yield conn
            except BaseException:
                conn.execute("ROLLBACK")
                raise
            conn.execute("COMMIT")

    @contextmanager
    def _read(self) -> Iterator[sqlite3.Connection]:
        conn = self._conn()
        conn.execute("BEGIN")        # one snapshot for the whole read
        try:
            yield conn
        finally:
            conn.execute("COMMIT")

    def close(self) -> None:
        with self._lock:
            for conn in self._connections:
                try:
                    conn.close()
                except sqlite3.ProgrammingError:  # pragma: no cover - closed in its thread
                    pass
            self._connections.clear()
        self._local = threading.local()

    # --- the experiment's sets against the stored ones ---

    def _check_sets(self) -> None:
        with self._write() as conn:
            version = conn.execute("SELECT value FROM meta WHERE key='schema'").fetchone()
            if version is None:
                conn.execute("INSERT INTO meta VALUES ('schema', ?)", (SCHEMA_VERSION,))
            elif version[0] == "1":
                # A database of the previous version: its judgments are all main trials.
                for table, columns in ADDED_IN_2.items():
                    for column in columns:
                        conn.execute(f"ALTER TABLE {table} ADD COLUMN {column}")
                conn.execute("UPDATE meta SET value=? WHERE key='schema'", (SCHEMA_VERSION,))
            elif version[0] != SCHEMA_VERSION:
                raise RendererError(f"{self.path}: database schema {version[0]}, this version "
                                    f"reads schema {SCHEMA_VERSION}")
            stored = {r["name"]: r["fingerprint"]
                      for r in conn.execute("SELECT name, fingerprint FROM sets")}
            used = {r[0] for r in conn.execute("SELECT DISTINCT set_name FROM assignments")}
            for s in self.experiment.sets:
                if s.name not in stored:
                    conn.execute("INSERT INTO sets VALUES (?, ?, ?)",
                                 (s.name, s.fingerprint(), json.dumps(s.definition())))
                elif stored[s.name] != s.fingerprint():
                    if s.name in used:
                        raise RendererError(
                            f"{self.path}: set {s.name!r} has answers for other stimuli, "
                            f"types, levels or sort than {self.experiment.path} now gives; "
                            f"use a new --db for a changed experiment")
                    conn.execute("UPDATE sets SET fingerprint=?, definition=? WHERE name=?",
                                 (s.fingerprint(), json.dumps(s.definition()), s.name))
            for name in stored:
                if name not in self._sets:
                    active = conn.execute(
                        "SELECT COUNT(*) FROM assignments WHERE set_name=? AND "
                        "finished_at IS NULL", (name,)).fetchone()[0]
                    if active:
                        raise RendererError(
                            f"{self.path}: set {name!r} is not in {self.experiment.path} but "
                            f"{active} observer(s) are in the middle of it")

    # --- observers ---

    def create_observer(self, consent: bool, age: int | None = None,
                        vision: str | None = None, display: dict[str, Any] | None = None,
                        params: dict[str, str] | None = None) -> tuple[int, str, bool]:
        """A new observer, or, when ``one_participation_per`` names a parameter and an
        observer signed up with the same value before, that observer again (resumed where
        they left, under a new token: only hashes are kept, so the first token cannot be
        handed out again). Returns (observer, token, resumed)."""
        token = secrets.token_urlsafe(24)
        seed = secrets.randbits(62)
        code = self.experiment.completion_code or secrets.token_hex(5).upper()
        display = display or {}
        params = {k: v for k, v in (params or {}).items() if v is not None}
        once = self.experiment.one_participation_per
        with self._write() as conn:
            if once is not None and params.get(once) is not None:
                # The name is checked against PARAM_RE when the file is read: safe to quote.
                earlier = conn.execute(
                    f"SELECT id FROM observers WHERE json_extract(params, '$.\"{once}\"') = ? "
                    "ORDER BY id LIMIT 1", (params[once],)).fetchone()
                if earlier is not None:
                    conn.execute("UPDATE observers SET token_sha256=? WHERE id=?",
                                 (token_hash(token), earlier[0]))
                    return int(earlier[0]), token, True
            cursor = conn.execute(
                "INSERT INTO observers (token_sha256, seed, code, consent, age, vision, "
                "created_at, screen_w, screen_h, dpr, viewport_w, viewport_h, user_agent, "
                "params) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (token_hash(token), seed, code, int(consent), age, vision, now(),
                 *(display.get(k) for k in DISPLAY_FIELDS),
                 json.dumps(params, sort_keys=True) if params else None))
            observer = int(cursor.lastrowid or 0)
            self._assign_next(conn, observer)
        return observer, token, False

    def _observer(self, conn: sqlite3.Connection, token: str) -> sqlite3.Row:
        row = conn.execute("SELECT id, seed, code FROM observers WHERE token_sha256=?",
                           (token_hash(token),)).fetchone()
        if row is None:
            raise UnknownObserver("unknown observer token")
        return row

    def _assign_next(self, conn: sqlite3.Connection, observer: int) -> bool:
        """Give the observer, among the sets they have not had, the one with the fewest
        observers who finished it or are still working on it (answered within
        ABANDONED_AFTER), then the fewest who finished, then the experiment's order.
        Counting those at work keeps observers who arrive together from all landing on
        the set that merely has no finisher yet; not counting those who left keeps an
        abandoned set from starving. False when the observer has had their sets."""
        had = {r[0] for r in conn.execute(
            "SELECT set_name FROM assignments WHERE observer=?", (observer,))}
        if len(had) >= self.experiment.sets_per_observer:
            return False
        candidates = [name for name in self._sets if name not in had]
        if not candidates:
            return False
        cutoff = stamp(datetime.now(UTC) - ABANDONED_AFTER)
        finished = dict.fromkeys(self._sets, 0)
        working = dict.fromkeys(self._sets, 0)
        for row in conn.execute(
                "SELECT a.set_name, a.finished_at, COALESCE((SELECT MAX(j.answered_at) "
                "FROM judgments j WHERE j.observer = a.observer AND j.set_name = a.set_name),"
                " a.started_at) FROM assignments a"):
            if row[0] not in finished:
                continue
            if row[1] is not None:
                finished[row[0]] += 1
            elif row[2] >= cutoff:
                working[row[0]] += 1
        chosen = min(candidates, key=lambda n: (finished[n] + working[n], finished[n],
                                                self._order[n]))
        conn.execute("INSERT INTO assignments (observer, position, set_name, started_at) "
                     "VALUES (?, ?, ?, ?)", (observer, len(had), chosen, now()))
        return True

    def _state(self, conn: sqlite3.Connection, row: sqlite3.Row) -> ObserverState:
        observer = int(row["id"])
        cursor = conn.cursor()
        cursor.row_factory = None          # plain tuples: this is every answer, every time
        answers: list[Answer] = cursor.execute(
            "SELECT set_name, kind, left, right, winner FROM judgments WHERE observer=? "
            "ORDER BY trial", (observer,)).fetchall()
        assignments = [(a[0], a[1] is not None) for a in conn.execute(
            "SELECT set_name, finished_at FROM assignments WHERE observer=? ORDER BY position",
            (observer,))]
        return self._derive(observer, int(row["seed"]), row["code"], answers, assignments)

    def _derive(self, observer: int, seed: int, code: str, answers: list[Answer],
                assignments: list[tuple[str, bool]], progress: SetProgress | None = None,
                *, estimate: bool = True) -> ObserverState:
        """The observer's state from their seed, answers and assignments alone.

        ``progress``: the current set's progress after these answers when the caller has
        it already (it recorded the last answer), so the sorter is not replayed again;
        ``estimate=False`` leaves out the progress bar's estimate (for a look ahead)."""
        answered = len(answers)
        current = next((name for name, finished in assignments if not finished), None)
        if current is None:
            return ObserverState(observer, code, answered, answered, seed=seed,
                                 answers=answers, assignments=assignments)
        exp_set = self._sets.get(current)
        if exp_set is None:   # pragma: no cover - refused at start (_check_sets)
            raise RendererError(f"set {current!r} is not in the experiment")
        if progress is None or progress.exp_set is not exp_set:
            main = [(a[2], a[3], a[4]) for a in answers if a[0] == current and a[1] == "main"]
            catch_done = sum(a[0] == current and a[1] == "catch" for a in answers)
            sorter = replay(exp_set.sort, self._stimuli[current], set_seed(seed, current),
                            main)
            total = self.experiment.catch_trials
            progress = SetProgress(seed, exp_set, sorter, catch_done, total, catch_slots(
                seed, exp_set, total, self._fresh_estimate[current]))
        sorter = progress.sorter
        practised = sum(a[1] == "practice" for a in answers)
        # Practice comes before anything else, never in the middle of a set (should
        # practice_trials grow between two runs).
        practising = practised < self.experiment.practice_trials and answered == practised
        trial = practice_trial(seed, exp_set, practised) if practising \
            else progress.next_trial()
        state = ObserverState(observer, code, answered, 0, exp_set, sorter, current=trial,
                              progress=progress, seed=seed, answers=answers,
                              assignments=assignments)
        if estimate:
            state.later = self._later_estimate({name for name, _ in assignments})
            to_practise = self.experiment.practice_trials - practised if practising else 0
            state.estimated_total = answered + to_practise + progress.remaining() + \
                state.later
        every = self.experiment.break_every
        judged = answered - practised
        state.break_before = bool(every) and not practising and judged > 0 and \
            judged % every == 0
        return state

    def following(self, state: ObserverState, winner: str) -> Trial | None:
        """The trial that comes after the current one if the observer chooses ``winner``
        (to preload its clips); None when it lies in a set not assigned yet."""
        trial = state.current
        assert trial is not None and state.progress is not None
        answers = [*state.answers, (trial.set.name, trial.kind, trial.left, trial.right,
                                    winner)]
        progress = state.progress if trial.kind == "practice" else \
            state.progress.after(trial, winner)
        return self._derive(state.observer, state.seed, state.code, answers,
                            state.assignments, progress, estimate=False).current

    def _later_estimate(self, had: set[str]) -> int:
        """Expected answers in the sets still to be assigned: the mean expected count of the
        sets the observer can still get, plus their catch trials, times how many they will
        get."""
        later = self.experiment.sets_per_observer - len(had)
        pool = [self._fresh_estimate[n] for n in self._sets if n not in had]
        if later <= 0 or not pool:
            return 0
        return round(later * (sum(pool) / len(pool) + self.experiment.catch_trials))

    def state(self, token: str) -> ObserverState:
        with self._read() as conn:
            state = self._state(conn, self._observer(conn, token))
        if not state.done and state.current is None:
            # A set complete but not closed: possible only if catch_trials shrank between
            # two runs while the observer was at the set's end. Close it now.
            with self._write() as conn:
                fresh = self._state(conn, self._observer(conn, token))
                if not fresh.done and fresh.current is None:
                    self._close_set(conn, fresh)
            with self._read() as conn:
                state = self._state(conn, self._observer(conn, token))
        return state

    def _close_set(self, conn: sqlite3.Connection, state: ObserverState) -> None:
        """The set is complete: its ranking, its end, and the next set or the end."""
        assert state.sorter is not None and state.set is not None
        conn.executemany(
            "INSERT INTO rankings VALUES (?, ?, ?, ?)",
            [(state.observer, state.set.name, stimulus, rank)
             for rank, stimulus in enumerate(state.sorter.ranking(), start=1)])
        conn.execute("UPDATE assignments SET finished_at=? WHERE observer=? AND set_name=?",
                     (now(), state.observer, state.set.name))
        if not self._assign_next(conn, state.observer):
            conn.execute("UPDATE observers SET finished_at=? WHERE id=?",
                         (now(), state.observer))

    def answer(self, token: str, trial: int, choice: str, response_ms: int,
               replays: dict[str, int], details: dict[str, Any] | None = None, *,
               check: Callable[[ObserverState], None] | None = None) -> ObserverState:
        """Record the answer to ``trial`` and return the observer's new state.

        Answering the trial just answered again changes nothing and returns the same state
        (a client retrying after a lost response); any other trial but the current one
        raises Conflict. ``check(state)`` may refuse the answer to the current trial
        (raising) before anything is written; ``details`` are the ANSWER_DETAILS the page
        measured.

        The state is rebuilt from a read snapshot, outside the write lock; the write
        transaction then only checks that the observer's answers are still those it saw
        (else it starts over: two requests of one observer raced) and inserts: a single
        INSERT ... WHERE statement (its own transaction), or, for the answer that ends a
        set, one transaction with the ranking and the next assignment. So the serialised
        part of an answer is little more than SQLite's durable commit.
        """
        details = details or {}
        while True:
            state = self.state(token)
            if trial == state.answered and trial >= 1:
                state.feedback = self._last_feedback(state)
                return state
            if state.done or trial != state.trial:
                what = "the observer has finished" if state.done else \
                    f"the current trial is {state.trial}"
                raise Conflict(f"trial {trial} is not the current one ({what})",
                               None if state.done else state.trial)
            spec = state.current
            assert spec is not None and state.set is not None and state.progress is not None
            if check is not None:
                check(state)
            winner = spec.left if choice == "left" else spec.right
            correct = spec.correct(winner)
            if spec.kind != "practice":
                state.progress.record(spec, winner)
            finished = spec.kind != "practice" and state.progress.complete
            values = {
                "observer": state.observer, "trial": trial, "set_name": state.set.name,
                "left": spec.left, "right": spec.right, "choice": choice, "winner": winner,
                "response_ms": response_ms, "replays_left": replays["left"],
                "replays_right": replays["right"], "replays_reference": replays["reference"],
                "answered_at": now(), "kind": spec.kind,
                "catch_correct": int(correct) if spec.kind == "catch" else None,
                "downscaled": self._downscaled(spec, details),
                **{k: details.get(k) for k in ANSWER_DETAILS}}
            record = tuple(values[k] for k in JUDGMENT_FIELDS)
            marks = ", ".join("?" * len(JUDGMENT_FIELDS))
            columns = ", ".join(JUDGMENT_FIELDS)
            if not finished:
                # One statement, so one implicit transaction: inserted only if the
                # observer's answers are still the ones the state was derived from.
                with self._write_lock:
                    inserted = self._conn().execute(
                        f"INSERT INTO judgments ({columns}) SELECT {marks} "
                        "WHERE (SELECT COUNT(*) FROM judgments WHERE observer = ?) = ?",
                        (*record, state.observer, state.answered)).rowcount
                if inserted != 1:
                    continue
                answers = [*state.answers, (state.set.name, spec.kind, spec.left, spec.right,
                                            winner)]
                after = self._derive(state.observer, state.seed, state.code, answers,
                                     state.assignments, state.progress)
                after.feedback = feedback(spec, winner)
                return after
            with self._write() as conn:
                stored = conn.execute("SELECT COUNT(*) FROM judgments WHERE observer=?",
                                      (state.observer,)).fetchone()[0]
                if stored != state.answered:
                    continue
                conn.execute(f"INSERT INTO judgments ({columns}) VALUES ({marks})", record)
                self._close_set(conn, state)
            after = self.state(token)       # the next set, or the end
            after.feedback = feedback(spec, winner)
            return after

    @staticmethod
    def _downscaled(trial: Trial, details: dict[str, Any]) -> int | None:
        """1 when the clips were shown on fewer device pixels than they have (the page
        reports the smaller of the two clips' displayed sizes), 0 when not, None unknown."""
        width, height = details.get("displayed_device_w"), details.get("displayed_device_h")
        clips = [trial.set.clip(s) for s in (trial.left, trial.right)]
        if width is None or height is None or any(c is None for c in clips):
            return None
        return int(width < max(c.width for c in clips if c) or
                   height < max(c.height for c in clips if c))

    def _last_feedback(self, state: ObserverState) -> dict[str, Any] | None:
        if not state.answers or state.answers[-1][1] != "practice":
            return None
        name, kind, left, right, winner = state.answers[-1]
        return feedback(Trial(kind, self._sets[name], left, right), winner)

    # --- reading for the admin page and the exports ---

    def rows(self, query: str, params: tuple[Any, ...] = ()) -> list[sqlite3.Row]:
        with self._read() as conn:
            return conn.execute(query, params).fetchall()

    def stored_sets(self) -> dict[str, dict[str, Any]]:
        return {r["name"]: json.loads(r["definition"])
                for r in self.rows("SELECT name, definition FROM sets")}
