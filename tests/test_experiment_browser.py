"""The observer's page in a real headless Chromium (Debian's chromium + chromium-driver,
driven by Selenium): run-study outputs served by run-experiment, whole sets clicked and
keyed through, the clips seen playing, the answers and the display record found in the
database and the exports.

Every wait follows an event or a state of the page, with a timeout far beyond what an idle
machine needs (LONG), so that a loaded machine is slower but not failing; nothing sleeps.

EXPERIMENT_SCREENSHOTS=DIR also saves the documentation's screenshots there
(experiment-trial.png, experiment-practice.png, experiment-catch.png,
experiment-small-screen.png), with the study rendered at 960x540.
"""

from __future__ import annotations

import csv
import http.server
import io
import os
import shutil
import sqlite3
import threading
from pathlib import Path
from urllib.parse import parse_qs, urlsplit

import pytest
from _experiment_fixtures import LiveServer, tiny_study

from renderer.experiment import load_experiment, make_sorter
from renderer.experiment.store import set_seed

CHROMIUM = Path("/usr/bin/chromium")
CHROMEDRIVER = Path("/usr/bin/chromedriver")
LATENT = ["Q1", "J1", "J2", "Q2"]    # the simulated observer's order, best first
LONG = 120                           # seconds: a limit for a loaded machine, not a target
SCREENSHOTS = os.environ.get("EXPERIMENT_SCREENSHOTS")

if not (CHROMIUM.is_file() and CHROMEDRIVER.is_file()):
    if os.environ.get("CI"):
        raise RuntimeError("CI needs /usr/bin/chromium and /usr/bin/chromedriver "
                           "(apt-get install chromium chromium-driver; .ci/run does)")
    pytest.skip("Debian's chromium and chromium-driver are not installed "
                "(apt-get install chromium chromium-driver)", allow_module_level=True)

from selenium import webdriver  # noqa: E402
from selenium.webdriver.chrome.service import Service  # noqa: E402
from selenium.webdriver.common.by import By  # noqa: E402
from selenium.webdriver.common.keys import Keys  # noqa: E402
from selenium.webdriver.support.ui import WebDriverWait  # noqa: E402


@pytest.fixture(scope="module")
def study(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tiny_study(tmp_path_factory.mktemp("browser-study"))


def from_study(study: Path, extra: str = "") -> str:
    # One command from a study output to an experiment: the 2 types x 2 levels of one mode.
    # At 960x540 (screenshots) the default min_viewport would exceed a 1920x1080 window.
    viewport = "min_viewport = [1280, 720]\n" if SCREENSHOTS and "min_viewport" not in extra \
        else ""
    return (f'title = "Which is closer to the original?"\nfrom_study = "{study}"\n'
            f'modes = ["shaded"]\ndistortions = ["Q1", "Q2", "J1", "J2"]\n{viewport}{extra}')


@pytest.fixture(scope="module")
def served(study: Path, tmp_path_factory: pytest.TempPathFactory):
    """The study with every default (watch the clips in full, the default min_viewport)."""
    root = tmp_path_factory.mktemp("browser")
    experiment = root / "experiment.toml"
    experiment.write_text(from_study(study))
    db = root / "experiment.sqlite"
    with LiveServer(experiment, db) as server:
        yield server, db


class _Completion(http.server.BaseHTTPRequestHandler):
    """The crowdsourcing platform's completion page."""

    def do_GET(self) -> None:  # noqa: N802 - the standard library's name
        self.send_response(200)
        self.send_header("content-type", "text/html")
        self.end_headers()
        self.wfile.write(b"<p id='platform'>completed</p>")

    def log_message(self, *args) -> None:
        pass


@pytest.fixture(scope="module")
def platform():
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), _Completion)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    yield f"http://127.0.0.1:{server.server_address[1]}/complete"
    server.shutdown()
    server.server_close()


@pytest.fixture(scope="module")
def protocol(study: Path, platform: str, tmp_path_factory: pytest.TempPathFactory):
    """Everything an online study adds: practice, a catch trial, a short watch time, a
    break, full screen, URL parameters, one participation per id, the redirect."""
    root = tmp_path_factory.mktemp("protocol")
    experiment = root / "experiment.toml"
    experiment.write_text(from_study(study, f"""
practice_trials = 1
catch_trials = 1
watch = 0.5
break_every = 2
fullscreen = true
capture_params = ["PROLIFIC_PID", "STUDY_ID", "SESSION_ID"]
one_participation_per = "PROLIFIC_PID"
completion_url = "{platform}?cc={{code}}"
"""))
    db = root / "experiment.sqlite"
    with LiveServer(experiment, db) as server:
        yield server, db, experiment


@pytest.fixture(scope="module")
def anywidth(study: Path, tmp_path_factory: pytest.TempPathFactory):
    """No minimum window and no watch time: the page at every width."""
    root = tmp_path_factory.mktemp("anywidth")
    experiment = root / "experiment.toml"
    experiment.write_text(from_study(study, 'min_viewport = [0, 0]\nwatch = "none"\n'))
    with LiveServer(experiment, root / "experiment.sqlite") as server:
        yield server


@pytest.fixture
def browser(tmp_path: Path, monkeypatch):
    # Nothing may be downloaded: the driver and the browser are given, Selenium Manager
    # is told to stay offline.
    monkeypatch.setenv("SE_OFFLINE", "true")
    options = webdriver.ChromeOptions()
    options.binary_location = str(CHROMIUM)
    for flag in ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                 "--no-first-run", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync",
                 f"--user-data-dir={tmp_path / 'profile'}", "--window-size=1920,1080",
                 "--mute-audio"):
        options.add_argument(flag)
    driver = webdriver.Chrome(service=Service(str(CHROMEDRIVER)), options=options)
    driver.set_script_timeout(LONG)
    try:
        viewport(driver, 1920, 1080)
        yield driver
    finally:
        driver.quit()
        shutil.rmtree(tmp_path / "profile", ignore_errors=True)


def viewport(driver, width: int, height: int) -> None:
    """The window's inner size, on a 1920x1080 screen (a larger window: that screen)."""
    driver.execute_cdp_cmd("Emulation.setDeviceMetricsOverride",
                           {"width": width, "height": height, "deviceScaleFactor": 1,
                            "mobile": False, "screenWidth": max(width, 1920),
                            "screenHeight": max(height, 1080)})


def wait(driver, condition, timeout: float = LONG):
    return WebDriverWait(driver, timeout, poll_frequency=0.05).until(condition)


def shown(driver, element_id: str) -> bool:
    return driver.find_element(By.ID, element_id).is_displayed()


def enabled(driver, element_id: str) -> bool:
    return driver.find_element(By.ID, element_id).is_enabled()


def video_times(driver, element_id: str) -> float:
    return driver.execute_script(f"return document.getElementById('{element_id}').currentTime")


def painted(driver) -> None:
    """Two animation frames later: what the page shows now is on the screen."""
    driver.execute_async_script(
        "const done = arguments[0]; requestAnimationFrame(() => requestAnimationFrame(done));")


def assert_plays(driver, element_id: str) -> None:
    """currentTime advances: the browser decodes and plays the H.264 clip."""
    state = driver.execute_script(
        f"const v = document.getElementById('{element_id}');"
        "return {error: v.error && v.error.code, muted: v.muted, w: v.videoWidth};")
    assert state["error"] is None and state["muted"] and state["w"] > 0, state
    first = wait(driver, lambda d: video_times(d, element_id) > 0.05 and
                 video_times(d, element_id))
    wait(driver, lambda d: video_times(d, element_id) > first + 0.2 or
         d.execute_script(f"return document.getElementById('{element_id}').ended"))


def layout(driver) -> dict:
    return driver.execute_script("""
        const box = (id) => document.getElementById(id).getBoundingClientRect();
        const l = box('video-left'), r = box('video-right'), n = box('next');
        const v = document.getElementById('video-left');
        return {left: [l.left, l.right, l.top, l.bottom, l.width, l.height],
                right: [r.left, r.right, r.top, r.bottom], next: n.bottom,
                width: innerWidth, height: innerHeight,
                aspect: v.videoWidth / v.videoHeight};""")


def current(driver) -> tuple[str, str]:
    return (driver.find_element(By.ID, "video-left").get_attribute("data-stimulus"),
            driver.find_element(By.ID, "video-right").get_attribute("data-stimulus"))


def close_reference(driver) -> None:
    wait(driver, lambda d: shown(d, "close-original"))
    driver.find_element(By.ID, "close-original").click()
    wait(driver, lambda d: not shown(d, "original"))


def sign_up(driver, url: str) -> None:
    driver.get(url)
    wait(driver, lambda d: shown(d, "consent"))
    driver.find_element(By.ID, "consent").click()
    driver.find_element(By.ID, "start").click()


def read_csv(text: str) -> list[dict[str, str]]:
    return list(csv.DictReader(io.StringIO(text)))


def export(server: LiveServer, name: str) -> list[dict[str, str]]:
    import urllib.request

    parts = urlsplit(server.admin)
    with urllib.request.urlopen(f"{server.url}admin/{name}?{parts.query}") as response:
        return read_csv(response.read().decode())


def save(driver, name: str, width: int = 960) -> None:
    """A documentation screenshot, scaled to ``width`` (the page is 1920 wide)."""
    painted(driver)
    if SCREENSHOTS:
        from PIL import Image

        image = Image.open(io.BytesIO(driver.get_screenshot_as_png())).convert("RGB")
        if image.width > width:
            image = image.resize((width, round(image.height * width / image.width)),
                                 Image.Resampling.LANCZOS)
        image.save(Path(SCREENSHOTS) / name, optimize=True)


def test_an_observer_takes_a_whole_set_in_the_browser(served, browser, tmp_path: Path):
    server, db = served
    driver = browser
    driver.get(server.url)
    wait(driver, lambda d: shown(d, "consent"))
    assert driver.find_element(By.ID, "title").text == "Which is closer to the original?"
    start = driver.find_element(By.ID, "start")
    assert not start.is_enabled()
    driver.find_element(By.ID, "consent").click()
    assert start.is_enabled()
    driver.find_element(By.ID, "age").send_keys("31")
    driver.find_element(By.CSS_SELECTOR, "#vision option[value='normal']").click()
    start.click()

    # The reference opens by itself first, and plays.
    wait(driver, lambda d: shown(d, "close-original"))
    assert_plays(driver, "video-original")
    close_reference(driver)

    # Trial 1: both clips play, side by side, at their aspect, within the screen.
    wait(driver, lambda d: all(current(d)))
    assert_plays(driver, "video-left")
    assert_plays(driver, "video-right")
    box = layout(driver)
    assert box["left"][1] <= box["right"][0]                  # left of each other
    assert abs(box["left"][2] - box["right"][2]) < 2          # on one line
    assert box["left"][3] <= box["height"] and box["next"] <= box["height"]
    assert abs(box["left"][4] / box["left"][5] - box["aspect"]) < 0.02
    first_pair = current(driver)
    assert set(first_pair) == {"Q2", "J2"}         # guo2016 starts with the poorest ones
    assert not enabled(driver, "next")

    # The clips of the next trial are fetched ahead, whichever is chosen now.
    with sqlite3.connect(db) as conn:
        assert conn.execute("SELECT COUNT(*) FROM observers").fetchone()[0] == 1
    wait(driver, lambda d: d.execute_script(
        "return performance.getEntriesByType('resource').filter(e => "
        "e.initiatorType === 'fetch' && e.name.includes('/clips/')).length") >= 2)

    # See original again, replay the left clip once, then choose with the mouse once both
    # clips have played to the end (watch = "full" by default).
    driver.find_element(By.ID, "see-original").click()
    close_reference(driver)
    driver.find_element(By.ID, "replay-left").click()
    winner = min(first_pair, key=LATENT.index)
    side = "left" if first_pair[0] == winner else "right"
    wait(driver, lambda d: enabled(d, f"choose-{side}"))
    driver.find_element(By.ID, f"choose-{side}").click()
    assert enabled(driver, "next")
    assert driver.find_element(By.ID, f"choose-{side}").get_attribute("aria-pressed") == "true"
    painted(driver)
    screenshot = tmp_path / "trial.png"
    driver.save_screenshot(str(screenshot))
    assert screenshot.stat().st_size > 20_000
    save(driver, "experiment-trial.png")
    driver.find_element(By.ID, "next").click()

    # A reload resumes at the same trial.
    wait(driver, lambda d: current(d) != first_pair and all(current(d)))
    second_pair = current(driver)
    driver.refresh()
    close_reference(driver)                              # the reference comes first
    wait(driver, lambda d: all(current(d)))
    assert current(driver) == second_pair

    # The rest by keyboard only: arrows choose, Enter goes on. On a laptop screen.
    viewport(driver, 1366, 768)
    body = driver.find_element(By.TAG_NAME, "body")
    answered = 1
    while not shown(driver, "done"):
        pair = current(driver)
        assert_plays(driver, "video-right")
        box = layout(driver)
        assert box["left"][1] <= box["right"][0] and box["next"] <= box["height"]
        wait(driver, lambda d: enabled(d, "choose-left"))
        key = Keys.ARROW_LEFT if min(pair, key=LATENT.index) == pair[0] else Keys.ARROW_RIGHT
        body.send_keys(key)
        body.send_keys(Keys.ENTER)
        answered += 1
        wait(driver, lambda d, pair=pair: shown(d, "done") or (
            current(d) != pair and all(current(d))))
        if not shown(driver, "done"):
            progress = driver.find_element(By.ID, "progress")
            assert int(progress.get_attribute("value")) == answered
    code = driver.find_element(By.ID, "done-code").text
    assert len(code) == 10
    assert not shown(driver, "done-redirect")         # no completion_url: no redirect
    driver.refresh()                                  # the end page survives a reload
    wait(driver, lambda d: shown(d, "done"))
    assert driver.find_element(By.ID, "done-code").text == code
    driver.find_element(By.ID, "new-observer").click()   # the next participant, same browser
    wait(driver, lambda d: shown(d, "consent"))
    assert not driver.find_element(By.ID, "consent").is_selected()
    assert not enabled(driver, "start")

    with sqlite3.connect(db) as conn:
        ranking = [r[0] for r in conn.execute(
            "SELECT stimulus FROM rankings WHERE observer = 1 ORDER BY rank")]
        judgments = conn.execute("SELECT trial, response_ms, replays_left, replays_right, "
                                 "replays_reference FROM judgments WHERE observer = 1 "
                                 "ORDER BY trial").fetchall()
        stored = conn.execute("SELECT code, age, vision FROM observers").fetchone()
    assert ranking == LATENT
    assert len(judgments) == answered
    assert judgments[0][2:] == (1, 0, 1)      # one replay of the left clip, one See original
    assert all(r[1] > 0 for r in judgments)
    assert stored == (code, 31, "normal")

    # The display record, in the exports: the window at sign-up, and per trial the clips'
    # displayed size (at most their 320x180 or 960x540 pixels), the play times (both clips
    # seen to the end: at least the clip's length less one frame of 1/8 s).
    clip = load_experiment(server.experiment).sets[0].reference_clip
    (observer,) = [o for o in export(server, "observers.csv") if o["observer"] == "1"]
    assert (observer["screen_w"], observer["viewport_w"], observer["viewport_h"]) == \
        ("1920", "1920", "1080")
    assert float(observer["dpr"]) == 1 and "Chrome" in observer["user_agent"]
    rows = [j for j in export(server, "judgments.csv") if j["observer"] == "1"]
    assert [j["kind"] for j in rows] == ["main"] * answered
    for j in rows:
        assert 0 < int(j["displayed_w"]) <= clip.width
        assert int(j["displayed_device_w"]) == int(j["displayed_w"])     # dpr 1
        assert abs(int(j["displayed_w"]) / int(j["displayed_h"]) - 16 / 9) < 0.02
        assert j["downscaled"] == str(int(int(j["displayed_device_w"]) < clip.width))
        for side in ("left", "right"):
            assert int(j[f"play_ms_{side}"]) >= (clip.duration - 1 / clip.fps) * 1000 - 1
        assert (j["fullscreen"], j["focus_losses"], j["break_ms"]) == ("0", "0", "")


def test_watch_practice_catch_break_parameters_and_redirect(protocol, browser, platform):
    server, db, experiment_path = protocol
    driver = browser
    driver.get(f"{server.url}?PROLIFIC_PID=5f3e9a1b2c4d&STUDY_ID=study-7&SESSION_ID=s42"
               f"&OTHER=not-captured")
    wait(driver, lambda d: shown(d, "consent"))
    # Every state of the choice buttons while the clips play is logged with the clips'
    # play times, by listeners added after the page's own (which update the buttons).
    driver.execute_script("""
        window.samples = [];
        const played = (v) => { let t = 0; for (let i = 0; i < v.played.length; i++)
            t += v.played.end(i) - v.played.start(i); return Math.floor(t * 1000); };
        const l = document.getElementById('video-left');
        const r = document.getElementById('video-right');
        const log = () => window.samples.push({
            disabled: document.getElementById('choose-left').disabled &&
                      document.getElementById('choose-right').disabled,
            enabled: !document.getElementById('choose-left').disabled &&
                     !document.getElementById('choose-right').disabled,
            note: !document.getElementById('watch-note').hidden,
            left: played(l), right: played(r)});
        for (const v of [l, r]) for (const t of ['playing', 'timeupdate', 'ended'])
            v.addEventListener(t, log);""")
    driver.find_element(By.ID, "consent").click()
    driver.find_element(By.ID, "start").click()
    wait(driver, lambda d: shown(d, "close-original"))
    # Start asked for full screen (headless Chromium grants it).
    entered = driver.execute_script("return document.fullscreenElement !== null")
    close_reference(driver)

    # Practice: the reference against the strongest distortion, feedback after the choice.
    fullscreen = "return document.fullscreenElement !== null"
    wait(driver, lambda d: all(current(d)) and shown(d, "practice-note"))
    in_fullscreen = [driver.execute_script(fullscreen)]   # per trial: all along or not
    pair = current(driver)
    assert "reference" in pair and {"Q2", "J2"} & set(pair)
    reference_side = "left" if pair[0] == "reference" else "right"
    wait(driver, lambda d: enabled(d, "choose-left") and enabled(d, "choose-right"))
    assert not shown(driver, "watch-note")
    samples = driver.execute_script("return window.samples.splice(0)")
    driver.find_element(By.ID, f"choose-{reference_side}").click()
    in_fullscreen[-1] &= driver.execute_script(fullscreen)
    driver.find_element(By.ID, "next").click()
    wait(driver, lambda d: shown(d, "feedback"))
    assert driver.find_element(By.ID, "feedback-text").text.startswith("Right")
    assert "reference-side" in driver.find_element(By.ID, f"side-{reference_side}") \
        .get_attribute("class")
    assert not enabled(driver, "choose-left") and not shown(driver, "next")
    save(driver, "experiment-practice.png")
    driver.find_element(By.ID, "continue").click()

    # The set, with its catch trial somewhere and a break after two trials.
    latent = ["reference", *LATENT]
    seen_catch = breaks = trials = 0
    away: tuple[str, str] | None = None
    while True:
        wait(driver, lambda d: shown(d, "done") or shown(d, "break") or (
            shown(d, "trial") and not shown(d, "feedback") and all(current(d))))
        if shown(driver, "done"):
            break
        if shown(driver, "break"):
            breaks += 1
            driver.find_element(By.ID, "break-continue").click()
            continue
        assert not shown(driver, "practice-note")
        in_fullscreen.append(driver.execute_script(fullscreen))
        pair = current(driver)
        if "reference" in pair:
            seen_catch += 1
        elif not away:
            # The observer looks at another tab during this trial, then comes back.
            away = pair
            page = driver.current_window_handle
            driver.switch_to.new_window("tab")
            driver.close()
            driver.switch_to.window(page)
        better = min(pair, key=latent.index)
        side = "left" if pair[0] == better else "right"
        wait(driver, lambda d, side=side: enabled(d, f"choose-{side}"))
        samples += driver.execute_script("return window.samples.splice(0)")
        driver.find_element(By.ID, f"choose-{side}").click()
        in_fullscreen[-1] &= driver.execute_script(fullscreen)
        if "reference" in pair:
            save(driver, "experiment-catch.png")
        driver.find_element(By.ID, "next").click()
        trials += 1
        wait(driver, lambda d, pair=pair: shown(d, "done") or shown(d, "break") or
             current(d) != pair)
    assert seen_catch == 1 and breaks == 1

    # The code stays shown, then the platform's completion page with the code.
    code = driver.find_element(By.ID, "done-code").text
    assert shown(driver, "done-redirect")
    wait(driver, lambda d: d.current_url.startswith(platform))
    assert parse_qs(urlsplit(driver.current_url).query) == {"cc": [code]}

    # The choice buttons were never enabled before both clips had played 0.5 s, and were
    # seen disabled while they had not.
    assert samples, "no playback events were logged"
    for sample in samples:
        if sample["enabled"]:
            assert sample["left"] >= 500 and sample["right"] >= 500, sample
    assert any(s["disabled"] and s["note"] and min(s["left"], s["right"]) < 500
               for s in samples)

    # Stored with their kinds; the ranking is the observer's main answers' alone: the same
    # seed without practice and catch trials shows the same pairs and ends the same.
    with sqlite3.connect(db) as conn:
        observer, seed, params = conn.execute(
            "SELECT id, seed, params FROM observers").fetchone()
        rows = conn.execute("SELECT kind, left, right, winner, catch_correct, break_ms "
                            "FROM judgments WHERE observer = ? ORDER BY trial",
                            (observer,)).fetchall()
        ranking = [r[0] for r in conn.execute(
            "SELECT stimulus FROM rankings WHERE observer = ? ORDER BY rank", (observer,))]
    kinds = [r[0] for r in rows]
    assert kinds[0] == "practice" and kinds.count("practice") == 1
    assert kinds.count("catch") == 1 and len(kinds) == 1 + trials
    (catch,) = [r for r in rows if r[0] == "catch"]
    assert catch[3] == "reference" and catch[4] == 1
    assert [r[5] is not None for r in rows] == [i == 3 for i in range(len(rows))]
    assert ranking == LATENT
    exp_set = load_experiment(experiment_path).sets[0]
    alone = make_sorter(exp_set.sort, exp_set.sorter_stimuli(), set_seed(seed, exp_set.name))
    pairs = []
    while (pair := alone.next_pair()) is not None:
        pairs.append(pair)
        alone.record(min(pair, key=LATENT.index))
    assert [(r[1], r[2]) for r in rows if r[0] == "main"] == pairs
    assert alone.ranking() == ranking

    # The exports: kinds, the captured parameters, the display record.
    judgments = [j for j in export(server, "judgments.csv") if j["observer"] == str(observer)]
    assert [j["kind"] for j in judgments] == kinds
    assert [j["catch_correct"] for j in judgments] == \
        ["1" if k == "catch" else "" for k in kinds]
    for j in judgments:
        assert int(j["play_ms_left"]) >= 500 and int(j["play_ms_right"]) >= 500
        assert int(j["displayed_w"]) > 0
    assert entered and in_fullscreen[0]
    assert [j["fullscreen"] for j in judgments] == [str(int(f)) for f in in_fullscreen]
    assert [j["focus_losses"] for j in judgments] == \
        ["1" if (j["left"], j["right"]) == away else "0" for j in judgments]
    observers = export(server, "observers.csv")
    (row,) = [o for o in observers if o["observer"] == str(observer)]
    assert (row["PROLIFIC_PID"], row["STUDY_ID"], row["SESSION_ID"]) == \
        ("5f3e9a1b2c4d", "study-7", "s42")
    assert "OTHER" not in row and "OTHER" not in (params or "")


def test_small_windows_are_refused_until_large_enough(served, browser):
    server, _ = served
    driver = browser
    experiment = load_experiment(server.experiment)
    clip = experiment.sets[0].reference_clip
    needed = experiment.min_viewport
    if not SCREENSHOTS:   # (which set min_viewport for their 960x540 clips)
        # The default: both clips at their size, beside each other, with the controls.
        assert needed == (2 * clip.width + 80, clip.height + 240)
    viewport(driver, 400, 700)
    driver.get(server.url)
    wait(driver, lambda d: shown(d, "small-screen"))
    assert not shown(driver, "consent")
    assert driver.find_element(By.ID, "small-screen-needed").text == \
        f"{needed[0]} × {needed[1]}"
    assert driver.find_element(By.ID, "small-screen-current").text == "400 × 700"
    save(driver, "experiment-small-screen.png")
    viewport(driver, 1366, 768)
    wait(driver, lambda d: shown(d, "consent") and not shown(d, "small-screen"))

    # In the middle of a trial too: refused while small (the clips pause), then it goes on.
    driver.find_element(By.ID, "consent").click()
    driver.find_element(By.ID, "start").click()
    close_reference(driver)
    wait(driver, lambda d: all(current(d)))
    pair = current(driver)
    viewport(driver, needed[0] - 1, needed[1])
    wait(driver, lambda d: shown(d, "small-screen") and not shown(d, "trial"))
    assert driver.execute_script("return document.getElementById('video-left').paused")
    viewport(driver, *needed)
    wait(driver, lambda d: shown(d, "trial") and not shown(d, "small-screen"))
    assert current(driver) == pair
    if SCREENSHOTS:
        return
    # Exactly the default min_viewport: both clips at their own size, every control in.
    sizes = driver.execute_script("""
        const out = {};
        for (const id of ['video-left', 'video-right']) {
          const v = document.getElementById(id);
          out[id] = [v.clientWidth, v.clientHeight, v.videoWidth, v.videoHeight];
        }
        out.bottom = Math.max(...[...document.querySelectorAll('#trial button, #progress')]
          .filter(e => e.offsetParent !== null).map(e => e.getBoundingClientRect().bottom));
        out.right = Math.max(...[...document.querySelectorAll('#trial button, video')]
          .filter(e => e.offsetParent !== null).map(e => e.getBoundingClientRect().right));
        return out;""")
    for v in ("video-left", "video-right"):
        assert sizes[v][:2] == sizes[v][2:] == [clip.width, clip.height], sizes
    assert sizes["bottom"] <= needed[1] and sizes["right"] <= needed[0], sizes


WIDTHS = (320, 400, 480, 640, 800, 1024, 1366, 1920)


def test_no_controls_overlap_at_any_width(anywidth, browser):
    driver = browser
    sign_up(driver, anywidth.url)
    close_reference(driver)
    wait(driver, lambda d: all(current(d)))
    for width in WIDTHS:
        viewport(driver, width, 700)
        wait(driver, lambda d, width=width: d.execute_script("return innerWidth") == width)
        painted(driver)
        boxes = driver.execute_script("""
            return [...document.querySelectorAll(
                '#trial button, #trial video, #trial progress, #trial .task')]
              .filter(e => e.offsetParent !== null)
              .map(e => { const r = e.getBoundingClientRect();
                          return [e.id || e.className, r.left, r.top, r.right, r.bottom]; });
            """)
        assert len(boxes) >= 8, boxes
        for name, left, top, right, _ in boxes:
            # Within the window's width (a page taller than the window may scroll).
            assert left >= -0.5 and right <= width + 0.5 and top >= 0, (width, name, left,
                                                                         right)
        for i, a in enumerate(boxes):
            for b in boxes[i + 1:]:
                overlap_w = min(a[3], b[3]) - max(a[1], b[1])
                overlap_h = min(a[4], b[4]) - max(a[2], b[2])
                assert overlap_w <= 0.5 or overlap_h <= 0.5, (width, a, b)
