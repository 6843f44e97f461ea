"""The experiment's exports: the inputs of the analysis (CSV, one row per record).

- ``judgments.csv``: every answer, in the order given (``trial`` counts an observer's
  answers over all their sets, practice and catch trials included, 1 = first), with its
  ``kind`` (main, practice, catch), the play times and how the trial was displayed;
- ``rankings.csv``: each finished observer x set ranking, rank 1 = best quality, with the
  stimulus's type and level (main trials only: practice and catch answers never enter it);
- ``observers.csv``: consent, the optional demographics, progress, completion code, the
  display at sign-up and the captured URL parameters.

Model and mode come from the set definitions stored in the database, so an export never
depends on the experiment file still describing past sets; so do the captured parameters'
columns (every name stored, the experiment's capture_params first).
"""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path
from typing import Any

from renderer.core.atomic import write_text_atomic
from renderer.experiment.store import Store

JUDGMENT_COLUMNS = ("observer", "set", "model", "mode", "trial", "left", "right", "choice",
                    "winner", "response_ms", "replays_left", "replays_right",
                    "replays_reference", "answered_at",
                    "kind", "catch_correct", "play_ms_left", "play_ms_right", "fullscreen",
                    "focus_losses", "displayed_w", "displayed_h",
                    # beyond those: the size in device pixels, whether that is smaller
                    # than the clips' own, and the pause taken before the trial
                    "displayed_device_w", "displayed_device_h", "downscaled", "break_ms")
# The columns, then the stimulus's type and level as the experiment knew them
# (empty when unknown), which the analysis reads before guessing from the name.
RANKING_COLUMNS = ("observer", "set", "model", "mode", "stimulus", "rank", "type", "level")
OBSERVER_COLUMNS = ("observer", "consent", "age", "vision", "created_at", "sets_assigned",
                    "sets_finished", "finished_at", "code", "screen_w", "screen_h", "dpr",
                    "viewport_w", "viewport_h", "user_agent")
EXPORTS = ("judgments.csv", "rankings.csv", "observers.csv")


def _with_set(store: Store, rows: list[Any]) -> list[dict[str, Any]]:
    sets = store.stored_sets()
    out = []
    for row in rows:
        record = dict(row)
        definition = sets.get(record["set"], {})
        record["model"] = definition.get("model", "")
        record["mode"] = definition.get("mode", "")
        out.append(record)
    return out


def judgments(store: Store) -> list[dict[str, Any]]:
    rest = ", ".join(c for c in JUDGMENT_COLUMNS if c not in ("set", "model", "mode"))
    return _with_set(store, store.rows(
        f"SELECT set_name AS \"set\", {rest} FROM judgments ORDER BY observer, trial"))


def rankings(store: Store) -> list[dict[str, Any]]:
    rows = _with_set(store, store.rows(
        "SELECT observer, set_name AS \"set\", stimulus, rank FROM rankings "
        "ORDER BY observer, set_name, rank"))
    kinds = {(name, sid): (kind, level) for name, definition in store.stored_sets().items()
             for sid, kind, level in definition.get("stimuli", [])}
    for row in rows:
        row["type"], row["level"] = kinds.get((row["set"], row["stimulus"]), (None, None))
    return rows


def observers(store: Store) -> list[dict[str, Any]]:
    rows = store.rows(
        "SELECT o.id AS observer, o.consent, o.age, o.vision, o.created_at, o.finished_at, "
        "o.code, o.screen_w, o.screen_h, o.dpr, o.viewport_w, o.viewport_h, o.user_agent, "
        "o.params, COUNT(a.set_name) AS sets_assigned, COUNT(a.finished_at) AS "
        "sets_finished FROM observers o LEFT JOIN assignments a ON a.observer = o.id "
        "GROUP BY o.id ORDER BY o.id")
    out = []
    for row in rows:
        record = dict(row)
        params = json.loads(record.pop("params") or "{}")
        # A captured parameter never overwrites a column of its own (refused at start).
        record.update({k: v for k, v in params.items() if k not in OBSERVER_COLUMNS})
        out.append(record)
    return out


def param_columns(store: Store, rows: list[dict[str, Any]]) -> tuple[str, ...]:
    """The captured parameters' columns: the experiment's capture_params, then any other
    name stored by an earlier run, alphabetically."""
    names = list(store.experiment.capture_params)
    stored = {k for row in rows for k in row if k not in OBSERVER_COLUMNS}
    return (*names, *sorted(stored - set(names)))


def csv_text(columns: tuple[str, ...], rows: list[dict[str, Any]]) -> str:
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=columns, lineterminator="\n",
                            extrasaction="ignore")
    writer.writeheader()
    for row in rows:
        writer.writerow({k: "" if row.get(k) is None else row[k] for k in columns})
    return buffer.getvalue()


def export_text(store: Store, name: str) -> str:
    """The text of one export (a name from EXPORTS)."""
    if name == "judgments.csv":
        return csv_text(JUDGMENT_COLUMNS, judgments(store))
    if name == "rankings.csv":
        return csv_text(RANKING_COLUMNS, rankings(store))
    if name == "observers.csv":
        rows = observers(store)
        return csv_text((*OBSERVER_COLUMNS, *param_columns(store, rows)), rows)
    raise KeyError(name)


def write_exports(store: Store, directory: str | Path) -> list[Path]:
    """Write every export into ``directory`` (each file atomically); returns the paths."""
    directory = Path(directory)
    paths = []
    for name in EXPORTS:
        path = directory / name
        write_text_atomic(path, export_text(store, name))
        paths.append(path)
    return paths
