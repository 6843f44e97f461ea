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
    study's experiment through the API, the exports are analysed without a data problem."""
    import random

    from fastapi.testclient import TestClient

    from renderer.analysis.report import analyze
    from renderer.experiment.app import create_app
    from renderer.experiment.export import write_exports
    from renderer.experiment.store import Store

    exp = load_experiment(write(tmp_path, f'from_study = "{study}"\nsets_per_observer = 2\n'))
    store = Store(tmp_path / "db.sqlite", exp)
    client = TestClient(create_app(exp, store, "a" * 32))
    latent = ["Q1", "J1", "Q2", "coarse", "J2+Si1", "J2"]     # best first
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
