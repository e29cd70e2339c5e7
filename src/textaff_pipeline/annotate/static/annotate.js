// textaff annotate: the page. Vanilla JS, no external resources.
// Coordinates sent to the server are pixels of F_obs: x right, y down, pixel centres at
// integers (the image spans [-0.5, w - 0.5) x [-0.5, h - 0.5)).
"use strict";

const SCALE = 2;            // backing-store pixels per image pixel of the F_obs canvases
const HIT_CSS_PX = 9;       // a press this close to a point grabs it (drag to move)
const DRAG_CSS_PX = 3;      // a press that moves less than this is a click
const PREVIEW_DELAY_MS = 200;

const $ = (id) => document.getElementById(id);

const S = {
  session: null,
  clip: null,               // /api/clips/<id> answer
  obsImg: null,             // Image of F_obs
  frames: [],               // Images of the window
  frame: 0,
  playTimer: null,
  mode: "contact",          // "contact" | "trajectory"
  contact: [],              // [[x, y], ...]
  traj: [],                 // [{t, x, y}, ...] sorted by t
  interaction: null,        // "hand" | "tool" | null
  tool: "",
  history: [],              // snapshots for undo
  drag: null,               // {kind, index, startX, startY, moved, snapshot}
  preview: null,            // {key, data}
  previewKey: null,         // key of the request in flight
  previewTimer: null,
  busy: false,
  toolSnap: null,           // the state when the tool-name field got the focus (one undo step per edit)
};

// ---------------------------------------------------------------- server

async function api(path, body) {
  const opts = body === undefined ? {} : {
    method: "POST", headers: {"Content-Type": "application/json"}, body: JSON.stringify(body)};
  const resp = await fetch(path, opts);
  let data = null;
  try { data = await resp.json(); } catch (e) { data = {error: `HTTP ${resp.status}`}; }
  if (!resp.ok) {
    const err = new Error(data && data.error ? data.error : `HTTP ${resp.status}`);
    err.status = resp.status;
    throw err;
  }
  return data;
}

function say(text, kind) {
  const m = $("message");
  m.textContent = text || "";
  m.dataset.kind = kind || "";
}

function loadImage(url) {
  return new Promise((resolve, reject) => {
    const img = new Image();
    img.onload = () => resolve(img);
    img.onerror = () => reject(new Error(`could not load ${url}`));
    img.src = url;
  });
}

// ---------------------------------------------------------------- state helpers

function snapshot() {
  return JSON.stringify({contact: S.contact, traj: S.traj, interaction: S.interaction, tool: S.tool});
}

function pushHistory(snap) {
  S.history.push(snap === undefined ? snapshot() : snap);
  if (S.history.length > 200) S.history.shift();
}

function restore(snap) {
  const o = JSON.parse(snap);
  S.contact = o.contact; S.traj = o.traj; S.interaction = o.interaction; S.tool = o.tool;
}

function tOfFrame(k) {
  const c = S.clip;
  const t = c.window_t[k] / c.track_seconds;
  return Math.min(1, Math.max(0, Math.round(t * 1e6) / 1e6));
}

function payload() {
  return {
    clip_id: S.clip.clip_id,
    interaction: S.interaction,
    tool: S.interaction === "tool" ? S.tool : null,
    contact_points: S.contact.map((p) => [p[0], p[1]]),
    trajectory: {t: S.traj.map((p) => p.t), points: S.traj.map((p) => [p.x, p.y])},
  };
}

function incomplete() {
  const n = S.session.n_contact;
  if (S.contact.length !== n) return `click ${n} contact points (${S.contact.length} so far)`;
  if (S.traj.length < 2) return "click at least two trajectory points (scrub the clip between them)";
  if (!S.interaction) return "choose hand-object (h) or tool-object (t)";
  if (S.interaction === "tool" && !S.tool.trim()) return "type or pick the tool's name";
  return null;
}

// ---------------------------------------------------------------- drawing

function sizeCanvas(cv, w, h, scale) {
  if (cv.width !== w * scale || cv.height !== h * scale) { cv.width = w * scale; cv.height = h * scale; }
}

function toCanvas(p) { return [(p[0] + 0.5) * SCALE, (p[1] + 0.5) * SCALE]; }

function drawMarker(ctx, p, color, label, filled, below) {
  const [x, y] = toCanvas(p);
  ctx.beginPath();
  ctx.arc(x, y, 5.5, 0, 2 * Math.PI);
  ctx.lineWidth = 2.5;
  ctx.strokeStyle = "#fff";
  ctx.stroke();
  ctx.lineWidth = 1.5;
  ctx.strokeStyle = color;
  if (filled) { ctx.fillStyle = color; ctx.fill(); }
  ctx.stroke();
  if (label !== undefined) {
    ctx.font = below ? "11px DejaVu Sans, sans-serif" : "bold 13px DejaVu Sans, sans-serif";
    const ly = below ? y + 17 : y - 7;
    ctx.lineWidth = 3;
    ctx.strokeStyle = "rgba(0,0,0,.8)";
    ctx.strokeText(label, x + 7, ly);
    ctx.fillStyle = below ? color : "#fff";
    ctx.fillText(label, x + 7, ly);
  }
}

function drawPolyline(ctx, pts, color, width, dash) {
  if (pts.length < 2) return;
  ctx.beginPath();
  pts.forEach((p, i) => { const [x, y] = toCanvas(p); if (i === 0) ctx.moveTo(x, y); else ctx.lineTo(x, y); });
  ctx.setLineDash(dash || []);
  ctx.lineWidth = width;
  ctx.strokeStyle = color;
  ctx.stroke();
  ctx.setLineDash([]);
}

function drawKeyPoints(ctx, dim) {
  const contactColor = getComputedStyle(document.documentElement).getPropertyValue("--contact").trim();
  const trajColor = getComputedStyle(document.documentElement).getPropertyValue("--traj").trim();
  drawPolyline(ctx, S.traj.map((p) => [p.x, p.y]), trajColor, 1.5, [4, 3]);
  const n = S.traj.length;
  S.traj.forEach((p, i) => drawMarker(ctx, [p.x, p.y], trajColor,
    dim || (n > 2 && i > 0 && i < n - 1) ? undefined : `t=${p.t.toFixed(2)}`, false, true));
  S.contact.forEach((p, i) => drawMarker(ctx, p, contactColor, dim ? undefined : String(i + 1), true));
}

function drawObs() {
  const cv = $("obs");
  const c = S.clip;
  if (!c || !S.obsImg) return;
  sizeCanvas(cv, c.width, c.height, SCALE);
  const ctx = cv.getContext("2d");
  ctx.drawImage(S.obsImg, 0, 0, cv.width, cv.height);
  drawKeyPoints(ctx, false);
  cv.dataset.mode = S.mode;
  cv.dataset.contact = String(S.contact.length);
  cv.dataset.trajectory = String(S.traj.length);
}

function drawPlayer() {
  const cv = $("player");
  const c = S.clip;
  if (!c || !S.frames.length) return;
  sizeCanvas(cv, c.width, c.height, 1);
  cv.getContext("2d").drawImage(S.frames[S.frame], 0, 0, cv.width, cv.height);
  const k = S.frame, t = tOfFrame(k);
  const scrub = $("scrub");
  scrub.value = String(k);
  scrub.dataset.t = String(t);
  scrub.dataset.frame = String(k);
  $("time-label").textContent =
    `frame ${k}/${S.frames.length - 1}, +${c.window_t[k].toFixed(3)} s, t = ${t.toFixed(3)}`;
}

function drawPreview() {
  const cv = $("preview");
  const c = S.clip;
  if (!c || !S.obsImg) return;
  sizeCanvas(cv, c.width, c.height, SCALE);
  const ctx = cv.getContext("2d");
  ctx.drawImage(S.obsImg, 0, 0, cv.width, cv.height);
  const fresh = S.preview && S.preview.key === JSON.stringify(payload());
  const state = $("preview-state");
  if (S.preview && S.preview.img) {
    ctx.globalAlpha = fresh ? 1 : 0.35;
    ctx.drawImage(S.preview.img, 0, 0, cv.width, cv.height);
    drawPolyline(ctx, S.preview.data.curve, "#ffffff", 4.5);
    drawPolyline(ctx, S.preview.data.curve, "#ff00c8", 2.5);
    ctx.globalAlpha = 1;
  }
  drawKeyPoints(ctx, true);
  cv.dataset.fresh = fresh ? "1" : "0";
  if (fresh) {
    const d = S.preview.data;
    state.textContent = "up to date"; state.dataset.state = "fresh";
    $("preview-info").textContent =
      `contact: ${d.n_components} Gaussian; trajectory: ${d.fit_model} model, ` +
      `fit RMSE ${d.fit_rmse.toFixed(2)} px`;
  } else if (state.dataset.state !== "error") {
    state.textContent = S.preview ? "outdated" : ""; state.dataset.state = "stale";
  }
  $("save").disabled = !fresh || S.busy;
}

function drawControls() {
  const n = S.session.n_contact;
  $("n-contact").textContent = `${S.contact.length}/${n}`;
  $("n-traj").textContent = String(S.traj.length);
  document.querySelectorAll('input[name="mode"]').forEach((r) => { r.checked = r.value === S.mode; });
  document.querySelectorAll('input[name="interaction"]').forEach((r) => { r.checked = r.value === S.interaction; });
  const tn = $("tool-name");
  tn.disabled = S.interaction !== "tool";
  if (document.activeElement !== tn) tn.value = S.interaction === "tool" ? S.tool : "";
}

function redraw() {
  drawObs();
  drawControls();
  drawPreview();
}

// ---------------------------------------------------------------- edits

function changed() {
  redraw();
  schedulePreview();
}

function setMode(mode) { S.mode = mode; redraw(); }

function setInteraction(kind) {
  if (S.interaction !== kind) {
    pushHistory();
    S.interaction = kind;
    changed();
  }
  if (kind === "tool") { const tn = $("tool-name"); tn.disabled = false; tn.focus(); }
}

function undo() {
  if (!S.history.length) { say("nothing to undo"); return; }
  restore(S.history.pop());
  changed();
}

function clearPoints(all) {
  pushHistory();
  if (all || S.mode === "contact") S.contact = [];
  if (all || S.mode === "trajectory") S.traj = [];
  changed();
}

function eventToImage(ev) {
  const cv = $("obs");
  const r = cv.getBoundingClientRect();
  const w = S.clip.width, h = S.clip.height;
  let x = (ev.clientX - r.left) / r.width * w - 0.5;
  let y = (ev.clientY - r.top) / r.height * h - 0.5;
  x = Math.min(w - 0.5 - 1e-3, Math.max(-0.5, x));
  y = Math.min(h - 0.5 - 1e-3, Math.max(-0.5, y));
  return [Math.round(x * 100) / 100, Math.round(y * 100) / 100];
}

function hit(ev) {
  // nearest point within HIT_CSS_PX of the press, points of the current mode first
  const cv = $("obs");
  const r = cv.getBoundingClientRect();
  const cssPerPx = r.width / S.clip.width;
  const [x, y] = eventToImage(ev);
  const lists = S.mode === "contact" ? [["contact", S.contact.map((p) => p)], ["trajectory", S.traj.map((p) => [p.x, p.y])]]
                                     : [["trajectory", S.traj.map((p) => [p.x, p.y])], ["contact", S.contact.map((p) => p)]];
  for (const [kind, pts] of lists) {
    let best = -1, bestD = Infinity;
    pts.forEach((p, i) => {
      const d = Math.hypot(p[0] - x, p[1] - y) * cssPerPx;
      if (d < bestD) { bestD = d; best = i; }
    });
    if (best >= 0 && bestD <= HIT_CSS_PX) return {kind, index: best};
  }
  return null;
}

function addPoint(p) {
  if (S.mode === "contact") {
    const n = S.session.n_contact;
    if (S.contact.length >= n) { say(`${n} contact points already: drag one to move it, z to undo, c to clear`); return; }
    pushHistory();
    S.contact.push(p);
    if (S.contact.length === n) { S.mode = "trajectory"; say("contact done; now the trajectory (scrub, click)"); }
    changed();
    return;
  }
  const max = S.session.max_trajectory;
  const t = tOfFrame(S.frame);
  const same = S.traj.findIndex((q) => q.t === t);
  if (same < 0 && S.traj.length >= max) { say(`at most ${max} trajectory points`); return; }
  pushHistory();
  if (same >= 0) S.traj[same] = {t, x: p[0], y: p[1]};
  else { S.traj.push({t, x: p[0], y: p[1]}); S.traj.sort((a, b) => a.t - b.t); }
  const step = parseFloat($("step").value);
  if (step > 0) showFrame(stepTarget(step));
  changed();
}

function stepTarget(step) {
  // the frame nearest to the multiple of the step (in seconds) after the one nearest to the current frame
  const wt = S.clip.window_t, dt = step * S.clip.track_seconds;
  const target = (Math.round(wt[S.frame] / dt) + 1) * dt;
  let best = Math.min(S.frame + 1, wt.length - 1);
  for (let k = best; k < wt.length; k++) if (Math.abs(wt[k] - target) < Math.abs(wt[best] - target) - 1e-9) best = k;
  return best;
}

function onPointerDown(ev) {
  if (!S.clip || ev.button !== 0) return;
  ev.preventDefault();
  $("obs").setPointerCapture(ev.pointerId);
  const h = hit(ev);
  S.drag = {hit: h, startX: ev.clientX, startY: ev.clientY, moved: false, snap: snapshot()};
}

function onPointerMove(ev) {
  const d = S.drag;
  if (!d) return;
  if (!d.moved && Math.hypot(ev.clientX - d.startX, ev.clientY - d.startY) < DRAG_CSS_PX) return;
  d.moved = true;
  if (!d.hit) return;
  const p = eventToImage(ev);
  if (d.hit.kind === "contact") S.contact[d.hit.index] = p;
  else { S.traj[d.hit.index].x = p[0]; S.traj[d.hit.index].y = p[1]; }
  drawObs();
}

function onPointerUp(ev) {
  const d = S.drag;
  S.drag = null;
  if (!d) return;
  if (d.moved) {
    if (d.hit) { pushHistory(d.snap); changed(); }
    return;
  }
  addPoint(eventToImage(ev));  // a click adds a point even next to one (the path starts at the contact)
}

// ---------------------------------------------------------------- preview

function schedulePreview() {
  clearTimeout(S.previewTimer);
  const why = incomplete();
  const state = $("preview-state");
  if (why) {
    state.textContent = why; state.dataset.state = "incomplete";
    $("preview-info").textContent = "";
    drawPreview();
    return;
  }
  S.previewTimer = setTimeout(runPreview, PREVIEW_DELAY_MS);
}

async function runPreview() {
  const body = payload();
  const key = JSON.stringify(body);
  if (S.preview && S.preview.key === key) { drawPreview(); return; }
  S.previewKey = key;
  const state = $("preview-state");
  state.textContent = "converting..."; state.dataset.state = "busy";
  try {
    const data = await api("/api/preview", body);
    if (S.previewKey !== key) return;  // the points changed meanwhile
    const img = await loadImage(data.overlay);
    S.preview = {key, data, img};
    state.dataset.state = "fresh";
  } catch (e) {
    if (S.previewKey !== key) return;
    S.preview = null;
    state.textContent = e.message; state.dataset.state = "error";
  }
  drawPreview();
}

// ---------------------------------------------------------------- player

function showFrame(k) {
  if (!S.frames.length) return;
  S.frame = Math.max(0, Math.min(S.frames.length - 1, k));
  drawPlayer();
}

function togglePlay() {
  if (S.playTimer) { clearInterval(S.playTimer); S.playTimer = null; $("play").classList.remove("on"); return; }
  const n = S.frames.length;
  if (n < 2) return;
  const dt = 1000 * S.clip.track_seconds / (n - 1);
  if (S.frame >= n - 1) showFrame(0);
  S.playTimer = setInterval(() => {
    if (S.frame >= n - 1) { togglePlay(); return; }
    showFrame(S.frame + 1);
  }, dt);
  $("play").classList.add("on");
}

// ---------------------------------------------------------------- clips

function fillSession() {
  const s = S.session;
  $("who").textContent = `${s.annotator} · shard ${s.shard} · ${s.tool_version}`;
  const c = s.counts;
  const pr = $("progress");
  pr.textContent = `${c.annotated} annotated, ${c.skipped} skipped, ${c.todo} to do (of ${c.total})`;
  pr.dataset.annotated = String(c.annotated); pr.dataset.total = String(c.total);
  const sel = $("clip-select");
  const current = S.clip ? S.clip.clip_id : sel.value;
  sel.innerHTML = "";
  const mark = {annotated: "\u2713", skipped: "\u21b7", todo: "\u00b7"};
  s.clips.forEach((cl) => {
    const o = document.createElement("option");
    o.value = cl.clip_id;
    o.textContent = `${mark[cl.status] || ""} ${cl.clip_id}: ${cl.narration}`;
    sel.appendChild(o);
  });
  if (current) sel.value = current;
  const dl = $("tool-names");
  dl.innerHTML = "";
  s.tools.forEach((t) => { const o = document.createElement("option"); o.value = t; dl.appendChild(o); });
}

async function refreshSession() {
  S.session = await api("/api/session");
  fillSession();
}

function resetEdits(record) {
  S.contact = []; S.traj = []; S.interaction = null; S.tool = ""; S.history = []; S.preview = null;
  S.previewKey = null; S.mode = "contact";
  if (record && !record.skipped) {
    S.contact = record.contact_points.map((p) => [p[0], p[1]]);
    S.traj = record.trajectory.t.map((t, i) => ({t, x: record.trajectory.points[i][0], y: record.trajectory.points[i][1]}));
    S.interaction = record.interaction;
    S.tool = record.tool || "";
  }
  $("preview-state").textContent = ""; $("preview-state").dataset.state = "";
  $("preview-info").textContent = "";
}

async function openClip(clipId) {
  if (S.playTimer) togglePlay();
  say("");
  let c;
  try {
    c = await api(`/api/clips/${encodeURIComponent(clipId)}`);
  } catch (e) {
    S.clip = {clip_id: clipId};
    S.obsImg = null; S.frames = [];
    ["obs", "player", "preview"].forEach((id) => { const cv = $(id); cv.getContext("2d").clearRect(0, 0, cv.width, cv.height); });
    $("inter").removeAttribute("src");
    $("clip-id").textContent = clipId;
    $("narration").textContent = "";
    say(e.message + (e.status === 422 ? " (press n to skip)" : ""), "error");
    document.body.dataset.clipId = clipId;
    return;
  }
  const [obs, ...frames] = await Promise.all([loadImage(c.obs_url), ...c.window_urls.map(loadImage)]);
  const inter = $("inter");
  inter.src = c.inter_url;
  S.clip = c; S.obsImg = obs; S.frames = frames; S.frame = 0;
  resetEdits(c.record);
  document.body.dataset.clipId = c.clip_id;
  $("clip-id").textContent = c.clip_id;
  $("narration").textContent = c.narration;
  const ctx = $("context");
  ctx.innerHTML = "";
  c.context.forEach((t) => { const s = document.createElement("span"); s.textContent = t; ctx.appendChild(s); });
  const st = $("clip-status");
  st.textContent = c.status === "todo" ? "to do" : c.status;
  st.dataset.status = c.status;
  $("size").textContent = `(${c.width}\u00d7${c.height} px, ${c.index + 1} of ${c.total})`;
  $("clip-select").value = c.clip_id;
  const scrub = $("scrub");
  scrub.max = String(frames.length - 1);
  showFrame(0);
  if (c.record && c.record.skipped) say("this clip was skipped; annotate it to replace the skip", "");
  else if (c.record) say(`saved ${c.record.annotated_at} by ${c.record.annotator}: correct it and save again`, "");
  changed();
}

async function afterWrite(res, verb) {
  const done = S.clip.clip_id;
  await refreshSession();
  await openClip(res.next || done);
  say(res.next ? `${verb} ${done}` : `${verb} ${done}; every clip of this shard has a record`, "ok");
}

async function save() {
  const why = S.clip && S.clip.width ? incomplete() : "no clip";
  if (why) { say(why, "error"); return; }
  if (!(S.preview && S.preview.key === JSON.stringify(payload()))) {
    say("wait for the converted preview: it is what will be scored", "error"); return;
  }
  if (S.busy) return;
  S.busy = true; drawPreview();
  try {
    const res = await api("/api/annotations", payload());
    await afterWrite(res, "saved");
  } catch (e) {
    say(e.message, "error");
  } finally {
    S.busy = false; drawPreview();
  }
}

async function skip() {
  if (!S.clip || S.busy) return;
  S.busy = true;
  try {
    const res = await api("/api/skip", {clip_id: S.clip.clip_id});
    await afterWrite(res, "skipped");
  } catch (e) {
    say(e.message, "error");
  } finally {
    S.busy = false; drawPreview();
  }
}

function stepClip(delta) {
  if (!S.session || !S.clip) return;
  const ids = S.session.clips.map((c) => c.clip_id);
  const i = ids.indexOf(S.clip.clip_id);
  const j = i + delta;
  if (j >= 0 && j < ids.length) openClip(ids[j]);
}

// ---------------------------------------------------------------- keys and wiring

function onKey(ev) {
  const tn = $("tool-name");
  if (document.activeElement === tn) {
    if (ev.key === "Enter" || ev.key === "Escape") { tn.blur(); ev.preventDefault(); }
    return;
  }
  if (ev.target && ev.target.tagName === "SELECT") return;
  if (ev.ctrlKey || ev.metaKey || ev.altKey) return;
  const actions = {
    "1": () => setMode("contact"),
    "2": () => setMode("trajectory"),
    "h": () => setInteraction("hand"),
    "t": () => setInteraction("tool"),
    "z": undo,
    "c": () => clearPoints(false),
    "C": () => clearPoints(true),
    "s": save,
    "n": skip,
    "ArrowLeft": () => showFrame(S.frame - 1),
    "ArrowRight": () => showFrame(S.frame + 1),
    "Home": () => showFrame(0),
    "End": () => showFrame(S.frames.length - 1),
    " ": togglePlay,
    "[": () => stepClip(-1),
    "]": () => stepClip(1),
    "?": () => { $("help").hidden = !$("help").hidden; },
  };
  const act = actions[ev.key];
  if (act) { ev.preventDefault(); act(); }
}

function wire() {
  const cv = $("obs");
  cv.addEventListener("pointerdown", onPointerDown);
  cv.addEventListener("pointermove", onPointerMove);
  cv.addEventListener("pointerup", onPointerUp);
  cv.addEventListener("pointercancel", () => { S.drag = null; drawObs(); });
  document.addEventListener("keydown", onKey);
  document.querySelectorAll('input[name="mode"]').forEach((r) => r.addEventListener("change", () => setMode(r.value)));
  document.querySelectorAll('input[name="interaction"]').forEach((r) =>
    r.addEventListener("change", () => setInteraction(r.value)));
  const tn = $("tool-name");
  tn.addEventListener("focus", () => { S.toolSnap = snapshot(); });
  tn.addEventListener("change", () => { if (S.toolSnap) pushHistory(S.toolSnap); S.toolSnap = snapshot(); });
  tn.addEventListener("input", () => { S.tool = tn.value; drawPreview(); schedulePreview(); });
  $("undo").addEventListener("click", undo);
  $("clear").addEventListener("click", () => clearPoints(false));
  $("save").addEventListener("click", save);
  $("skip").addEventListener("click", skip);
  $("play").addEventListener("click", togglePlay);
  $("scrub").addEventListener("input", (ev) => showFrame(parseInt(ev.target.value, 10)));
  $("clip-select").addEventListener("change", (ev) => { openClip(ev.target.value); ev.target.blur(); });
  $("prev-clip").addEventListener("click", () => stepClip(-1));
  $("next-clip").addEventListener("click", () => stepClip(1));
  $("help-toggle").addEventListener("click", () => { $("help").hidden = !$("help").hidden; });
  // buttons keep no focus, so that space and the letters stay shortcuts
  document.querySelectorAll("button, input[type=radio], input[type=range], select#step").forEach((b) =>
    b.addEventListener("mouseup", () => b.blur()));
}

async function main() {
  wire();
  try {
    await refreshSession();
  } catch (e) {
    say(e.message, "error");
    return;
  }
  const s = S.session;
  if (!s.clips.length) { say("this shard has no clips", "error"); return; }
  await openClip(s.next || s.clips[0].clip_id);
  document.body.dataset.ready = "1";
}

main();
