// cocoa dashboard: a single page over the /v1 API. Hash routes: `#/` (missions) and
// `#/missions/{id}` (one mission). Everything is drawn here, with no library and no network
// access beyond the daemon that served the page.
//
// When the daemon has API tokens, the first 401 shows a token form instead of the views; the
// token is kept in this tab's sessionStorage (key `cocoa.token`; never a URL, a cookie or
// localStorage) and sent as `Authorization: Bearer` on every API call.
"use strict";

// What the page polls, and how often. The HTTP benchmark reads this object from the served
// script (the line after the begin marker, to the end marker) as JSON, so it must stay JSON.
// A path's `{name}` is replaced by that value, URI-encoded; see apiPath.
// polling definition: begin
const POLLING = {
  "poll_ms": 2000,
  "model_min_ms": 4000,
  "grid": 15,
  "point_scale": 1000,
  "paths": {
    "missions": "/v1/missions?limit=1000",
    "mission": "/v1/missions/{id}",
    "trials": "/v1/missions/{id}/trials?limit=1000",
    "model": "/v1/missions/{id}/model?points={points}&space=raw&task={task}"
  }
};
// polling definition: end
const POLL_MS = POLLING.poll_ms;
const MODEL_MIN_MS = POLLING.model_min_ms; // the model is re-read at most this often (it searches allocations)
const GRID = POLLING.grid;
const RECENT = 10;
const SVG_NS = "http://www.w3.org/2000/svg";
const TOKEN_KEY = "cocoa.token";
const VIEWS = ["token-view", "list-view", "mission-view", "error-view"];

// ---------------------------------------------------------------- helpers

function el(tag, attrs, ...children) {
  const node = document.createElement(tag);
  setAttrs(node, attrs);
  for (const child of children.flat(Infinity)) {
    if (child === null || child === undefined) continue;
    node.append(child instanceof Node ? child : document.createTextNode(String(child)));
  }
  return node;
}

function svgEl(tag, attrs, text) {
  const node = document.createElementNS(SVG_NS, tag);
  setAttrs(node, attrs);
  if (text !== undefined) node.textContent = String(text);
  return node;
}

function setAttrs(node, attrs) {
  if (!attrs) return;
  for (const [k, v] of Object.entries(attrs)) {
    if (v === null || v === undefined || v === false) continue;
    if (k === "onclick") node.addEventListener("click", v);
    else node.setAttribute(k, v === true ? "" : String(v));
  }
}

function fmt(x, digits = 2) {
  if (x === null || x === undefined || Number.isNaN(x)) return "–";
  const a = Math.abs(x);
  if (a !== 0 && (a >= 1e5 || a < 1e-3)) return x.toExponential(2);
  return x.toFixed(digits).replace(/\.?0+$/, "") || "0";
}

/// The path `POLLING.paths[name]` with each `{key}` replaced by `vars[key]`, then each of
/// `optional`'s parameters whose value is not null appended as `&key=value`, in order (values
/// URI-encoded).
function apiPath(name, vars, optional) {
  let path = POLLING.paths[name].replace(/\{(\w+)\}/g, (_, key) => encodeURIComponent(String(vars[key])));
  for (const [key, value] of Object.entries(optional || {})) {
    if (value !== null && value !== undefined) path += `&${key}=${encodeURIComponent(String(value))}`;
  }
  return path;
}

function fmtTime(text) {
  if (!text) return "–";
  const d = new Date(text);
  return Number.isNaN(d.getTime()) ? text : d.toLocaleString();
}

// ---------------------------------------------------------------- API token

let memoryToken = null; // only if sessionStorage is unavailable: then the token lives in this page
let authEpoch = 0; // bumped whenever the token changes or the form is shown
let accepted = false; // the API answered the current token (or none) with something other than 401
let wanted = null; // the view the route asks for, shown once `accepted`

function readToken() {
  try { return sessionStorage.getItem(TOKEN_KEY) ?? memoryToken; } catch (_) { return memoryToken; }
}

function storeToken(token) {
  try { sessionStorage.setItem(TOKEN_KEY, token); } catch (_) { memoryToken = token; }
  authEpoch += 1;
  accepted = false;
  updateForget();
}

function clearToken() {
  try { sessionStorage.removeItem(TOKEN_KEY); } catch (_) { /* nothing stored */ }
  memoryToken = null;
  authEpoch += 1;
  accepted = false;
  updateForget();
}

function updateForget() {
  document.getElementById("forget-token").hidden = readToken() === null;
}

/// Stops polling, drops what the page has drawn, and shows the token form (with `message`, an
/// error unless `info`).
function askForToken(message, info) {
  stop();
  clearData();
  authEpoch += 1;
  accepted = false;
  document.title = "cocoa: API token";
  const note = document.getElementById("token-message");
  note.textContent = message || "";
  note.hidden = !message;
  note.classList.toggle("info", !!info);
  setStatus("API token needed", !info && !!message);
  const input = document.getElementById("token-input");
  input.value = "";
  show("token-view");
  input.focus();
}

/// Handles the API's authentication answers: true when `err` was a 401 or a 403 (polling stops).
function authFailed(err) {
  if (err.status === 401) {
    if (err.token !== null && readToken() === err.token) clearToken();
    askForToken(err.token === null ? null
      : `The daemon refused this token (${err.detail}). Enter another one.`);
    return true;
  }
  if (err.status === 403) {
    stop();
    setStatus("forbidden", true);
    showError(err.token === null
      ? `The daemon refuses this request (${err.detail}).`
      : `This token may not read this (${err.detail}). Use a token with the read scope, or forget this one.`);
    return true;
  }
  return false;
}

document.addEventListener("DOMContentLoaded", () => {
  updateForget();
  document.getElementById("token-form").addEventListener("submit", (ev) => {
    ev.preventDefault();
    const input = document.getElementById("token-input");
    const token = input.value.trim();
    const note = document.getElementById("token-message");
    if (!/^[\x21-\x7e]+$/.test(token)) {
      note.textContent = token ? "A token is one word of letters, digits and underscores (cocoa_…)." : "Enter a token.";
      note.classList.remove("info");
      note.hidden = false;
      input.focus();
      return;
    }
    input.value = "";
    note.hidden = true;
    storeToken(token);
    setStatus("checking the token…");
    route(); // the form stays until the API accepts the token
  });
  document.getElementById("forget-token").addEventListener("click", () => {
    clearToken();
    askForToken("Token forgotten: it is no longer stored in this tab.", true);
  });
});

// ---------------------------------------------------------------- API

async function getJson(path) {
  const token = readToken();
  const epoch = authEpoch;
  const headers = { Accept: "application/json" };
  if (token !== null) headers.Authorization = `Bearer ${token}`;
  const response = await fetch(path, { headers, cache: "no-store", credentials: "omit" });
  if (response.status !== 401 && epoch === authEpoch && !accepted) {
    accepted = true;
    if (wanted) reveal(wanted);
  }
  if (!response.ok) {
    let detail = response.statusText;
    try {
      const body = await response.json();
      detail = body.detail || body.title || detail;
    } catch (_) { /* not JSON */ }
    const err = new Error(`${response.status} ${detail}`);
    err.status = response.status;
    err.detail = detail;
    err.token = token;
    throw err;
  }
  return response.json();
}

function setStatus(text, isError) {
  const node = document.getElementById("status");
  node.textContent = text;
  node.classList.toggle("error", !!isError);
}

/// Shows view `id`; a data view waits until the API has accepted the token (or needs none).
function show(id) {
  wanted = id;
  if (accepted || id === "token-view") reveal(id);
}

function reveal(id) {
  for (const view of VIEWS) {
    document.getElementById(view).hidden = view !== id;
  }
}

/// Empties everything drawn from API data (after the token is forgotten or refused).
function clearData() {
  list.missions = [];
  current = null;
  document.getElementById("missions-table").tBodies[0].replaceChildren();
  document.getElementById("missions-empty").hidden = true;
  for (const id of ["rewards-table", "coalition-table"]) {
    const table = document.getElementById(id);
    table.tHead.replaceChildren();
    table.tBodies[0].replaceChildren();
  }
  document.getElementById("utilisation-table").tBodies[0].replaceChildren();
  for (const id of ["curve", "heatmaps", "heat-x", "heat-y"]) document.getElementById(id).replaceChildren();
  for (const id of ["heat-x", "heat-y"]) delete document.getElementById(id).dataset.key;
  for (const id of ["mission-name", "mission-strategy", "mission-horizon", "team-version",
    "heat-caption", "utilisation-caption", "error-text"]) document.getElementById(id).textContent = "";
  document.getElementById("trial-count").textContent = "0";
  document.getElementById("best-total").textContent = "–";
  document.getElementById("best-predicted").textContent = "–";
}

function showError(text) {
  document.getElementById("error-text").textContent = text;
  show("error-view");
}

// ---------------------------------------------------------------- routing and polling

let timer = null;
let generation = 0; // bumped on every navigation; stale polls drop their results

/// Stops polling: results still in flight are dropped.
function stop() {
  generation += 1;
  if (timer) clearTimeout(timer);
  timer = null;
}

function route() {
  stop();
  const hash = location.hash || "#/";
  const m = hash.match(/^#\/missions\/(\d+)\/?$/);
  if (m) {
    startMission(Number(m[1]), generation);
  } else {
    startList(generation);
  }
}

function schedule(gen, fn) {
  if (gen !== generation) return;
  timer = setTimeout(() => fn(gen), POLL_MS);
}

window.addEventListener("hashchange", route);
window.addEventListener("DOMContentLoaded", route);

// ---------------------------------------------------------------- missions list

const list = { missions: [], sort: "updated_at", dir: -1 };

function startList(gen) {
  document.title = "cocoa: missions";
  show("list-view");
  pollList(gen);
}

async function pollList(gen) {
  try {
    const missions = [];
    let after = null;
    do {
      const body = await getJson(apiPath("missions", {}, { after }));
      missions.push(...body.missions);
      after = body.next_after ?? null;
    } while (after !== null);
    if (gen !== generation) return;
    list.missions = missions;
    renderList();
    setStatus(`updated ${new Date().toLocaleTimeString()}`);
  } catch (err) {
    if (gen !== generation) return;
    if (authFailed(err)) return;
    setStatus(`cannot read missions: ${err.message}`, true);
  }
  schedule(gen, pollList);
}

function renderList() {
  const table = document.getElementById("missions-table");
  for (const th of table.querySelectorAll("th[data-sort]")) {
    th.classList.toggle("sorted-asc", th.dataset.sort === list.sort && list.dir > 0);
    th.classList.toggle("sorted-desc", th.dataset.sort === list.sort && list.dir < 0);
  }
  const key = list.sort;
  const rows = [...list.missions].sort((a, b) => {
    const x = a[key];
    const y = b[key];
    if (x === y) return a.id - b.id;
    if (x === null || x === undefined) return 1; // missing values last either way
    if (y === null || y === undefined) return -1;
    const c = typeof x === "string" ? x.localeCompare(y) : x - y;
    return c * list.dir;
  });
  const body = table.tBodies[0];
  body.replaceChildren(...rows.map((m) => {
    const href = `#/missions/${m.id}`;
    return el("tr", { "data-mission-id": m.id, onclick: () => { location.hash = href; } },
      el("td", null, el("a", { href }, m.name)),
      el("td", null, m.strategy),
      el("td", { class: "num" }, m.robots),
      el("td", { class: "num" }, `${m.trials_completed} / ${m.horizon}`),
      el("td", { class: "num" }, fmt(m.best_total)),
      el("td", null, fmtTime(m.updated_at)));
  }));
  document.getElementById("missions-empty").hidden = rows.length > 0;
}

document.addEventListener("DOMContentLoaded", () => {
  for (const th of document.querySelectorAll("#missions-table th[data-sort]")) {
    th.addEventListener("click", () => {
      if (list.sort === th.dataset.sort) list.dir = -list.dir;
      else { list.sort = th.dataset.sort; list.dir = th.dataset.sort === "name" || th.dataset.sort === "strategy" ? 1 : -1; }
      renderList();
    });
  }
  for (const id of ["heat-x", "heat-y"]) {
    document.getElementById(id).addEventListener("change", () => {
      if (current) { current.heatKey = null; refreshModel(current, current.gen, true); }
    });
  }
});

// ---------------------------------------------------------------- one mission

let current = null; // state of the mission being shown

function startMission(id, gen) {
  current = {
    id, gen, mission: null, trials: new Map(), revision: null,
    model: null, heat: null, heatKey: null, modelAt: 0, modelCompleted: -1, modelBusy: false,
  };
  show("mission-view");
  document.getElementById("mission-name").textContent = `Mission ${id}`;
  pollMission(gen);
}

/// Reads every trial page (cursor `after`) of the trials changed since revision `since` (null:
/// every trial), merging into `state.trials`; returns the revision of the first page.
async function readTrials(state, since) {
  let after = null;
  let revision = null;
  for (;;) {
    const page = await getJson(apiPath("trials", { id: state.id }, { since_revision: since, after }));
    if (revision === null) revision = page.revision;
    for (const t of page.trials) state.trials.set(t.number, t);
    if (page.next_after === null || page.next_after === undefined) return revision;
    after = page.next_after;
  }
}

async function pollMission(gen) {
  const state = current;
  try {
    const mission = await getJson(apiPath("mission", { id: state.id }));
    if (gen !== generation) return;
    if (state.revision === null) {
      // First read: every trial. The revision kept is the one the server read before the
      // trials, so a change racing this read comes again with the next poll.
      const revision = await readTrials(state, null);
      state.revision = revision === null ? mission.revision : revision;
    } else if (mission.revision !== state.revision) {
      const revision = await readTrials(state, state.revision);
      if (revision !== null) state.revision = revision;
    }
    if (gen !== generation) return;
    state.mission = mission;
    renderMission(state);
    refreshModel(state, gen, false);
    setStatus(`revision ${state.revision}, updated ${new Date().toLocaleTimeString()}`);
  } catch (err) {
    if (gen !== generation) return;
    if (authFailed(err)) return;
    if (err.status === 404) {
      showError(err.token === null ? `No mission ${state.id}.` : `No mission ${state.id}, or this token may not see it.`);
      return;
    }
    setStatus(`cannot read mission: ${err.message}`, true);
  }
  schedule(gen, pollMission);
}

function sortedTrials(state) {
  return [...state.trials.values()].sort((a, b) => a.number - b.number);
}

function completedTrials(state) {
  return sortedTrials(state).filter((t) => t.status === "completed" && t.total !== null);
}

function teamOf(state, version) {
  const teams = state.mission.teams || [];
  return teams.find((t) => t.version === version) || state.mission.team;
}

/// Sum over species of count × trait value, per trait of the mission.
function teamTotals(mission) {
  return mission.traits.map((_, k) =>
    mission.team.species.reduce((s, sp) => s + sp.count * (sp.traits[k] || 0), 0));
}

function renderMission(state) {
  const m = state.mission;
  document.title = `cocoa: ${m.name}`;
  document.getElementById("mission-name").textContent = m.name;
  document.getElementById("mission-strategy").textContent = m.strategy;
  document.getElementById("trial-count").textContent = String(m.trials_completed);
  document.getElementById("mission-horizon").textContent = String(m.horizon);
  document.getElementById("best-total").textContent = fmt(m.best_total);
  document.getElementById("team-version").textContent = String(m.team.version);
  renderRules(m);
  renderTraitSelects(state);
  renderCurve(state);
  renderRewards(state);
  renderCoalitions(state);
  renderUtilisation(state);
  if (state.heat) renderHeat(state);
}

// The mission's rules in words, one line per task that has any, and deploy_all.
function ruleLines(constraints) {
  const lines = [];
  for (const [task, r] of Object.entries(constraints.tasks || {})) {
    const parts = [];
    const robots = (n) => `${n} robot${n === 1 ? "" : "s"}`;
    if (r.min_robots !== undefined && r.max_robots !== undefined) parts.push(`${r.min_robots}–${robots(r.max_robots)}`);
    else if (r.min_robots !== undefined) parts.push(`at least ${robots(r.min_robots)}`);
    else if (r.max_robots !== undefined) parts.push(`at most ${robots(r.max_robots)}`);
    for (const [species, b] of Object.entries(r.species || {})) {
      if (b.max === 0) parts.push(`no ${species}`);
      else if (b.min !== undefined && b.max !== undefined) parts.push(`${b.min}–${b.max} ${species}`);
      else if (b.min !== undefined) parts.push(`at least ${b.min} ${species}`);
      else if (b.max !== undefined) parts.push(`at most ${b.max} ${species}`);
    }
    for (const [name, v] of Object.entries(r.min_traits || {})) parts.push(`${name} ≥ ${fmt(v)}`);
    if (parts.length) lines.push(`${task}: ${parts.join(", ")}`);
  }
  if (constraints.deploy_all) lines.push("every robot deployed");
  return lines;
}

function renderRules(mission) {
  const lines = ruleLines(mission.constraints || {});
  document.getElementById("rules").hidden = lines.length === 0;
  document.getElementById("rules-list").replaceChildren(...lines.map((l) => el("li", null, l)));
}

// ---------------------------------------------------------------- learning curve

function niceTicks(lo, hi, n) {
  const span = hi - lo || 1;
  const step0 = span / n;
  const mag = Math.pow(10, Math.floor(Math.log10(step0)));
  const step = [1, 2, 5, 10].map((f) => f * mag).find((s) => s >= step0) || step0;
  const ticks = [];
  for (let v = Math.ceil(lo / step) * step; v <= hi + 1e-9; v += step) ticks.push(v);
  return ticks;
}

function renderCurve(state) {
  const svg = document.getElementById("curve");
  const W = 800, H = 280, L = 56, R = 12, T = 12, B = 28;
  const done = completedTrials(state);
  const predicted = state.model ? state.model.best_predicted_total : null;
  const ys = done.map((t) => t.total);
  if (predicted !== null && predicted !== undefined && Number.isFinite(predicted)) ys.push(predicted);
  let yLo = ys.length ? Math.min(0, ...ys) : 0;
  let yHi = ys.length ? Math.max(...ys) : 1;
  if (yHi <= yLo) yHi = yLo + 1;
  yHi += (yHi - yLo) * 0.05;
  const xHi = Math.max(2, ...sortedTrials(state).map((t) => t.number));
  const sx = (x) => L + ((x - 1) / (xHi - 1)) * (W - L - R);
  const sy = (y) => H - B - ((y - yLo) / (yHi - yLo)) * (H - T - B);

  const nodes = [];
  for (const v of niceTicks(yLo, yHi, 5)) {
    nodes.push(svgEl("line", { class: "grid", x1: L, x2: W - R, y1: sy(v), y2: sy(v) }));
    nodes.push(svgEl("text", { x: L - 6, y: sy(v) + 4, "text-anchor": "end" }, fmt(v)));
  }
  for (const v of niceTicks(1, xHi, 8).filter((v) => Number.isInteger(v))) {
    nodes.push(svgEl("text", { x: sx(v), y: H - B + 16, "text-anchor": "middle" }, v));
  }
  nodes.push(svgEl("line", { class: "axis", x1: L, x2: L, y1: T, y2: H - B }));
  nodes.push(svgEl("line", { class: "axis", x1: L, x2: W - R, y1: H - B, y2: H - B }));
  for (const team of (state.mission.teams || []).slice(1)) {
    const x = sx(team.first_trial);
    const line = svgEl("line", { class: "team-line", x1: x, x2: x, y1: T, y2: H - B, "data-team-version": team.version });
    line.append(svgEl("title", null, `team v${team.version} from trial ${team.first_trial}`));
    nodes.push(line);
  }
  if (predicted !== null && predicted !== undefined && Number.isFinite(predicted)) {
    const line = svgEl("line", { class: "pred-line", x1: L, x2: W - R, y1: sy(predicted), y2: sy(predicted) });
    line.append(svgEl("title", null, `model's best predicted total ${fmt(predicted)}`));
    nodes.push(line);
  }
  let best = -Infinity;
  const path = [];
  for (const t of done) {
    const before = best;
    best = Math.max(best, t.total);
    if (path.length === 0) path.push(`M${sx(t.number)},${sy(best)}`);
    else {
      path.push(`H${sx(t.number)}`);
      if (best !== before) path.push(`V${sy(best)}`);
    }
  }
  if (path.length) {
    path.push(`H${sx(xHi)}`);
    nodes.push(svgEl("path", { class: "best-line", d: path.join("") }));
  }
  for (const t of done) {
    const c = svgEl("circle", { class: "obs", cx: sx(t.number), cy: sy(t.total), r: 3.5, "data-trial": t.number });
    c.append(svgEl("title", null, `trial ${t.number}: ${fmt(t.total)}`));
    nodes.push(c);
  }
  if (!done.length) {
    nodes.push(svgEl("text", { x: W / 2, y: H / 2, "text-anchor": "middle" }, "no completed trial yet"));
  }
  svg.replaceChildren(...nodes);
}

// ---------------------------------------------------------------- per-task rewards

function renderRewards(state) {
  const table = document.getElementById("rewards-table");
  const tasks = state.mission.tasks;
  table.tHead.replaceChildren(el("tr", null, el("th", null, "Trial"),
    tasks.map((t) => el("th", { class: "num" }, t)), el("th", { class: "num" }, "Total")));
  const recent = completedTrials(state).slice(-RECENT).reverse();
  table.tBodies[0].replaceChildren(...recent.map((t) =>
    el("tr", { "data-trial": t.number }, el("td", null, t.number),
      t.coalition.map((c) => el("td", {
        class: "num", "data-task": c.task,
        title: `predicted ${fmt(c.predicted_mean)} ± ${fmt(c.predicted_std)}`,
      }, fmt(c.reward), el("span", { class: "muted" }, ` (${fmt(c.predicted_mean)}±${fmt(c.predicted_std)})`))),
      el("td", { class: "num" }, fmt(t.total)))));
  if (!recent.length) {
    table.tBodies[0].replaceChildren(el("tr", null, el("td", { colspan: tasks.length + 2, class: "muted" }, "no completed trial yet")));
  }
}

// ---------------------------------------------------------------- coalitions

/// Pending trials and the most recent others, newest first.
function shownTrials(state) {
  const all = sortedTrials(state);
  const pending = all.filter((t) => t.status === "pending");
  const others = all.filter((t) => t.status !== "pending").slice(-RECENT);
  return [...pending, ...others].sort((a, b) => b.number - a.number);
}

function speciesNames(state, trials) {
  const names = state.mission.team.species.map((s) => s.name);
  for (const t of trials) {
    for (const s of teamOf(state, t.team_version).species) if (!names.includes(s.name)) names.push(s.name);
  }
  return names;
}

/// Names of a target row's columns: the model's traits (those some robot has) if they fit.
function targetNames(state, row) {
  if (state.model && state.model.traits && state.model.traits.length === row.length) return state.model.traits;
  return state.mission.traits.length === row.length ? state.mission.traits : null;
}

function renderCoalitions(state) {
  const table = document.getElementById("coalition-table");
  const tasks = state.mission.tasks;
  const trials = shownTrials(state);
  const species = speciesNames(state, trials);
  table.tHead.replaceChildren(
    el("tr", null, el("th", { rowspan: 2 }, "Trial"), el("th", { rowspan: 2 }, "Status"),
      tasks.map((t) => el("th", { colspan: species.length + 1 }, t)),
      el("th", { rowspan: 2, class: "num" }, "Total")),
    el("tr", null, tasks.map(() => [
      species.map((s) => el("th", { class: "num" }, s)),
      el("th", { title: "trait aggregate (raw units) and the strategy's normalised target" },
        `traits (${state.mission.traits.join(" · ")})`),
    ])));
  table.tBodies[0].replaceChildren(...trials.map((t) => {
    const cells = [];
    t.coalition.forEach((c, m) => {
      for (const s of species) {
        cells.push(el("td", { class: "num", "data-task": c.task, "data-species": s }, c.robots[s] || 0));
      }
      const agg = state.mission.traits.map((name) => fmt(c.traits[name])).join(" · ");
      const aggTitle = state.mission.traits.map((name) => `${name} ${fmt(c.traits[name])}`).join(", ");
      const row = t.target ? t.target[m] : null;
      const names = row ? targetNames(state, row) : null;
      const target = row ? row.map((v) => fmt(v, 3)).join(" · ") : null;
      const targetTitle = row ? row.map((v, k) => (names ? `${names[k]} ${fmt(v, 3)}` : fmt(v, 3))).join(", ") : null;
      cells.push(el("td", { class: "traits", "data-task-traits": c.task },
        el("span", { class: "agg", title: `aggregate: ${aggTitle}` }, agg),
        target ? el("span", { class: "target", title: `normalised target: ${targetTitle}` }, `target ${target}`) : null));
    });
    return el("tr", { "data-trial": t.number, class: t.status },
      el("td", null, t.number),
      el("td", null, el("span", { class: `badge ${t.status}` }, t.status), t.source === "external" ? " ext" : null,
        t.violations && t.violations.length
          ? el("span", { class: "badge breaks", title: `breaks ${t.violations.join(", ")}` }, "breaks rules")
          : null),
      cells,
      el("td", { class: "num" }, fmt(t.total)));
  }));
  if (!trials.length) {
    table.tBodies[0].replaceChildren(el("tr", null, el("td", { colspan: 3 + tasks.length * (species.length + 1), class: "muted" }, "no trial yet")));
  }
}

// ---------------------------------------------------------------- utilisation

function renderUtilisation(state) {
  const all = sortedTrials(state);
  const pending = all.filter((t) => t.status === "pending");
  const basis = pending.length ? pending : all.slice(-1);
  const caption = document.getElementById("utilisation-caption");
  const body = document.getElementById("utilisation-table").tBodies[0];
  if (!basis.length) {
    caption.textContent = "No trial yet: every robot is idle.";
  } else if (pending.length) {
    caption.textContent = `Robots reserved by pending trial${pending.length > 1 ? "s" : ""} ${pending.map((t) => t.number).join(", ")}.`;
  } else {
    caption.textContent = `No pending trial; latest trial ${basis[0].number}.`;
  }
  const team = basis.length ? teamOf(state, basis[basis.length - 1].team_version) : state.mission.team;
  body.replaceChildren(...team.species.map((s, j) => {
    let deployed = 0;
    for (const t of basis) {
      const tv = teamOf(state, t.team_version);
      const col = tv.species.findIndex((x) => x.name === s.name);
      if (col < 0) continue;
      for (const row of t.allocation) deployed += row[col] || 0;
    }
    return el("tr", { "data-species": s.name },
      el("td", null, s.name), el("td", { class: "num" }, s.count),
      el("td", { class: "num" }, deployed),
      el("td", { class: "num", "data-idle": s.name }, Math.max(0, s.count - deployed)));
  }));
}

// ---------------------------------------------------------------- model and heat maps

function activeTraitIndices(state) {
  const totals = teamTotals(state.mission);
  return state.mission.traits.map((_, k) => k).filter((k) => totals[k] > 0);
}

function renderTraitSelects(state) {
  const traits = state.mission.traits;
  const active = activeTraitIndices(state);
  for (const [id, fallback] of [["heat-x", 0], ["heat-y", 1]]) {
    const select = document.getElementById(id);
    const key = active.join(",");
    if (select.dataset.key === key) continue;
    select.dataset.key = key;
    select.replaceChildren(...active.map((k) => el("option", { value: k }, traits[k])));
    select.value = String(active[Math.min(fallback, active.length - 1)] ?? "");
  }
}

/// The trial whose aggregates fix the traits not on the axes: the best completed, else the latest.
function referenceTrial(state) {
  const done = completedTrials(state);
  if (done.length) return done.reduce((a, b) => (b.total > a.total ? b : a));
  const all = sortedTrials(state);
  return all.length ? all[all.length - 1] : null;
}

async function refreshModel(state, gen, force) {
  if (!state.mission || state.modelBusy) return;
  const now = Date.now();
  const completed = state.mission.trials_completed;
  const xi = Number(document.getElementById("heat-x").value);
  const yi = Number(document.getElementById("heat-y").value);
  const heatKey = `${state.mission.team.version}:${completed}:${xi}:${yi}`;
  if (!force && state.heatKey === heatKey) return;
  if (!force && state.model && now - state.modelAt < MODEL_MIN_MS) return;
  state.modelBusy = true;
  try {
    const mission = state.mission;
    const totals = teamTotals(mission);
    const ref = referenceTrial(state);
    const tasks = mission.tasks;
    const results = [];
    const caption = document.getElementById("heat-caption");
    const canHeat = Number.isInteger(xi) && Number.isInteger(yi) && xi !== yi && totals[xi] > 0 && totals[yi] > 0;
    for (let m = 0; m < tasks.length; m++) {
      let points = [];
      if (canHeat) {
        const fixed = mission.traits.map((_, k) =>
          ref && ref.aggregate[m] && ref.aggregate[m][k] !== undefined ? ref.aggregate[m][k] : totals[k] / 2);
        for (let j = 0; j < GRID; j++) {
          for (let i = 0; i < GRID; i++) {
            const p = fixed.slice();
            p[xi] = (totals[xi] * i) / (GRID - 1);
            p[yi] = (totals[yi] * j) / (GRID - 1);
            points.push(p.map((v) => Math.round(v * POLLING.point_scale) / POLLING.point_scale)); // a shorter URL
          }
        }
      }
      const body = await getJson(apiPath("model", { id: state.id, points: JSON.stringify(points), task: tasks[m] }));
      if (gen !== generation) return;
      results.push(body);
    }
    const last = results[results.length - 1] || null;
    state.model = last;
    state.modelAt = Date.now();
    state.heatKey = heatKey;
    state.heat = canHeat ? { xi, yi, totals, ref: ref ? ref.number : null, tasks: results.map((r) => r.tasks[0]) } : null;
    caption.textContent = canHeat
      ? `other traits fixed at ${ref ? `trial ${ref.number}'s aggregate` : "half the team total"}; ${GRID}×${GRID} grid, 0 to the team total`
      : "choose two different traits";
    document.getElementById("best-predicted").textContent = fmt(last ? last.best_predicted_total : null);
    renderCurve(state);
    renderCoalitions(state);
    renderHeat(state);
  } catch (err) {
    if (gen === generation && !authFailed(err)) setStatus(`cannot read model: ${err.message}`, true);
  } finally {
    state.modelBusy = false;
  }
}

function colour(t) {
  // A perceptually even-ish ramp from dark blue through teal to yellow.
  const stops = [[48, 18, 59], [40, 110, 190], [30, 170, 150], [140, 210, 80], [250, 230, 40]];
  const x = Math.min(1, Math.max(0, Number.isFinite(t) ? t : 0)) * (stops.length - 1);
  const i = Math.min(stops.length - 2, Math.floor(x));
  const f = x - i;
  const c = stops[i].map((v, k) => Math.round(v + (stops[i + 1][k] - v) * f));
  return `rgb(${c[0]},${c[1]},${c[2]})`;
}

function heatSvg(state, values, taskIndex, label) {
  const { xi, yi, totals } = state.heat;
  const S = 12, L = 40, B = 26, T = 4, R = 4;
  const W = L + GRID * S + R, H = T + GRID * S + B;
  const finite = values.filter(Number.isFinite);
  const lo = finite.length ? Math.min(...finite) : 0;
  const hi = finite.length ? Math.max(...finite) : 1;
  const svg = svgEl("svg", { width: W, height: H, viewBox: `0 0 ${W} ${H}`, "data-map": label });
  for (let j = 0; j < GRID; j++) {
    for (let i = 0; i < GRID; i++) {
      const v = values[j * GRID + i];
      const rect = svgEl("rect", {
        x: L + i * S, y: T + (GRID - 1 - j) * S, width: S, height: S,
        fill: colour(hi > lo ? (v - lo) / (hi - lo) : 0.5),
      });
      rect.append(svgEl("title", null, `${state.mission.traits[xi]} ${fmt((totals[xi] * i) / (GRID - 1))}, ${state.mission.traits[yi]} ${fmt((totals[yi] * j) / (GRID - 1))}: ${label} ${fmt(v)}`));
      svg.append(rect);
    }
  }
  const task = state.mission.tasks[taskIndex];
  for (const t of completedTrials(state)) {
    const agg = t.aggregate[taskIndex];
    if (!agg) continue;
    const px = L + (agg[xi] / totals[xi]) * (GRID - 1) * S + S / 2;
    const py = T + (GRID - 1 - (agg[yi] / totals[yi]) * (GRID - 1)) * S + S / 2;
    const c = svgEl("circle", { class: "seen", cx: px, cy: py, r: 3, "data-trial": t.number });
    const reward = t.coalition[taskIndex] ? t.coalition[taskIndex].reward : null;
    c.append(svgEl("title", null, `trial ${t.number} on ${task}: reward ${fmt(reward)}`));
    svg.append(c);
  }
  svg.append(svgEl("text", { x: L, y: H - 14 }, "0"));
  svg.append(svgEl("text", { x: L + GRID * S, y: H - 14, "text-anchor": "end" }, fmt(totals[xi])));
  svg.append(svgEl("text", { x: L + (GRID * S) / 2, y: H - 3, "text-anchor": "middle" }, state.mission.traits[xi]));
  svg.append(svgEl("text", { x: L - 3, y: T + GRID * S, "text-anchor": "end" }, "0"));
  svg.append(svgEl("text", { x: L - 3, y: T + 9, "text-anchor": "end" }, fmt(totals[yi])));
  svg.append(svgEl("text", { x: 10, y: T + (GRID * S) / 2, transform: `rotate(-90 10 ${T + (GRID * S) / 2})`, "text-anchor": "middle" }, state.mission.traits[yi]));
  const scale = el("div", { class: "muted" }, `${label}: ${fmt(lo)} … ${fmt(hi)}`);
  return el("div", null, svg, scale);
}

function renderHeat(state) {
  const box = document.getElementById("heatmaps");
  if (!state.heat) { box.replaceChildren(); return; }
  box.replaceChildren(...state.heat.tasks.map((tm, m) =>
    el("div", { class: "heat", "data-task": tm.task },
      el("h3", null, `${tm.task} (${tm.observations} observations)`),
      el("div", { class: "heat-pair" },
        heatSvg(state, tm.mean, m, "mean"),
        heatSvg(state, tm.std, m, "std")))));
}
