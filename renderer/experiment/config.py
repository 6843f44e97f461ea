"""Experiment files (TOML): the sets of stimuli an observer judges, with errors naming the line.

A set is one reference clip and the distorted clips compared against it (one model in one
rendering mode). Sets are written out (``[[set]]`` with ``[[set.stimulus]]``) or built from a
run-study output folder (``from_study``): one set per model x mode. See docs/experiment.md.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

from renderer.core.errors import RendererError, UsageError
from renderer.core.toml_lines import TomlLines, parse_toml
from renderer.distortions.presets import TYPE_OF_OPERATION, stimulus_type_level
from renderer.distortions.registry import OPERATIONS
from renderer.experiment.sorting import SORTS, Stimulus, make_sorter

AUTO_SORT = "auto"
STUDY_FILTERS = ("models", "modes", "distortions")
# The keys of an experiment run outside the lab: training, checks, the screen, hand-off.
PROTOCOL_KEYS = {"practice_trials", "catch_trials", "watch", "fullscreen", "min_viewport",
                 "break_every", "capture_params", "completion_url", "one_participation_per"}
TOP_KEYS = {"title", "instructions", "sets_per_observer", "completion_code", "from_study",
            "sort", *STUDY_FILTERS, "set", *PROTOCOL_KEYS}
SET_KEYS = {"name", "model", "mode", "reference", "sort", "stimulus"}
STIMULUS_KEYS = {"id", "path", "type", "level"}
NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._+-]{0,63}$")
CODE_RE = re.compile(r"^[A-Za-z0-9_-]{1,64}$")
PARAM_RE = re.compile(r"^[A-Za-z][A-Za-z0-9_]{0,63}$")
# The stimulus id of the reference clip when it is shown as one side of a pair (practice
# and catch trials); a set using them may not have a stimulus of that name.
REFERENCE = "reference"
MAX_EXTRA_TRIALS = 100
# Room the observer's page needs around the two clips, in CSS pixels: the page's margins,
# the gap and frames of the two sides, and the rows of controls (the question, the buttons
# under each clip, Next, the progress bar). The browser test checks the page against it:
# at exactly the default min_viewport both clips are shown at their size, controls visible.
PAGE_EXTRA_W = 80
PAGE_EXTRA_H = 240
# A full-HD window: a default min_viewport larger than this refuses most screens.
COMMON_VIEWPORT = (1920, 1080)
# Codecs every current browser decodes in <video>.
BROWSER_CODECS = {"h264", "vp8", "vp9", "av1"}
# Containers every current browser plays (with H.264 or VP9/AV1 inside).
PLAYABLE = {".mp4": "video/mp4", ".m4v": "video/mp4", ".webm": "video/webm",
            ".mov": "video/mp4"}
DEFAULT_TITLE = "Visual quality of 3D models"
DEFAULT_INSTRUCTIONS = (
    "In each trial two videos of a distorted 3D model are shown side by side. Choose the one "
    "that looks **most similar to the reference** model, then press **Next**.\n\n"
    "The reference is shown before the first trial and at any time with **See original**. "
    "You can replay the videos as often as you like. Keys: ← and → choose, Enter goes on.")
class ExperimentError(UsageError):
    """An experiment file that cannot describe an experiment; starts with ``FILE:LINE:``."""


@dataclass(frozen=True)
class ClipInfo:
    """What the server knows of a clip from probing it at start."""

    width: int
    height: int
    duration: float          # seconds
    fps: float | None

    def watch_ms(self, watch: str | float) -> int:
        """Milliseconds of this clip an observer must have seen before choosing.

        ``"full"``: up to the start of the last frame (what the browser's played range
        reaches when the clip ends, less one frame for the container's rounding);
        ``"none"``: 0; seconds: that much, or the full clip if it is shorter.
        """
        if watch == "none":
            return 0
        frame = 1.0 / self.fps if self.fps else 0.0
        full = max(0, math.floor((self.duration - frame) * 1000))
        if watch == "full":
            return full
        return min(full, math.floor(float(watch) * 1000))


@dataclass(frozen=True)
class StimulusEntry:
    id: str
    path: Path
    type: str | None = None
    level: int | None = None
    clip: ClipInfo | None = None


@dataclass(frozen=True)
class ExperimentSet:
    name: str
    model: str
    mode: str
    reference: Path
    sort: str
    stimuli: tuple[StimulusEntry, ...]
    reference_clip: ClipInfo | None = None

    def sorter_stimuli(self) -> list[Stimulus]:
        return [Stimulus(s.id, s.type, s.level) for s in self.stimuli]

    def strongest(self) -> tuple[str, ...]:
        """The stimuli with the highest level of the set (level 1 = weakest; run-study
        sets are levelled by the distortion registry's direction): the known-answer side
        of practice and catch trials. Empty when no stimulus has a level."""
        levels = [s.level for s in self.stimuli if s.level is not None]
        if not levels:
            return ()
        return tuple(s.id for s in self.stimuli if s.level == max(levels))

    def clip(self, stimulus: str) -> ClipInfo | None:
        """The probed clip of a stimulus id, or of the reference (``REFERENCE``)."""
        if stimulus == REFERENCE:
            return self.reference_clip
        return next((s.clip for s in self.stimuli if s.id == stimulus), None)

    def definition(self) -> dict[str, Any]:
        """What stored answers depend on: replaying them needs exactly these (clip paths
        may change, e.g. a moved study folder, without invalidating a database)."""
        return {"name": self.name, "model": self.model, "mode": self.mode, "sort": self.sort,
                "stimuli": [[s.id, s.type, s.level] for s in self.stimuli]}

    def fingerprint(self) -> str:
        text = json.dumps(self.definition(), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()


@dataclass(frozen=True)
class Experiment:
    path: Path
    title: str
    instructions: str
    sets_per_observer: int
    completion_code: str | None
    sets: tuple[ExperimentSet, ...]
    warnings: tuple[str, ...] = field(default=())
    practice_trials: int = 0
    catch_trials: int = 0                    # per set
    watch: str | float = "full"              # "full", "none" or seconds
    fullscreen: bool = False
    min_viewport: tuple[int, int] = (0, 0)   # CSS pixels
    break_every: int | None = None
    capture_params: tuple[str, ...] = ()
    completion_url: str | None = None        # with {code} for the completion code
    one_participation_per: str | None = None

    def set(self, name: str) -> ExperimentSet:
        for s in self.sets:
            if s.name == name:
                return s
        raise KeyError(name)


def auto_sort(stimuli: list[StimulusEntry]) -> str:
    """guo2016 when its assumption can be stated (every stimulus has a type and a level,
    levels distinct within a type, at least two types); binary-insertion otherwise."""
    try:
        make_sorter("guo2016", [Stimulus(s.id, s.type, s.level) for s in stimuli], 0)
    except ValueError:
        return "binary-insertion"
    return "guo2016"


class _Parser:
    def __init__(self, path: Path, text: str) -> None:
        self.path = path
        self.loc = TomlLines(text)
        self.warnings: list[str] = []
        self.clips: dict[Path, ClipInfo] = {}

    def fail(self, message: str, table: str = "", index: int = 0,
             key: str | None = None) -> ExperimentError:
        return ExperimentError(f"{self.path}:{self.loc.line(table, index, key)}: {message}")

    def resolve(self, text: str) -> Path:
        path = Path(text).expanduser()
        return path if path.is_absolute() else Path(os.path.abspath(self.path.parent / path))

    def unknown(self, data: dict[str, Any], allowed: set[str], table: str, index: int,
                where: str) -> None:
        for key in data:
            if key not in allowed:
                raise self.fail(f"unknown key {key!r} in {where} (expected one of "
                                f"{', '.join(sorted(allowed))})", table, index, key)

    def text(self, data: dict[str, Any], key: str, table: str, index: int, where: str,
             *, required: bool = False) -> str | None:
        value = data.get(key)
        if value is None:
            if required:
                raise self.fail(f"{where} needs {key} = \"...\"", table, index)
            return None
        if not isinstance(value, str) or not value.strip():
            raise self.fail(f"{key} in {where} must be a non-empty string, not {value!r}",
                            table, index, key)
        return value

    def name(self, value: str, key: str, table: str, index: int, where: str) -> str:
        if not NAME_RE.match(value):
            raise self.fail(f"{key} {value!r} in {where} must be 1-64 letters, digits and "
                            f"._+- starting with a letter or digit", table, index, key)
        return value

    def clip(self, text: str, key: str, table: str, index: int, where: str) -> Path:
        path = self.resolve(text)
        if not path.is_file():
            what = "is a folder, not a video file" if path.is_dir() else "not found"
            raise self.fail(f"{key} of {where}: {path} {what}", table, index, key)
        if not os.access(path, os.R_OK):
            raise self.fail(f"{key} of {where}: {path} is not readable", table, index, key)
        if path.suffix.lower() not in PLAYABLE:
            self.warnings.append(f"{path}: browsers may not play {path.suffix or 'this'} "
                                 f"files (use H.264 in .mp4, run-study's default)")
        self.probe(path, table, index, key, where)
        return path

    def probe(self, path: Path, table: str, index: int, key: str, where: str) -> ClipInfo:
        """Every clip is opened and its first frame decoded at start, so an empty file or
        a text file named .mp4 is refused here, not found out in an observer's browser."""
        if path in self.clips:
            return self.clips[path]
        from renderer.io.decode import playable

        try:
            info = playable(path)
        except RendererError as exc:
            raise self.fail(f"{key} of {where}: {exc}", table, index, key) from None
        if info.codec not in BROWSER_CODECS:
            self.warnings.append(f"{path}: browsers may not play {info.codec} video (use "
                                 f"H.264, run-study's default)")
        assert info.duration is not None
        clip = ClipInfo(info.width, info.height, float(info.duration), info.fps)
        self.clips[path] = clip
        return clip

    def sort(self, value: Any, table: str, index: int, where: str) -> str:
        if value is None:
            return AUTO_SORT
        if value not in (*SORTS, AUTO_SORT):
            raise self.fail(f"sort in {where} must be one of {', '.join(SORTS)} or "
                            f"{AUTO_SORT!r}, not {value!r}", table, index, "sort")
        return value

    def checked_sort(self, sort: str, stimuli: list[StimulusEntry], table: str, index: int,
                     where: str) -> str:
        if sort == AUTO_SORT:
            return auto_sort(stimuli)
        try:
            make_sorter(sort, [Stimulus(s.id, s.type, s.level) for s in stimuli], 0)
        except ValueError as exc:
            raise self.fail(f"{where}: {exc}", table, index, "sort") from None
        return sort

    # --- explicit sets ---

    def explicit_set(self, data: Any, index: int, first_stimulus: int) -> ExperimentSet:
        if not isinstance(data, dict):
            raise self.fail("set must be an array of tables: [[set]]", "", 0, "set")
        label = data.get("name")
        where = f"[[set]] {label!r}" if isinstance(label, str) else "[[set]]"
        self.unknown(data, SET_KEYS, "set", index, where)
        name = self.name(self.text(data, "name", "set", index, where, required=True) or "",
                         "name", "set", index, where)
        model = self.text(data, "model", "set", index, where) or name
        mode = self.text(data, "mode", "set", index, where) or ""
        reference_text = self.text(data, "reference", "set", index, where, required=True)
        reference = self.clip(reference_text or "", "reference", "set", index, where)
        sort = self.sort(data.get("sort"), "set", index, where)
        raw = data.get("stimulus", [])
        if not isinstance(raw, list) or not all(isinstance(s, dict) for s in raw):
            raise self.fail(f"stimulus in {where} must be an array of tables: "
                            f"[[set.stimulus]]", "set", index, "stimulus")
        if len(raw) < 2:
            raise self.fail(f"{where} needs at least two [[set.stimulus]] to compare",
                            "set", index)
        stimuli: list[StimulusEntry] = []
        for k, entry in enumerate(raw):
            stimuli.append(self.stimulus(entry, first_stimulus + k, where,
                                         {s.id for s in stimuli}))
        return ExperimentSet(name, model, mode, reference,
                             self.checked_sort(sort, stimuli, "set", index, where),
                             tuple(stimuli), self.clips[reference])

    def stimulus(self, data: dict[str, Any], index: int, set_where: str,
                 seen: set[str]) -> StimulusEntry:
        table = "set.stimulus"
        label = data.get("id")
        where = f"[[set.stimulus]] {label!r} of {set_where}" if isinstance(label, str) \
            else f"[[set.stimulus]] of {set_where}"
        self.unknown(data, STIMULUS_KEYS, table, index, where)
        sid = self.name(self.text(data, "id", table, index, where, required=True) or "",
                        "id", table, index, where)
        if sid in seen:
            raise self.fail(f"{where}: id {sid!r} is used twice in the set", table, index,
                            "id")
        path = self.clip(self.text(data, "path", table, index, where, required=True) or "",
                         "path", table, index, where)
        kind = self.text(data, "type", table, index, where)
        level = data.get("level")
        if level is not None and (isinstance(level, bool) or not isinstance(level, int)
                                  or level < 1):
            raise self.fail(f"level in {where} must be a positive integer (1 = weakest "
                            f"distortion), not {level!r}", table, index, "level")
        if kind is None and level is None:
            # A Table II ID as the stimulus id says both (Q3: quantization, level 3).
            named = stimulus_type_level(sid)
            if named is not None:
                kind, level = named
        elif (kind is None) != (level is None):
            raise self.fail(f"{where} gives {'level' if kind is None else 'type'} without "
                            f"{'type' if kind is None else 'level'}", table, index,
                            "level" if kind is None else "type")
        return StimulusEntry(sid, path, kind, level, self.clips[path])

    # --- sets from a run-study folder ---

    def study_sets(self, data: dict[str, Any]) -> list[ExperimentSet]:
        folder = self.resolve(self.text(data, "from_study", "", 0, "the experiment") or "")
        results = folder / "results.json"
        try:
            document = json.loads(results.read_text(encoding="utf-8"))
            rows = document["rows"]
            if not isinstance(rows, list):
                raise TypeError
        except FileNotFoundError:
            raise self.fail(f"from_study: {results} not found (is {folder} a run-study "
                            f"output folder?)", "", 0, "from_study") from None
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise self.fail(f"from_study: {results} is not a run-study results file "
                            f"({type(exc).__name__})", "", 0, "from_study") from None
        filters = {}
        for key in STUDY_FILTERS:
            value = data.get(key)
            if value is not None:
                if not isinstance(value, list) or not value or \
                        not all(isinstance(v, str) for v in value):
                    raise self.fail(f"{key} must be a non-empty list of strings", "", 0, key)
                filters[key] = set(value)
        sort = self.sort(data.get("sort"), "", 0, "the experiment")
        groups: dict[tuple[str, str], list[dict[str, Any]]] = {}
        for row in rows:
            if not isinstance(row, dict) or not all(
                    isinstance(row.get(k), str) for k in ("model", "mode", "distortion",
                                                          "reference", "distorted")):
                raise self.fail(f"from_study: {results} has a malformed row", "", 0,
                                "from_study")
            if "models" in filters and row["model"] not in filters["models"]:
                continue
            if "modes" in filters and row["mode"] not in filters["modes"]:
                continue
            if "distortions" in filters and row["distortion"] not in filters["distortions"]:
                continue
            if row.get("status") != "ok":
                self.warnings.append(f"{row['model']}/{row['mode']}/{row['distortion']}: "
                                     f"left out ({row.get('status')}: {row.get('error')})")
                continue
            groups.setdefault((row["model"], row["mode"]), []).append(row)
        sets = []
        for (model, mode), group in groups.items():
            name = f"{model}-{mode}"
            if len(group) < 2:
                self.warnings.append(f"{name}: left out (fewer than two stimuli rendered)")
                continue
            reference = self.study_clip(folder, group[0]["reference"], name)
            stimuli = []
            for row in group:
                stimuli.append(StimulusEntry(row["distortion"],
                                             self.study_clip(folder, row["distorted"], name)))
            stimuli = [StimulusEntry(s.id, s.path, s.type, s.level, self.clips[s.path])
                       for s in _study_types(folder, model, stimuli)]
            chosen = auto_sort(stimuli) if sort == AUTO_SORT else sort
            sets.append(ExperimentSet(name, model, mode, reference,
                                      self.checked_sort(chosen, stimuli, "", 0,
                                                        f"from_study set {name!r}"),
                                      tuple(stimuli), self.clips[reference]))
        if not sets:
            raise self.fail(f"from_study: {results} has no model x mode with two or more "
                            f"rendered stimuli", "", 0, "from_study")
        return sets

    def study_clip(self, folder: Path, relative: str, set_name: str) -> Path:
        path = Path(relative)
        path = path if path.is_absolute() else folder / path
        if not path.is_file():
            raise self.fail(f"from_study set {set_name!r}: {path} not found", "", 0,
                            "from_study")
        self.probe(path, "", 0, "from_study", f"set {set_name!r}")
        return path


def _operations(folder: Path, model: str, distortion: str) -> list[dict[str, Any]] | None:
    try:
        record = json.loads((folder / "models" / model / distortion / "distortion.json")
                            .read_text(encoding="utf-8"))
        operations = record["operations"]
    except (OSError, ValueError, KeyError, TypeError):
        return None
    if not isinstance(operations, list) or not all(isinstance(o, dict) for o in operations):
        return None
    return operations


def _study_types(folder: Path, model: str,
                 stimuli: list[StimulusEntry]) -> list[StimulusEntry]:
    """Type and level of each stimulus of a run-study set.

    A Table II ID as the distortion name (Q3) gives both, unless the operations recorded in
    its distortion.json are a single operation of another type (then they are what was
    done, and win). Another name with a single operation gets that operation's type; if any
    stimulus of a type has no level from its name, the whole type is levelled by the
    strength of its parameter instead (1 = weakest), so names and parameters never mix.
    A compound (several operations) gets no type and no level.
    """
    info: dict[str, tuple[str | None, int | None, float | None]] = {}
    for s in stimuli:
        operations = _operations(folder, model, s.id)
        single = operations[0] if operations and len(operations) == 1 else None
        op_type = TYPE_OF_OPERATION.get(str(single.get("op"))) if single else None
        strength = None
        if single is not None and single.get("op") in OPERATIONS:
            operation = OPERATIONS[str(single["op"])]
            sign = 1.0 if operation.stronger == "higher" else -1.0
            value = single.get(operation.record_key)
            if isinstance(value, (int, float)) and not isinstance(value, bool):
                strength = sign * float(value)
        named = stimulus_type_level(s.id)
        if named is not None and (operations is None or op_type == named[0]):
            info[s.id] = (named[0], named[1], strength)
        elif op_type is not None:
            info[s.id] = (op_type, None, strength)
        else:
            info[s.id] = (None, None, None)
    by_type: dict[str, list[str]] = {}
    for sid, (kind, _, _) in info.items():
        if kind is not None:
            by_type.setdefault(kind, []).append(sid)
    levels: dict[str, int | None] = {sid: level for sid, (_, level, _) in info.items()}
    for ids in by_type.values():
        if all(levels[i] is not None for i in ids):
            continue
        strengths = [info[i][2] for i in ids]
        if any(v is None for v in strengths) or len(set(strengths)) != len(strengths):
            for i in ids:
                levels[i] = None
            continue
        for rank, i in enumerate(sorted(ids, key=lambda i: info[i][2]), start=1):
            levels[i] = rank
    out = []
    for s in stimuli:
        kind = info[s.id][0]
        level = levels[s.id]
        out.append(StimulusEntry(s.id, s.path, kind if level is not None else None, level))
    return out


def parse_experiment(text: str, path: str | Path = "experiment.toml") -> Experiment:
    """Parse experiment text; relative paths resolve against ``path``'s folder."""
    path = Path(path)
    data = parse_toml(text, path, ExperimentError)
    parser = _Parser(path, text)
    parser.unknown(data, TOP_KEYS, "", 0, "the experiment")
    title = parser.text(data, "title", "", 0, "the experiment") or DEFAULT_TITLE
    instructions = parser.text(data, "instructions", "", 0, "the experiment") \
        or DEFAULT_INSTRUCTIONS
    code = data.get("completion_code")
    if code is not None and (not isinstance(code, str) or not CODE_RE.match(code)):
        raise parser.fail("completion_code must be 1-64 letters, digits, _ or -", "", 0,
                          "completion_code")
    if "from_study" not in data:
        for key in ("sort", *STUDY_FILTERS):
            if key in data:
                raise parser.fail(f"{key} applies to the sets of from_study; put it in a "
                                  f"[[set]] instead" if key == "sort" else
                                  f"{key} filters the sets of from_study, which is not set",
                                  "", 0, key)
    sets: list[ExperimentSet] = []
    if "from_study" in data:
        sets.extend(parser.study_sets(data))
    raw = data.get("set", [])
    if not isinstance(raw, list):
        raise parser.fail("set must be an array of tables: [[set]]", "", 0, "set")
    first_stimulus = 0
    for index, entry in enumerate(raw):
        sets.append(parser.explicit_set(entry, index, first_stimulus))
        stimuli = entry.get("stimulus", []) if isinstance(entry, dict) else []
        first_stimulus += len(stimuli) if isinstance(stimuli, list) else 0
    if not sets:
        raise ExperimentError(f"{path}:1: the experiment has no [[set]] and no from_study")
    names: dict[str, int] = {}
    for index, s in enumerate(sets):
        if s.name in names:
            raise parser.fail(f"set name {s.name!r} is used twice", "set",
                              max(index - (len(sets) - len(raw)), 0), "name")
        names[s.name] = index
    per_observer = data.get("sets_per_observer", 1)
    if isinstance(per_observer, bool) or not isinstance(per_observer, int) or \
            not 1 <= per_observer <= len(sets):
        raise parser.fail(f"sets_per_observer must be an integer from 1 to the number of "
                          f"sets ({len(sets)}), not {per_observer!r}", "", 0,
                          "sets_per_observer")
    protocol = _protocol(parser, data, sets)
    return Experiment(path, title, instructions, per_observer, code, tuple(sets),
                      tuple(parser.warnings), **protocol)


def _count(parser: _Parser, data: dict[str, Any], key: str, low: int, high: int,
           default: int | None) -> int | None:
    value = data.get(key, default)
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
        raise parser.fail(f"{key} must be an integer from {low} to {high}, not {value!r}",
                          "", 0, key)
    return value


def default_min_viewport(sets: list[ExperimentSet]) -> tuple[int, int]:
    """Room for the two largest clips side by side at their size, with the controls."""
    clips = [s.clip for x in sets for s in x.stimuli if s.clip is not None]
    width = max((c.width for c in clips), default=0)
    height = max((c.height for c in clips), default=0)
    return 2 * width + PAGE_EXTRA_W, height + PAGE_EXTRA_H


def _protocol(parser: _Parser, data: dict[str, Any],
              sets: list[ExperimentSet]) -> dict[str, Any]:
    """The keys for experiments outside the lab, checked; see docs/experiment.md."""
    out: dict[str, Any] = {
        "practice_trials": _count(parser, data, "practice_trials", 0, MAX_EXTRA_TRIALS, 0),
        "catch_trials": _count(parser, data, "catch_trials", 0, MAX_EXTRA_TRIALS, 0),
        "break_every": _count(parser, data, "break_every", 1, 10_000, None),
    }
    for key in ("practice_trials", "catch_trials"):
        if not out[key]:
            continue
        for s in sets:
            if not s.strongest():
                raise parser.fail(f"{key} needs the strongest distortion of every set, and "
                                  f"no stimulus of set {s.name!r} has a level (give its "
                                  f"stimuli type and level, 1 = weakest)", "", 0, key)
            if any(x.id == REFERENCE for x in s.stimuli):
                raise parser.fail(f"{key} shows the reference as a stimulus named "
                                  f"{REFERENCE!r}; set {s.name!r} has a stimulus of that "
                                  f"name: rename it", "", 0, key)
    watch = data.get("watch", "full")
    if watch not in ("full", "none") and (
            isinstance(watch, bool) or not isinstance(watch, (int, float))
            or not 0 < watch <= 3600):
        raise parser.fail(f'watch must be "full", "none" or seconds (0-3600], not '
                          f"{watch!r}", "", 0, "watch")
    out["watch"] = watch if isinstance(watch, str) else float(watch)
    fullscreen = data.get("fullscreen", False)
    if not isinstance(fullscreen, bool):
        raise parser.fail(f"fullscreen must be true or false, not {fullscreen!r}", "", 0,
                          "fullscreen")
    out["fullscreen"] = fullscreen
    viewport = data.get("min_viewport")
    if viewport is None:
        out["min_viewport"] = default_min_viewport(sets)
        if out["min_viewport"][0] > COMMON_VIEWPORT[0] or \
                out["min_viewport"][1] > COMMON_VIEWPORT[1]:
            w, h = out["min_viewport"]
            parser.warnings.append(
                f"both clips at their size need a {w}x{h} window (the default "
                f"min_viewport), larger than most screens; set min_viewport = [W, H] to "
                f"show them smaller (judgments.csv records the displayed size)")
    else:
        if not isinstance(viewport, list) or len(viewport) != 2 or not all(
                isinstance(v, int) and not isinstance(v, bool) and 0 <= v <= 20_000
                for v in viewport):
            raise parser.fail(f"min_viewport must be [width, height] in CSS pixels, two "
                              f"integers from 0 to 20000, not {viewport!r}", "", 0,
                              "min_viewport")
        out["min_viewport"] = (viewport[0], viewport[1])
    params = data.get("capture_params", [])
    if not isinstance(params, list) or not all(isinstance(p, str) for p in params):
        raise parser.fail("capture_params must be a list of URL parameter names", "", 0,
                          "capture_params")
    from renderer.experiment.export import OBSERVER_COLUMNS

    for name in params:
        if not PARAM_RE.match(name):
            raise parser.fail(f"capture_params: {name!r} must be 1-64 letters, digits or _ "
                              f"starting with a letter", "", 0, "capture_params")
        if name in OBSERVER_COLUMNS:
            raise parser.fail(f"capture_params: {name!r} is a column of observers.csv "
                              f"already", "", 0, "capture_params")
    if len(set(params)) != len(params):
        raise parser.fail("capture_params names a parameter twice", "", 0, "capture_params")
    out["capture_params"] = tuple(params)
    url = data.get("completion_url")
    if url is not None:
        out["completion_url"] = _completion_url(parser, url)
    once = data.get("one_participation_per")
    if once is not None:
        if not isinstance(once, str) or once not in params:
            raise parser.fail(f"one_participation_per must be one of capture_params "
                              f"({', '.join(params) or 'none given'}), not {once!r}", "", 0,
                              "one_participation_per")
        out["one_participation_per"] = once
    return out


def _completion_url(parser: _Parser, url: Any) -> str:
    def bad(why: str) -> ExperimentError:
        return parser.fail(f"completion_url {url!r}: {why}", "", 0, "completion_url")

    if not isinstance(url, str):
        raise bad("must be a string")
    parts = urlsplit(url)
    if parts.scheme not in ("http", "https") or not parts.netloc:
        raise bad("must be an http:// or https:// address")
    if any(ord(c) < 33 or ord(c) > 126 for c in url):
        raise bad("must not contain spaces or non-ASCII characters (percent-encode them)")
    if re.sub(r"\{code\}", "", url).count("{") or re.sub(r"\{code\}", "", url).count("}"):
        raise bad("the only placeholder is {code}")
    return url


def load_experiment(path: str | Path) -> Experiment:
    """Read an experiment file; a run-study output folder stands for ``from_study = FOLDER``
    (every model x mode a set, with the defaults), so one command serves a study."""
    path = Path(path)
    if path.is_dir():
        if not (path / "results.json").is_file():
            raise ExperimentError(f"{path}: is a folder, neither an experiment file nor a "
                                  f"run-study output (no results.json)")
        return parse_experiment(f"from_study = {json.dumps(str(path.resolve()))}\n", path)
    try:
        text = path.read_bytes().decode("utf-8")
    except FileNotFoundError:
        raise ExperimentError(f"{path}: experiment file not found") from None
    except UnicodeDecodeError:
        raise ExperimentError(f"{path}: experiment file is not UTF-8 text") from None
    except OSError as exc:
        raise ExperimentError(f"{path}: cannot read experiment file ({exc.strerror})") \
            from None
    return parse_experiment(text, path)
