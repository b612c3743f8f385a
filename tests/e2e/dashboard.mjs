// Browser test of the dashboard against a running daemon (base URL in COCOA_URL).
//
// Drives a mission over HTTP (5 completed trials and one pending), checks the missions list and
// the mission page in headless Chromium, posts 3 more trials and waits for the page to follow,
// checks the coalition table against the API, and writes a screenshot (COCOA_SCREENSHOT, by
// default target/dashboard.png under the repository).
//
// Run through tests/e2e/run.sh, or: COCOA_URL=http://127.0.0.1:8080 node tests/e2e/dashboard.mjs

import { mkdirSync } from "node:fs";
import { dirname } from "node:path";
import { fileURLToPath } from "node:url";
import { chromium } from "playwright-core";

const base = (process.env.COCOA_URL || "").replace(/\/+$/, "");
if (!base) {
  console.error("set COCOA_URL to the daemon's base URL, e.g. http://127.0.0.1:8080");
  process.exit(2);
}
const chromiumPath = process.env.CHROMIUM || "/usr/bin/chromium";
const screenshot = process.env.COCOA_SCREENSHOT
  || fileURLToPath(new URL("../../target/dashboard.png", import.meta.url));
const TIMEOUT = 20_000;

function check(condition, message) {
  if (!condition) throw new Error(`assertion failed: ${message}`);
}

async function api(method, path, body) {
  const response = await fetch(base + path, {
    method,
    headers: body === undefined ? {} : { "content-type": "application/json" },
    body: body === undefined ? undefined : JSON.stringify(body),
  });
  const text = await response.text();
  if (!response.ok) throw new Error(`${method} ${path}: ${response.status} ${text}`);
  return text ? JSON.parse(text) : null;
}

// Made-up rewards: a smooth function of each task's trait aggregate, different per task.
function rewardsOf(trial) {
  return trial.aggregate.map((row, m) => {
    const s = row.reduce((acc, v, k) => acc + Math.sqrt(Math.max(0, v)) * (1 + ((m + k) % 3)), 0);
    return Math.round((s / (2 + m)) * 100) / 100;
  });
}

async function ask(id) {
  const trial = await api("POST", `/v1/missions/${id}/trials`, {});
  check(trial.status === "pending", `trial ${trial.number} is pending`);
  return trial;
}

async function complete(id) {
  const trial = await ask(id);
  const done = await api("POST", `/v1/missions/${id}/trials/${trial.number}/observations`, { rewards: rewardsOf(trial) });
  check(done.status === "completed", `trial ${trial.number} completed`);
  return done;
}

async function waitForObs(page, n) {
  await page.waitForFunction(
    (count) => document.querySelectorAll("#curve circle.obs").length === count,
    n, { timeout: TIMEOUT });
  const seen = await page.locator("#curve circle.obs").count();
  check(seen === n, `${n} observed points on the curve (saw ${seen})`);
  await page.waitForFunction(
    (count) => document.getElementById("trial-count").textContent === String(count),
    n, { timeout: TIMEOUT });
}

/// The coalition table's row for `trial` shows the API's allocation, cell by cell.
async function checkCoalitionRow(page, mission, trial) {
  const row = page.locator(`#coalition-table tr[data-trial="${trial.number}"]`);
  await row.waitFor({ timeout: TIMEOUT });
  const species = mission.teams.find((t) => t.version === trial.team_version).species;
  for (const [m, task] of mission.tasks.entries()) {
    for (const [j, s] of species.entries()) {
      const cell = row.locator(`td[data-task="${task}"][data-species="${s.name}"]`);
      const text = (await cell.textContent()).trim();
      check(text === String(trial.allocation[m][j]),
        `trial ${trial.number}, task ${task}, species ${s.name}: page ${text}, API ${trial.allocation[m][j]}`);
    }
  }
}

const mission = await api("POST", "/v1/missions", {
  name: `e2e-dashboard-${Date.now()}`,
  tasks: ["search", "debris", "supply"],
  traits: ["speed", "payload", "battery"],
  species: [
    { name: "drone", count: 4, traits: [30, 40, 30] },
    { name: "rover", count: 3, traits: [10, 400, 50] },
  ],
  strategy: "cmtab",
  horizon: 30,
  seed: 7,
});
const id = mission.id;
for (let i = 0; i < 5; i++) await complete(id);
const pending = await ask(id);
console.log(`mission ${id}: 5 completed trials, trial ${pending.number} pending`);

const browser = await chromium.launch({
  executablePath: chromiumPath,
  headless: true,
  args: ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
    "--disable-component-update", "--disable-sync", "--no-first-run"],
});
let failed = false;
try {
  const page = await browser.newPage({ viewport: { width: 1280, height: 1800 } });
  const problems = [];
  page.on("pageerror", (err) => problems.push(`page error: ${err.message}`));
  page.on("console", (msg) => { if (msg.type() === "error") problems.push(`console: ${msg.text()}`); });
  page.on("response", (res) => { if (res.status() >= 400) problems.push(`${res.status()} from ${res.url()}`); });
  page.on("request", (req) => {
    if (!req.url().startsWith(base)) problems.push(`request outside the daemon: ${req.url()}`);
  });

  await page.goto(`${base}/#/`);
  const listed = page.locator(`#missions-table tr[data-mission-id="${id}"]`);
  await listed.waitFor({ timeout: TIMEOUT });
  check((await listed.textContent()).includes(mission.name), "the mission's row shows its name");
  console.log("listed on #/");

  await listed.locator("a").click();
  await page.waitForFunction((mid) => location.hash === `#/missions/${mid}`, id, { timeout: TIMEOUT });
  await waitForObs(page, 5);
  await checkCoalitionRow(page, await api("GET", `/v1/missions/${id}`), pending);
  console.log("mission page: 5 observations, pending row matches");

  await api("POST", `/v1/missions/${id}/trials/${pending.number}/observations`, { rewards: rewardsOf(pending) });
  await complete(id);
  await complete(id);
  const last = await ask(id);
  await waitForObs(page, 8);
  const fresh = await api("GET", `/v1/missions/${id}`);
  const apiTrial = await api("GET", `/v1/missions/${id}/trials/${last.number}`);
  await checkCoalitionRow(page, fresh, apiTrial);
  const best = (await page.locator("#best-total").textContent()).trim();
  check(Math.abs(Number(best) - fresh.best_total) < 0.01 * Math.max(1, Math.abs(fresh.best_total)),
    `best total on the page ${best}, API ${fresh.best_total}`);
  console.log(`followed to 8 observations; pending trial ${last.number} matches the API`);

  // Let the heat maps arrive before the picture (not an assertion: the model may be slow).
  await page.locator("#heatmaps svg rect").first().waitFor({ timeout: TIMEOUT }).catch(() => {
    console.log("note: heat maps not drawn within the timeout");
  });
  mkdirSync(dirname(screenshot), { recursive: true });
  await page.screenshot({ path: screenshot, fullPage: true });
  console.log(`screenshot: ${screenshot}`);
  check(problems.length === 0, `no page errors:\n${problems.join("\n")}`);
} catch (err) {
  failed = true;
  console.error(err.stack || String(err));
} finally {
  await browser.close();
}
if (failed) process.exit(1);
console.log("dashboard e2e: ok");
