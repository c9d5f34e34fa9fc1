// The playground page: tabs for the six tasks, the shared options, requests (streamed or
// not), results, downloads and uploads.

import { ApiError, getApiKey, getJson, postBlob, postJson, postStream, setApiKey } from './api.js';
import { FPS, integratePath, jointsToNpy, readHumanFile, readRobotFile, velocitiesToNpy } from './formats.js';
import { GoalGridView, RobotSamplePanel } from './robot.js';
import { SkeletonViewer } from './skeleton.js';

const TASKS = {
  robot: { endpoint: '/v1/robot/motion', kind: 'robot', limit: 'max_robot_tokens', stream: true, bestOf: true },
  goal: { endpoint: '/v1/robot/goal', kind: 'robot', limit: 'max_robot_tokens', stream: true },
  human: { endpoint: '/v1/human/motion', kind: 'human', limit: 'max_human_tokens', stream: true, bestOf: true },
  answer: { endpoint: '/v1/human/answer', kind: 'human', limit: 'max_human_tokens', stream: true },
  'caption-human': { endpoint: '/v1/human/caption', kind: 'caption-human', limit: 'max_caption_tokens', stream: false },
  'caption-robot': { endpoint: '/v1/robot/caption', kind: 'caption-robot', limit: 'max_caption_tokens', stream: false },
};

const $ = (selector, root = document) => root.querySelector(selector);
const $$ = (selector, root = document) => [...root.querySelectorAll(selector)];

let models = null;
let keyStateTimer = 0;
let activeTask = 'robot';
/** Per task: the panel's elements and the last request / response. */
const state = {};
/** The motions the caption tasks can use as "last generated". */
const last = { human: null, robot: null };

// ------------------------------------------------------------------ helpers

function el(tag, attrs = {}, children = []) {
  const node = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (k === 'text') node.textContent = v;
    else if (v !== null && v !== undefined) node.setAttribute(k, v);
  }
  for (const child of children) node.append(child);
  return node;
}

function download(data, type, filename) {
  const blob = data instanceof Blob ? data : new Blob([data], { type });
  const url = URL.createObjectURL(blob.type === type ? blob : new Blob([blob], { type }));
  const a = el('a', { href: url, download: filename });
  document.body.append(a);
  a.click();
  a.remove();
  setTimeout(() => URL.revokeObjectURL(url), 10_000);
}

function numberValue(input) {
  const raw = input.value.trim();
  if (raw === '') return undefined;
  const v = Number(raw);
  return Number.isFinite(v) ? v : undefined;
}

function ms(v) {
  return v < 10 ? `${v.toFixed(1)} ms` : `${Math.round(v)} ms`;
}

// ------------------------------------------------------------------ options

// The task's options; best_of only where the task ranks candidates.
function readOptions(task) {
  const options = {};
  const sampling = {};
  const n = numberValue($('#opt-n'));
  const bestOf = TASKS[task].bestOf ? numberValue($('#opt-best-of')) : undefined;
  const seed = numberValue($('#opt-seed'));
  const maxTokens = numberValue($('#opt-max-tokens'));
  const minTokens = numberValue($('#opt-min-tokens'));
  const temperature = numberValue($('#opt-temperature'));
  const topK = numberValue($('#opt-top-k'));
  const topP = numberValue($('#opt-top-p'));
  if (n !== undefined) options.n = n;
  if (bestOf !== undefined && bestOf !== 1) options.best_of = bestOf;
  if (seed !== undefined) options.seed = seed;
  if (maxTokens !== undefined) options.max_tokens = maxTokens;
  if (minTokens !== undefined) options.min_tokens = minTokens;
  if (temperature !== undefined) sampling.temperature = temperature;
  if (topK !== undefined) sampling.top_k = topK;
  if (topP !== undefined) sampling.top_p = topP;
  if ($('#opt-greedy').checked) sampling.greedy = true;
  if (Object.keys(sampling).length) options.sampling = sampling;
  return options;
}

function placeOptions(task) {
  const form = $(`form.task-form[data-task="${task}"]`);
  $('.options-slot', form).append($('#options'));
  const limitName = TASKS[task].limit;
  const maxTokens = $('#opt-max-tokens');
  const hint = $('#opt-max-tokens-hint');
  if (models && models.limits[limitName]) {
    const limit = models.limits[limitName];
    maxTokens.max = String(limit);
    const seconds = TASKS[task].kind === 'robot' || TASKS[task].kind === 'human' ? ` = ${((limit * models.frames_per_token) / models.fps).toFixed(1)} s` : '';
    hint.textContent = `at most ${limit}${seconds}`;
    $('#opt-min-tokens').max = String(limit);
  } else {
    maxTokens.removeAttribute('max');
    hint.textContent = '';
  }
  $('.stream-option').hidden = !TASKS[task].stream;
  $('.best-of-option').hidden = !TASKS[task].bestOf;
}

// Best of N answers once all candidates are done, so such a request is never streamed.
function streams(options) {
  return $('#opt-stream').checked && !(options.best_of > 1);
}

// ------------------------------------------------------------------ result panel plumbing

function panelParts(task) {
  const section = $(`#panel-${task}`);
  const result = $('.result', section);
  return {
    section,
    form: $('form', section),
    result,
    status: $('.status', result),
    error: $('.error', result),
    seedRow: $('.seed-row', result),
    seed: $('.seed-row output', result),
    downloads: $('.downloads', result),
    run: $('button[type="submit"]', section),
    cancel: $('.cancel', section),
  };
}

function setStatus(task, text) {
  state[task].parts.status.textContent = text;
}

function showError(task, err) {
  const p = state[task].parts;
  p.error.hidden = false;
  p.error.textContent = err.message;
  p.error.dataset.status = String(err.status ?? 0);
  p.error.dataset.code = err.code || '';
  p.result.dataset.state = 'error';
  setStatus(task, err.code === 'cancelled' ? 'Cancelled.' : 'Failed.');
}

function clearError(task) {
  const p = state[task].parts;
  p.error.hidden = true;
  p.error.textContent = '';
}

function showSeed(task, seed) {
  const p = state[task].parts;
  p.seedRow.hidden = false;
  p.seed.textContent = String(seed);
  p.result.dataset.seed = String(seed);
}

async function run(task, body, { stream, onEvent }) {
  const s = state[task];
  const p = s.parts;
  if (s.abort) s.abort.abort();
  const abort = new AbortController();
  s.abort = abort;
  clearError(task);
  p.result.dataset.state = 'running';
  p.result.dataset.chunks = '0';
  p.result.dataset.streamedFrames = '0';
  p.run.disabled = true;
  p.cancel.hidden = false;
  p.downloads.hidden = true;
  const started = performance.now();
  s.started = started;
  try {
    const response = stream
      ? await postStream(TASKS[task].endpoint, body, onEvent, abort.signal)
      : await postJson(TASKS[task].endpoint, body, abort.signal);
    s.request = body;
    s.response = response;
    p.result.dataset.state = 'done';
    p.downloads.hidden = false;
    return response;
  } catch (err) {
    showError(task, err instanceof ApiError ? err : new ApiError(0, 'error', String(err && err.message ? err.message : err)));
    return null;
  } finally {
    if (s.abort === abort) s.abort = null;
    p.run.disabled = false;
    p.cancel.hidden = true;
  }
}

function statsText(response, started, firstChunk) {
  const st = response.stats || {};
  const parts = [`${response.samples.length} sample${response.samples.length === 1 ? '' : 's'}`];
  if (st.total_ms !== undefined) parts.push(`server ${ms(st.total_ms)} (queue ${ms(st.queue_ms)}, inference ${ms(st.inference_ms)})`);
  if (st.generated_tokens !== undefined) parts.push(`${st.generated_tokens} tokens generated`);
  parts.push(`round trip ${ms(performance.now() - started)}`);
  if (firstChunk !== null && firstChunk !== undefined) parts.push(`first frames after ${ms(firstChunk)}`);
  const words = st.replaced_words || [];
  const replaced = words.filter((r) => r.read_as).map((r) => `"${r.word}" as "${r.read_as}"`);
  const left = words.filter((r) => !r.read_as).map((r) => `"${r.word}"`);
  const read = replaced.length ? ` The model read ${replaced.join(', ')} (words it never saw in training).` : '';
  const skipped = left.length ? ` It left out ${left.join(', ')} (never seen in training, no synonym known).` : '';
  const clauses = (st.clauses || []).map((c) => `"${c}"`);
  const steps = clauses.length ? ` Answered clause by clause: ${clauses.join(', then ')}.` : '';
  const cut = st.prompt_truncated ? ' The text was cut to fit the prompt budget.' : '';
  return `Done: ${parts.join(' · ')}.${read}${skipped}${steps}${cut}`;
}

// ------------------------------------------------------------------ robot tasks

function robotPanels(task) {
  const s = state[task];
  const box = $('.robot-samples', s.parts.result);
  return {
    reset() {
      s.panels = [];
      box.replaceChildren();
      box.dataset.count = '0';
    },
    get(i) {
      while (s.panels.length <= i) {
        const index = s.panels.length;
        const panel = new RobotSamplePanel(index, {
          geometry: task === 'goal' ? state.goal.grid.geometry : null,
          onNpy: (k) => {
            const sample = s.response.samples[k];
            download(velocitiesToNpy(sample.velocities), 'application/octet-stream', `motionglot-${task}-seed${s.response.seed}-sample${k + 1}-velocities.npy`);
          },
          onCaption: (k) => {
            const sample = s.response.samples[k];
            last.robot = { velocities: sample.velocities, label: `${task} sample ${k + 1}, seed ${s.response.seed}` };
            updateLastInfo();
            selectSource('caption-robot', 'last');
            showTask('caption-robot');
          },
        });
        s.panels.push(panel);
        box.append(panel.root);
        box.dataset.count = String(s.panels.length);
      }
      return s.panels[i];
    },
  };
}

async function runRobot(task) {
  const s = state[task];
  const form = s.parts.form;
  const options = readOptions(task);
  let body;
  if (task === 'robot') {
    body = { text: form.elements.text.value };
    if (form.elements.gait.value) body.gait = form.elements.gait.value;
  } else {
    const cell = numberValue(form.elements.cell);
    body = { cell: cell === undefined ? null : cell };
  }
  if (Object.keys(options).length) body.options = options;
  const stream = streams(options);
  const panels = robotPanels(task);
  panels.reset();
  if (task === 'goal') s.grid.setResult(null);
  s.parts.seedRow.hidden = true;
  setStatus(task, 'Sending…');
  const live = [];
  let chunks = 0;
  let firstChunk = null;
  const redrawGrid = () => task === 'goal' && s.grid.setResult(live.filter(Boolean));
  const response = await run(task, body, {
    stream,
    onEvent(name, data) {
      if (name === 'admitted') {
        showSeed(task, data.seed);
        setStatus(task, `Admitted after ${ms(data.queue_ms)} in the queue; generating…`);
      } else if (name === 'tokens') {
        const sample = (live[data.sample] ||= { velocities: [], path: [], tokens: [], fps: FPS });
        if (data.gait) sample.gait = data.gait;
        sample.tokens.push(...(data.tokens || []));
        panels.get(data.sample).set(sample, false);
        const total = live.reduce((n, x) => n + (x ? x.tokens.length : 0), 0);
        setStatus(task, `Generating: ${total} motion tokens, ${chunks} chunks so far…`);
      } else if (name === 'chunk') {
        chunks++;
        if (firstChunk === null) firstChunk = performance.now() - s.started;
        s.parts.result.dataset.chunks = String(chunks);
        const sample = (live[data.sample] ||= { velocities: [], path: [], tokens: [], fps: FPS });
        const c = data.chunk;
        (c.velocities || []).forEach((v, k) => (sample.velocities[c.start_frame + k] = v));
        (c.path || []).forEach((v, k) => (sample.path[c.start_frame + k] = v));
        s.parts.result.dataset.streamedFrames = String(live.reduce((n, x) => n + (x ? x.velocities.length : 0), 0));
        panels.get(data.sample).set(sample, false);
        redrawGrid();
      }
    },
  });
  if (!response) return;
  showSeed(task, response.seed);
  panels.reset();
  response.samples.forEach((sample, i) => panels.get(i).set(sample, true));
  if (task === 'goal') {
    s.grid.setResult(response.samples);
    const reached = response.samples.filter((x) => x.goal && x.goal.reached).length;
    $('.goal-legend', s.parts.result).textContent =
      `Target cell ${body.cell} (filled amber); each sample's path and end cell (outlined) in its colour: ${reached} of ${response.samples.length} reached the target.`;
  }
  if (response.samples.length) {
    last.robot = { velocities: response.samples[0].velocities, label: `${task} sample 1, seed ${response.seed}` };
    updateLastInfo();
  }
  setStatus(task, statsText(response, s.started, stream ? firstChunk : null) + (stream ? ` Streamed ${chunks} chunks.` : ''));
}

// ------------------------------------------------------------------ human tasks

function humanSampleList(task) {
  const s = state[task];
  const list = $('.human-samples', s.parts.result);
  return {
    render(samples, final) {
      list.replaceChildren();
      list.dataset.count = String(samples.length);
      samples.forEach((sample, i) => {
        const frames = sample.joints.length;
        const text = [`Sample ${i + 1}`, `${frames} frames`, `${(frames / (sample.fps || FPS)).toFixed(2)} s`];
        if (sample.tokens) text.push(`${sample.tokens.length} tokens`);
        if (sample.finish_reason) text.push(`finish: ${sample.finish_reason}`);
        const button = el('button', {
          type: 'button',
          class: 'sample-chip',
          'data-testid': 'human-sample',
          'data-index': String(i),
          'data-frames': String(frames),
          'data-final': String(final),
          'aria-pressed': String(i === s.selected),
          text: text.join(' · '),
        });
        button.addEventListener('click', () => {
          s.selected = i;
          for (const b of $$('button', list)) b.setAttribute('aria-pressed', String(b === button));
          const chosen = (s.response ? s.response.samples : samples)[i];
          s.viewer.setMotion(chosen.joints, chosen.fps || FPS);
          rememberHuman(task);
        });
        list.append(el('li', {}, [button]));
      });
    },
  };
}

function rememberHuman(task) {
  const s = state[task];
  if (!s.response || !s.response.samples.length) return;
  const sample = s.response.samples[s.selected] || s.response.samples[0];
  last.human = { joints: sample.joints, fps: sample.fps || FPS, label: `${task} sample ${s.selected + 1}, seed ${s.response.seed}` };
  updateLastInfo();
}

async function runHuman(task) {
  const s = state[task];
  const form = s.parts.form;
  const options = readOptions(task);
  const body = task === 'human' ? { text: form.elements.text.value } : { question: form.elements.question.value };
  if (Object.keys(options).length) body.options = options;
  const stream = streams(options);
  const list = humanSampleList(task);
  s.selected = 0;
  s.response = null;
  s.viewer.clear();
  list.render([], false);
  s.parts.seedRow.hidden = true;
  setStatus(task, 'Sending…');
  const live = [];
  let chunks = 0;
  let firstChunk = null;
  const response = await run(task, body, {
    stream,
    onEvent(name, data) {
      if (name === 'admitted') {
        showSeed(task, data.seed);
        setStatus(task, `Admitted after ${ms(data.queue_ms)} in the queue; generating…`);
      } else if (name === 'tokens') {
        const sample = (live[data.sample] ||= { joints: [], tokens: [], fps: FPS });
        sample.tokens.push(...(data.tokens || []));
        const total = live.reduce((n, x) => n + (x ? x.tokens.length : 0), 0);
        setStatus(task, `Generating: ${total} motion tokens, ${chunks} chunks so far…`);
      } else if (name === 'chunk') {
        chunks++;
        if (firstChunk === null) firstChunk = performance.now() - s.started;
        s.parts.result.dataset.chunks = String(chunks);
        const sample = (live[data.sample] ||= { joints: [], tokens: [], fps: FPS });
        const c = data.chunk;
        (c.joints || []).forEach((pose, k) => (sample.joints[c.start_frame + k] = pose));
        s.parts.result.dataset.streamedFrames = String(live.reduce((n, x) => n + (x ? x.joints.length : 0), 0));
        if (data.sample === s.selected) s.viewer.putFrames(c.start_frame, c.joints || []);
        list.render(live.map((x) => x || { joints: [], tokens: [] }), false);
      }
    },
  });
  if (!response) return;
  showSeed(task, response.seed);
  s.selected = 0;
  list.render(response.samples, true);
  if (response.samples.length) s.viewer.setMotion(response.samples[0].joints, response.samples[0].fps || FPS);
  $('[data-download="bvh"]', s.parts.result).textContent = response.samples.length > 1 ? 'Download BVH (sample 1)' : 'Download BVH';
  rememberHuman(task);
  setStatus(task, statsText(response, s.started, stream ? firstChunk : null) + (stream ? ` Streamed ${chunks} chunks.` : ''));
}

async function downloadBvh(task) {
  const s = state[task];
  if (!s.request || !s.response) return;
  const body = { ...s.request, format: 'bvh', options: { ...(s.request.options || {}), seed: s.response.seed } };
  delete body.stream;
  const button = $('[data-download="bvh"]', s.parts.result);
  button.disabled = true;
  try {
    const { blob } = await postBlob(TASKS[task].endpoint, body, 'application/x-bvh');
    download(blob, 'application/x-bvh', `motionglot-${task}-seed${s.response.seed}.bvh`);
  } catch (err) {
    showError(task, err);
  } finally {
    button.disabled = false;
  }
}

// ------------------------------------------------------------------ caption tasks

function selectSource(task, value) {
  const form = state[task].parts.form;
  for (const radio of form.elements.source) radio.checked = radio.value === value;
  updatePreview(task);
}

function updateLastInfo() {
  const h = $('#panel-caption-human .source-last-info');
  h.textContent = last.human ? `(${last.human.label}: ${last.human.joints.length} frames)` : '(none yet)';
  const r = $('#panel-caption-robot .source-last-info');
  r.textContent = last.robot ? `(${last.robot.label}: ${last.robot.velocities.length} frames)` : '(none yet)';
  updatePreview('caption-human');
  updatePreview('caption-robot');
}

function captionInput(task) {
  const s = state[task];
  const source = s.parts.form.elements.source.value;
  if (source === 'file') return s.file || null;
  return task === 'caption-human' ? last.human : last.robot;
}

function updatePreview(task) {
  const s = state[task];
  if (!s) return;
  const input = captionInput(task);
  if (task === 'caption-human') {
    if (input) s.viewer.setMotion(input.joints, input.fps || FPS, { autoplay: false });
    else s.viewer.clear();
  } else {
    const box = $('.robot-samples', s.parts.result);
    box.replaceChildren();
    box.dataset.count = '0';
    if (input) {
      const panel = new RobotSamplePanel(0);
      panel.title.textContent = input.label || 'Input';
      box.append(panel.root);
      box.dataset.count = '1';
      panel.set({ velocities: input.velocities, path: integratePath(input.velocities), fps: FPS }, true);
    }
  }
}

async function loadCaptionFile(task, file) {
  const s = state[task];
  const info = $('.file-info', s.parts.form);
  s.file = null;
  s.fileError = null;
  clearError(task);
  if (!file) {
    info.textContent = '';
    updatePreview(task);
    return;
  }
  try {
    if (task === 'caption-human') {
      const parsed = await readHumanFile(file);
      s.file = { ...parsed, label: file.name };
      const rate = Math.abs(parsed.fps - FPS) > 0.01 ? ` — note: ${parsed.fps.toFixed(2)} fps, the model expects ${FPS}` : '';
      info.textContent = `${file.name}: ${parsed.format.toUpperCase()}, ${parsed.joints.length} frames of 22 joints${rate}.`;
    } else {
      const parsed = await readRobotFile(file);
      s.file = { ...parsed, label: file.name };
      info.textContent = `${file.name}: ${parsed.format.toUpperCase()}, ${parsed.velocities.length} frames of (v_forward, v_left, yaw_rate).`;
    }
    info.dataset.frames = String(task === 'caption-human' ? s.file.joints.length : s.file.velocities.length);
    selectSource(task, 'file');
  } catch (err) {
    info.textContent = '';
    delete info.dataset.frames;
    s.fileError = new ApiError(0, 'file', `Could not read ${file.name}: ${err.message}`);
    selectSource(task, 'file');
    showError(task, s.fileError);
  }
}

async function runCaption(task) {
  const s = state[task];
  const input = captionInput(task);
  const list = $('.captions', s.parts.result);
  list.replaceChildren();
  s.parts.seedRow.hidden = true;
  s.parts.downloads.hidden = true;
  s.response = null;
  if (!input && s.fileError && s.parts.form.elements.source.value === 'file') {
    showError(task, s.fileError);
    return;
  }
  if (!input) {
    showError(task, new ApiError(0, 'no_input', s.parts.form.elements.source.value === 'file'
      ? 'Choose a motion file first.'
      : 'No motion generated yet: generate one on another tab, or choose a file.'));
    return;
  }
  const body = task === 'caption-human' ? { joints: input.joints } : { velocities: input.velocities };
  const options = readOptions(task);
  if (Object.keys(options).length) body.options = options;
  setStatus(task, 'Captioning…');
  const response = await run(task, body, { stream: false });
  if (!response) return;
  showSeed(task, response.seed);
  response.samples.forEach((sample) => {
    list.append(
      el('li', { 'data-testid': 'caption' }, [
        el('span', { class: 'caption-text', text: sample.text || '(empty)' }),
        el('span', { class: 'muted small', text: ` — ${sample.finish_reason}` }),
      ]),
    );
  });
  list.dataset.count = String(response.samples.length);
  setStatus(task, `${statsText(response, s.started)} Input: ${response.input_tokens.length} motion tokens.`);
}

// ------------------------------------------------------------------ tabs and start-up

function showTask(task) {
  if (!TASKS[task]) task = 'robot';
  activeTask = task;
  for (const tab of $$('[role="tab"]')) {
    const selected = tab.dataset.task === task;
    tab.setAttribute('aria-selected', String(selected));
    tab.tabIndex = selected ? 0 : -1;
  }
  for (const panel of $$('[role="tabpanel"]')) panel.hidden = panel.dataset.task !== task;
  placeOptions(task);
  if (location.hash !== `#${task}`) history.replaceState(null, '', `#${task}`);
}

function applyLimits() {
  if (!models) return;
  const l = models.limits;
  $('#opt-n').max = String(l.max_samples);
  for (const area of $$('[data-limit="text"]')) area.maxLength = l.max_text_chars;
  const grid = models.goal_grid;
  if (grid) {
    state.goal.grid.setGeometry(grid.size_m, grid.cell_m);
    $('#goal-cell').max = String(grid.cells - 1);
    $('label[for="goal-cell"]').textContent = `Goal cell (0 – ${grid.cells - 1})`;
  }
  placeOptions(activeTask);
  const secs = (tokens) => ((tokens * models.frames_per_token) / models.fps).toFixed(1);
  $('#model-info').textContent =
    `Model ${models.name} · ${models.gpt.n_layer} layers × ${models.gpt.n_embd} · up to ${l.max_samples} samples, ` +
    `robot ≤ ${secs(l.max_robot_tokens)} s, human ≤ ${secs(l.max_human_tokens)} s`;
  $('#model-info').title = models.description;
}

async function loadModels() {
  const banner = $('#banner');
  try {
    models = await getJson('/v1/models');
    banner.hidden = true;
    applyLimits();
  } catch (err) {
    banner.hidden = false;
    banner.textContent = `Could not load the model information from /v1/models — ${err.message}`;
    $('#model-info').textContent = 'Model information unavailable.';
  }
}

function init() {
  for (const task of Object.keys(TASKS)) state[task] = { parts: panelParts(task), panels: [], selected: 0 };
  for (const task of ['human', 'answer', 'caption-human']) {
    state[task].viewer = new SkeletonViewer($('.viewer-slot', state[task].parts.result), task);
  }
  state.goal.grid = new GoalGridView($('#panel-goal canvas.goal-grid'), (cell) => {
    $('#goal-cell').value = String(cell);
    updateGoalCell();
  });

  const tabs = $$('[role="tab"]');
  tabs.forEach((tab, i) => {
    tab.addEventListener('click', () => showTask(tab.dataset.task));
    tab.addEventListener('keydown', (e) => {
      const move = { ArrowRight: 1, ArrowLeft: -1 }[e.key];
      if (e.key === 'Home' || e.key === 'End' || move) {
        e.preventDefault();
        const next = e.key === 'Home' ? 0 : e.key === 'End' ? tabs.length - 1 : (i + move + tabs.length) % tabs.length;
        tabs[next].focus();
        showTask(tabs[next].dataset.task);
      }
    });
  });

  for (const form of $$('form.task-form')) {
    const task = form.dataset.task;
    form.addEventListener('submit', (e) => {
      e.preventDefault();
      const kind = TASKS[task].kind;
      if (kind === 'robot') runRobot(task);
      else if (kind === 'human') runHuman(task);
      else runCaption(task);
    });
    for (const chip of $$('[data-fill]', form)) {
      chip.addEventListener('click', () => {
        form.elements.text.value = chip.dataset.fill;
        form.elements.text.focus();
      });
    }
    $('.cancel', form).addEventListener('click', () => state[task].abort && state[task].abort.abort());
    if (form.elements.file) {
      form.elements.file.addEventListener('change', () => loadCaptionFile(task, form.elements.file.files[0]));
      for (const radio of form.elements.source) radio.addEventListener('change', () => updatePreview(task));
    }
  }

  for (const task of Object.keys(TASKS)) {
    const p = state[task].parts;
    $('.reuse-seed', p.result).addEventListener('click', () => {
      $('#opt-seed').value = p.seed.textContent;
      $('#opt-seed').focus();
    });
    for (const button of $$('[data-download]', p.result)) {
      button.addEventListener('click', () => {
        const s = state[task];
        if (!s.response) return;
        const what = button.dataset.download;
        if (what === 'json') {
          download(JSON.stringify(s.response, null, 2), 'application/json', `motionglot-${task}-seed${s.response.seed}.json`);
        } else if (what === 'bvh') {
          downloadBvh(task);
        } else if (what === 'npy') {
          const sample = s.response.samples[s.selected] || s.response.samples[0];
          download(jointsToNpy(sample.joints), 'application/octet-stream', `motionglot-${task}-seed${s.response.seed}-sample${s.selected + 1}-joints.npy`);
        }
      });
    }
    const caption = $('[data-action="caption"]', p.result);
    if (caption) {
      caption.addEventListener('click', () => {
        if (TASKS[task].kind === 'human') {
          rememberHuman(task);
          selectSource('caption-human', 'last');
          showTask('caption-human');
        } else {
          const s = state[task];
          if (!s.response || !s.response.samples.length) return;
          last.robot = { velocities: s.response.samples[0].velocities, label: `${task} sample 1, seed ${s.response.seed}` };
          updateLastInfo();
          selectSource('caption-robot', 'last');
          showTask('caption-robot');
        }
      });
    }
  }
  // Robot results have per-sample caption buttons; the row button is for human results.
  for (const task of ['robot', 'goal']) $('[data-action="caption"]', state[task].parts.result).remove();

  $('#goal-cell').addEventListener('input', updateGoalCell);
  updateGoalCell();

  const keyInput = $('#api-key');
  keyInput.value = getApiKey();
  $('#key-state').textContent = keyInput.value ? 'key set' : '';
  $('#key-form').addEventListener('submit', (e) => {
    e.preventDefault();
    const key = keyInput.value.trim();
    setApiKey(key);
    $('#key-state').textContent = key ? 'key saved in this browser' : 'key cleared';
    clearTimeout(keyStateTimer);
    keyStateTimer = setTimeout(() => {
      $('#key-state').textContent = getApiKey() ? 'key set' : '';
    }, 4000);
    loadModels();
  });

  window.addEventListener('hashchange', () => showTask(location.hash.slice(1)));
  showTask(location.hash.slice(1) || 'robot');
  updateLastInfo();
  loadModels();
  document.body.dataset.ready = 'true';
}

function updateGoalCell() {
  const grid = state.goal.grid;
  const cell = numberValue($('#goal-cell'));
  const info = $('#goal-cell-info');
  if (cell === undefined || !Number.isInteger(cell) || cell < 0 || cell >= grid.geometry.cells) {
    info.textContent = `Not a cell: cells are 0 … ${grid.geometry.cells - 1}.`;
    grid.setTarget(null);
    return;
  }
  info.textContent = grid.geometry.describe(cell);
  grid.setTarget(cell);
}

init();
