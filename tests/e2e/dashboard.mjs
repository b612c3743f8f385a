// Browser test of the dashboard against a running daemon with API tokens (base URL in
// COCOA_URL, a `write` token in COCOA_E2E_WRITE_TOKEN for the script's own calls, a `read`
// token in COCOA_E2E_READ_TOKEN for the page).
//
// Checks the daemon's answers without a token (401 problem+json with WWW-Authenticate, open
// static files and /healthz, 403 for a read token's write), drives a mission over HTTP (5
// completed trials and one pending), opens the page in headless Chromium and checks that it asks
// for a token (the 401s before the read token is entered are expected; every other >=400
// response is a failure), refuses a mistyped token, takes the read token, checks the missions
// list and the mission page, posts 3 more trials and waits for the page to follow, checks the
// coalition table against the API, writes screenshots (COCOA_SCREENSHOT, by default
// target/dashboard.png under the repository; the token form beside it as dashboard-token.png),
// then forgets the token and checks the form is back, polling stopped and nothing was kept in
// cookies or localStorage. Last, a mocked 403 shows the "may not read" message.
//
// Run through tests/e2e/run.sh, or:
//   COCOA_URL=http://127.0.0.1:8080 COCOA_E2E_WRITE_TOKEN=cocoa_... COCOA_E2E_READ_TOKEN=cocoa_... \
//     node tests/e2e/dashboard.mjs

import { mkdirSync } from "node:fs";
import { dirname, join } from "node:path";
import { fileURLToPath } from "node:url";
import { chromium } from "playwright-core";

const base = (process.env.COCOA_URL || "").replace(/\/+$/, "");
if (!base) {
  console.error("set COCOA_URL to the daemon's base URL, e.g. http://127.0.0.1:8080");
  process.exit(2);
}
const writeToken = process.env.COCOA_E2E_WRITE_TOKEN || "";
const readToken = process.env.COCOA_E2E_READ_TOKEN || "";
if (!writeToken || !readToken) {
  console.error("set COCOA_E2E_WRITE_TOKEN and COCOA_E2E_READ_TOKEN (cocoa token create --scope write|read)");
  process.exit(2);
}
const chromiumPath = process.env.CHROMIUM || "/usr/bin/chromium";
const screenshot = process.env.COCOA_SCREENSHOT
  || fileURLToPath(new URL("../../target/dashboard.png", import.meta.url));
const tokenShot = join(dirname(screenshot), "dashboard-token.png");
const TIMEOUT = 20_000;
const POLL_MS = 2000; // the page's poll period (app.js)
// Well-formed but unknown to the daemon.
const WRONG_TOKEN = `cocoa_${"0".repeat(16)}_${"0".repeat(64)}`;

function check(condition, message) {
  if (!condition) throw new Error(`assertion failed: ${message}`);
}

async function api(method, path, body) {
  const headers = { authorization: `Bearer ${writeToken}` };
  if (body !== undefined) headers["content-type"] = "application/json";
  const response = await fetch(base + path, {
    method,
    headers,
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

/// The daemon's answers without a working token, as the dashboard relies on them.
async function checkAuthContract() {
  for (const path of ["/healthz", "/", "/dashboard/app.js", "/dashboard/style.css"]) {
    const res = await fetch(base + path);
    check(res.ok, `${path} is open without a token (got ${res.status})`);
  }
  for (const [what, headers] of [
    ["no token", {}],
    ["an unknown token", { authorization: `Bearer ${WRONG_TOKEN}` }],
    ["a malformed header", { authorization: "Basic Y29jb2E6Y29jb2E=" }],
  ]) {
    const res = await fetch(`${base}/v1/missions`, { headers });
    const text = await res.text();
    check(res.status === 401, `GET /v1/missions with ${what}: 401 (got ${res.status} ${text})`);
    check((res.headers.get("content-type") || "").startsWith("application/problem+json"),
      `401 with ${what} is application/problem+json (got ${res.headers.get("content-type")})`);
    check(res.headers.get("www-authenticate") === 'Bearer realm="cocoa"',
      `401 with ${what} has WWW-Authenticate: Bearer realm="cocoa" (got ${res.headers.get("www-authenticate")})`);
    const body = JSON.parse(text);
    check(body.type === "/problems/unauthorized" && body.status === 401 && typeof body.title === "string"
      && typeof body.detail === "string", `401 body with ${what}: ${text}`);
  }
  const read = await fetch(`${base}/v1/missions`, { headers: { authorization: `Bearer ${readToken}` } });
  check(read.status === 200, `GET /v1/missions with the read token: 200 (got ${read.status})`);
  const write = await fetch(`${base}/v1/missions`, {
    method: "POST",
    headers: { authorization: `Bearer ${readToken}`, "content-type": "application/json" },
    body: "{}",
  });
  const text = await write.text();
  check(write.status === 403, `POST /v1/missions with the read token: 403 (got ${write.status} ${text})`);
  const body = JSON.parse(text);
  check(body.type === "/problems/forbidden" && body.status === 403, `403 body: ${text}`);
  console.log("auth contract: 401 without a working token, 403 for a read token's write, static files open");
}

await checkAuthContract();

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
  constraints: { tasks: { debris: { min_robots: 1, species: { drone: { max: 0 } } } } },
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
  const pendingChecks = [];
  let tokenGiven = false; // the read token has been entered: from now on no 401 is expected
  let expected401 = 0;
  let apiRequests = 0;
  // Chromium logs every failed fetch as a console error ("Failed to load resource: ... 401"):
  // those are the expected 401s, counted here instead.
  const isExpected401Log = (msg) => !tokenGiven && /status of 401/.test(msg.text());
  page.on("pageerror", (err) => problems.push(`page error: ${err.message}`));
  page.on("console", (msg) => {
    if (msg.type() === "error" && !isExpected401Log(msg)) problems.push(`console: ${msg.text()}`);
  });
  page.on("response", (res) => {
    const isApi = new URL(res.url()).pathname.startsWith("/v1/");
    if (res.status() === 401 && isApi && !tokenGiven) expected401 += 1;
    else if (res.status() >= 400) problems.push(`${res.status()} from ${res.url()}`);
  });
  page.on("request", (req) => {
    const url = req.url();
    if (!url.startsWith(base)) problems.push(`request outside the daemon: ${url}`);
    if (url.includes(readToken) || url.includes(WRONG_TOKEN)) problems.push(`a token in a URL: ${url}`);
    if (!new URL(url).pathname.startsWith("/v1/")) return;
    apiRequests += 1;
    const given = tokenGiven;
    pendingChecks.push(req.headerValue("authorization").then((auth) => {
      if (given && auth !== `Bearer ${readToken}`) {
        problems.push(`${url} sent without the read token (authorization: ${auth === null ? "none" : "another"})`);
      }
    }));
  });
  const storage = () => page.evaluate(() => ({
    token: sessionStorage.getItem("cocoa.token"),
    cookie: document.cookie,
    local: localStorage.length,
  }));
  const tokenForm = page.locator("#token-view");
  const tokenInput = page.locator("#token-input");
  const useToken = page.getByRole("button", { name: "Use token" });
  const forget = page.getByRole("button", { name: "Forget token" });

  await page.goto(`${base}/#/`);
  await tokenForm.waitFor({ state: "visible", timeout: TIMEOUT });
  check(expected401 > 0, "the page got a 401 before showing the token form");
  check(await tokenInput.getAttribute("type") === "password", "the token input is a password field");
  check(await page.locator("#list-view").isHidden(), "the missions list is hidden while no token is known");
  check(await forget.isHidden(), "no Forget token control while no token is stored");
  check(await page.locator("#token-message").isHidden(), "no error message before a token was tried");
  mkdirSync(dirname(screenshot), { recursive: true });
  await page.screenshot({ path: tokenShot, clip: { x: 0, y: 0, width: 1280, height: 420 } });
  console.log(`token form shown after ${expected401} 401(s); screenshot: ${tokenShot}`);

  const before = expected401;
  await tokenInput.fill(WRONG_TOKEN);
  await useToken.click();
  await page.waitForFunction(() => {
    const note = document.getElementById("token-message");
    return !note.hidden && /refused/.test(note.textContent);
  }, null, { timeout: TIMEOUT });
  check(expected401 > before, "the mistyped token was sent and refused with 401");
  check(await tokenForm.isVisible(), "the form is shown again after a refused token");
  check((await storage()).token === null, "a refused token is not kept");
  await page.screenshot({ path: join(dirname(screenshot), "dashboard-token-refused.png"), clip: { x: 0, y: 0, width: 1280, height: 420 } });
  console.log("a mistyped token is refused: the form is back with a message");

  tokenGiven = true;
  await tokenInput.fill(readToken);
  await useToken.click();
  const listed = page.locator(`#missions-table tr[data-mission-id="${id}"]`);
  await listed.waitFor({ timeout: TIMEOUT });
  check((await listed.textContent()).includes(mission.name), "the mission's row shows its name");
  check(await tokenForm.isHidden(), "the token form is hidden once the token works");
  check(await forget.isVisible(), "the Forget token control is shown while a token is stored");
  check((await storage()).token === readToken, "the token is kept in sessionStorage (cocoa.token)");
  console.log("read token accepted; listed on #/");

  await listed.locator("a").click();
  await page.waitForFunction((mid) => location.hash === `#/missions/${mid}`, id, { timeout: TIMEOUT });
  await waitForObs(page, 5);
  const rules = await page.locator("#rules-list li").allTextContents();
  check(rules.length === 1 && rules[0] === "debris: at least 1 robot, no drone",
    `the mission's rules are shown: ${JSON.stringify(rules)}`);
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
  await page.screenshot({ path: screenshot, fullPage: true });
  console.log(`screenshot: ${screenshot}`);

  await forget.click();
  await tokenForm.waitFor({ state: "visible", timeout: TIMEOUT });
  check(await page.locator("#mission-view").isHidden(), "the mission page is hidden after Forget token");
  check(await forget.isHidden(), "the Forget token control is hidden once the token is forgotten");
  check(await page.locator("#coalition-table tbody tr").count() === 0, "the mission's data is dropped from the page");
  const kept = await storage();
  check(kept.token === null, "Forget token clears sessionStorage");
  check(kept.cookie === "", `no cookie (document.cookie ${JSON.stringify(kept.cookie)})`);
  check(kept.local === 0, `nothing in localStorage (${kept.local} items)`);
  const requests = apiRequests;
  await page.waitForTimeout(POLL_MS + 1000);
  check(apiRequests === requests, `polling stops after Forget token (${apiRequests - requests} API requests)`);
  console.log("Forget token: the form is back, polling stopped, no cookie and nothing in localStorage");

  await Promise.all(pendingChecks);
  check(problems.length === 0, `no page errors:\n${problems.join("\n")}`);

  // A token without the scope (mocked: a read token reads everything the page shows).
  const denied = await browser.newPage();
  const deniedProblems = [];
  denied.on("pageerror", (err) => deniedProblems.push(`page error: ${err.message}`));
  await denied.addInitScript((t) => sessionStorage.setItem("cocoa.token", t), readToken);
  await denied.route((url) => url.pathname === "/v1/missions", (route) => route.fulfill({
    status: 403,
    contentType: "application/problem+json",
    body: JSON.stringify({ type: "/problems/forbidden", title: "Forbidden", status: 403, detail: "the token lacks the scope" }),
  }));
  await denied.goto(`${base}/#/`);
  await denied.locator("#error-view").waitFor({ state: "visible", timeout: TIMEOUT });
  const deniedText = await denied.locator("#error-text").textContent();
  check(/may not read/.test(deniedText), `a 403 says the token may not read this (page: ${deniedText})`);
  check(await denied.locator("#token-view").isHidden(), "a 403 does not ask for another token");
  check(deniedProblems.length === 0, `no page errors on the 403 page:\n${deniedProblems.join("\n")}`);
  await denied.close();
  console.log("a 403 shows that the token may not read this");
} catch (err) {
  failed = true;
  console.error(err.stack || String(err));
} finally {
  await browser.close();
}
if (failed) process.exit(1);
console.log("dashboard e2e: ok");
