/* manipred human study page: training demonstrations, timed test trials, optional feedback, responses JSON.
 *
 * Data: window.HS_STUDY (study.js, the same content as study.json). Clips are <script> files in segments/ and
 * training/ calling HS_SEGMENT(id, {fps, frames: [JPEG data-URIs], ...}) / HS_DEMO(...): script tags load from
 * file:// as well as over http, where fetch()/XHR of local files would be blocked. Frames are drawn on a canvas
 * at the study's fixed fps.
 *
 * Protocol per trial: fixation cross (500 ms), the segment plays once (with settings.replay a "Play again"
 * button appears after it ended; replays are counted), the answer buttons (the object's actions, keys 1..n)
 * are enabled when the video has ended and the response time is measured from that moment to the click
 * (performance.now()). In feedback mode the correct action is shown after each answer until "Next".
 *
 * Test hook: ?autotest=1[&pid=P01][&answer=cycle|correct|first|none][&max_trials=N][&delay=MS] runs the page unattended: it
 * clicks through training and answers trials (each click DELAY ms, default 30, after the button is ready) (cycle: the i-th trial answers action i mod n), then writes the
 * responses JSON into <pre id="hs-responses"> (any error goes to <pre id="hs-error">). answer=none stops at the
 * first trial's answer buttons (for screenshots).
 */
(function () {
  "use strict";

  var S = window.HS_STUDY;
  var params = new URLSearchParams(window.location.search);
  var AUTO = params.get("autotest") === "1";
  var AUTO_ANSWER = params.get("answer") || "cycle";
  var MAX_TRIALS = parseInt(params.get("max_trials") || "0", 10) || Infinity;
  var AUTO_DELAY = parseInt(params.get("delay") || "30", 10);
  var FIXATION_MS = 500, GAP_MS = 300, DEMO_GAP_MS = 700;

  function $(id) { return document.getElementById(id); }
  function sleep(ms) { return new Promise(function (r) { setTimeout(r, ms); }); }
  function now() { return performance.now(); }

  function fail(err) {
    var msg = (err && err.message) ? err.message : String(err);
    $("hs-error").textContent = msg;
    $("error-text").textContent = msg;
    show("screen-error");
  }
  window.addEventListener("error", function (e) { fail(e.error || e.message); });
  window.addEventListener("unhandledrejection", function (e) { fail(e.reason); });

  function show(id) {
    var screens = document.querySelectorAll(".screen");
    for (var i = 0; i < screens.length; i++) screens[i].hidden = screens[i].id !== id;
  }

  // ------------------------------------------------------------------------------------------ clips
  var waiting = {};
  function deliver(id, data) { var w = waiting[id]; if (w) { delete waiting[id]; w(data); } }
  window.HS_SEGMENT = deliver;
  window.HS_DEMO = deliver;
  var cache = {};

  function decodeImage(uri) {
    return new Promise(function (resolve, reject) {
      var img = new Image();
      img.onload = function () { resolve(img); };
      img.onerror = function () { reject(new Error("cannot decode a video frame")); };
      img.src = uri;
    });
  }

  function loadClip(file, id) {
    if (cache[id]) return cache[id];
    var p = new Promise(function (resolve, reject) {
      var s = document.createElement("script");
      waiting[id] = resolve;
      s.src = file;
      s.onerror = function () { delete waiting[id]; s.remove(); reject(new Error("cannot load " + file)); };
      s.onload = function () {
        s.remove();
        if (waiting[id]) { delete waiting[id]; reject(new Error(file + " does not hold clip " + id)); }
      };
      document.head.appendChild(s);
    }).then(function (data) {
      return Promise.all(data.frames.map(decodeImage)).then(function (imgs) {
        return { fps: data.fps, frames: imgs, size: data.size };
      });
    });
    cache[id] = p;
    return p;
  }

  function draw(canvas, img) {
    if (canvas.width !== img.naturalWidth) { canvas.width = img.naturalWidth; canvas.height = img.naturalHeight; }
    canvas.getContext("2d").drawImage(img, 0, 0, canvas.width, canvas.height);
  }

  // Frame i is drawn at t0 + i/fps; resolves one frame interval after the last frame (the last frame stays).
  function play(canvas, clip) {
    var dt = 1000 / clip.fps, t0 = now(), i = 0;
    return new Promise(function (resolve) {
      function tick() {
        while (i < clip.frames.length && now() - t0 >= i * dt - 1) { draw(canvas, clip.frames[i]); i++; }
        if (i >= clip.frames.length && now() - t0 >= clip.frames.length * dt - 1) { resolve(); return; }
        setTimeout(tick, Math.max(1, Math.min(dt, t0 + i * dt - now())));
      }
      tick();
    });
  }

  function clearCanvas(canvas) {
    var c = canvas.getContext("2d"); c.fillStyle = "#000"; c.fillRect(0, 0, canvas.width, canvas.height);
  }

  // ------------------------------------------------------------------------------------------ input
  function firstClick(buttons, autoPick) {
    return new Promise(function (resolve) {
      var handlers = [];
      function done(b) {
        buttons.forEach(function (x, k) { x.removeEventListener("click", handlers[k]); });
        resolve(b);
      }
      buttons.forEach(function (b, k) { handlers[k] = function () { done(b); }; b.addEventListener("click", handlers[k]); });
      if (AUTO && autoPick) setTimeout(function () { autoPick.click(); }, AUTO_DELAY);
    });
  }

  // ------------------------------------------------------------------------------------------ state
  var run = { design: null, participant: "", trials: [], responses: [], started: null };
  var settings = S ? S.settings : {};

  function storageKey() { return "manipred-humanstudy:" + S.study_id + ":" + run.participant; }

  function responsesDoc(complete) {
    return {
      schema: 1, kind: "manipred-humanstudy-responses", study_id: S.study_id, study: S.name,
      participant: run.participant, design: run.design.id, feedback: !!settings.feedback,
      replay_allowed: !!settings.replay, fps: settings.fps, started: run.started,
      finished: complete ? new Date().toISOString() : null, complete: complete,
      n_trials: run.trials.length, user_agent: navigator.userAgent, autotest: AUTO,
      responses: run.responses
    };
  }

  function backup() {
    try { window.localStorage.setItem(storageKey(), JSON.stringify(responsesDoc(false))); } catch (e) { /* none */ }
  }

  // ------------------------------------------------------------------------------------------ screens
  async function training(obj) {
    var demos = (S.training[obj] || []);
    if (!demos.length) return;
    show("screen-training");
    $("train-object").textContent = obj;
    var cont = $("train-continue"), again = $("train-replay"), canvas = $("train-canvas");
    for (;;) {
      cont.disabled = true; again.disabled = true;
      for (var i = 0; i < demos.length; i++) {
        var d = demos[i];
        $("train-index").textContent = (i + 1) + " of " + demos.length;
        $("train-action").textContent = d.action;
        var clip = await loadClip(d.file, d.id);
        if (i + 1 < demos.length) loadClip(demos[i + 1].file, demos[i + 1].id);
        await play(canvas, clip);
        delete cache[d.id];
        await sleep(DEMO_GAP_MS);
      }
      cont.disabled = false; again.disabled = false;
      var b = await firstClick([cont, again], cont);
      if (b === cont) return;
    }
  }

  async function message(title, text) {
    show("screen-message");
    $("message-title").textContent = title;
    $("message-text").textContent = text;
    await firstClick([$("message-continue")], $("message-continue"));
  }

  function autoAnswer(i, t, actions) {
    if (AUTO_ANSWER === "correct") return actions.indexOf(t.action);
    if (AUTO_ANSWER === "first") return 0;
    if (AUTO_ANSWER === "none") return -1;
    return i % actions.length;
  }

  async function trial(i) {
    var t = run.trials[i], actions = S.actions[t.object], seg = S.segments[t.segment];
    show("screen-trial");
    $("progress").textContent = "Trial " + (i + 1) + " of " + run.trials.length;
    $("trial-object").textContent = "Object: " + t.object + (settings.sets > 1 ? " \u00b7 set " + t.set + " of " + settings.sets : "");
    var blockTrials = run.trials.filter(function (x) { return x.block === t.block && x.set === t.set; });
    $("trial-count").textContent = "video " + (blockTrials.indexOf(t) + 1) + " of " + blockTrials.length;
    var box = $("answers"); box.innerHTML = "";
    var buttons = actions.map(function (a, k) {
      var b = document.createElement("button");
      b.type = "button"; b.disabled = true; b.dataset.action = a;
      var key = document.createElement("span"); key.className = "key"; key.textContent = String(k + 1);
      b.appendChild(key); b.appendChild(document.createTextNode(a));
      box.appendChild(b);
      return b;
    });
    var fb = $("feedback"), next = $("trial-next"), rep = $("trial-replay"), canvas = $("trial-canvas");
    fb.hidden = true; fb.className = "feedback"; next.hidden = true; rep.hidden = true;
    $("trial-prompt").textContent = "Watch the video\u2026";
    clearCanvas(canvas);
    var clip = await loadClip(seg.file, seg.id);
    if (i + 1 < run.trials.length) { var n = S.segments[run.trials[i + 1].segment]; loadClip(n.file, n.id); }
    $("fixation").hidden = false;
    await sleep(FIXATION_MS);
    $("fixation").hidden = true;
    await play(canvas, clip);
    var t0 = now(), replays = 0;
    buttons.forEach(function (b) { b.disabled = false; });
    $("trial-prompt").textContent = "Which action is it?";
    function onKey(e) {
      var k = parseInt(e.key, 10);
      if (k >= 1 && k <= buttons.length && !buttons[k - 1].disabled) buttons[k - 1].click();
    }
    document.addEventListener("keydown", onKey);
    if (settings.replay) {
      rep.hidden = false; rep.disabled = false;
      rep.onclick = async function () {
        rep.disabled = true; replays++;
        await play(canvas, clip);
        rep.disabled = false;
      };
    }
    var chosen = await firstClick(buttons, AUTO ? buttons[autoAnswer(i, t, actions)] : null);  // answer=none: wait
    var rt = now() - t0;
    document.removeEventListener("keydown", onKey);
    rep.onclick = null; rep.hidden = true;
    buttons.forEach(function (b) { b.disabled = true; });
    chosen.classList.add("chosen");
    var answer = chosen.dataset.action, correct = answer === t.action;
    run.responses.push({
      trial: t.trial, block: t.block, set: t.set, segment: t.segment, object: t.object, offset: t.offset,
      cut_frame: t.cut_frame, answer: answer, correct_answer: t.action, correct: correct,
      rt_ms: Math.round(rt * 10) / 10, replays: replays
    });
    backup();
    delete cache[seg.id];
    if (settings.feedback) {
      buttons.forEach(function (b) { if (b.dataset.action === t.action) b.classList.add("right"); });
      if (!correct) chosen.classList.add("wrong");
      fb.hidden = false;
      fb.className = "feedback " + (correct ? "ok" : "bad");
      fb.textContent = correct ? "Correct: " + t.action : "Not quite \u2014 it was: " + t.action;
      $("trial-prompt").textContent = "";
      next.hidden = false;
      await firstClick([next], next);
    } else {
      $("trial-prompt").textContent = "";
      await sleep(GAP_MS);
    }
  }

  var downloads = 0;
  function finish() {
    var doc = responsesDoc(true), text = JSON.stringify(doc, null, 1);
    $("progress").textContent = "";
    $("responses-text").value = text;
    $("hs-responses").textContent = text;
    backup();
    try { window.localStorage.setItem(storageKey(), text); } catch (e) { /* none */ }
    var name = "responses_" + run.participant.replace(/[^A-Za-z0-9_.-]/g, "_") + "_" + S.study_id + ".json";
    $("download").onclick = function () {
      var url = URL.createObjectURL(new Blob([text], { type: "application/json" }));
      var a = document.createElement("a");
      a.href = url; a.download = name; document.body.appendChild(a); a.click(); a.remove();
      setTimeout(function () { URL.revokeObjectURL(url); }, 5000);
      $("hs-responses").dataset.downloads = String(++downloads);
    };
    show("screen-end");
    if (AUTO) setTimeout(function () { $("download").click(); }, AUTO_DELAY);
    document.title = "Finished \u2014 " + document.title;
  }

  async function runStudy() {
    var prev = null;
    for (var i = 0; i < run.trials.length; i++) {
      var t = run.trials[i];
      if (!prev || t.block !== prev.block) {
        await training(t.object);
        if (settings.sets > 1) await message("Set " + t.set + " of " + settings.sets + ": " + t.object,
          "After each answer you will see the correct action.");
      } else if (t.set !== prev.set) {
        await message("Set " + t.set + " of " + settings.sets + ": " + t.object,
          "Well done. Take a short break if you like, then continue with the next set.");
      }
      await trial(i);
      prev = t;
    }
    finish();
  }

  function start() {
    var pid = $("pid").value.trim();
    var design = S.participants.filter(function (p) { return p.id.toLowerCase() === pid.toLowerCase(); })[0];
    if (!design) {
      $("start-error").textContent = pid ? "Unknown participant id \u201c" + pid + "\u201d. Ask the experimenter for your id."
        : "Please enter your participant id.";
      return;
    }
    run.participant = pid; run.design = design; run.started = new Date().toISOString();
    run.trials = design.trials.slice(0, MAX_TRIALS);
    $("start").disabled = true;
    runStudy().catch(fail);
  }

  function init() {
    if (!S || !S.participants) { fail(new Error("study.js is missing or damaged (make the study with 'manipred humanstudy make')")); return; }
    document.title = S.name || document.title;
    $("study-name").textContent = S.name || "Action prediction study";
    if (settings.replay) $("replay-rule").textContent = "once (you may play it again)";
    $("feedback-rule").hidden = !settings.feedback;
    show("screen-start");
    $("start").addEventListener("click", start);
    $("pid").addEventListener("keydown", function (e) { if (e.key === "Enter") start(); });
    if (AUTO) { $("pid").value = params.get("pid") || S.participants[0].id; setTimeout(start, 10); }
    else $("pid").focus();
  }

  init();
})();
