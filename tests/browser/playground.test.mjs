#!/usr/bin/env node
// End-to-end test of the web playground (/playground/) and the API reference (/docs/) in
// headless Chromium, against a real MotionGlot server.
//
//   node tests/browser/playground.test.mjs --binary target/debug/motionglot [--bundle models/motionglot-tiny]
//   node tests/browser/playground.test.mjs --base-url http://127.0.0.1:8080
//
// Options (environment variable in brackets):
//   --base-url URL      test a server that is already running (MOTIONGLOT_BASE_URL)
//   --binary PATH       start this motionglot binary on 127.0.0.1:0 (MOTIONGLOT_BINARY);
//                       default when neither is given: target/release/motionglot, else target/debug/motionglot
//   --bundle DIR        model bundle for --binary (MOTIONGLOT_BUNDLE; default models/motionglot-tiny)
//   --chromium PATH     browser executable (CHROMIUM_PATH; default /usr/bin/chromium)
//   --screenshots DIR   where the PNGs go (default docs/screenshots)
//   --api-key KEY       for a server that requires one (MOTIONGLOT_API_KEY)
//   --timeout-s N       give up after N seconds in all (default 300)
//
// It prints one line per check ("ok" or "FAIL" with the reason) and exits non-zero when any
// check fails.

import { spawn } from 'node:child_process';
import fs from 'node:fs';
import os from 'node:os';
import path from 'node:path';
import readline from 'node:readline';
import { fileURLToPath } from 'node:url';
import { chromium } from 'playwright-core';

const HERE = path.dirname(fileURLToPath(import.meta.url));
const REPO = path.resolve(HERE, '..', '..');
const SEED = 7;
const ROBOT_TEXT = 'walk forward then turn left';
const HUMAN_TEXT = 'a person waves with the right hand';
const GOAL_CELL = 468; // row 16, col 20: x 3 .. 3.5 m forward, y 1 .. 1.5 m left
let API_KEY = '';

function authorization() {
  return API_KEY ? { authorization: `Bearer ${API_KEY}` } : {};
}

// ------------------------------------------------------------------ arguments

function parseArgs(argv) {
  const args = {
    baseUrl: process.env.MOTIONGLOT_BASE_URL || '',
    binary: process.env.MOTIONGLOT_BINARY || '',
    bundle: process.env.MOTIONGLOT_BUNDLE || path.join(REPO, 'models', 'motionglot-tiny'),
    chromium: process.env.CHROMIUM_PATH || '/usr/bin/chromium',
    screenshots: path.join(REPO, 'docs', 'screenshots'),
    timeoutS: 300,
    apiKey: process.env.MOTIONGLOT_API_KEY || '',
  };
  for (let i = 2; i < argv.length; i++) {
    const flag = argv[i];
    const value = () => {
      if (i + 1 >= argv.length) usage(`${flag} needs a value`);
      return argv[++i];
    };
    if (flag === '--base-url') args.baseUrl = value();
    else if (flag === '--binary') args.binary = value();
    else if (flag === '--bundle') args.bundle = value();
    else if (flag === '--chromium') args.chromium = value();
    else if (flag === '--screenshots') args.screenshots = value();
    else if (flag === '--timeout-s') args.timeoutS = Number(value());
    else if (flag === '--api-key') args.apiKey = value();
    else if (flag === '-h' || flag === '--help') usage();
    else usage(`unknown argument ${flag}`);
  }
  if (!args.baseUrl && !args.binary) {
    for (const candidate of ['target/release/motionglot', 'target/debug/motionglot']) {
      if (fs.existsSync(path.join(REPO, candidate))) {
        args.binary = path.join(REPO, candidate);
        break;
      }
    }
    if (!args.binary) usage('give --base-url or --binary (no target/{release,debug}/motionglot found)');
  }
  args.baseUrl = args.baseUrl.replace(/\/+$/, '');
  return args;
}

function usage(problem) {
  const text = fs.readFileSync(fileURLToPath(import.meta.url), 'utf8').split('\n').slice(1, 20).map((l) => l.replace(/^\/\/ ?/, '')).join('\n');
  if (problem) console.error(`error: ${problem}\n`);
  console.error(text);
  process.exit(problem ? 2 : 0);
}

// ------------------------------------------------------------------ reporting

const results = [];
function pass(name, detail = '') {
  results.push({ name, ok: true });
  console.log(`ok   - ${name}${detail ? ` (${detail})` : ''}`);
}
function fail(name, reason) {
  results.push({ name, ok: false, reason });
  console.log(`FAIL - ${name}: ${reason}`);
}
function check(name, condition, reason, detail) {
  if (condition) pass(name, detail);
  else fail(name, reason);
  return condition;
}
/** Runs a group of checks; an exception fails the group with its message and goes on. */
async function step(name, fn) {
  console.log(`# ${name}`);
  try {
    await fn();
  } catch (err) {
    const text = err && err.stack ? err.stack.split('\n').slice(0, 3).join(' | ') : String(err);
    fail(name, text.replace(/\u001b\[[0-9;]*m/g, ''));
  }
}

// ------------------------------------------------------------------ server

async function startServer(binary, bundle) {
  if (!fs.existsSync(binary)) throw new Error(`no server binary at ${binary}`);
  const child = spawn(
    binary,
    ['serve', '--bundle', bundle, '--http-addr', '127.0.0.1:0', '--grpc-addr', 'off', '--shutdown-grace-s', '2'],
    { stdio: ['ignore', 'pipe', 'pipe'] },
  );
  const stderr = [];
  child.stderr.on('data', (d) => {
    stderr.push(d.toString());
    if (stderr.length > 200) stderr.shift();
  });
  const address = await new Promise((resolve, reject) => {
    const timer = setTimeout(() => reject(new Error(`the server printed no address within 60 s; stderr:\n${stderr.join('')}`)), 60_000);
    child.on('exit', (code) => {
      clearTimeout(timer);
      reject(new Error(`the server exited with status ${code} before printing its address; stderr:\n${stderr.join('')}`));
    });
    readline.createInterface({ input: child.stdout }).on('line', (line) => {
      try {
        const info = JSON.parse(line);
        if (info.http) {
          clearTimeout(timer);
          resolve(info.http);
        }
      } catch {
        // Not the address line.
      }
    });
  });
  return { child, baseUrl: `http://${address}`, stderr };
}

async function stopServer(server) {
  if (!server || server.child.exitCode !== null) return;
  const exited = new Promise((resolve) => server.child.once('exit', resolve));
  server.child.kill('SIGTERM');
  const timer = setTimeout(() => server.child.kill('SIGKILL'), 8000);
  await exited;
  clearTimeout(timer);
}

async function waitReady(baseUrl) {
  const deadline = Date.now() + 60_000;
  let last = '';
  while (Date.now() < deadline) {
    try {
      const r = await fetch(`${baseUrl}/health/ready`, { headers: authorization() });
      if (r.ok) return;
      last = `HTTP ${r.status}`;
    } catch (err) {
      last = err.message;
    }
    await new Promise((r) => setTimeout(r, 250));
  }
  throw new Error(`${baseUrl}/health/ready did not answer 200 within 60 s (${last})`);
}

async function api(baseUrl, route, body) {
  const r = await fetch(`${baseUrl}${route}`, {
    method: 'POST',
    headers: { 'content-type': 'application/json', ...authorization() },
    body: JSON.stringify(body),
  });
  const text = await r.text();
  let json = null;
  try {
    json = JSON.parse(text);
  } catch {
    // Not JSON (BVH).
  }
  return { status: r.status, json, text, headers: r.headers };
}

// ------------------------------------------------------------------ page helpers

/** Pixel statistics of a canvas: how many pixels differ from `background` and the variance. */
async function canvasStats(locator) {
  return locator.evaluate((canvas) => {
    const ctx = canvas.getContext('2d');
    const { width, height } = canvas;
    const data = ctx.getImageData(0, 0, width, height).data;
    const [br, bg, bb] = [data[0], data[1], data[2]];
    let differing = 0;
    let red = 0;
    let blue = 0;
    let sum = 0;
    let sum2 = 0;
    const n = width * height;
    for (let i = 0; i < data.length; i += 4) {
      const r = data[i];
      const g = data[i + 1];
      const b = data[i + 2];
      if (Math.abs(r - br) + Math.abs(g - bg) + Math.abs(b - bb) > 30) differing++;
      if (r > 150 && r - g > 80 && r - b > 80) red++;
      if (b > 150 && b - r > 80 && b - g > 40) blue++;
      const l = 0.299 * r + 0.587 * g + 0.114 * b;
      sum += l;
      sum2 += l * l;
    }
    const mean = sum / n;
    return { width, height, differing, fraction: differing / n, red, blue, variance: sum2 / n - mean * mean };
  });
}

function nonBlank(name, stats, minFraction = 0.005) {
  check(
    `${name} is not blank`,
    stats.width > 10 && stats.height > 10 && stats.fraction >= minFraction && stats.variance > 5,
    `canvas ${stats.width}x${stats.height}: ${stats.differing} pixels differ from the background (${(stats.fraction * 100).toFixed(2)} %), luminance variance ${stats.variance.toFixed(1)}`,
    `${stats.width}x${stats.height}, ${(stats.fraction * 100).toFixed(1)} % drawn, variance ${stats.variance.toFixed(0)}`,
  );
}

async function waitDone(page, task, timeout = 120_000) {
  await page.waitForFunction(
    (t) => {
      const el = document.querySelector(`[data-testid="${t}-result"]`);
      return el && (el.dataset.state === 'done' || el.dataset.state === 'error');
    },
    task,
    { timeout },
  );
  return page.getAttribute(`[data-testid="${task}-result"]`, 'data-state');
}

async function errorText(page, task) {
  return (await page.textContent(`[data-testid="${task}-error"]`)) || '';
}

async function readDownload(download) {
  const file = await download.path();
  return { name: download.suggestedFilename(), bytes: fs.readFileSync(file) };
}

function parseNpyHeader(bytes) {
  if (bytes[0] !== 0x93 || bytes.subarray(1, 6).toString('latin1') !== 'NUMPY') return null;
  const headerLength = bytes.readUInt16LE(8);
  const header = bytes.subarray(10, 10 + headerLength).toString('latin1');
  const shape = /'shape': \(([^)]*)\)/.exec(header)[1].split(',').map((s) => s.trim()).filter(Boolean).map(Number);
  return { version: [bytes[6], bytes[7]], header, shape, dataOffset: 10 + headerLength };
}

// ------------------------------------------------------------------ the test

async function main() {
  const args = parseArgs(process.argv);
  API_KEY = args.apiKey;
  const overall = setTimeout(() => {
    console.log(`FAIL - the whole test took longer than ${args.timeoutS} s`);
    process.exit(1);
  }, args.timeoutS * 1000);
  overall.unref();

  let server = null;
  let baseUrl = args.baseUrl;
  if (!baseUrl) {
    server = await startServer(path.resolve(args.binary), path.resolve(args.bundle));
    baseUrl = server.baseUrl;
    console.log(`# started ${args.binary} at ${baseUrl}`);
  } else {
    console.log(`# testing ${baseUrl}`);
  }
  fs.mkdirSync(args.screenshots, { recursive: true });
  const userData = fs.mkdtempSync(path.join(os.tmpdir(), 'motionglot-browser-'));
  let context = null;
  try {
    await waitReady(baseUrl);
    await checkRoutes(baseUrl);
    context = await chromium.launchPersistentContext(userData, {
      executablePath: args.chromium,
      headless: true,
      viewport: { width: 1280, height: 900 },
      deviceScaleFactor: 1,
      acceptDownloads: true,
      args: [
        '--headless',
        '--no-sandbox',
        '--disable-gpu',
        '--disable-quic',
        '--no-first-run',
        '--disable-background-networking',
        '--disable-component-update',
        '--disable-sync',
      ],
    });
    if (API_KEY) await context.addInitScript((key) => localStorage.setItem('motionglot.apiKey', key), API_KEY);
    await runBrowserChecks(context, baseUrl, args.screenshots);
  } catch (err) {
    fail('test run', err && err.stack ? err.stack : String(err));
  } finally {
    if (context) await context.close().catch(() => {});
    fs.rmSync(userData, { recursive: true, force: true });
    await stopServer(server);
  }

  const failed = results.filter((r) => !r.ok);
  console.log(`\n# ${results.length - failed.length} passed, ${failed.length} failed`);
  for (const f of failed) console.log(`#   FAILED: ${f.name}: ${f.reason}`);
  process.exit(failed.length || results.length === 0 ? 1 : 0);
}

async function checkRoutes(baseUrl) {
  await step('routes and MIME types', async () => {
    const get = (p) => fetch(`${baseUrl}${p}`, { redirect: 'manual', headers: authorization() });
    for (const [from, to] of [
      ['/', '/playground/'],
      ['/docs', '/docs/'],
    ]) {
      const r = await get(from);
      const location = r.headers.get('location') || '';
      check(
        `GET ${from} redirects to ${to}`,
        r.status >= 300 && r.status < 400 && new URL(location, `${baseUrl}${from}`).pathname === to,
        `HTTP ${r.status}, location "${location}"`,
        `HTTP ${r.status}`,
      );
    }
    const types = [
      ['/playground/', 'text/html'],
      ['/playground/app.js', 'javascript'],
      ['/playground/api.js', 'javascript'],
      ['/playground/formats.js', 'javascript'],
      ['/playground/robot.js', 'javascript'],
      ['/playground/skeleton.js', 'javascript'],
      ['/playground/style.css', 'text/css'],
      ['/docs/', 'text/html'],
      ['/docs/init.js', 'javascript'],
      ['/docs/swagger-ui-bundle.js', 'javascript'],
      ['/docs/swagger-ui.css', 'text/css'],
      ['/openapi.json', 'application/json'],
    ];
    for (const [p, type] of types) {
      const r = await get(p);
      const got = r.headers.get('content-type') || '';
      await r.arrayBuffer();
      check(
        `GET ${p} is ${type}`,
        r.status === 200 && got.includes(type),
        r.status === 404
          ? `HTTP 404: the server does not serve ${p} (are the web assets wired into the server?)`
          : `HTTP ${r.status}, content-type "${got}"`,
        got,
      );
    }
  });
}

async function runBrowserChecks(context, baseUrl, shots) {
  const origin = new URL(baseUrl).origin;
  const page = await context.newPage();
  const foreign = [];
  const consoleErrors = [];
  const authHeaders = [];
  page.on('request', (request) => {
    const url = request.url();
    if (!url.startsWith('data:') && !url.startsWith('blob:') && new URL(url).origin !== origin) foreign.push(url);
    if (url.includes('/v1/')) authHeaders.push(request.headers().authorization || '');
  });
  const badResponses = [];
  page.on('response', (response) => {
    // Error answers of the API are part of the test; any other failing resource is a bug.
    const url = new URL(response.url());
    if (response.status() >= 400 && !url.pathname.startsWith('/v1/')) badResponses.push(`${response.status()} ${url.pathname}`);
  });
  page.on('console', (message) => {
    // Chromium logs every non-2xx fetch as "Failed to load resource"; those are checked above.
    if (message.type() === 'error' && !message.text().startsWith('Failed to load resource')) consoleErrors.push(message.text());
  });
  page.on('pageerror', (err) => consoleErrors.push(`page error: ${err.message}`));

  let loaded = false;
  await step('page loads', async () => {
    const response = await page.goto(`${baseUrl}/playground/`);
    if (!check('GET /playground/ in the browser answers 200', response && response.status() === 200, `HTTP ${response && response.status()}`)) return;
    await page.waitForSelector('body[data-ready="true"]', { timeout: 20_000 });
    loaded = true;
    await page.waitForFunction(() => document.querySelector('[data-testid="model-info"]').textContent.startsWith('Model '), null, { timeout: 20_000 });
    const models = await (await fetch(`${baseUrl}/v1/models`, { headers: authorization() })).json();
    const info = await page.textContent('[data-testid="model-info"]');
    check('model information from /v1/models is shown', info.includes(models.name), `model info reads "${info}"`, info);
    const nMax = await page.getAttribute('[data-testid="opt-n"]', 'max');
    check('n input takes its maximum from /v1/models', Number(nMax) === models.limits.max_samples, `max=${nMax}, limits.max_samples=${models.limits.max_samples}`, `max ${nMax}`);
    const tokensMax = await page.getAttribute('[data-testid="opt-max-tokens"]', 'max');
    check('max length input takes the robot limit', Number(tokensMax) === models.limits.max_robot_tokens, `max=${tokensMax}, limit ${models.limits.max_robot_tokens}`, `max ${tokensMax}`);
  });

  if (loaded) await playgroundChecks(page, baseUrl, shots, authHeaders);
  else fail('playground checks', 'skipped: /playground/ did not load');

  check('no console errors on the playground', consoleErrors.length === 0, consoleErrors.slice(0, 5).join(' | '));
  check('no asset of the playground failed to load', badResponses.length === 0, badResponses.slice(0, 5).join(', '));
  consoleErrors.length = 0;
  badResponses.length = 0;

  // ---------------------------------------------------------------- docs
  await step('API reference at /docs/', async () => {
    const response = await page.goto(`${baseUrl}/docs/`);
    if (!check('GET /docs/ answers 200', response && response.status() === 200, `HTTP ${response && response.status()}`)) return;
    await page.waitForSelector('.opblock', { timeout: 30_000 });
    const spec = await (await fetch(`${baseUrl}/openapi.json`, { headers: authorization() })).json();
    const want = [];
    for (const [p, item] of Object.entries(spec.paths)) for (const method of Object.keys(item)) want.push(`${method.toUpperCase()} ${p}`);
    const listed = await page.$$eval('.opblock', (blocks) =>
      blocks.map((b) => `${(b.querySelector('.opblock-summary-method') || {}).textContent || ''} ${(b.querySelector('.opblock-summary-path') || {}).getAttribute?.('data-path') || ''}`.trim()),
    );
    const missing = want.filter((w) => !listed.includes(w));
    check(`all ${want.length} operations of openapi.json are listed`, missing.length === 0 && want.length > 0, `missing ${missing.join(', ')}; listed ${listed.join(', ')}`, `${listed.length} listed`);
    const title = await page.textContent('.info .title');
    check('the document title is rendered', title.includes(spec.info.title), `title "${title}"`, title.trim());
    await page.screenshot({ path: path.join(shots, 'docs.png'), fullPage: false });
    pass('screenshot docs.png');
  });

  check('nothing is fetched from another origin', foreign.length === 0, `requests to ${[...new Set(foreign)].slice(0, 5).join(', ')}`);
  check('no console errors on the docs page', consoleErrors.length === 0, consoleErrors.slice(0, 5).join(' | '));
  check('no asset of the docs page failed to load', badResponses.length === 0, badResponses.slice(0, 5).join(', '));
}

async function playgroundChecks(page, baseUrl, shots, authHeaders) {
  // ---------------------------------------------------------------- robot
  await step('text to robot motion (streamed, n = 2)', async () => {
    await page.click('#tab-robot');
    await page.fill('[data-testid="robot-text"]', ROBOT_TEXT);
    await page.fill('[data-testid="opt-seed"]', String(SEED));
    await page.fill('[data-testid="opt-n"]', '2');
    check('streaming is on by default', await page.isChecked('[data-testid="opt-stream"]'), 'the stream checkbox is off');
    // Record what the panels draw before the final answer replaces it.
    await page.evaluate(() => {
      window.__partialDraws = [];
      new MutationObserver((mutations) => {
        for (const m of mutations) {
          const t = m.target;
          if (t.dataset && t.dataset.testid === 'robot-sample' && t.dataset.final === 'false' && Number(t.dataset.pathPoints) > 0) {
            window.__partialDraws.push(Number(t.dataset.pathPoints));
          }
        }
      }).observe(document.body, { subtree: true, attributes: true, attributeFilter: ['data-path-points', 'data-final'] });
    });
    await page.click('[data-testid="robot-run"]');
    const state = await waitDone(page, 'robot');
    if (!check('robot request finishes', state === 'done', `state ${state}: ${await errorText(page, 'robot')}`)) return;
    const expected = await api(baseUrl, '/v1/robot/motion', { text: ROBOT_TEXT, options: { seed: SEED, n: 2 } });
    if (!check('direct API call answers 200', expected.status === 200, `HTTP ${expected.status}: ${expected.text.slice(0, 200)}`)) return;
    const want = expected.json.samples;
    const seedShown = (await page.textContent('[data-testid="robot-seed"]')).trim();
    check('the seed used is shown', seedShown === String(SEED) && expected.json.seed === SEED, `page shows "${seedShown}", API seed ${expected.json.seed}`, seedShown);
    const chunks = Number(await page.getAttribute('[data-testid="robot-result"]', 'data-chunks'));
    check('motion arrived as server-sent chunk events', chunks > 0, `${chunks} chunk events`, `${chunks} chunks`);
    const streamed = Number(await page.getAttribute('[data-testid="robot-result"]', 'data-streamed-frames'));
    const total = want.reduce((n, s) => n + s.velocities.length, 0);
    check('the streamed chunks add up to the unary result', streamed === total, `${streamed} frames streamed, the unary answer has ${total}`, `${streamed} frames`);
    const partial = await page.evaluate(() => window.__partialDraws);
    if (partial.length) pass('path drawn from chunks before the final answer', `${partial.length} partial draws, up to ${Math.max(...partial)} points`);
    else console.log('# note: the stream finished within one animation frame, so no partial draw was seen (not a failure)');
    const panels = page.locator('[data-testid="robot-samples"] [data-testid="robot-sample"]');
    const count = await panels.count();
    check('sample count equals the API answer', count === want.length && count === 2, `${count} panels drawn, API answered ${want.length} samples`, `${count}`);
    for (let i = 0; i < Math.min(count, want.length); i++) {
      const panel = panels.nth(i);
      const points = Number(await panel.getAttribute('data-path-points'));
      const frames = Number(await panel.getAttribute('data-velocity-frames'));
      const gait = await panel.getAttribute('data-gait');
      check(`sample ${i + 1}: path points drawn equal the API's path length`, points === want[i].path.length, `${points} drawn, API path has ${want[i].path.length}`, `${points}`);
      check(`sample ${i + 1}: velocity frames plotted equal the API's`, frames === want[i].velocities.length, `${frames} plotted, API has ${want[i].velocities.length}`, `${frames}`);
      check(`sample ${i + 1}: gait equals the API's`, gait === (want[i].gait || ''), `page "${gait}", API "${want[i].gait}"`, gait);
      nonBlank(`sample ${i + 1} path canvas`, await canvasStats(panel.locator('canvas.path')));
      nonBlank(`sample ${i + 1} velocity plot`, await canvasStats(panel.locator('canvas.plot')));
    }
    await page.screenshot({ path: path.join(shots, 'robot.png'), fullPage: true });
    pass('screenshot robot.png');

    const [download] = await Promise.all([page.waitForEvent('download'), panels.nth(0).locator('button', { hasText: '.npy' }).click()]);
    const { bytes, name } = await readDownload(download);
    const npy = parseNpyHeader(bytes);
    const frames = want[0].velocities.length;
    check(
      'robot .npy download is float32 [T, 3] (npy v1.0)',
      npy && npy.version.join('.') === '1.0' && npy.header.includes("'descr': '<f4'") && npy.shape.join(',') === `${frames},3` && bytes.length === npy.dataOffset + frames * 12 && npy.dataOffset % 64 === 0,
      `${name}: ${npy ? `header ${JSON.stringify(npy.header)}, ${bytes.length} bytes` : 'not an npy file'}`,
      `${name}, ${bytes.length} bytes`,
    );
    if (npy) {
      const v = bytes.readFloatLE(npy.dataOffset + 4);
      check('robot .npy values equal the API velocities', Math.abs(v - want[0].velocities[0][1]) < 1e-6, `${v} vs ${want[0].velocities[0][1]}`);
    }
  });

  // ---------------------------------------------------------------- error cases
  await step('errors are shown in words', async () => {
    await page.fill('[data-testid="robot-text"]', '');
    await page.click('[data-testid="robot-run"]');
    let state = await waitDone(page, 'robot');
    const direct = await api(baseUrl, '/v1/robot/motion', { text: '', options: { seed: SEED } });
    let text = await errorText(page, 'robot');
    check(
      'empty text: the 422 message of the API is shown',
      state === 'error' && direct.status === 422 && text.includes('422') && text.includes(direct.json.error.message) && text.includes('invalid_request'),
      `state ${state}, shown "${text}", API ${direct.status} ${JSON.stringify(direct.json)}`,
      text,
    );
    await page.fill('[data-testid="robot-text"]', ROBOT_TEXT);

    // Answers the server gives behind a gateway or under load, simulated in the browser.
    await page.route('**/v1/robot/motion', (route) =>
      route.fulfill({ status: 429, headers: { 'content-type': 'application/json', 'retry-after': '3' }, body: JSON.stringify({ error: { code: 'overloaded', message: 'the queue is full (64 requests)' } }) }),
    );
    await page.click('[data-testid="robot-run"]');
    state = await waitDone(page, 'robot');
    text = await errorText(page, 'robot');
    check('429: "server busy, retry in 3 s" from Retry-After', state === 'error' && text.includes('server busy, retry in 3 s'), `shown "${text}"`, text);
    await page.unroute('**/v1/robot/motion');

    await page.route('**/v1/robot/motion', (route) =>
      route.fulfill({ status: 401, headers: { 'content-type': 'application/json' }, body: JSON.stringify({ error: { code: 'unauthorized', message: 'missing bearer token' } }) }),
    );
    await page.click('[data-testid="robot-run"]');
    state = await waitDone(page, 'robot');
    text = await errorText(page, 'robot');
    const wanted401 = API_KEY ? 'API key invalid' : 'API key required';
    check(`401: "${wanted401}"`, state === 'error' && text.includes(wanted401), `shown "${text}"`, text);
    await page.unroute('**/v1/robot/motion');

    await page.route('**/v1/robot/motion', (route) =>
      route.fulfill({
        status: 200,
        headers: { 'content-type': 'text/event-stream' },
        body: 'event: admitted\ndata: {"id":1,"seed":7,"queue_ms":0.1}\n\n: keep-alive\n\nevent: error\ndata: {"error":{"code":"timeout","message":"request deadline exceeded"}}\n\n',
      }),
    );
    await page.click('[data-testid="robot-run"]');
    state = await waitDone(page, 'robot');
    text = await errorText(page, 'robot');
    check('an error event in the stream is shown', state === 'error' && text.includes('504') && text.includes('request deadline exceeded'), `shown "${text}"`, text);
    await page.unroute('**/v1/robot/motion');

    await page.route('**/v1/robot/motion', (route) => route.abort('connectionrefused'));
    await page.click('[data-testid="robot-run"]');
    state = await waitDone(page, 'robot');
    text = await errorText(page, 'robot');
    check('network failure is reported', state === 'error' && text.includes('Network failure'), `shown "${text}"`, text);
    await page.unroute('**/v1/robot/motion');

    // After the errors, the same request as before works again and clears the message.
    await page.click('[data-testid="robot-run"]');
    state = await waitDone(page, 'robot');
    const panels = await page.locator('[data-testid="robot-samples"] [data-testid="robot-sample"]').count();
    check('a good request after errors succeeds and hides the error', state === 'done' && panels === 2 && !(await page.isVisible('[data-testid="robot-error"]')), `state ${state}, ${panels} panels`);

  });

  // ---------------------------------------------------------------- words the model never read
  // (before best of N: the robot tab keeps the best-of answer for the captioning step)
  await step('the status says how the model read words it never saw', async () => {
    await page.fill('[data-testid="robot-text"]', 'walk rearward whilst humming');
    await page.click('[data-testid="robot-run"]');
    const state = await waitDone(page, 'robot');
    await page.fill('[data-testid="robot-text"]', ROBOT_TEXT);
    if (!check('the request finishes', state === 'done', `state ${state}: ${await errorText(page, 'robot')}`)) return;
    const shown = await page.textContent('[data-testid="robot-result"] .status');
    check(
      'the synonym read and the words left out are named',
      shown.includes('"rearward" as "back"') && shown.includes('left out "whilst", "humming"'),
      `status "${shown}"`,
    );
  });

  // ---------------------------------------------------------------- best of N
  await step('text to robot motion, best of 3 (not streamed)', async () => {
    await page.fill('[data-testid="opt-n"]', '1');
    await page.fill('[data-testid="opt-best-of"]', '3');
    await page.click('[data-testid="robot-run"]');
    const state = await waitDone(page, 'robot');
    await page.fill('[data-testid="opt-best-of"]', '1');
    if (!check('best-of request finishes', state === 'done', `state ${state}: ${await errorText(page, 'robot')}`)) return;
    const expected = await api(baseUrl, '/v1/robot/motion', { text: ROBOT_TEXT, options: { seed: SEED, n: 1, best_of: 3 } });
    if (!check('direct best-of API call answers 200', expected.status === 200, `HTTP ${expected.status}: ${expected.text.slice(0, 200)}`)) return;
    const chunks = Number(await page.getAttribute('[data-testid="robot-result"]', 'data-chunks'));
    check('a best-of request is not streamed', chunks === 0, `${chunks} chunk events`);
    const panel = page.locator('[data-testid="robot-samples"] [data-testid="robot-sample"]').nth(0);
    const points = Number(await panel.getAttribute('data-path-points'));
    check('the kept candidate is the API\'s', points === expected.json.samples[0].path.length, `${points} drawn, API path has ${expected.json.samples[0].path.length}`, `${points}`);
  });

  // ---------------------------------------------------------------- human
  let humanFrames = 0;
  let bvhPath = '';
  await step('text to human motion (streamed)', async () => {
    await page.click('#tab-human');
    await page.fill('[data-testid="human-text"]', HUMAN_TEXT);
    await page.fill('[data-testid="opt-seed"]', String(SEED));
    await page.fill('[data-testid="opt-n"]', '1');
    await page.click('[data-testid="human-run"]');
    const state = await waitDone(page, 'human');
    if (!check('human request finishes', state === 'done', `state ${state}: ${await errorText(page, 'human')}`)) return;
    const expected = await api(baseUrl, '/v1/human/motion', { text: HUMAN_TEXT, options: { seed: SEED } });
    if (!check('direct API call answers 200', expected.status === 200, `HTTP ${expected.status}`)) return;
    const want = expected.json.samples;
    humanFrames = want[0].joints.length;
    const seedShown = (await page.textContent('[data-testid="human-seed"]')).trim();
    check('the seed used is shown', seedShown === String(SEED), `page shows "${seedShown}"`, seedShown);
    const chunks = Number(await page.getAttribute('[data-testid="human-result"]', 'data-chunks'));
    check('motion arrived as server-sent chunk events', chunks > 0, `${chunks} chunk events`, `${chunks} chunks`);
    const streamed = Number(await page.getAttribute('[data-testid="human-result"]', 'data-streamed-frames'));
    check('the streamed chunks add up to the unary result', streamed === humanFrames, `${streamed} frames streamed, the unary answer has ${humanFrames}`, `${streamed} frames`);
    const count = await page.locator('[data-testid="human-samples"] [data-testid="human-sample"]').count();
    check('sample count equals the API answer', count === want.length, `${count} listed, API ${want.length}`, `${count}`);
    const canvas = page.locator('[data-testid="human-canvas"]');
    const frames = Number(await canvas.getAttribute('data-frames'));
    check('frames loaded in the viewer equal the API joints length', frames === humanFrames, `${frames} vs ${humanFrames}`, `${frames}`);
    const listed = Number(await page.getAttribute('[data-testid="human-samples"] [data-testid="human-sample"]', 'data-frames'));
    check('sample list shows the same frame count', listed === humanFrames, `${listed} vs ${humanFrames}`);
    const bones = Number(await canvas.getAttribute('data-bones-drawn'));
    check('all 21 bones of the 22-joint skeleton are drawn', bones === 21, `${bones} bones drawn`, `${bones}`);
    const stats = await canvasStats(canvas);
    nonBlank('skeleton canvas', stats);
    check('left (blue) and right (red) limbs are visible', stats.red > 30 && stats.blue > 30, `${stats.red} red and ${stats.blue} blue pixels`, `${stats.red} red, ${stats.blue} blue px`);
    const f1 = Number(await canvas.getAttribute('data-frame'));
    await page.waitForTimeout(600);
    const f2 = Number(await canvas.getAttribute('data-frame'));
    check('the animation plays', f1 !== f2, `frame stayed at ${f1}`, `frame ${f1} -> ${f2}`);
    await page.click('[data-testid="human-play"]');
    await page.locator('[data-testid="human-scrub"]').fill(String(Math.floor(humanFrames / 2)));
    await page.waitForTimeout(150);
    const f3 = Number(await canvas.getAttribute('data-frame'));
    await page.waitForTimeout(300);
    const f4 = Number(await canvas.getAttribute('data-frame'));
    check('pause and scrub', f3 === Math.floor(humanFrames / 2) && f4 === f3, `frames ${f3}, ${f4} after scrubbing to ${Math.floor(humanFrames / 2)}`, `frame ${f3}`);
    // Orbit: a drag changes the picture.
    const before = await canvas.evaluate((c) => c.toDataURL());
    const box = await canvas.boundingBox();
    await page.mouse.move(box.x + box.width / 2, box.y + box.height / 2);
    await page.mouse.down();
    await page.mouse.move(box.x + box.width / 2 + 120, box.y + box.height / 2 + 30, { steps: 5 });
    await page.mouse.up();
    await page.waitForTimeout(100);
    check('dragging orbits the camera', (await canvas.evaluate((c) => c.toDataURL())) !== before, 'the canvas did not change');
    await page.dblclick('[data-testid="human-canvas"]');
    await page.waitForTimeout(100);
    await page.screenshot({ path: path.join(shots, 'human.png'), fullPage: true });
    pass('screenshot human.png');

    // Downloads: .npy written in the page, BVH re-requested with the same seed, JSON.
    const result = page.locator('[data-testid="human-result"]');
    let [download] = await Promise.all([page.waitForEvent('download'), result.locator('[data-download="npy"]').click()]);
    let { bytes, name } = await readDownload(download);
    const npy = parseNpyHeader(bytes);
    check(
      'human .npy download is float32 [T, 22, 3] (npy v1.0)',
      npy && npy.shape.join(',') === `${humanFrames},22,3` && bytes.length === npy.dataOffset + humanFrames * 264 && npy.dataOffset % 64 === 0,
      `${name}: ${npy ? JSON.stringify(npy.header) : 'not npy'}, ${bytes.length} bytes`,
      `${name}, ${bytes.length} bytes`,
    );
    if (npy) {
      const v = bytes.readFloatLE(npy.dataOffset + (5 * 3 + 1) * 4);
      check('human .npy values equal the API joints', Math.abs(v - want[0].joints[0][5][1]) < 1e-6, `${v} vs ${want[0].joints[0][5][1]}`);
    }
    [download] = await Promise.all([page.waitForEvent('download'), result.locator('[data-download="bvh"]').click()]);
    ({ bytes, name } = await readDownload(download));
    const bvh = bytes.toString('utf8');
    const direct = await api(baseUrl, '/v1/human/motion', { text: HUMAN_TEXT, format: 'bvh', options: { seed: SEED } });
    check(
      'BVH download equals the API BVH for the same seed',
      bvh.startsWith('HIERARCHY') && bvh.includes(`Frames: ${humanFrames}`) && bvh === direct.text,
      `${name}: ${bvh.slice(0, 40)}… (${bvh.length} chars, API ${direct.text.length})`,
      `${name}, ${bvh.length} chars`,
    );
    bvhPath = path.join(os.tmpdir(), `motionglot-test-${process.pid}.bvh`);
    fs.writeFileSync(bvhPath, bytes);
    [download] = await Promise.all([page.waitForEvent('download'), result.locator('[data-download="json"]').click()]);
    ({ bytes, name } = await readDownload(download));
    const json = JSON.parse(bytes.toString('utf8'));
    check('JSON download is the response body', json.seed === SEED && json.samples[0].joints.length === humanFrames, `seed ${json.seed}, ${json.samples && json.samples[0].joints.length} frames`, name);
  });

  // ---------------------------------------------------------------- captions
  await step('human captioning of the generated motion and of a BVH file', async () => {
    await page.click('[data-testid="human-result"] [data-action="caption"]');
    check('"Caption this motion" opens the caption tab', await page.isVisible('#panel-caption-human'), 'caption tab hidden');
    await page.fill('[data-testid="opt-seed"]', String(SEED));
    await page.click('[data-testid="caption-human-run"]');
    let state = await waitDone(page, 'caption-human');
    if (!check('caption request finishes', state === 'done', `state ${state}: ${await errorText(page, 'caption-human')}`)) return;
    const joints = (await api(baseUrl, '/v1/human/motion', { text: HUMAN_TEXT, options: { seed: SEED } })).json.samples[0].joints;
    const expected = await api(baseUrl, '/v1/human/caption', { joints, options: { seed: SEED } });
    const shown = (await page.locator('[data-testid="caption-human-captions"] .caption-text').allTextContents()).map((s) => s.trim());
    const want = expected.json.samples.map((s) => s.text.trim() || '(empty)');
    check('captions equal the API answer for the same joints and seed', JSON.stringify(shown) === JSON.stringify(want), `page ${JSON.stringify(shown)}, API ${JSON.stringify(want)}`, JSON.stringify(shown));
    if (bvhPath) {
      await page.setInputFiles('[data-testid="caption-human-file"]', bvhPath);
      await page.waitForFunction(() => document.querySelector('[data-testid="caption-human-file-info"]').dataset.frames, null, { timeout: 10_000 });
      const frames = Number(await page.getAttribute('[data-testid="caption-human-file-info"]', 'data-frames'));
      check('the BVH file is parsed in the page (forward kinematics)', frames === humanFrames, `${frames} frames read, the motion has ${humanFrames}`, `${frames} frames`);
      // The parsed joints must reproduce the API joints (to the exporter's fit of the rig).
      const err = await page.evaluate(async (want) => {
        const { parseBvh, bvhToJoints } = await import('./formats.js');
        const input = document.querySelector('[data-testid="caption-human-file"]');
        const got = bvhToJoints(parseBvh(await input.files[0].text()));
        let sum = 0;
        for (let t = 0; t < want.length; t++) for (let j = 0; j < 22; j++) sum += Math.hypot(...[0, 1, 2].map((k) => got[t][j][k] - want[t][j][k]));
        return { mean: sum / (want.length * 22), root: Math.hypot(...[0, 1, 2].map((k) => got[3][0][k] - want[3][0][k])) };
      }, joints);
      check('BVH forward kinematics reproduces the joints', err.root < 1e-4 && err.mean < 0.05, `root error ${err.root} m, mean joint error ${err.mean} m`, `root ${err.root.toExponential(1)} m, mean ${(err.mean * 100).toFixed(2)} cm`);
      await page.click('[data-testid="caption-human-run"]');
      state = await waitDone(page, 'caption-human');
      const n = await page.locator('[data-testid="caption-human-captions"] [data-testid="caption"]').count();
      check('the uploaded BVH is captioned', state === 'done' && n === 1, `state ${state}, ${n} captions: ${await errorText(page, 'caption-human')}`, `${n} caption`);
      const preview = await canvasStats(page.locator('[data-testid="caption-human-canvas"]'));
      check('the uploaded motion is previewed as a skeleton', preview.red > 30 && preview.blue > 30, `${preview.red} red and ${preview.blue} blue pixels`, `${preview.red} red, ${preview.blue} blue px`);
      fs.rmSync(bvhPath, { force: true });
    }
  });

  await step('robot captioning of the generated motion', async () => {
    await page.click('#tab-robot');
    await page.click('[data-testid="robot-samples"] [data-testid="robot-sample"] >> nth=0 >> button:has-text("Caption")');
    await page.fill('[data-testid="opt-seed"]', String(SEED));
    await page.fill('[data-testid="opt-n"]', '1');
    await page.click('[data-testid="caption-robot-run"]');
    const state = await waitDone(page, 'caption-robot');
    if (!check('robot caption request finishes', state === 'done', `state ${state}: ${await errorText(page, 'caption-robot')}`)) return;
    // The robot tab shows the best-of step's answer, whose kept candidate depends on the model.
    const shownRequest = { text: ROBOT_TEXT, options: { seed: SEED, n: 1, best_of: 3 } };
    const velocities = (await api(baseUrl, '/v1/robot/motion', shownRequest)).json.samples[0].velocities;
    const expected = await api(baseUrl, '/v1/robot/caption', { velocities, options: { seed: SEED } });
    const shown = (await page.locator('[data-testid="caption-robot-captions"] .caption-text').allTextContents()).map((s) => s.trim());
    const want = expected.json.samples.map((s) => s.text.trim() || '(empty)');
    check('robot captions equal the API answer', JSON.stringify(shown) === JSON.stringify(want), `page ${JSON.stringify(shown)}, API ${JSON.stringify(want)}`, JSON.stringify(shown));
  });

  // ---------------------------------------------------------------- goal
  await step('goal cell picked on the grid', async () => {
    await page.click('#tab-goal');
    const grid = page.locator('[data-testid="goal-grid"]');
    const box = await grid.boundingBox();
    // The grid is drawn in a square with a 30 px margin, x up and y left, 0.5 m cells.
    const scale = (Math.min(box.width, box.height) - 60) / 14;
    const x = 3.25;
    const y = 1.25;
    await page.mouse.click(box.x + box.width / 2 - y * scale, box.y + box.height / 2 - x * scale);
    const picked = Number(await page.inputValue('[data-testid="goal-cell"]'));
    check(`clicking at x ${x} m, y ${y} m picks cell ${GOAL_CELL}`, picked === GOAL_CELL, `picked ${picked}`, `${picked}`);
    await page.fill('[data-testid="opt-seed"]', String(SEED));
    await page.fill('[data-testid="opt-n"]', '2');
    await page.click('[data-testid="goal-run"]');
    const state = await waitDone(page, 'goal');
    if (!check('goal request finishes', state === 'done', `state ${state}: ${await errorText(page, 'goal')}`)) return;
    const expected = await api(baseUrl, '/v1/robot/goal', { cell: GOAL_CELL, options: { seed: SEED, n: 2 } });
    const want = expected.json.samples;
    const panels = page.locator('[data-testid="goal-samples"] [data-testid="robot-sample"]');
    const count = await panels.count();
    check('goal sample count equals the API answer', count === want.length, `${count} vs ${want.length}`, `${count}`);
    for (let i = 0; i < Math.min(count, want.length); i++) {
      const panel = panels.nth(i);
      const points = Number(await panel.getAttribute('data-path-points'));
      const endCell = await panel.getAttribute('data-end-cell');
      const reached = await panel.getAttribute('data-reached');
      check(
        `goal sample ${i + 1}: path length, end cell and reached equal the API's`,
        points === want[i].path.length && endCell === String(want[i].goal.end_cell ?? '') && reached === String(want[i].goal.reached),
        `page ${points} points, end cell ${endCell}, reached ${reached}; API ${want[i].path.length}, ${want[i].goal.end_cell}, ${want[i].goal.reached}`,
        `${points} points, end cell ${endCell}, reached ${reached}`,
      );
    }
    check('target cell is marked on the grid', (await grid.getAttribute('data-target-cell')) === String(GOAL_CELL), `data-target-cell ${await grid.getAttribute('data-target-cell')}`);
    check('every sample path is drawn on the grid', Number(await grid.getAttribute('data-paths-drawn')) === want.length, `${await grid.getAttribute('data-paths-drawn')} paths`);
    nonBlank('goal grid canvas', await canvasStats(grid));
    await page.screenshot({ path: path.join(shots, 'goal.png'), fullPage: true });
    pass('screenshot goal.png');
  });

  await step('API key', async () => {
    await page.click('#tab-robot');
    // The API key field: kept in localStorage and sent as a bearer token.
    const key = API_KEY || 'test-key-123';
    await page.fill('[data-testid="api-key"]', key);
    await page.click('#key-form button[type="submit"]');
    authHeaders.length = 0;
    await page.click('[data-testid="robot-run"]');
    await waitDone(page, 'robot');
    const stored = await page.evaluate(() => localStorage.getItem('motionglot.apiKey'));
    check(
      'API key is stored and sent as Authorization: Bearer',
      stored === key && authHeaders.includes(`Bearer ${key}`),
      `localStorage "${stored}", headers sent ${JSON.stringify(authHeaders)}`,
    );
    await page.fill('[data-testid="api-key"]', '');
    await page.click('#key-form button[type="submit"]');
    check('API key can be cleared', (await page.evaluate(() => localStorage.getItem('motionglot.apiKey'))) === null, 'still stored');
    if (API_KEY) {
      await page.fill('[data-testid="api-key"]', API_KEY);
      await page.click('#key-form button[type="submit"]');
    }
  });
}

main().catch((err) => {
  console.error(err);
  process.exit(1);
});
