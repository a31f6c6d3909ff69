// ROG-Cell operator dashboard: plain JS, no build step.
//
// Tokens: the operator logs in with one or more API tokens (sessionStorage, this tab only); each
// action uses a token whose role may do it (commands and teaching: operator; jobs: mes). Login
// also opens a session (an HttpOnly cookie) that the live streams and the 3-D page use: no token
// ever goes into a URL.
// Live: /api/v1/ws/status (state, phase, joints at a fixed rate) and /api/v1/ws/events (state,
// job, pick, holder events; resumed after a lost connection with ?after_seq=<last seen>).
"use strict";

const API = "/api/v1";
const COMMANDS = ["reset", "start", "stop", "hold", "unhold", "suspend", "unsuspend", "abort", "clear"];
const ACTION_ROLES = { command: ["operator"], teach: ["operator"], job: ["mes"], cancel: ["mes", "operator"] };
const BACKOFF_MIN_MS = 500;
const BACKOFF_MAX_MS = 8000;
const MAX_PICKS = 20;
const CHART_WINDOW_S = 3600;
const CHART_BIN_S = 300;
// What the operator can do about a state that needs attention (the fault banner).
const RECOVERY = {
  Aborted: { title: "Fault: the cell aborted", help: "Find and fix the cause, then Clear (resets latched faults; the arm does not move), Reset and Start.", commands: ["clear"], kind: "error" },
  Aborting: { title: "Fault: the cell is stopping", help: "The robot stops first; then Clear, Reset and Start.", commands: [], kind: "error" },
  Held: { title: "Held: an internal problem", help: "Fix it, then Unhold to go on, or Stop.", commands: ["unhold", "stop"], kind: "error" },
  Suspended: { title: "Suspended: starved", help: "No produce found or no free holder: refill the table or free a holder, then Unsuspend.", commands: ["unsuspend", "stop"], kind: "warn" },
};
const WAITING = {
  tray: { title: "Waiting for a tray", help: "The cell places nothing until the line reports a tray in place (TrayPresent).", kind: "warn" },
  infeed: { title: "Waiting for the infeed", help: "The cell observes once the infeed reports produce ready (InfeedReady).", kind: "warn" },
};

const state = {
  tokens: JSON.parse(sessionStorage.getItem("rogcell.tokens") || "{}"), // role -> token
  lastSeq: 0,
  allowed: [],
  holders: [],
  picks: [],
  streams: {},
  statusTimes: [],
  started: false,
  seqs: [], // the most recent event sequence numbers received (oldest first)
  cell: {}, // the latest known cell (state, reason, allowed, line, ...)
  images: {}, // element id -> object URL of the image it shows
  selected: null, // the pick shown in the detail view: "job_id#attempt"
  holdingProduce: false, // the gripper holds produce: a Reset moves it and needs confirmation
};

const $ = (id) => document.getElementById(id);

function el(tag, attrs = {}, ...children) {
  const node = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (k === "dataset") Object.assign(node.dataset, v);
    else if (k.startsWith("on")) node.addEventListener(k.slice(2), v);
    else node.setAttribute(k, v);
  }
  for (const c of children) node.append(c instanceof Node ? c : document.createTextNode(String(c)));
  return node;
}

// -- messages ------------------------------------------------------------------------------

let messageTimer = null;
function showMessage(text, kind = "info") {
  const box = $("message");
  box.textContent = text;
  box.className = `message message-${kind}`;
  box.hidden = false;
  clearTimeout(messageTimer);
  if (kind !== "error") messageTimer = setTimeout(() => { box.hidden = true; }, 6000);
}

function setConnection(text, ok) {
  const c = $("conn");
  c.textContent = text;
  c.className = `conn ${ok ? "conn-on" : "conn-off"}`;
}

// -- HTTP ----------------------------------------------------------------------------------

function anyToken() {
  return state.tokens.operator || state.tokens.mes || state.tokens.viewer || null;
}

function tokenFor(action) {
  for (const role of ACTION_ROLES[action]) if (state.tokens[role]) return state.tokens[role];
  return null;
}

class ApiProblem extends Error {
  constructor(status, body) {
    super(body && body.detail ? body.detail : `HTTP ${status}`);
    this.status = status;
    this.body = body || {};
  }
}

async function api(method, path, { body, token, headers } = {}) {
  const t = token || anyToken();
  const init = { method, headers: { ...(headers || {}) } };
  if (t) init.headers.Authorization = `Bearer ${t}`;
  if (body !== undefined) {
    init.headers["Content-Type"] = "application/json";
    init.body = JSON.stringify(body);
  }
  let r;
  try {
    r = await fetch(API + path, init);
  } catch (err) {
    throw new ApiProblem(0, { title: "Network error", detail: `the service is not reachable (${err.message})` });
  }
  const text = await r.text();
  let data = null;
  try { data = text ? JSON.parse(text) : null; } catch (_) { data = { detail: text }; }
  if (!r.ok) throw new ApiProblem(r.status, data);
  return data;
}

function describeProblem(action, err) {
  const b = err.body || {};
  if (err.status === 409) {
    const allowed = b.allowed ? ` Allowed now: ${b.allowed.join(", ") || "none"}.` : "";
    const st = b.state ? ` (state ${b.state})` : "";
    return `Refused${st}: ${b.detail || b.title}.${allowed}`;
  }
  if (err.status === 401) return "Not logged in or the token is unknown: log in again.";
  if (err.status === 403) return `Not allowed: ${b.detail || "this token's role may not do this"}.`;
  if (err.status === 422 && b.errors) {
    return `Invalid ${action}: ` + b.errors.map((e) => `${e.loc.slice(1).join(".")}: ${e.msg}`).join("; ");
  }
  return `${action} failed: ${b.detail || err.message}`;
}

// -- login ---------------------------------------------------------------------------------

function saveTokens() {
  sessionStorage.setItem("rogcell.tokens", JSON.stringify(state.tokens));
}

function renderRoles() {
  const ul = $("roles");
  ul.replaceChildren(...Object.keys(state.tokens).map((role) => el("li", { dataset: { role } }, `Logged in as ${role}`)));
  const loggedIn = Object.keys(state.tokens).length > 0;
  $("logout-button").hidden = !loggedIn;
  $("app").hidden = !loggedIn;
  $("job-submit").disabled = !state.tokens.mes;
  $("job-submit").title = state.tokens.mes ? "" : "queuing jobs needs an MES token";
}

async function login(token) {
  let who;
  try {
    who = await api("GET", "/auth/whoami", { token });
  } catch (err) {
    showMessage(err.status === 401 ? "Unknown token." : describeProblem("log in", err), "error");
    return;
  }
  state.tokens[who.role] = token;
  saveTokens();
  renderRoles();
  showMessage(`Logged in as ${who.role}.`);
  await start();
}

// The session cookie (HttpOnly, SameSite=Strict) authenticates the WebSockets and the 3-D page.
async function openSession(token) {
  try {
    await api("POST", "/auth/session", { token });
  } catch (err) {
    showMessage(describeProblem("opening a session", err), "error");
  }
}

async function renewSession() {
  try { await api("POST", "/auth/session"); } catch (_) { /* the reconnect shows why */ }
}

function logout() {
  if (anyToken()) api("DELETE", "/auth/session").catch(() => {});
  state.tokens = {};
  state.started = false;
  state.lastSeq = 0;
  state.seqs = [];
  state.picks = [];
  renderPicks();
  saveTokens();
  stopStreams();
  renderRoles();
  setConnection("Not connected", false);
}

// -- cell ----------------------------------------------------------------------------------

function renderCommands() {
  const box = $("commands");
  if (!box.childElementCount) {
    for (const cmd of COMMANDS) {
      box.append(el("button", { type: "button", dataset: { command: cmd }, onclick: () => sendCommand(cmd) }, cmd));
    }
  }
  const operator = !!state.tokens.operator;
  for (const b of box.querySelectorAll("button")) {
    const ok = state.allowed.includes(b.dataset.command);
    b.hidden = !ok;
    b.disabled = !ok || !operator;
    b.title = operator ? "" : "commands need an operator token";
  }
}

function renderBanner() {
  const c = state.cell;
  const recovery = RECOVERY[c.state];
  const waiting = c.line && c.line.waiting_for ? WAITING[c.line.waiting_for] : null;
  const info = recovery || waiting;
  const banner = $("fault-banner");
  if (!info) {
    banner.hidden = true;
    return;
  }
  banner.hidden = false;
  banner.className = `banner banner-${info.kind}`;
  banner.dataset.state = c.state;
  $("fault-title").textContent = info.title;
  $("fault-reason").textContent = recovery && c.reason ? `Reason: ${c.reason}.` : "";
  $("fault-help").textContent = info.help;
  const operator = !!state.tokens.operator;
  const commands = recovery ? recovery.commands.filter((cmd) => (c.allowed || []).includes(cmd)) : [];
  // Rebuild the buttons only when they change: the cell reports many times a second, and a
  // button replaced under the operator's finger loses the tap.
  const actions = $("fault-actions");
  const key = `${operator}|${commands.join(",")}`;
  if (actions.dataset.key === key) return;
  actions.dataset.key = key;
  actions.replaceChildren(...commands.map((cmd) => el("button", {
    type: "button", dataset: { command: cmd }, onclick: () => sendCommand(cmd),
    ...(operator ? {} : { disabled: "", title: "commands need an operator token" }),
  }, cmd)));
}

function describeLine(line) {
  if (!line || line.source === "none") return "no line (tray always present)";
  const parts = [line.tray_present ? "tray present" : "no tray", line.infeed_ready ? "infeed ready" : "infeed not ready"];
  if (line.tray_full) parts.push("tray full: index requested");
  if (line.tray_capacity) parts.push(`${line.placed_in_tray}/${line.tray_capacity} placed`);
  if (line.waiting_for) parts.push(`waiting for ${line.waiting_for}`);
  return parts.join(", ");
}

function renderCell(c) {
  Object.assign(state.cell, c);
  if (c.line) $("cell-line").textContent = describeLine(c.line);
  if ("speed_override_pct" in c) $("cell-speed").textContent = `${Number(c.speed_override_pct).toFixed(0)} % override`;
  renderBanner();
  $("cell-state").textContent = c.state;
  if ("phase" in c) $("cell-phase").textContent = c.phase || "-";
  if ("job_id" in c) $("cell-job").textContent = c.job_id || "-";
  if ("reason" in c) $("cell-reason").textContent = c.reason || "-";
  if ("queue_length" in c) $("cell-queue").textContent = c.queue_length;
  if ("holding_produce" in c) state.holdingProduce = !!c.holding_produce;
  if (c.counters) $("cell-counters").textContent = `${c.counters.succeeded} ok / ${c.counters.processed} processed`;
  if (c.allowed) {
    state.allowed = c.allowed;
    renderCommands();
  }
}

const PUT_DOWN_QUESTION =
  "Produce is still in the gripper. Reset moves the arm to put it down: into its holder if the " +
  "interrupted pick can be finished, otherwise onto the table spot. Is the cell clear to move?";

async function sendCommand(command, confirmed = false) {
  const token = tokenFor("command");
  if (!token) return showMessage("Commands need an operator token.", "error");
  const body = { command };
  if (command === "reset" && (confirmed || state.holdingProduce)) {
    if (!confirmed && !window.confirm(PUT_DOWN_QUESTION)) return;
    body.confirm_put_down = true;
  }
  try {
    const c = await api("POST", "/cell/commands", { body, token });
    renderCell(c);
    showMessage(`Command ${command} accepted: now ${c.state}.`);
  } catch (err) {
    if (err.status === 409 && err.body.reason === "confirm_put_down" && !body.confirm_put_down) {
      if (window.confirm(PUT_DOWN_QUESTION)) return sendCommand(command, true);
    }
    showMessage(describeProblem(`command ${command}`, err), "error");
    refreshCell();
  }
}

async function refreshCell() {
  try {
    const c = await api("GET", "/cell");
    renderCell(c);
    return c;
  } catch (err) {
    showMessage(describeProblem("reading the cell", err), "error");
    return null;
  }
}

// -- jobs ----------------------------------------------------------------------------------

async function refreshJobs() {
  let page;
  try { page = await api("GET", "/jobs?limit=20"); } catch (err) { return; }
  const rows = page.data.map((j) => {
    const cancellable = j.status === "queued" || j.status === "running";
    return el("tr", { dataset: { job: j.id, status: j.status } },
      el("td", {}, j.id), el("td", { class: `status status-${j.status}` }, j.status), el("td", {}, j.produce),
      el("td", {}, j.holder), el("td", {}, `${j.succeeded}/${j.count}`), el("td", {}, j.reason || ""),
      el("td", {}, cancellable ? el("button", { type: "button", onclick: () => cancelJob(j.id) }, "Cancel") : ""));
  });
  $("job-table").tBodies[0].replaceChildren(...rows);
}

async function submitJob(ev) {
  ev.preventDefault();
  const token = tokenFor("job");
  if (!token) return showMessage("Queuing jobs needs an MES token: log in with one as well.", "error");
  const body = {
    produce: $("job-produce").value,
    holder: $("job-holder").value,
    count: Number($("job-count").value),
    priority: Number($("job-priority").value || 0),
  };
  const key = `dash-${Date.now()}-${Math.random().toString(36).slice(2)}`;
  try {
    const job = await api("POST", "/jobs", { body, token, headers: { "Idempotency-Key": key } });
    showMessage(`Job ${job.id} queued.`);
    refreshJobs();
  } catch (err) {
    showMessage(describeProblem("job", err), "error");
  }
}

async function cancelJob(id) {
  try {
    await api("POST", `/jobs/${encodeURIComponent(id)}/cancel`, { token: tokenFor("cancel") });
    showMessage(`Job ${id} cancelled.`);
  } catch (err) {
    showMessage(describeProblem("cancel", err), "error");
  }
  refreshJobs();
}

// -- picks ---------------------------------------------------------------------------------

function fmt(v, digits, unit) {
  return v === null || v === undefined || Number.isNaN(v) ? "-" : `${Number(v).toFixed(digits)}${unit}`;
}

function addPick(p) {
  state.picks.unshift(p);
  state.picks.length = Math.min(state.picks.length, MAX_PICKS);
  renderPicks();
}

function renderPicks() {
  const rows = state.picks.map((p) => {
    const truth = p.truth || {};
    const phases = el("ul", { class: "phase-chips" }, ...(p.phases || []).map((ph) =>
      el("li", { title: `${ph.phase}: ${fmt(ph.duration_s, 2, " s")}` }, `${ph.phase} ${fmt(ph.duration_s, 1, "s")}`)));
    const key = `${p.job_id}#${p.attempt}`;
    return el("tr", {
      dataset: { job: p.job_id, attempt: String(p.attempt), outcome: p.outcome },
      class: key === state.selected ? "selected" : "",
      tabindex: "0",
      onclick: () => showPick(p.job_id, p.attempt),
      onkeydown: (ev) => { if (ev.key === "Enter") showPick(p.job_id, p.attempt); },
    },
    el("td", { class: "job-id" }, p.job_id), el("td", {}, p.attempt), el("td", { class: `outcome outcome-${p.outcome}` }, p.outcome),
    el("td", {}, p.produce || "-"), el("td", { class: "normal-err" }, fmt(truth.normal_err_deg, 1, "°")),
    el("td", { class: "cycle" }, fmt(p.cycle_s, 2, " s")), el("td", { class: "phases" }, phases),
    el("td", { class: "reason" }, p.reason || ""));
  });
  $("pick-table").tBodies[0].replaceChildren(...rows);
}

// -- pictures ------------------------------------------------------------------------------

async function fetchImage(path) {
  const t = anyToken();
  const r = await fetch(API + path, { headers: t ? { Authorization: `Bearer ${t}` } : {} });
  if (!r.ok) return null;
  return URL.createObjectURL(await r.blob());
}

function showImage(id, url) {
  const img = $(id);
  if (state.images[id]) URL.revokeObjectURL(state.images[id]);
  state.images[id] = url;
  img.src = url;
  img.hidden = false;
}

let observationBusy = false;
let observationAgain = false;
async function refreshObservation() {
  if (observationBusy) { observationAgain = true; return; }
  observationBusy = true;
  try {
    const url = await fetchImage("/cell/observation");
    if (url) {
      showImage("observation-img", url);
      $("observation-note").textContent = `Captured ${new Date().toLocaleTimeString()}.`;
      $("observation-img").dataset.loaded = String(Number($("observation-img").dataset.loaded || 0) + 1);
    }
  } finally {
    observationBusy = false;
  }
  if (observationAgain) { observationAgain = false; refreshObservation(); }
}

async function showPick(jobId, attempt) {
  state.selected = `${jobId}#${attempt}`;
  renderPicks();
  let job;
  try { job = await api("GET", `/jobs/${encodeURIComponent(jobId)}`); } catch (err) {
    return showMessage(describeProblem("reading the pick", err), "error");
  }
  const p = (job.picks || []).find((x) => x.attempt === attempt);
  if (!p) return showMessage(`Pick ${attempt} of job ${jobId} is not stored.`, "error");
  $("pick-detail").hidden = false;
  $("pick-detail").dataset.pick = state.selected;
  $("pick-detail-title").textContent = `Job ${jobId}, attempt ${attempt}: ${p.outcome}`;
  $("pick-detail-reason").textContent = p.reason;
  const plan = p.plan || {};
  const facts = [];
  const add = (k, v) => { if (v !== undefined && v !== null && v !== "") facts.push(el("dt", {}, k), el("dd", {}, v)); };
  add("Produce", p.produce);
  const grasp = plan.grasp || null;
  add("Grasp", grasp ? `${grasp.mode} ${grasp.label}` : "");
  add("Width", grasp ? fmt(grasp.width_m * 1000, 1, " mm") : "");
  add("Holder", plan.holder);
  add("Segments", (plan.segments || []).map((sg) => `${sg.phase} (${sg.kind})`).join(", "));
  add("Place yaw", plan.place_yaw_deg !== undefined ? fmt(plan.place_yaw_deg, 0, "°") : "");
  add("Planning", p.perception && p.perception.plan_ms !== undefined ? fmt(p.perception.plan_ms, 1, " ms") : "");
  add("Perception", p.perception && p.perception.timings_ms ? fmt(p.perception.timings_ms.total, 1, " ms") : "");
  add("Cycle", fmt(p.cycle_s, 2, " s"));
  if (plan.rejections && plan.rejections.length) add("Rejected", `${plan.rejections.length} candidate(s)`);
  $("pick-detail-plan").replaceChildren(...facts);
  $("pick-detail-phases").replaceChildren(...(p.phases || []).map((ph) => el("li", {}, `${ph.phase}: ${fmt(ph.duration_s, 2, " s")}`)));
  const url = await fetchImage(`/jobs/${encodeURIComponent(jobId)}/picks/${attempt}/image`);
  if (url) showImage("pick-detail-img", url);
  else $("pick-detail-img").hidden = true;
}

// -- charts --------------------------------------------------------------------------------

function svg(tag, attrs = {}, text) {
  const node = document.createElementNS("http://www.w3.org/2000/svg", tag);
  for (const [k, v] of Object.entries(attrs)) node.setAttribute(k, v);
  if (text !== undefined) node.textContent = text;
  return node;
}

function axes(box, yLabel, yMax, fmtY) {
  const { x0, x1, y0, y1 } = box;
  const out = [svg("line", { x1: x0, y1: y1, x2: x1, y2: y1, class: "axis" }), svg("line", { x1: x0, y1: y0, x2: x0, y2: y1, class: "axis" })];
  for (const f of [0, 0.5, 1]) {
    const y = y1 - f * (y1 - y0);
    out.push(svg("line", { x1: x0, y1: y, x2: x1, y2: y, class: "grid" }));
    out.push(svg("text", { x: x0 - 4, y: y + 4, "text-anchor": "end", class: "tick" }, fmtY(f * yMax)));
  }
  out.push(svg("text", { x: x0, y: y1 + 14, class: "tick" }, "-60 min"));
  out.push(svg("text", { x: x1, y: y1 + 14, "text-anchor": "end", class: "tick" }, "now"));
  out.push(svg("text", { x: x0, y: y0 - 6, class: "tick" }, yLabel));
  return out;
}

async function refreshCharts() {
  let page;
  try { page = await api("GET", `/picks?since_s=${CHART_WINDOW_S}`); } catch (err) { return; }
  const now = Date.now() / 1000;
  const box = { x0: 40, x1: 350, y0: 18, y1: 125 };
  const xOf = (t) => box.x0 + ((t - (now - CHART_WINDOW_S)) / CHART_WINDOW_S) * (box.x1 - box.x0);
  const bins = Math.round(CHART_WINDOW_S / CHART_BIN_S);
  const ok = new Array(bins).fill(0);
  const all = new Array(bins).fill(0);
  const cycles = [];
  for (const p of page.data) {
    const i = Math.min(bins - 1, Math.max(0, Math.floor((p.started_at - (now - CHART_WINDOW_S)) / CHART_BIN_S)));
    if (p.outcome === "interrupted") continue;
    all[i] += 1;
    if (p.outcome === "success" || p.outcome === "placed") ok[i] += 1;
    if (p.cycle_s !== null) cycles.push([p.started_at, p.cycle_s]);
  }
  const success = $("chart-success");
  const bars = [];
  const w = (box.x1 - box.x0) / bins;
  for (let i = 0; i < bins; i++) {
    if (!all[i]) continue;
    const rate = ok[i] / all[i];
    const h = rate * (box.y1 - box.y0);
    bars.push(svg("rect", { x: box.x0 + i * w + 1, y: box.y1 - h, width: w - 2, height: Math.max(h, 1), class: "bar", "data-rate": rate.toFixed(3) },
    ));
    bars[bars.length - 1].append(svg("title", {}, `${ok[i]}/${all[i]} succeeded`));
  }
  success.replaceChildren(...axes(box, "success %", 100, (v) => v.toFixed(0)), ...bars);
  const cycle = $("chart-cycle");
  const yMax = Math.max(10, ...cycles.map((c) => c[1]));
  const dots = cycles.map(([t, c]) => svg("circle", { cx: xOf(t).toFixed(1), cy: (box.y1 - (c / yMax) * (box.y1 - box.y0)).toFixed(1), r: 3, class: "dot" }));
  cycle.replaceChildren(...axes(box, "cycle s", yMax, (v) => v.toFixed(0)), ...dots);
  const n = all.reduce((a, b) => a + b, 0);
  const k = ok.reduce((a, b) => a + b, 0);
  const median = cycles.length ? cycles.map((c) => c[1]).sort((a, b) => a - b)[Math.floor(cycles.length / 2)] : null;
  $("chart-summary").textContent = n ? `${k}/${n} picks succeeded (${((100 * k) / n).toFixed(0)} %), median cycle ${fmt(median, 2, " s")}.` : "No picks in the last hour.";
}

// -- holders -------------------------------------------------------------------------------

async function refreshHolders() {
  let page;
  try { page = await api("GET", "/holders"); } catch (err) { return; }
  state.holders = page.data;
  const rows = page.data.map((h) => el("tr", { dataset: { holder: h.id } },
    el("td", {}, h.id), el("td", { class: "holder-point" }, h.p_base_g_star_m.map((v) => v.toFixed(3)).join(", ")),
    el("td", {}, fmt(h.radius_m * 1000, 0, " mm")), el("td", { class: "holder-source" }, h.source),
    el("td", {}, el("button", { type: "button", class: "teach", onclick: () => teach(h.id, h.radius_m) }, "Teach here"))));
  $("holder-table").tBodies[0].replaceChildren(...rows);
  const select = $("job-holder");
  const current = select.value;
  select.replaceChildren(...page.data.map((h) => el("option", { value: h.id }, h.id)));
  if (page.data.some((h) => h.id === current)) select.value = current;
}

async function teach(id, radius) {
  const token = tokenFor("teach");
  if (!token) return showMessage("Teaching needs an operator token.", "error");
  try {
    const h = await api("POST", `/holders/${encodeURIComponent(id)}/teach`, { body: { radius_m: radius || 0.03 }, token });
    showMessage(`Holder ${h.id} taught at ${h.p_base_g_star_m.map((v) => v.toFixed(3)).join(", ")} m.`);
  } catch (err) {
    showMessage(describeProblem(`teaching ${id}`, err), "error");
  }
  refreshHolders();
}

// -- live streams --------------------------------------------------------------------------

class Stream {
  constructor(name, url, onMessage) {
    this.name = name;
    this.url = url; // function: the URL for the next connection
    this.onMessage = onMessage;
    this.delay = BACKOFF_MIN_MS;
    this.closed = false;
    this.connected = false;
    this.connect();
  }

  connect() {
    if (this.closed) return;
    const ws = new WebSocket(this.url());
    this.ws = ws;
    let opened = false;
    ws.onopen = () => {
      opened = true;
      this.connected = true;
      this.delay = BACKOFF_MIN_MS;
      updateConnection();
    };
    ws.onmessage = (ev) => this.onMessage(JSON.parse(ev.data));
    ws.onclose = (ev) => {
      this.connected = false;
      if (this.closed) return;
      const wait = this.delay;
      this.delay = Math.min(this.delay * 2, BACKOFF_MAX_MS);
      const why = ev.code === 1008 ? "session refused" : ev.reason || `code ${ev.code}`;
      setConnection(`Connection lost (${this.name}: ${why}); reconnecting in ${(wait / 1000).toFixed(1)} s`, false);
      // Refused before it opened: the service may have restarted (sessions live in its memory), so
      // the next try asks for a new session first.
      this.timer = setTimeout(async () => {
        if (!opened && anyToken()) await renewSession();
        this.connect();
      }, wait);
    };
  }

  close() {
    this.closed = true;
    clearTimeout(this.timer);
    if (this.ws) this.ws.close();
  }
}

function wsUrl(path, params) {
  // The session cookie authenticates the socket: the URL carries no token.
  const proto = location.protocol === "https:" ? "wss:" : "ws:";
  const q = new URLSearchParams(params);
  const query = q.toString();
  return `${proto}//${location.host}${API}${path}${query ? `?${query}` : ""}`;
}

function updateConnection() {
  const streams = Object.values(state.streams);
  if (streams.length && streams.every((s) => s.connected)) setConnection("Live", true);
}

function onStatus(m) {
  renderCell(m);
  $("cell-tcp").textContent = m.p_base_co_m.map((v) => v.toFixed(3)).join(", ") + " m";
  const now = performance.now();
  state.statusTimes.push(now);
  while (state.statusTimes.length && now - state.statusTimes[0] > 2000) state.statusTimes.shift();
  $("status-rate").textContent = `status ${(state.statusTimes.length / 2).toFixed(0)} Hz`;
}

function onEvent(m) {
  if (m.type === "gap") {
    showMessage(`Events ${m.from_seq}–${m.to_seq} are no longer stored; showing what followed.`, "info");
    return;
  }
  if (m.type !== "event") return;
  if (m.seq <= state.lastSeq) return; // already seen (a replay overlapping what we had)
  state.lastSeq = m.seq;
  state.seqs.push(m.seq);
  if (state.seqs.length > 1000) state.seqs.shift();
  const d = m.data || {};
  switch (m.kind) {
    case "state":
      renderCell({ state: d.state, phase: $("cell-phase").textContent, job_id: $("cell-job").textContent, reason: d.reason, allowed: d.allowed });
      if (d.state === "Stopped" || d.state === "Aborted" || d.state === "Held") refreshCell();
      break;
    case "job":
      refreshJobs();
      refreshCell();
      break;
    case "pick":
      addPick(d);
      refreshObservation();
      refreshCharts();
      break;
    case "perception":
      refreshObservation();
      break;
    case "line":
      renderCell({ state: state.cell.state, line: d });
      break;
    case "speed":
      renderCell({ state: state.cell.state, speed_override_pct: d.speed_override_pct });
      break;
    case "holder":
      refreshHolders();
      break;
    case "fault":
      showMessage(`Fault: ${d.reason}`, "error");
      break;
    default:
      break;
  }
}

// One start at a time: a log-in while an earlier start still waits on the service replaces it
// (``generation``), so no stale start installs streams and none is left with the page showing
// "Live" over closed streams. A start that cannot reach the service tries again, backing off as
// the streams do.
const starting = { generation: 0, timer: null, delay: BACKOFF_MIN_MS };

function stopStreams() {
  starting.generation += 1;
  clearTimeout(starting.timer);
  for (const s of Object.values(state.streams)) s.close();
  state.streams = {};
}

async function start() {
  stopStreams();
  const generation = starting.generation;
  const current = () => generation === starting.generation;
  setConnection("Connecting…", false);
  await openSession(anyToken());
  if (!current()) return;
  let c;
  try {
    c = await api("GET", "/cell");
  } catch (err) {
    if (!current()) return;
    if (err.status === 401 || err.status === 403) {
      setConnection(`Not connected: ${describeProblem("reading the cell", err)}`, false);
      return;
    }
    const wait = starting.delay;
    starting.delay = Math.min(starting.delay * 2, BACKOFF_MAX_MS);
    setConnection(`Not connected: ${err.message}; retrying in ${(wait / 1000).toFixed(1)} s`, false);
    starting.timer = setTimeout(() => { if (current()) start(); }, wait);
    return;
  }
  starting.delay = BACKOFF_MIN_MS;
  renderCell(c);
  if (!state.started) {
    state.lastSeq = Math.max(0, c.last_seq - 200); // replay the recent picks once
    state.started = true;
  }
  await Promise.all([refreshJobs(), refreshHolders(), refreshScene(), refreshCharts(), refreshObservation()]);
  if (!current()) return;
  state.streams = {
    status: new Stream("status", () => wsUrl("/ws/status", {}), onStatus),
    events: new Stream("events", () => wsUrl("/ws/events", { after_seq: String(state.lastSeq) }), onEvent),
  };
}

async function refreshScene() {
  let s;
  try { s = await api("GET", "/scene"); } catch (err) { return; }
  const frame = $("scene-frame");
  if (s.running) {
    $("scene-note").textContent = "Live 3-D scene (drag to orbit). Its side panel needs an operator token for commands.";
    if (!frame.getAttribute("src")) frame.setAttribute("src", `${s.url}?hideViserLogo`);
    frame.hidden = false;
  } else {
    $("scene-note").textContent = "The 3-D scene is not running (viewer.enabled is off or it failed to start).";
    frame.hidden = true;
  }
}

// -- wiring --------------------------------------------------------------------------------

document.addEventListener("DOMContentLoaded", async () => {
  $("login-form").addEventListener("submit", (ev) => {
    ev.preventDefault();
    const t = $("token").value.trim();
    $("token").value = "";
    if (t) login(t);
  });
  $("logout-button").addEventListener("click", logout);
  $("job-form").addEventListener("submit", submitJob);
  $("teach-form").addEventListener("submit", (ev) => {
    ev.preventDefault();
    const id = $("teach-id").value.trim();
    if (id) teach(id, 0.03);
  });
  renderCommands();
  renderRoles();
  try {
    const h = await fetch(`${API}/health`).then((r) => r.json());
    $("cell-name").textContent = h.cell;
  } catch (_) { /* shown by the streams */ }
  if (anyToken()) start();
});

window.rogcell = { state, start, sendCommand, refreshCell, refreshCharts, showPick };
