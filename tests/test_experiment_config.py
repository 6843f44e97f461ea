"""Experiment files: explicit sets, sets from a real run-study output, errors naming the line."""

from __future__ import annotations

from pathlib import Path

import pytest
from _distort_fixtures import write_sphere
from _experiment_fixtures import make_clip, tiny_study

from renderer.experiment import ExperimentError, load_experiment, parse_experiment


@pytest.fixture(scope="module")
def clips(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("clips")
    for name in ("reference", "Q1", "Q2", "J1", "J2", "X"):
        make_clip(root / "clips" / f"{name}.mp4", 5, seconds=0.5)
    return root


@pytest.fixture(scope="module")
def study(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tiny_study(tmp_path_factory.mktemp("study"))


SET = """\
title = "T"
[[set]]
name = "cow-shaded"
model = "cow"
mode = "shaded"
reference = "clips/reference.mp4"
{set_extra}
[[set.stimulus]]
id = "Q1"
path = "clips/Q1.mp4"
{stim_extra}
[[set.stimulus]]
id = "J2"
path = "clips/J2.mp4"
"""


def write(folder: Path, text: str, name: str = "exp.toml") -> Path:
    path = folder / name
    path.write_text(text)
    return path


def test_explicit_set_types_levels_and_relative_paths(clips: Path, monkeypatch) -> None:
    monkeypatch.chdir("/")
    exp = load_experiment(write(clips, SET.format(set_extra="", stim_extra="")))
    assert exp.title == "T" and exp.sets_per_observer == 1 and exp.completion_code is None
    (s,) = exp.sets
    assert (s.name, s.model, s.mode) == ("cow-shaded", "cow", "shaded")
    assert s.reference == clips / "clips" / "reference.mp4"
    # Table II IDs as stimulus ids give type and level; every stimulus has both: guo2016.
    assert [(x.id, x.type, x.level) for x in s.stimuli] == [("Q1", "Q", 1), ("J2", "J", 2)]
    assert s.sort == "guo2016"
    assert s.stimuli[0].path == clips / "clips" / "Q1.mp4"
    assert "Pick" not in exp.instructions and "most similar" in exp.instructions  # default


def test_explicit_types_levels_and_sorts(clips: Path) -> None:
    text = SET.format(set_extra='sort = "full"', stim_extra='type = "geometry"\nlevel = 3')
    (s,) = load_experiment(write(clips, text)).sets
    assert s.sort == "full"
    assert (s.stimuli[0].type, s.stimuli[0].level) == ("geometry", 3)
    # A stimulus id that is no Table II ID and has no type: auto picks binary-insertion.
    text = SET.format(set_extra="", stim_extra="").replace('id = "Q1"', 'id = "wobbly"')
    (s,) = load_experiment(write(clips, text)).sets
    assert s.stimuli[0].type is None and s.sort == "binary-insertion"


BAD = [
    # (replace in SET, line, words)
    (('{set_extra}', 'nme = "x"'), 7, ["unknown key 'nme' in [[set]] 'cow-shaded'"]),
    (('{stim_extra}', 'pth = "x"'), 11, ["unknown key 'pth'", "[[set.stimulus]] 'Q1'"]),
    (('clips/Q1.mp4', 'clips/nope.mp4'), 10, ["nope.mp4 not found"]),
    (('clips/reference.mp4', 'clips'), 6, ["is a folder, not a video file"]),
    (('{set_extra}', 'sort = "bubble"'), 7, ["sort in [[set]] 'cow-shaded' must be one of"]),
    (('{stim_extra}', 'level = 0\ntype = "Q"'), 11, ["level in", "positive integer"]),
    (('{stim_extra}', 'level = 2'), 11, ["gives level without type"]),
    (('id = "J2"', 'id = "Q1"'), 13, ["id 'Q1' is used twice"]),
    (('id = "J2"', 'id = "a/b"'), 13, ["id 'a/b'", "letters, digits"]),
    (('{set_extra}', 'sort = "guo2016"'), 7, []),   # fine: both have type and level
    (('name = "cow-shaded"', 'name = 3'), 3, ["name in [[set]] must be a non-empty string"]),
]


@pytest.mark.parametrize(("change", "line", "words"), BAD)
def test_errors_name_the_line(clips: Path, change, line, words) -> None:
    text = SET.replace(*change).format(set_extra="", stim_extra="")
    path = write(clips, text)
    if not words:
        load_experiment(path)
        return
    with pytest.raises(ExperimentError) as err:
        load_experiment(path)
    message = str(err.value)
    assert message.startswith(f"{path}:{line}: "), message
    for w in words:
        assert w in message
    assert "\n" not in message


def test_file_level_errors(clips: Path) -> None:
    cases = [
        ('title = "x"\n', "1: the experiment has no [[set]] and no from_study"),
        ('title = "x"\nsets_per_observer = 2\n' + SET.format(set_extra="", stim_extra="")
         .replace('title = "T"\n', ""), "2: sets_per_observer must be an integer from 1 to "
                                        "the number of sets (1)"),
        ('title = [\n', "not valid TOML"),
        ('sort = "full"\n' + SET.format(set_extra="", stim_extra=""), "1: sort applies to"),
        ('modes = ["shaded"]\n' + SET.format(set_extra="", stim_extra=""),
         "1: modes filters the sets of from_study"),
        ('completion_code = "a b"\n' + SET.format(set_extra="", stim_extra=""),
         "1: completion_code must be"),
        ('from_study = "nowhere"\n', "1: from_study:"),
        (SET.format(set_extra="", stim_extra="") + SET.format(set_extra="", stim_extra="")
         .replace('title = "T"\n', ""), "set name 'cow-shaded' is used twice"),
        (SET.format(set_extra="", stim_extra="").split("[[set.stimulus]]\nid = \"J2\"")[0],
         "needs at least two [[set.stimulus]]"),
    ]
    for text, words in cases:
        with pytest.raises(ExperimentError, match=None) as err:
            parse_experiment(text, clips / "e.toml")
        assert words in str(err.value), (text, str(err.value))
    with pytest.raises(ExperimentError, match="experiment file not found"):
        load_experiment(clips / "missing.toml")
    with pytest.raises(ExperimentError, match="is a folder, neither an experiment file nor"):
        load_experiment(clips)


def test_from_study_builds_one_set_per_model_and_mode(study: Path, tmp_path: Path) -> None:
    exp = load_experiment(write(tmp_path, f'from_study = "{study}"\n'))
    assert [s.name for s in exp.sets] == ["ball-shaded", "ball-albedo"]
    s = exp.set("ball-shaded")
    assert (s.model, s.mode) == ("ball", "shaded")
    assert s.reference == study / "clips" / "ball" / "shaded" / "reference.mp4"
    levels = {x.id: (x.type, x.level) for x in s.stimuli}
    # Q1 and Q2 are Table II names but "coarse" (4 bits) is not: the whole Q type is then
    # levelled by bits (9 -> 1, 6 -> 2, 4 -> 3). The J type is levelled by its names. The
    # compound has neither, so the set needs binary-insertion.
    assert levels == {"Q1": ("Q", 1), "Q2": ("Q", 2), "coarse": ("Q", 3), "J1": ("J", 1),
                      "J2": ("J", 2), "J2+Si1": (None, None)}
    assert s.sort == "binary-insertion"
    for x in s.stimuli:
        assert x.path == study / "clips" / "ball" / "shaded" / f"{x.id}.mp4"


def test_a_study_folder_is_an_experiment_by_itself(study: Path) -> None:
    from renderer.experiment import default_db

    exp = load_experiment(study)
    assert [s.name for s in exp.sets] == ["ball-shaded", "ball-albedo"]
    assert exp.sets == load_experiment(write(study.parent, f'from_study = "{study}"\n')).sets
    assert default_db(study) == study / "experiment.sqlite"
    assert default_db(study.parent / "exp.toml") == study.parent / "exp.sqlite"


def test_from_study_filters_sort_and_relative_folder(study: Path, tmp_path: Path) -> None:
    import os

    relative = os.path.relpath(study, tmp_path)
    text = (f'from_study = "{relative}"\nmodes = ["albedo"]\n'
            f'distortions = ["Q1", "Q2", "J1", "J2"]\nsets_per_observer = 1\n')
    (s,) = load_experiment(write(tmp_path, text)).sets
    assert s.name == "ball-albedo" and s.sort == "guo2016"
    assert [x.id for x in s.stimuli] == ["Q1", "Q2", "J1", "J2"]
    text = f'from_study = "{relative}"\nsort = "full"\nmodels = ["ball"]\n'
    assert {s.sort for s in load_experiment(write(tmp_path, text)).sets} == {"full"}
    text = f'from_study = "{relative}"\nsort = "guo2016"\n'
    with pytest.raises(ExperimentError, match="from_study set 'ball-shaded': guo2016 needs"):
        load_experiment(write(tmp_path, text))
    text = f'from_study = "{relative}"\nmodels = ["cow"]\n'
    with pytest.raises(ExperimentError, match="no model x mode with two or more"):
        load_experiment(write(tmp_path, text))


def test_from_study_with_explicit_sets_too(study: Path, clips: Path) -> None:
    text = f'from_study = "{study}"\nmodes = ["shaded"]\n' + \
        SET.format(set_extra="", stim_extra="").replace('title = "T"\n', "")
    exp = load_experiment(write(clips, text, "both.toml"))
    assert [s.name for s in exp.sets] == ["ball-shaded", "cow-shaded"]


def test_from_study_leaves_out_failed_rows(study: Path, tmp_path: Path) -> None:
    import json
    import shutil

    copy = tmp_path / "study"
    shutil.copytree(study, copy, ignore=shutil.ignore_patterns("*.obj", "*.png", "*.jpg"))
    document = json.loads((copy / "results.json").read_text())
    for row in document["rows"]:
        if row["distortion"] == "J1":
            row["status"], row["error"] = "failed", "render/ball/x/J1: boom"
    (copy / "results.json").write_text(json.dumps(document))
    exp = load_experiment(write(tmp_path, 'from_study = "study"\n'))
    assert "J1" not in [x.id for x in exp.set("ball-shaded").stimuli]
    assert any("J1: left out (failed" in w for w in exp.warnings)
    (copy / "clips" / "ball" / "shaded" / "Q2.mp4").unlink()
    with pytest.raises(ExperimentError, match="Q2.mp4 not found"):
        load_experiment(write(tmp_path, 'from_study = "study"\n'))
    (copy / "results.json").write_text("{")
    with pytest.raises(ExperimentError, match="is not a run-study results file"):
        load_experiment(write(tmp_path, 'from_study = "study"\n'))


def test_every_distortion_operation_records_its_strength_and_direction(tmp_path: Path) -> None:
    """Levels of unnamed stimuli come from their operation's strength as distortion.json
    records it: each registry entry must name that record key and its direction."""
    from renderer.distortions import distort
    from renderer.distortions.registry import OPERATIONS
    from renderer.load import load_model

    model = load_model(write_sphere(tmp_path / "in"))
    values = {"simplify": 0.5, "smooth": 1, "quantize": 8, "subsample": 0.5, "jpeg": 50}
    for operation in OPERATIONS:
        assert operation.stronger in ("higher", "lower")
        value = values[operation.name]
        record = distort(model, tmp_path / operation.name, **{operation.name: value})
        assert record["operations"][0][operation.record_key] == value


def test_exports_of_a_study_experiment_feed_the_analysis(study: Path, tmp_path: Path) -> None:
    """run-study -> run-experiment -> analyze-study: observers answer both sets of the
    study's experiment through the API (practice and catch trials included), the exports
    are analysed without a data problem, from the main trials alone."""
    import random

    from fastapi.testclient import TestClient

    from renderer.analysis.report import analyze
    from renderer.experiment.app import create_app
    from renderer.experiment.export import write_exports
    from renderer.experiment.store import Store

    exp = load_experiment(write(tmp_path, f'from_study = "{study}"\nsets_per_observer = 2\n'
                                          f'practice_trials = 2\ncatch_trials = 2\n'))
    store = Store(tmp_path / "db.sqlite", exp)
    client = TestClient(create_app(exp, store, "a" * 32))
    latent = ["reference", "Q1", "J1", "Q2", "coarse", "J2+Si1", "J2"]     # best first
    rng = random.Random(0)
    for _ in range(4):
        token = client.post("/api/observers", json={"consent": True}).json()["token"]
        trial = client.get("/api/trial", params={"token": token}).json()
        while not trial["done"]:
            pair = [trial["left"]["id"], trial["right"]["id"]]
            better = min(pair, key=latent.index)
            if rng.random() < 0.1:                           # an occasional slip
                better = max(pair, key=latent.index)
            choice = "left" if pair[0] == better else "right"
            trial = client.post("/api/answer", json={
                "token": token, "trial": trial["trial"], "choice": choice,
                "response_ms": 2000, "replays": {"left": 0, "right": 0, "reference": 0},
                "play_ms": trial["watch_ms"]}).json()
    write_exports(store, tmp_path / "exports")
    store.close()
    result = analyze(tmp_path / "exports" / "rankings.csv", study / "results.csv",
                     tmp_path / "exports" / "judgments.csv", bootstrap=0, progress=False)
    # The only problems are the study's own: metrics it did not compute (psnr only here).
    # "coarse" has its type and level from rankings.csv; only the compound has none.
    assert result["problems"], "expected the missing metrics to be reported"
    for problem in result["problems"]:
        assert "results.csv" in problem or (
            "type unknown" in problem and "coarse" not in problem), problem
    assert {(a["model"], a["mode"]) for a in result["agreement"]} == {("ball", "shaded"),
                                                                      ("ball", "albedo")}
    assert all(a["observers"] == 4 for a in result["agreement"])
    import csv

    with open(tmp_path / "exports" / "judgments.csv", newline="") as handle:
        kinds = [row["kind"] for row in csv.DictReader(handle)]
    assert kinds.count("practice") == 4 * 2 and kinds.count("catch") == 4 * 2 * 2
    assert sum(r["judgments"] for r in result["experiment"]) == kinds.count("main")


# --- the keys of experiments outside the lab -------------------------------------------

PROTOCOL_BAD = [
    ("practice_trials = -1", "practice_trials must be an integer from 0 to 100"),
    ('practice_trials = "2"', "practice_trials must be an integer"),
    ("catch_trials = true", "catch_trials must be an integer"),
    ("catch_trials = 101", "catch_trials must be an integer from 0 to 100"),
    ('watch = "half"', 'watch must be "full", "none" or seconds'),
    ("watch = 0", "watch must be"),
    ("watch = true", "watch must be"),
    ('fullscreen = "yes"', "fullscreen must be true or false"),
    ("min_viewport = [1280]", "min_viewport must be [width, height]"),
    ("min_viewport = [-1, 720]", "min_viewport must be"),
    ('min_viewport = ["wide", 720]', "min_viewport must be"),
    ("break_every = 0", "break_every must be an integer from 1"),
    ('capture_params = "PROLIFIC_PID"', "capture_params must be a list"),
    ('capture_params = ["1st"]', "capture_params: '1st' must be"),
    ('capture_params = ["age"]', "capture_params: 'age' is a column of observers.csv"),
    ('capture_params = ["A", "A"]', "names a parameter twice"),
    ('completion_url = "ftp://x.org/done"', "must be an http:// or https:// address"),
    ('completion_url = "https://x.org/done?id={id}"', "the only placeholder is {code}"),
    ('completion_url = "https://x.org/a b"', "must not contain spaces"),
    ('completion_url = 3', "must be a string"),
    ('one_participation_per = "PID"', "one_participation_per must be one of capture_params"),
]


@pytest.mark.parametrize(("line", "words"), PROTOCOL_BAD)
def test_protocol_keys_are_checked_naming_the_line(clips: Path, line: str, words: str) -> None:
    text = SET.format(set_extra="", stim_extra="").replace('title = "T"\n',
                                                           f'title = "T"\n{line}\n')
    with pytest.raises(ExperimentError) as err:
        load_experiment(write(clips, text))
    assert str(err.value).startswith(f"{clips / 'exp.toml'}:2: "), str(err.value)
    assert words in str(err.value)


def test_protocol_defaults_and_values(clips: Path) -> None:
    base = SET.format(set_extra="", stim_extra="")
    exp = load_experiment(write(clips, base))
    # Watch the clips in full; no practice, catch trials or breaks; the window must hold
    # both 320x180 clips at their size with the page's controls.
    assert (exp.watch, exp.practice_trials, exp.catch_trials, exp.break_every) == \
        ("full", 0, 0, None)
    assert exp.min_viewport == (2 * 320 + 80, 180 + 240) and exp.fullscreen is False
    assert (exp.capture_params, exp.completion_url, exp.one_participation_per) == \
        ((), None, None)
    text = base.replace('title = "T"\n', 'title = "T"\nwatch = 1.5\nfullscreen = true\n'
                        'min_viewport = [1024, 600]\npractice_trials = 3\ncatch_trials = 2\n'
                        'break_every = 20\ncapture_params = ["PROLIFIC_PID", "SESSION_ID"]\n'
                        'one_participation_per = "PROLIFIC_PID"\n'
                        'completion_url = "https://p.example/c?cc={code}"\n')
    exp = load_experiment(write(clips, text))
    assert (exp.watch, exp.fullscreen, exp.min_viewport) == (1.5, True, (1024, 600))
    assert (exp.practice_trials, exp.catch_trials, exp.break_every) == (3, 2, 20)
    assert exp.capture_params == ("PROLIFIC_PID", "SESSION_ID")
    assert exp.one_participation_per == "PROLIFIC_PID"
    assert exp.completion_url == "https://p.example/c?cc={code}"
    (s,) = exp.sets
    assert s.strongest() == ("J2",)          # the highest level of the set (Q1, J2)
    assert (s.reference_clip.width, s.reference_clip.height) == (320, 180)


def test_practice_and_catch_trials_need_a_strongest_distortion(clips: Path) -> None:
    base = SET.format(set_extra="", stim_extra="")
    free = base.replace('id = "Q1"', 'id = "wobbly"').replace('id = "J2"', 'id = "wavy"')
    for key in ("practice_trials", "catch_trials"):
        with pytest.raises(ExperimentError, match=f"{key} needs the strongest distortion .* "
                                                  "set 'cow-shaded' has a level"):
            load_experiment(write(clips, free.replace('title = "T"\n',
                                                      f'title = "T"\n{key} = 1\n')))
    named = base.replace('id = "Q1"', 'id = "reference"\ntype = "Q"\nlevel = 1')
    load_experiment(write(clips, named))                  # fine without them
    with pytest.raises(ExperimentError, match="stimulus of that name: rename it"):
        load_experiment(write(clips, named.replace('title = "T"\n',
                                                   'title = "T"\ncatch_trials = 1\n')))


def test_clips_too_large_for_a_common_screen_give_a_warning(clips: Path) -> None:
    wide = make_clip(clips / "wide" / "reference.mp4", 0, size="1000x200", seconds=0.2)
    for name in ("Q1", "J2"):
        make_clip(wide.parent / f"{name}.mp4", 20, size="1000x200", seconds=0.2)
    text = SET.format(set_extra="", stim_extra="").replace("clips/", "wide/")
    exp = load_experiment(write(clips, text))
    assert exp.min_viewport == (2080, 440)
    assert any("need a 2080x440 window" in w and "min_viewport" in w for w in exp.warnings)
    exp = load_experiment(write(clips, text.replace('title = "T"\n',
                                                    'title = "T"\nmin_viewport = [1200, 400]\n')))
    assert not exp.warnings


def test_every_clip_is_probed_as_a_playable_video(clips: Path) -> None:
    broken = clips / "broken"
    broken.mkdir(exist_ok=True)
    (broken / "empty.mp4").write_bytes(b"")
    (broken / "text.mp4").write_text("this is not a video\n" * 50)
    whole = (clips / "clips" / "Q1.mp4").read_bytes()
    (broken / "cut.mp4").write_bytes(whole[:len(whole) // 3])
    for name, words in (("empty.mp4", "empty file"), ("text.mp4", "not a"),
                        ("cut.mp4", "not a")):
        text = SET.format(set_extra="", stim_extra="").replace("clips/J2.mp4",
                                                               f"broken/{name}")
        with pytest.raises(ExperimentError) as err:
            load_experiment(write(clips, text))
        message = str(err.value)
        assert message.startswith(f"{clips / 'exp.toml'}:14: path of [[set.stimulus]] 'J2'")
        assert str(broken / name) in message and words in message, message
