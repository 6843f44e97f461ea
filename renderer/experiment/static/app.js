// The observer's page: consent, the reference, then one paired comparison per trial.
// Plain JavaScript, no build step. The server decides every pair; this page only shows
// them, measures the response and how the trial was displayed, and sends the answer
// (see docs/experiment.md).
"use strict";

(() => {
  const $ = (id) => document.getElementById(id);
  const TOKEN_KEY = "mesh-turntable-observer:" + location.pathname;
  const SECTIONS = ["loading", "welcome", "break", "trial", "done", "error"];
  const SIDES = ["left", "right"];
  const REDIRECT_AFTER_MS = 3000;   // the completion code stays readable before leaving
  const ATTENTION_BACK_MS = 300;    // focused and visible this long ends a focus loss

  let about = null;            // GET api/experiment
  let token = localStorage.getItem(TOKEN_KEY);
  let trial = null;            // the current trial as the server sent it
  let choice = null;           // "left" | "right" | null
  let replays = { left: 0, right: 0, reference: 0 };
  let shownAt = 0;             // when the trial appeared
  let startedAt = null;        // when both clips started playing
  let pairReady = false;
  let pairStarted = false;
  let resumeAfterOverlay = [];
  let resumeAfterSmall = [];
  let currentSet = null;
  let sending = false;
  let pendingAnswer = null;    // resent by "Try again" after a network failure
  let afterFeedback = null;    // the server's next trial, shown once feedback is read
  let breakMs = null;          // time on the pause page before this trial
  let breakStartedAt = null;
  let breakTakenFor = null;    // the trial number the last break preceded
  let record = null;           // how the current trial is displayed (see newRecord)
  const clips = new Map();     // url -> { objectUrl: string | null } (preloaded clips)

  class HttpError extends Error {
    constructor(status, message) { super(message); this.status = status; }
  }

  async function api(method, path, body) {
    const options = { method, headers: {}, cache: "no-store" };
    if (body !== undefined) {
      options.headers["Content-Type"] = "application/json";
      options.body = JSON.stringify(body);
    }
    const response = await fetch(path, options);
    let data = null;
    try { data = await response.json(); } catch (_) { data = null; }
    if (!response.ok) {
      throw new HttpError(response.status, (data && data.error) || response.statusText);
    }
    return data;
  }

  function show(section) {
    for (const id of SECTIONS) $(id).hidden = id !== section;
  }

  function fail(error) {
    $("error-text").textContent = error instanceof HttpError
      ? `The server answered: ${error.message}.`
      : error instanceof TypeError ? "The server cannot be reached." : `Sorry: ${error.message}.`;
    closeOriginal(false);
    show("error");
  }

  // --- the window: refused while smaller than min_viewport ---

  function tooSmall() {
    if (!about) return false;
    const [w, h] = about.min_viewport;
    return innerWidth < w || innerHeight < h;
  }

  function checkViewport() {
    const small = tooSmall();
    const was = document.body.classList.contains("too-small");
    if (about) {
      $("small-screen-needed").textContent = `${about.min_viewport[0]}\u00a0×\u00a0${about.min_viewport[1]}`;
      $("small-screen-current").textContent = `${innerWidth}\u00a0×\u00a0${innerHeight}`;
    }
    if (small === was) return;
    document.body.classList.toggle("too-small", small);
    $("small-screen").hidden = !small;
    const videos = [...SIDES.map((s) => $("video-" + s)), $("video-original")];
    if (small) {
      resumeAfterSmall = videos.filter((v) => !v.paused && !v.ended);
      for (const v of resumeAfterSmall) v.pause();
    } else {
      for (const v of resumeAfterSmall) v.play().catch(() => {});
      resumeAfterSmall = [];
      startPair();
    }
  }

  // --- the display record of a trial ---

  function attending() {
    return document.visibilityState === "visible" && document.hasFocus();
  }

  function newRecord() {
    return { css: null, device: null, fullscreen: document.fullscreenElement !== null,
             focusLosses: 0, attending: attending() };
  }

  function displayedSize(video) {
    // The picture inside the element (object-fit: contain), in CSS pixels.
    if (!video.videoWidth || !video.clientWidth) return null;
    const scale = Math.min(video.clientWidth / video.videoWidth,
                           video.clientHeight / video.videoHeight);
    return [video.videoWidth * scale, video.videoHeight * scale];
  }

  function measure() {
    // The smallest size either clip has been shown at during the trial.
    if (!record || !trial || $("trial").hidden || tooSmall()) return;
    for (const side of SIDES) {
      const size = displayedSize($("video-" + side));
      if (!size) continue;
      const device = size.map((v) => v * devicePixelRatio);
      if (!record.css || size[0] < record.css[0]) { record.css = size; record.device = device; }
    }
  }

  function attentionChanged() {
    if (!record) return;
    const now = attending();
    if (record.attending && !now) {
      record.focusLosses += 1;
      record.attending = false;
    } else if (!record.attending && now) {
      // Back only if it stays so: the blur, focus and visibility events of one switch to
      // another tab or window come in any order, with brief returns in between.
      const current = record;
      clearTimeout(current.regain);
      current.regain = setTimeout(() => {
        if (record === current && attending()) current.attending = true;
      }, ATTENTION_BACK_MS);
    }
  }

  function displayRecord() {
    measure();
    if (!record || !record.css) return undefined;
    return {
      displayed_w: Math.round(record.css[0]), displayed_h: Math.round(record.css[1]),
      displayed_device_w: Math.round(record.device[0]),
      displayed_device_h: Math.round(record.device[1]),
      fullscreen: record.fullscreen && document.fullscreenElement !== null,
      focus_losses: record.focusLosses,
    };
  }

  function askFullscreen() {
    const root = document.documentElement;
    if (document.fullscreenElement || !root.requestFullscreen) return;
    root.requestFullscreen().catch(() => {});
  }

  function showFullscreenButton() {
    $("fullscreen").hidden = !(about && about.fullscreen) || document.fullscreenElement !== null;
  }

  // --- clips: preloaded one trial ahead into memory, played from there ---

  function preload(url) {
    if (clips.has(url)) return;
    const entry = { objectUrl: null };
    clips.set(url, entry);
    fetch(url).then((r) => (r.ok ? r.blob() : null)).then((blob) => {
      if (blob && clips.get(url) === entry) entry.objectUrl = URL.createObjectURL(blob);
    }).catch(() => {});
  }

  function source(url) {
    const entry = clips.get(url);
    return entry && entry.objectUrl ? entry.objectUrl : url;
  }

  function keepOnly(urls) {
    for (const [url, entry] of clips) {
      if (!urls.has(url)) {
        clips.delete(url);
        if (entry.objectUrl) URL.revokeObjectURL(entry.objectUrl);
      }
    }
  }

  function load(video, url) {
    video.pause();
    video.src = source(url);
    video.load();
  }

  function ready(video) {
    if (video.readyState >= 3) return Promise.resolve();
    return new Promise((resolve) => {
      const done = () => { video.removeEventListener("canplay", done); resolve(); };
      video.addEventListener("canplay", done);
    });
  }

  function fitNative(video) {
    // Never enlarge a clip beyond its own pixels: scaling up would blur the stimulus.
    const apply = () => { if (video.videoWidth) video.style.maxWidth = video.videoWidth + "px"; };
    video.addEventListener("loadedmetadata", apply, { once: true });
  }

  function play(video) {
    video.currentTime = 0;
    const promise = video.play();
    if (promise) promise.catch(() => {});
  }

  function playedMs(video) {
    // The media time seen: the union of the ranges played (a replay adds nothing new).
    let total = 0;
    for (let i = 0; i < video.played.length; i += 1) {
      total += video.played.end(i) - video.played.start(i);
    }
    return Math.floor(total * 1000);
  }

  // --- watch before choosing ---

  function watched() {
    if (!trial) return false;
    return SIDES.every((side) => playedMs($("video-" + side)) >= trial.watch_ms[side]);
  }

  function updateLock() {
    const locked = !trial || !watched();
    for (const side of SIDES) $("choose-" + side).disabled = locked || afterFeedback !== null;
    $("watch-note").hidden = !locked || !trial;
  }

  // --- the reference overlay ---

  function originalOpen() { return !$("original").hidden; }

  function openOriginal(counted) {
    if (!trial) return;
    if (counted) replays.reference += 1;
    resumeAfterOverlay = [];
    for (const side of SIDES) {
      const video = $("video-" + side);
      if (!video.paused && !video.ended) { resumeAfterOverlay.push(video); video.pause(); }
    }
    const reference = $("video-original");
    if (reference.dataset.url !== trial.reference) {
      reference.dataset.url = trial.reference;
      fitNative(reference);
      load(reference, trial.reference);
    }
    $("original").hidden = false;
    ready(reference).then(() => { if (originalOpen() && !tooSmall()) play(reference); });
    $("close-original").focus();
  }

  function closeOriginal(resume = true) {
    if (!originalOpen()) return;
    $("original").hidden = true;
    $("video-original").pause();
    if (!resume) return;
    for (const video of resumeAfterOverlay) video.play().catch(() => {});
    resumeAfterOverlay = [];
    startPair();
  }

  // --- trials ---

  function setChoice(side) {
    if (side !== null && (!watched() || afterFeedback !== null)) return;
    choice = side;
    for (const s of SIDES) {
      $("choose-" + s).setAttribute("aria-pressed", String(s === side));
      $("side-" + s).classList.toggle("chosen", s === side);
    }
    $("next").disabled = side === null || sending;
  }

  function startPair() {
    if (!pairReady || pairStarted || originalOpen() || tooSmall()) return;
    pairStarted = true;
    for (const side of SIDES) play($("video-" + side));
    startedAt = performance.now();
    measure();
  }

  function showBreak(next) {
    breakTakenFor = next.trial;
    breakStartedAt = performance.now();
    trial = null;
    for (const side of SIDES) $("video-" + side).pause();
    show("break");
    $("break-continue").focus();
    $("break-continue").onclick = () => {
      breakMs = Math.round(performance.now() - breakStartedAt);
      showTrial(next);
    };
  }

  function showTrial(next) {
    if (next.break && breakTakenFor !== next.trial) { showBreak(next); return; }
    if (!next.break) breakMs = null;
    const newSet = next.set !== currentSet;
    trial = next;
    currentSet = next.set;
    replays = { left: 0, right: 0, reference: 0 };
    pairReady = false;
    pairStarted = false;
    startedAt = null;
    afterFeedback = null;
    $("feedback").hidden = true;
    $("actions").hidden = false;
    for (const side of SIDES) $("side-" + side).classList.remove("reference-side", "wrong");
    $("practice-note").hidden = next.kind !== "practice";
    setChoice(null);
    updateLock();
    const progress = $("progress");
    progress.max = Math.max(next.progress.estimated_total, 1);
    progress.value = next.progress.answered;
    $("progress-text").textContent =
      `${next.progress.answered} of about ${next.progress.estimated_total}`;
    const videos = SIDES.map((side) => $("video-" + side));
    SIDES.forEach((side, i) => {
      videos[i].dataset.stimulus = next[side].id;
      fitNative(videos[i]);
      load(videos[i], next[side].url);
    });
    const wanted = new Set([next.reference, next.left.url, next.right.url, ...(next.preload || [])]);
    keepOnly(wanted);
    preload(next.reference);
    for (const url of next.preload || []) preload(url);
    show("trial");
    showFullscreenButton();
    record = newRecord();
    shownAt = performance.now();
    const shown = trial;
    Promise.all(videos.map(ready)).then(() => {
      if (trial !== shown) return;
      pairReady = true;
      startPair();
    });
    // The reference comes first: when the experiment starts and whenever a new set does.
    if (newSet) openOriginal(false);
  }

  function showFeedback(feedback, next) {
    // Practice: the reference's side is framed, the observer's choice judged, then Continue.
    afterFeedback = next;
    updateLock();
    $("next").disabled = true;
    $("side-" + feedback.reference).classList.add("reference-side");
    if (!feedback.correct && choice) $("side-" + choice).classList.add("wrong");
    $("feedback-text").textContent = feedback.correct
      ? `Right: the ${feedback.reference} video was the reference itself, the most similar there can be.`
      : `Not this time: the ${feedback.reference} video was the reference itself; the other one was strongly distorted.`;
    $("actions").hidden = true;
    $("feedback").hidden = false;
    $("continue").focus();
  }

  function continueAfterFeedback() {
    if (afterFeedback === null) return;
    const next = afterFeedback;
    afterFeedback = null;
    handle(next);
  }

  function handle(data) {
    pendingAnswer = null;
    if (data.feedback && trial) {
      const { feedback, ...next } = data;
      showFeedback(feedback, next);
      return;
    }
    if (data.done) {
      trial = null;
      closeOriginal(false);
      for (const side of SIDES) $("video-" + side).pause();
      keepOnly(new Set());
      $("done-code").textContent = data.code;
      show("done");
      if (data.redirect) {
        $("done-link").href = data.redirect;
        $("done-redirect").hidden = false;
        setTimeout(() => location.assign(data.redirect), REDIRECT_AFTER_MS);
      }
      return;
    }
    showTrial(data);
  }

  async function send(answer) {
    sending = true;
    $("next").disabled = true;
    try {
      handle(await api("POST", "api/answer", answer));
    } catch (error) {
      if (error instanceof HttpError && error.status === 409) {
        // Answered elsewhere (another tab): continue from the server's current trial.
        await refresh();
      } else if (error instanceof HttpError && error.status === 403) {
        forget();
      } else {
        pendingAnswer = answer;
        fail(error);
      }
    } finally {
      sending = false;
      $("next").disabled = choice === null || afterFeedback !== null;
    }
  }

  function next() {
    if (!trial || choice === null || sending || originalOpen() || afterFeedback !== null) return;
    const since = startedAt === null ? shownAt : startedAt;
    const answer = {
      token, trial: trial.trial, choice,
      response_ms: Math.max(0, Math.round(performance.now() - since)),
      replays: { ...replays },
      play_ms: { left: playedMs($("video-left")), right: playedMs($("video-right")) },
    };
    const display = displayRecord();
    if (display) answer.display = display;
    if (trial.break && breakMs !== null) answer.break_ms = breakMs;
    send(answer);
  }

  function replay(side) {
    if (!trial) return;
    replays[side] += 1;
    play($("video-" + side));
  }

  async function refresh() {
    try {
      handle(await api("GET", "api/trial?token=" + encodeURIComponent(token)));
    } catch (error) {
      if (error instanceof HttpError && error.status === 403) forget();
      else fail(error);
    }
  }

  function forget() {
    // The server does not know this observer (a new database): start again.
    localStorage.removeItem(TOKEN_KEY);
    token = null;
    trial = null;
    show("welcome");
  }

  function signUpDisplay() {
    return {
      screen_w: screen.width, screen_h: screen.height, dpr: devicePixelRatio,
      viewport_w: innerWidth, viewport_h: innerHeight, user_agent: navigator.userAgent,
    };
  }

  function capturedParams() {
    const query = new URLSearchParams(location.search);
    const params = {};
    for (const name of about.capture_params) {
      if (query.has(name)) params[name] = query.get(name);
    }
    return params;
  }

  async function start(event) {
    event.preventDefault();
    if (!$("consent").checked) return;
    // Full screen needs a user gesture: this click is the first one.
    if (about.fullscreen) askFullscreen();
    $("start").disabled = true;
    const body = { consent: true, display: signUpDisplay() };
    const age = parseInt($("age").value, 10);
    if (Number.isInteger(age)) body.age = age;
    if ($("vision").value) body.vision = $("vision").value;
    const params = capturedParams();
    if (Object.keys(params).length) body.params = params;
    try {
      const created = await api("POST", "api/observers", body);
      token = created.token;
      localStorage.setItem(TOKEN_KEY, token);
      await refresh();
    } catch (error) {
      $("start").disabled = false;
      fail(error);
    }
  }

  // --- wiring ---

  function wire() {
    $("consent").addEventListener("change", () => { $("start").disabled = !$("consent").checked; });
    $("consent-form").addEventListener("submit", start);
    for (const side of SIDES) {
      $("choose-" + side).addEventListener("click", () => setChoice(side));
      $("replay-" + side).addEventListener("click", () => replay(side));
      const video = $("video-" + side);
      for (const type of ["timeupdate", "ended", "seeked"]) video.addEventListener(type, updateLock);
      video.addEventListener("playing", measure);
    }
    $("next").addEventListener("click", next);
    $("continue").addEventListener("click", continueAfterFeedback);
    $("see-original").addEventListener("click", () => openOriginal(true));
    $("close-original").addEventListener("click", () => closeOriginal());
    $("replay-original").addEventListener("click", () => {
      replays.reference += 1;
      play($("video-original"));
    });
    $("fullscreen").addEventListener("click", askFullscreen);
    document.addEventListener("fullscreenchange", () => {
      if (record && document.fullscreenElement === null) record.fullscreen = false;
      showFullscreenButton();
    });
    window.addEventListener("resize", () => { checkViewport(); measure(); });
    window.addEventListener("blur", attentionChanged);
    window.addEventListener("focus", attentionChanged);
    document.addEventListener("visibilitychange", attentionChanged);
    $("new-observer").addEventListener("click", () => {
      // One lab computer, one participant after another: forget the finished one.
      forget();
      $("consent").checked = false;
      $("start").disabled = true;
      $("age").value = "";
      $("vision").value = "";
    });
    for (const side of SIDES) {
      $("video-" + side).addEventListener("error", () => {
        if (trial) fail(new Error("a clip could not be played"));
      });
    }
    $("retry").addEventListener("click", () => {
      if (pendingAnswer) send(pendingAnswer); else if (token) refresh(); else show("welcome");
    });
    document.addEventListener("keydown", (event) => {
      if (tooSmall()) return;
      if (originalOpen()) {
        if (event.key === "Escape") { event.preventDefault(); closeOriginal(); }
        return;
      }
      if (event.altKey || event.ctrlKey || event.metaKey) return;
      if (!$("break").hidden && event.key === "Enter") {
        event.preventDefault();
        $("break-continue").click();
        return;
      }
      if ($("trial").hidden) return;
      if (afterFeedback !== null) {
        if (event.key === "Enter") { event.preventDefault(); continueAfterFeedback(); }
        return;
      }
      if (event.key === "ArrowLeft") { event.preventDefault(); setChoice("left"); }
      else if (event.key === "ArrowRight") { event.preventDefault(); setChoice("right"); }
      else if (event.key === "Enter") { event.preventDefault(); next(); }
    });
  }

  async function boot() {
    wire();
    $("start").disabled = !$("consent").checked;   // a reload may keep the box ticked
    try {
      about = await api("GET", "api/experiment");
      document.title = about.title;
      $("title").textContent = about.title;
      // Rendered by the server from the experiment file's Markdown, raw HTML escaped.
      $("instructions").innerHTML = about.instructions_html;
      $("watch-note").textContent = about.watch === "full"
        ? "Watch both videos to the end to choose."
        : `Watch both videos for ${about.watch} s to choose.`;
    } catch (error) {
      fail(error);
      return;
    }
    checkViewport();
    if (token) await refresh(); else show("welcome");
  }

  boot();
})();
