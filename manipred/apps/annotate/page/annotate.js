/* manipred annotation page: step through each clip frame by frame, set the touching frame, the action and the
 * hand box per frame, and save into the dataset's manifest.csv through the local server (see server.py).
 *
 * Frames are JPEGs from api/frame (decoded once by the server); the current frame and a few either side are
 * kept decoded here, so a step only repaints a canvas. Unsaved edits are kept per clip until saved (the clip
 * list marks them). The last frame viewed is posted to api/state (debounced), so a reload resumes there.
 *
 * For tests: window.annotator exposes the state; body[data-ready] is set once the dataset is shown and
 * body[data-shown] = "SEQ#FRAME" after each frame is painted; body[data-saves] counts finished saves.
 */
(function () {
  "use strict";

  function $(id) { return document.getElementById(id); }
  var PREFETCH_AHEAD = 8, PREFETCH_BEHIND = 3, KEEP = 120, STATE_DELAY_MS = 250;

  var D = null;                  // api/dataset
  var clips = {};                // seq_id -> summary (as saved on the server)
  var drafts = {};               // seq_id -> {touch, action, boxes: {frame: box|null}} (unsaved edits)
  var cur = null;                // {seq, info: api/clip, frame, images: Map}
  var drag = null, stateTimer = null, saves = 0, stepTimes = [];

  function status(text, kind) {
    var s = $("status");
    s.textContent = text;
    s.className = kind || "";
  }
  window.addEventListener("error", function (e) { status("page error: " + (e.message || e.error), "error"); });
  window.addEventListener("unhandledrejection", function (e) {
    status("page error: " + ((e.reason && e.reason.message) || e.reason), "error");
  });

  function api(path, body) {
    var opts = body === undefined ? {} : { method: "POST", headers: { "Content-Type": "application/json" },
                                           body: JSON.stringify(body) };
    return fetch("api/" + path, opts).then(function (r) {
      return r.json().catch(function () { return { error: "HTTP " + r.status }; }).then(function (j) {
        if (!r.ok) throw new Error(j.error || ("HTTP " + r.status));
        return j;
      });
    }, function () { throw new Error("the annotation server does not answer (is `manipred annotate` running?)"); });
  }

  // ------------------------------------------------------------------------------------------ labels
  function draft(seq) {
    if (!drafts[seq]) drafts[seq] = { touch: clips[seq].touch_frame, action: clips[seq].action, boxes: {} };
    return drafts[seq];
  }
  function isDirty(seq) {
    var d = drafts[seq], c = clips[seq];
    return !!d && (d.touch !== c.touch_frame || d.action !== c.action || Object.keys(d.boxes).length > 0);
  }
  function missing(seq) {
    var d = drafts[seq] || { touch: clips[seq].touch_frame, action: clips[seq].action };
    var m = [];
    if (d.touch === null || d.touch === undefined) m.push("touch frame");
    if (!d.action) m.push("action");
    return m;
  }
  function actionsOf(seq) { return D.actions[clips[seq].object] || []; }

  // ------------------------------------------------------------------------------------------ clip list
  function renderList() {
    var ol = $("clip-list"), only = $("only-missing").checked, todo = 0;
    ol.textContent = "";
    D.clips.forEach(function (s) {
      var seq = s.seq_id, c = clips[seq], need = c.missing.length > 0;
      if (need) todo++;
      if (only && !need && !(cur && cur.seq === seq)) return;
      var li = document.createElement("li");
      li.dataset.seq = seq;
      li.className = (need ? "missing" : "done") + (cur && cur.seq === seq ? " current" : "");
      var lab = (c.object || "?") + "/" + (c.action || "?") + " \u00b7 touch " +
                (c.touch_frame === null ? "?" : c.touch_frame) + " \u00b7 " + c.n_frames + " frames";
      li.innerHTML = '<span class="id"></span><span class="lab"></span><span class="need"></span>';
      li.querySelector(".id").textContent = seq;
      li.querySelector(".lab").textContent = lab;
      li.querySelector(".need").textContent = need ? "needs " + c.missing.map(function (m) {
        return m === "touch_frame" ? "touch frame" : m; }).join(", ") : "labelled";
      if (isDirty(seq)) {
        var u = document.createElement("span");
        u.className = "unsaved";
        u.textContent = " (unsaved)";
        li.querySelector(".id").appendChild(u);
      }
      li.addEventListener("click", function () { openClip(seq, null); });
      ol.appendChild(li);
    });
    $("todo-count").textContent = todo + " of " + D.clips.length + " clips still missing labels";
    $("todo-count").dataset.todo = String(todo);
  }

  // ------------------------------------------------------------------------------------------ frames
  function frameUrl(t) {
    return "api/frame?seq=" + encodeURIComponent(cur.seq) + "&t=" + t + "&v=" + cur.info.frames_version;
  }
  function image(t) {
    var img = cur.images.get(t);
    if (!img) {
      img = new Image();
      img.ready = new Promise(function (resolve) {
        img.onload = function () { (img.decode ? img.decode() : Promise.resolve()).then(resolve, resolve); };
        img.onerror = function () { img.failed = true; resolve(); };
      });
      img.src = frameUrl(t);
      cur.images.set(t, img);
    }
    return img;
  }
  function prefetch(t) {
    for (var k = 1; k <= PREFETCH_AHEAD; k++) if (t + k < cur.info.n_frames) image(t + k);
    for (k = 1; k <= PREFETCH_BEHIND; k++) if (t - k >= 0) image(t - k);
    if (cur.images.size > KEEP) {
      cur.images.forEach(function (img, k2) { if (Math.abs(k2 - t) > KEEP / 2) cur.images.delete(k2); });
    }
  }
  function boxAt(t) {
    var d = drafts[cur.seq];
    if (d && Object.prototype.hasOwnProperty.call(d.boxes, t)) return d.boxes[t];
    return cur.info.boxes ? cur.info.boxes[t] : null;
  }
  function paint() {
    var cv = $("frame"), g = cv.getContext("2d"), t = cur.frame, img = cur.images.get(t);
    if (img && img.complete && !img.failed && img.naturalWidth) g.drawImage(img, 0, 0, cv.width, cv.height);
    else { g.fillStyle = "#000"; g.fillRect(0, 0, cv.width, cv.height); }
    var b = drag ? drag.box : boxAt(t);
    if (b) {
      var edited = drag || (drafts[cur.seq] && Object.prototype.hasOwnProperty.call(drafts[cur.seq].boxes, t));
      g.lineWidth = Math.max(2, cv.width / 320);
      g.strokeStyle = edited ? "#ffb74d" : "#4fc3f7";
      g.strokeRect(b[0], b[1], b[2] - b[0], b[3] - b[1]);
    }
  }
  function showFrame(t) {
    if (!cur) return;
    t = Math.max(0, Math.min(cur.info.n_frames - 1, t));
    var t0 = performance.now(), seq = cur.seq;
    cur.frame = t;
    renderControls();
    scheduleState();
    if (cur.info.video_error) { document.body.dataset.shown = seq + "#" + t; return; }
    var img = image(t);
    img.ready.then(function () {
      if (!cur || cur.seq !== seq || cur.frame !== t) return;
      paint();
      if (img.failed) {  // ask again for the server's reason (an <img> cannot read it)
        api(frameUrl(t).slice(4)).then(function () { status("frame " + t + " could not be shown", "error"); },
                                       function (e) { status(e.message, "error"); });
      }
      stepTimes.push(performance.now() - t0);
      document.body.dataset.shown = seq + "#" + t;
    });
    prefetch(t);
  }

  // ------------------------------------------------------------------------------------------ controls
  function fmtBox(b) { return b ? b.map(function (v) { return Math.round(v); }).join(", ") : "none"; }
  function renderControls() {
    var seq = cur.seq, d = draft(seq), n = cur.info.n_frames, t = cur.frame;
    $("frame-label").textContent = "frame " + t + " / " + (n - 1);
    $("scrub").max = String(n - 1);
    $("scrub").value = String(t);
    $("touch-value").textContent = d.touch === null ? "unknown" : "frame " + d.touch;
    var mark = $("touch-mark");
    mark.hidden = d.touch === null;
    if (d.touch !== null) mark.style.left = (n > 1 ? (100 * d.touch / (n - 1)) : 0) + "%";
    var buttons = $("actions").querySelectorAll("button");
    for (var i = 0; i < buttons.length; i++) buttons[i].classList.toggle("chosen", buttons[i].dataset.action === d.action);
    var editable = !cur.info.box_error && !cur.info.video_error;
    var b = boxAt(t), edited = Object.prototype.hasOwnProperty.call(d.boxes, t);
    $("box-value").textContent = cur.info.box_error ? cur.info.box_error : fmtBox(b) + (edited ? " (edited)" : "");
    $("clear-box").disabled = !editable;
    $("undo-boxes").disabled = Object.keys(d.boxes).length === 0;
    $("goto-touch").disabled = d.touch === null;
    $("dirty").textContent = isDirty(seq) ? "unsaved changes" : "";
  }
  function renderActions() {
    var box = $("actions"), acts = actionsOf(cur.seq);
    box.textContent = "";
    acts.forEach(function (a, i) {
      var b = document.createElement("button");
      b.dataset.action = a;
      b.innerHTML = (i < 9 ? '<span class="key">' + (i + 1) + "</span>" : "") + "<span></span>";
      b.lastChild.textContent = a;
      b.addEventListener("click", function () { setAction(a); });
      box.appendChild(b);
    });
    if (!acts.length) box.textContent = "object " + JSON.stringify(clips[cur.seq].object) + " is not declared in dataset.json";
  }
  function edited() { renderControls(); renderList(); paint(); }
  function setTouch(v) { draft(cur.seq).touch = v; edited(); }
  function setAction(a) { draft(cur.seq).action = a; edited(); }
  function setBox(b) { draft(cur.seq).boxes[cur.frame] = b; edited(); }

  // ------------------------------------------------------------------------------------------ clips
  function openClip(seq, frame) {
    if (!clips[seq]) return Promise.resolve();
    status("loading " + seq + " \u2026");
    return api("clip?seq=" + encodeURIComponent(seq)).then(function (info) {
      var st = $("frame");
      cur = { seq: seq, info: info, frame: 0, images: new Map() };
      $("clip-title").textContent = seq + " \u00b7 " + (clips[seq].object || "?") + " \u00b7 subject " +
                                    (clips[seq].subject || "?");
      st.getContext("2d").clearRect(0, 0, st.width, st.height);
      $("no-video").hidden = !info.video_error;
      $("no-video").textContent = info.video_error || "";
      if (info.width) { st.width = info.width; st.height = info.height; }
      renderActions();
      renderList();
      status(info.video_error ? info.video_error : "", info.video_error ? "error" : "");
      showFrame(frame === null || frame === undefined ? (drafts[seq] && drafts[seq].frame) || 0 : frame);
    }, function (e) { status(e.message, "error"); });
  }
  function nextMissing() {
    var order = D.clips.map(function (c) { return c.seq_id; }), i0 = cur ? order.indexOf(cur.seq) : -1;
    for (var k = 1; k <= order.length; k++) {
      var seq = order[(i0 + k) % order.length];
      if (missing(seq).length) return openClip(seq, null);
    }
    status("every clip has a touch frame and an action", "ok");
  }
  function scheduleState() {
    clearTimeout(stateTimer);
    var seq = cur.seq, t = cur.frame;
    if (drafts[seq]) drafts[seq].frame = t;
    stateTimer = setTimeout(function () {
      api("state", { seq_id: seq, frame: t }).then(function () { document.body.dataset.stateSaved = seq + "#" + t; },
                                                     function (e) { status("position not stored: " + e.message, "error"); });
    }, STATE_DELAY_MS);
  }

  function save() {
    if (!cur) return Promise.resolve();
    var seq = cur.seq, d = draft(seq);
    var payload = { seq_id: seq, touch_frame: d.touch, action: d.action || "", boxes: d.boxes };
    $("save").disabled = true;
    status("saving " + seq + " \u2026");
    return api("save", payload).then(function (summary) {
      clips[seq] = summary;
      D.clips = D.clips.map(function (c) { return c.seq_id === seq ? summary : c; });
      var had = Object.keys(d.boxes).length;
      delete drafts[seq];
      var after = had ? api("clip?seq=" + encodeURIComponent(seq)).then(function (info) {
        if (cur && cur.seq === seq) cur.info.boxes = info.boxes;
      }) : Promise.resolve();
      return after.then(function () {
        if (cur && cur.seq === seq) { renderControls(); paint(); }
        renderList();
        status("saved " + seq + ": touch " + (summary.touch_frame === null ? "unknown" : summary.touch_frame) +
               ", action " + (summary.action || "unknown") + (had ? ", " + had + " box edit(s) in " +
               summary.boxes : ""), "ok");
      });
    }, function (e) {
      status("not saved: " + e.message, "error");
    }).then(function () {
      $("save").disabled = false;
      document.body.dataset.saves = String(++saves);
    });
  }

  // ------------------------------------------------------------------------------------------ input
  function toImage(ev) {
    var cv = $("frame"), r = cv.getBoundingClientRect();
    var x = (ev.clientX - r.left) * cv.width / r.width, y = (ev.clientY - r.top) * cv.height / r.height;
    return [Math.max(0, Math.min(cv.width, x)), Math.max(0, Math.min(cv.height, y))];
  }
  function wire() {
    $("prev").onclick = function () { showFrame(cur.frame - 1); };
    $("next").onclick = function () { showFrame(cur.frame + 1); };
    $("prev10").onclick = function () { showFrame(cur.frame - 10); };
    $("next10").onclick = function () { showFrame(cur.frame + 10); };
    $("scrub").oninput = function () { showFrame(parseInt($("scrub").value, 10)); };
    $("set-touch").onclick = function () { setTouch(cur.frame); };
    $("clear-touch").onclick = function () { setTouch(null); };
    $("goto-touch").onclick = function () { var d = draft(cur.seq); if (d.touch !== null) showFrame(d.touch); };
    $("clear-box").onclick = function () { setBox(null); };
    $("undo-boxes").onclick = function () { draft(cur.seq).boxes = {}; edited(); };
    $("save").onclick = save;
    $("next-missing").onclick = nextMissing;
    $("only-missing").onchange = renderList;
    var cv = $("frame");
    cv.addEventListener("mousedown", function (ev) {
      if (!cur || cur.info.video_error || cur.info.box_error || ev.button !== 0) return;
      var p = toImage(ev);
      drag = { start: p, box: null };
      ev.preventDefault();
    });
    window.addEventListener("mousemove", function (ev) {
      if (!drag) return;
      var p = toImage(ev), s = drag.start;
      drag.box = [Math.min(s[0], p[0]), Math.min(s[1], p[1]), Math.max(s[0], p[0]), Math.max(s[1], p[1])];
      paint();
    });
    window.addEventListener("mouseup", function () {
      if (!drag) return;
      var b = drag.box;
      drag = null;
      if (b && b[2] - b[0] >= 2 && b[3] - b[1] >= 2) setBox(b.map(function (v) { return Math.round(v * 10) / 10; }));
      else paint();
    });
    document.addEventListener("keydown", function (ev) {
      if (!cur || ev.ctrlKey || ev.metaKey || ev.altKey) return;
      if (ev.target && ev.target.tagName === "INPUT" && ev.target.type !== "range" && ev.target.type !== "checkbox") return;
      var k = ev.key, step = ev.shiftKey ? 10 : 1, acts = actionsOf(cur.seq);
      if (k === "ArrowRight") showFrame(cur.frame + step);
      else if (k === "ArrowLeft") showFrame(cur.frame - step);
      else if (k === "Home") showFrame(0);
      else if (k === "End") showFrame(cur.info.n_frames - 1);
      else if (k === "t" || k === "T") setTouch(cur.frame);
      else if (k === "u" || k === "U") setTouch(null);
      else if ((k === "g" || k === "G") && draft(cur.seq).touch !== null) showFrame(draft(cur.seq).touch);
      else if (k === "Delete" || k === "Backspace") { if (!$("clear-box").disabled) setBox(null); }
      else if (k === "s" || k === "S") save();
      else if (k === "n" || k === "N") nextMissing();
      else if (k === "Escape" && drag) { drag = null; paint(); }
      else if (/^[1-9]$/.test(k) && parseInt(k, 10) <= acts.length) setAction(acts[parseInt(k, 10) - 1]);
      else return;
      ev.preventDefault();
    });
    window.addEventListener("beforeunload", function (ev) {
      if (Object.keys(drafts).some(isDirty)) { ev.preventDefault(); ev.returnValue = ""; }
    });
  }

  window.annotator = {
    get seq() { return cur && cur.seq; }, get frame() { return cur && cur.frame; },
    draft: function (seq) { return drafts[seq || (cur && cur.seq)] || null; },
    clip: function (seq) { return clips[seq || (cur && cur.seq)] || null; },
    info: function () { return cur && cur.info; }, stepTimes: stepTimes
  };

  wire();
  api("dataset").then(function (data) {
    D = data;
    data.clips.forEach(function (c) { clips[c.seq_id] = c; });
    $("dataset-name").textContent = data.name + " \u2014 " + data.root;
    document.title = "Annotate " + data.name;
    renderList();
    if (!data.resume.seq_id) { status("manifest.csv has no clips", "error"); return; }
    return openClip(data.resume.seq_id, data.resume.frame);
  }).then(function () { document.body.dataset.ready = "1"; }, function (e) {
    status("cannot load the dataset: " + e.message, "error");
    document.body.dataset.ready = "error";
  });
})();
