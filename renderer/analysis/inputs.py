"""Read and check the analysis inputs: run-experiment's rankings.csv and judgments.csv, and
run-study's results.csv.

Errors (a RendererError naming the file and line) are for input that cannot be analysed:
a missing column, a stimulus ranked twice by one observer, an incomplete ranking. Anything
that can be analysed without a row or a value (a row that joins nothing, a missing metric
value, a failed study row) is kept as a *problem*: a sentence naming the row, shown in the
report and by the CLI, so that nothing is dropped silently.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy import stats

from renderer.core.errors import RendererError
from renderer.distortions.presets import (
    GEOMETRY_TYPES,
    ID_ORDER,
    TEXTURE_TYPES,
    stimulus_type_level,
)

RANKING_COLUMNS = ("observer", "set", "model", "mode", "stimulus", "rank")
JUDGMENT_COLUMNS = ("observer", "set", "model", "mode", "trial", "left", "right", "choice",
                    "winner", "response_ms", "replays_left", "replays_right",
                    "replays_reference", "answered_at")
RESULT_KEYS = ("model", "distortion", "mode")
# run-study's columns that are not metrics (frames is numeric but counts, not scores).
NOT_METRICS = frozenset({"model", "distortion", "stimulus", "mode", "reference", "distorted",
                         "frames", "status", "error", "type", "level", "set", "observer"})

Key = tuple[str, str, str]  # (model, mode, stimulus)


def stimulus_label(key: Key) -> str:
    return "/".join(key)


@dataclass
class RankedSet:
    """One set (a model x mode): its stimuli and each observer's mid-ranks (1 = best)."""
    name: str
    model: str
    mode: str
    stimuli: list[str]
    observers: list[str]
    ranks: np.ndarray                       # (observers, stimuli), ties as mid-ranks
    explicit: dict[str, tuple[str, str]] = field(default_factory=dict)  # stimulus -> type, level


@dataclass
class ObjectiveRow:
    line: int
    key: Key
    values: dict[str, float]                # metric -> value (NaN when missing)
    status: str
    error: str
    explicit: tuple[str, str] = ("", "")


@dataclass
class Objective:
    path: Path
    rows: dict[Key, ObjectiveRow]
    metrics: list[str]


@dataclass
class Judgment:
    line: int
    observer: str
    set: str
    left: str
    right: str
    winner: str
    response_ms: float
    replays: float


def _open_csv(path: Path, required: Iterable[str], what: str
              ) -> tuple[list[str], list[tuple[int, dict[str, str]]]]:
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise RendererError(f"{path}: no such {what} file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise RendererError(f"{path}: cannot read {what} ({exc})") from None
    reader = csv.DictReader(text.splitlines())
    header = [h.strip() for h in (reader.fieldnames or [])]
    if not header:
        raise RendererError(f"{path}: empty file, expected a header line with "
                            f"{','.join(required)}")
    missing = [c for c in required if c not in header]
    if missing:
        raise RendererError(f"{path}: missing column(s) {', '.join(missing)} (expected "
                            f"{','.join(required)})")
    reader.fieldnames = header
    rows = []
    for number, row in enumerate(reader, start=2):
        if None in row:
            raise RendererError(f"{path}:{number}: more fields than the header has")
        cleaned = {k: (v or "").strip() for k, v in row.items()}
        if not any(cleaned.values()):
            continue
        rows.append((number, cleaned))
    if not rows:
        raise RendererError(f"{path}: no data rows")
    return header, rows


def canonical_type(text: str) -> str:
    """A Table II type ID in its canonical spelling (``q`` -> ``Q``), other names as given."""
    for ident in ID_ORDER:
        if text.lower() == ident.lower():
            return ident
    return text


def kind_of(stimulus_type: str) -> str:
    """"geometry", "texture" or "other" (compound or unknown types)."""
    if stimulus_type in GEOMETRY_TYPES:
        return "geometry"
    if stimulus_type in TEXTURE_TYPES:
        return "texture"
    return "other"


def read_rankings(path: str | Path) -> list[RankedSet]:
    """The sets of rankings.csv, checked: one model and mode per set, one set per model and
    mode, every observer ranking every stimulus of the set exactly once, ranks in [1, n]."""
    path = Path(path)
    header, rows = _open_csv(path, RANKING_COLUMNS, "rankings")
    has_type = "type" in header
    has_level = "level" in header
    sets: dict[str, dict] = {}
    seen: dict[tuple[str, str, str], int] = {}
    for line, row in rows:
        for column in RANKING_COLUMNS:
            if not row[column]:
                raise RendererError(f"{path}:{line}: empty '{column}'")
        name = row["set"]
        entry = sets.setdefault(name, {"model": row["model"], "mode": row["mode"],
                                       "line": line, "ranks": {}, "explicit": {}})
        if (row["model"], row["mode"]) != (entry["model"], entry["mode"]):
            raise RendererError(
                f"{path}:{line}: set '{name}' is model {row['model']} mode {row['mode']} "
                f"here but model {entry['model']} mode {entry['mode']} at line "
                f"{entry['line']}")
        observer, stimulus = row["observer"], row["stimulus"]
        first = seen.get((name, observer, stimulus))
        if first is not None:
            raise RendererError(f"{path}:{line}: observer {observer} ranked stimulus "
                                f"'{stimulus}' twice in set '{name}' (first at line {first})")
        seen[(name, observer, stimulus)] = line
        try:
            rank = float(row["rank"])
        except ValueError:
            rank = float("nan")
        if not math.isfinite(rank) or rank < 1:
            raise RendererError(f"{path}:{line}: rank '{row['rank']}' is not a number >= 1")
        entry["ranks"].setdefault(observer, {})[stimulus] = (rank, line)
        explicit = (canonical_type(row["type"]) if has_type else "",
                    row["level"] if has_level else "")
        if any(explicit):
            entry["explicit"][stimulus] = explicit
    owners: dict[tuple[str, str], str] = {}
    result = []
    for name, entry in sets.items():
        pair = (entry["model"], entry["mode"])
        if pair in owners:
            raise RendererError(f"{path}: sets '{owners[pair]}' and '{name}' both hold model "
                                f"{pair[0]} mode {pair[1]}; analyse them separately")
        owners[pair] = name
        stimuli = list(dict.fromkeys(s for ranking in entry["ranks"].values() for s in ranking))
        n = len(stimuli)
        observers = list(entry["ranks"])
        matrix = np.empty((len(observers), n))
        for o, observer in enumerate(observers):
            ranking = entry["ranks"][observer]
            absent = [s for s in stimuli if s not in ranking]
            if absent:
                raise RendererError(
                    f"{path}: observer {observer}'s ranking of set '{name}' is incomplete: "
                    f"{len(ranking)} of {n} stimuli, missing {', '.join(absent)}")
            values = np.array([ranking[s][0] for s in stimuli])
            over = [s for s in stimuli if ranking[s][0] > n]
            if over:
                s = over[0]
                raise RendererError(
                    f"{path}:{ranking[s][1]}: rank {ranking[s][0]:g} of '{s}' exceeds the "
                    f"{n} stimuli of set '{name}'")
            if len(np.unique(values)) == n and not np.array_equal(np.sort(values),
                                                                  np.arange(1, n + 1)):
                raise RendererError(f"{path}: observer {observer}'s ranks in set '{name}' "
                                    f"are not 1..{n}")
            matrix[o] = stats.rankdata(values, method="average")
        if n < 2:
            raise RendererError(f"{path}: set '{name}' has {n} stimulus; ranking needs 2 or "
                                "more")
        result.append(RankedSet(name, entry["model"], entry["mode"], stimuli, observers,
                                matrix, entry["explicit"]))
    return result


def read_objective(path: str | Path, problems: list[str]) -> Objective:
    """results.csv of run-study: one row per (model, mode, distortion); every numeric
    column but NOT_METRICS is a metric. Missing and non-numeric values become problems."""
    path = Path(path)
    header, rows = _open_csv(path, RESULT_KEYS, "objective results")
    candidates = [c for c in header if c not in NOT_METRICS and c]
    numeric: dict[str, list[float]] = {c: [] for c in candidates}
    not_numeric: dict[str, tuple[int, str]] = {}
    for line, row in rows:
        for column in candidates:
            text = row.get(column, "")
            try:
                value = float(text) if text else float("nan")
            except ValueError:
                not_numeric.setdefault(column, (line, text))
                value = float("nan")
            numeric[column].append(value)
    metrics = []
    for column in candidates:
        if column in not_numeric:
            line, text = not_numeric[column]
            problems.append(f"{path.name}: column '{column}' is not numeric (line {line}: "
                            f"'{text}'); not analysed")
        elif np.all(np.isnan(numeric[column])):
            problems.append(f"{path.name}: column '{column}' has no values; not analysed")
        else:
            metrics.append(column)
    table: dict[Key, ObjectiveRow] = {}
    for index, (line, row) in enumerate(rows):
        for column in RESULT_KEYS:
            if not row[column]:
                raise RendererError(f"{path}:{line}: empty '{column}'")
        key = (row["model"], row["mode"], row["distortion"])
        if key in table:
            raise RendererError(f"{path}:{line}: {stimulus_label(key)} appears twice (first "
                                f"at line {table[key].line})")
        values = {m: numeric[m][index] for m in metrics}
        explicit = (canonical_type(row.get("type", "")), row.get("level", ""))
        table[key] = ObjectiveRow(line, key, values, row.get("status", "") or "ok",
                                  row.get("error", ""), explicit)
    return Objective(path, table, metrics)


def read_judgments(path: str | Path, sets: list[RankedSet], problems: list[str]
                   ) -> list[Judgment]:
    """judgments.csv of run-experiment: its main trials; rows naming an unknown observer,
    set, stimulus or kind are reported and left out."""
    path = Path(path)
    _, rows = _open_csv(path, JUDGMENT_COLUMNS, "judgments")
    by_name = {s.name: s for s in sets}
    result = []
    for line, row in rows:
        where = f"{path.name}:{line}"
        # Practice and catch trials (run-experiment's kind column; an export without it
        # has main trials only) are no comparisons of the ranked stimuli.
        kind = row.get("kind", "") or "main"
        if kind in ("practice", "catch"):
            continue
        if kind != "main":
            problems.append(f"{where}: kind '{kind}' is not main, practice or catch; "
                            "judgment not analysed")
            continue
        ranked = by_name.get(row["set"])
        if ranked is None:
            problems.append(f"{where}: set '{row['set']}' has no rankings; judgment not "
                            "analysed")
            continue
        if row["observer"] not in ranked.observers:
            problems.append(f"{where}: observer {row['observer']} has no ranking of set "
                            f"'{row['set']}'; judgment not analysed")
            continue
        unknown = [row[c] for c in ("left", "right") if row[c] not in ranked.stimuli]
        if unknown:
            problems.append(f"{where}: stimulus {', '.join(unknown)} is not in set "
                            f"'{row['set']}'; judgment not analysed")
            continue
        if (row["model"], row["mode"]) != (ranked.model, ranked.mode):
            problems.append(f"{where}: model {row['model']} mode {row['mode']} but set "
                            f"'{ranked.name}' is model {ranked.model} mode {ranked.mode}; "
                            "judgment not analysed")
            continue
        winner, choice = row["winner"], row["choice"]
        chosen = row[choice] if choice in ("left", "right") else None
        if winner not in (row["left"], row["right"]) or (chosen and chosen != winner):
            if winner or not chosen:
                problems.append(f"{where}: winner '{winner}' and choice '{choice}' do not "
                                "name the same shown stimulus; judgment not analysed")
                continue
            winner = chosen
        result.append(Judgment(line, row["observer"], row["set"], row["left"], row["right"],
                               winner, _number(row["response_ms"]),
                               sum(_number(row[c], 0.0) for c in
                                   ("replays_left", "replays_right", "replays_reference"))))
    return result


def _number(text: str, default: float = float("nan")) -> float:
    try:
        return float(text)
    except ValueError:
        return default


@dataclass(frozen=True)
class StimulusType:
    type: str       # Table II type, an explicit type, or "" when unknown
    level: str      # "1".. or "" when unknown
    kind: str       # geometry / texture / other


def resolve_type(key: Key, from_rankings: tuple[str, str] | None,
                 from_results: tuple[str, str] | None, problems: list[str]) -> StimulusType:
    """Type and level of a stimulus: explicit columns (rankings.csv, then results.csv)
    first, else the Table II ID in its name (``Q3``, ``squirrel:Q3``); neither gives an
    unknown type (excluded from the by-type figures and the geometry/texture subsets)."""
    parsed = stimulus_type_level(key[2])
    parsed_pair = (parsed[0], str(parsed[1])) if parsed else None
    explicit = [p for p in (from_rankings, from_results) if p and any(p)]
    if explicit:
        chosen = explicit[0]
        level = chosen[1] or (parsed_pair[1] if parsed_pair and parsed_pair[0] == chosen[0]
                              else "")
        chosen = (chosen[0] or (parsed_pair[0] if parsed_pair else ""), level)
        for other in [*explicit[1:], *([parsed_pair] if parsed_pair else [])]:
            if (other[0] and other[0] != chosen[0]) or (other[1] and other[1] != chosen[1]):
                problems.append(f"{stimulus_label(key)}: type/level {chosen[0]}/{chosen[1]} "
                                f"given explicitly, {other[0]}/{other[1]} elsewhere; the "
                                "explicit column of rankings.csv, then results.csv, wins")
                break
        return StimulusType(chosen[0], chosen[1], kind_of(chosen[0]))
    if parsed_pair:
        return StimulusType(parsed_pair[0], parsed_pair[1], kind_of(parsed_pair[0]))
    return StimulusType("", "", "other")


def type_order(stimulus_type: str) -> tuple[int, str]:
    if stimulus_type in ID_ORDER:
        return ID_ORDER.index(stimulus_type), ""
    return len(ID_ORDER), stimulus_type
