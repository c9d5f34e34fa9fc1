// Robot motion views on 2-D canvases: the top-down path with heading arrows and start/end
// poses, the velocity plots, and the clickable 28 x 28 goal grid.
// Top-down convention: x (forward) points up the screen, y (left) points left, so the robot
// starts at the origin facing up and a left turn bends the path to the left.

export const PALETTE = ['#2563eb', '#dc2626', '#16a34a', '#9333ea', '#ea580c', '#0891b2', '#ca8a04', '#db2777'];
const SERIES = [
  { name: 'v_forward (m/s)', color: '#2563eb' },
  { name: 'v_left (m/s)', color: '#16a34a' },
  { name: 'yaw_rate (rad/s)', color: '#ea580c' },
];

function el(tag, attrs = {}, children = []) {
  const node = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (k === 'text') node.textContent = v;
    else if (v !== null && v !== undefined) node.setAttribute(k, v);
  }
  for (const child of children) node.append(child);
  return node;
}

/** Sizes a canvas's backing store to its CSS box; answers [ctx, width, height, dpr]. */
function prepare(canvas) {
  const dpr = window.devicePixelRatio || 1;
  const w = Math.max(1, Math.round(canvas.clientWidth * dpr));
  const h = Math.max(1, Math.round(canvas.clientHeight * dpr));
  if (canvas.width !== w) canvas.width = w;
  if (canvas.height !== h) canvas.height = h;
  const ctx = canvas.getContext('2d');
  ctx.setTransform(1, 0, 0, 1, 0, 0);
  ctx.fillStyle = '#ffffff';
  ctx.fillRect(0, 0, w, h);
  return [ctx, w, h, dpr];
}

/** A step of 1, 2 or 5 times a power of ten giving about `count` intervals over `span`. */
export function niceStep(span, count = 6) {
  const raw = Math.max(span, 1e-9) / count;
  const power = 10 ** Math.floor(Math.log10(raw));
  for (const m of [1, 2, 2.5, 5, 10]) if (m * power >= raw) return m * power;
  return 10 * power;
}

function fmt(v) {
  const r = Math.round(v * 1000) / 1000;
  return String(Object.is(r, -0) ? 0 : r);
}

/** A pose marker: a triangle at screen (sx, sy) pointing along world heading `h`. */
function poseMarker(ctx, sx, sy, h, size, fill, stroke) {
  const dx = -Math.sin(h);
  const dy = -Math.cos(h);
  ctx.beginPath();
  ctx.moveTo(sx + dx * size, sy + dy * size);
  ctx.lineTo(sx - dx * size * 0.6 - dy * size * 0.6, sy - dy * size * 0.6 + dx * size * 0.6);
  ctx.lineTo(sx - dx * size * 0.6 + dy * size * 0.6, sy - dy * size * 0.6 - dx * size * 0.6);
  ctx.closePath();
  if (fill) {
    ctx.fillStyle = fill;
    ctx.fill();
  }
  if (stroke) {
    ctx.strokeStyle = stroke;
    ctx.stroke();
  }
}

function arrow(ctx, sx, sy, h, length, color, width) {
  const dx = -Math.sin(h);
  const dy = -Math.cos(h);
  const ex = sx + dx * length;
  const ey = sy + dy * length;
  ctx.strokeStyle = color;
  ctx.fillStyle = color;
  ctx.lineWidth = width;
  ctx.beginPath();
  ctx.moveTo(sx, sy);
  ctx.lineTo(ex, ey);
  ctx.stroke();
  const head = length * 0.45;
  ctx.beginPath();
  ctx.moveTo(ex, ey);
  ctx.lineTo(ex - dx * head - dy * head * 0.5, ey - dy * head + dx * head * 0.5);
  ctx.lineTo(ex - dx * head + dy * head * 0.5, ey - dy * head - dx * head * 0.5);
  ctx.closePath();
  ctx.fill();
}

/**
 * Draws top-down paths. `paths`: [{path: [[x, y, heading]...], color}]; `extra`: world
 * rectangles {x0, x1, y0, y1, fill, stroke} to draw under the paths and fit in view.
 * Answers the number of path points drawn per path.
 */
export function drawPaths(canvas, paths, extra = []) {
  const [ctx, w, h, dpr] = prepare(canvas);
  let minX = 0;
  let maxX = 0;
  let minY = 0;
  let maxY = 0;
  for (const { path } of paths) {
    for (const [x, y] of path) {
      minX = Math.min(minX, x);
      maxX = Math.max(maxX, x);
      minY = Math.min(minY, y);
      maxY = Math.max(maxY, y);
    }
  }
  for (const r of extra) {
    minX = Math.min(minX, r.x0);
    maxX = Math.max(maxX, r.x1);
    minY = Math.min(minY, r.y0);
    maxY = Math.max(maxY, r.y1);
  }
  const pad = Math.max(0.4, 0.08 * Math.max(maxX - minX, maxY - minY));
  minX -= pad;
  maxX += pad;
  minY -= pad;
  maxY += pad;
  const margin = { left: 40 * dpr, right: 12 * dpr, top: 22 * dpr, bottom: 34 * dpr };
  const scale = Math.min((w - margin.left - margin.right) / (maxY - minY), (h - margin.top - margin.bottom) / (maxX - minX));
  const cx = margin.left + (w - margin.left - margin.right) / 2;
  const cy = margin.top + (h - margin.top - margin.bottom) / 2;
  const midX = (minX + maxX) / 2;
  const midY = (minY + maxY) / 2;
  const sx = (y) => cx - (y - midY) * scale;
  const sy = (x) => cy - (x - midX) * scale;
  const left = margin.left;
  const right = w - margin.right;
  const top = margin.top;
  const bottom = h - margin.bottom;

  // Grid in metres with labels: x on the left edge, y along the bottom.
  const step = niceStep(Math.max((right - left) / scale, (bottom - top) / scale), 7);
  ctx.font = `${10 * dpr}px system-ui, sans-serif`;
  ctx.lineWidth = 1 * dpr;
  ctx.fillStyle = '#64748b';
  ctx.textAlign = 'right';
  ctx.textBaseline = 'middle';
  for (let x = Math.ceil((midX - (bottom - cy) / scale) / step) * step; sy(x) >= top - 0.5; x += step) {
    const y = sy(x);
    if (y > bottom + 0.5) continue;
    ctx.strokeStyle = Math.abs(x) < 1e-9 ? '#94a3b8' : '#e2e8f0';
    ctx.beginPath();
    ctx.moveTo(left, y);
    ctx.lineTo(right, y);
    ctx.stroke();
    ctx.fillText(fmt(x), left - 4 * dpr, y);
  }
  ctx.textAlign = 'center';
  ctx.textBaseline = 'top';
  for (let y = Math.ceil((midY - (right - cx) / scale) / step) * step; sx(y) >= left - 0.5; y += step) {
    const x = sx(y);
    if (x > right + 0.5) continue;
    ctx.strokeStyle = Math.abs(y) < 1e-9 ? '#94a3b8' : '#e2e8f0';
    ctx.beginPath();
    ctx.moveTo(x, top);
    ctx.lineTo(x, bottom);
    ctx.stroke();
    ctx.fillText(fmt(y), x, bottom + 3 * dpr);
  }
  ctx.strokeStyle = '#cbd5e1';
  ctx.strokeRect(left, top, right - left, bottom - top);
  ctx.fillStyle = '#334155';
  ctx.font = `${11 * dpr}px system-ui, sans-serif`;
  ctx.textAlign = 'left';
  ctx.textBaseline = 'bottom';
  ctx.fillText('↑ x forward (m)', 4 * dpr, top - 5 * dpr);
  ctx.textAlign = 'right';
  ctx.textBaseline = 'bottom';
  ctx.fillText('← y left (m)', right, h - 2 * dpr);

  for (const r of extra) {
    const x0 = sx(r.y1);
    const y0 = sy(r.x1);
    const rw = sx(r.y0) - x0;
    const rh = sy(r.x0) - y0;
    if (r.fill) {
      ctx.fillStyle = r.fill;
      ctx.fillRect(x0, y0, rw, rh);
    }
    if (r.stroke) {
      ctx.strokeStyle = r.stroke;
      ctx.lineWidth = 2 * dpr;
      ctx.strokeRect(x0, y0, rw, rh);
    }
  }

  const drawn = [];
  for (const { path, color } of paths) {
    ctx.strokeStyle = color;
    ctx.lineWidth = 2.5 * dpr;
    ctx.lineJoin = 'round';
    ctx.beginPath();
    ctx.moveTo(sx(0), sy(0));
    for (const [x, y] of path) ctx.lineTo(sx(y), sy(x));
    ctx.stroke();
    // Heading arrows every 0.5 s (10 frames), skipped where the robot has barely moved
    // since the last one (turning on the spot would stack them into a blot).
    let lastArrow = [sx(0), sy(0)];
    for (let t = 9; t < path.length - 5; t += 10) {
      const [x, y, heading] = path[t];
      const at = [sx(y), sy(x)];
      if (Math.hypot(at[0] - lastArrow[0], at[1] - lastArrow[1]) < 18 * dpr) continue;
      arrow(ctx, at[0], at[1], heading, 15 * dpr, '#0f172a', 1.5 * dpr);
      lastArrow = at;
    }
    drawn.push(path.length);
  }
  // Start pose (hollow green) and end poses (filled in the sample's colour, dark outline).
  ctx.lineWidth = 2 * dpr;
  poseMarker(ctx, sx(0), sy(0), 0, 11 * dpr, '#dcfce7', '#15803d');
  for (const { path, color } of paths) {
    if (!path.length) continue;
    const [x, y, heading] = path[path.length - 1];
    poseMarker(ctx, sx(y), sy(x), heading, 11 * dpr, color, '#0f172a');
  }
  return drawn;
}

/** Plots v_forward, v_left and yaw_rate over time; answers the frames plotted. */
export function drawPlot(canvas, velocities, fps = 20) {
  const [ctx, w, h, dpr] = prepare(canvas);
  const n = velocities.length;
  let lo = 0;
  let hi = 0;
  for (const v of velocities) {
    for (const c of v) {
      lo = Math.min(lo, c);
      hi = Math.max(hi, c);
    }
  }
  if (hi - lo < 0.5) {
    hi += 0.25;
    lo -= 0.25;
  }
  const span = hi - lo;
  hi += span * 0.08;
  lo -= span * 0.08;
  const duration = Math.max(1, n / fps);
  const m = { left: 40 * dpr, right: 10 * dpr, top: 24 * dpr, bottom: 30 * dpr };
  const px = (t) => m.left + (t / duration) * (w - m.left - m.right);
  const py = (v) => m.top + ((hi - v) / (hi - lo)) * (h - m.top - m.bottom);

  ctx.font = `${10 * dpr}px system-ui, sans-serif`;
  ctx.lineWidth = 1 * dpr;
  ctx.fillStyle = '#64748b';
  const ystep = niceStep(hi - lo, 5);
  ctx.textAlign = 'right';
  ctx.textBaseline = 'middle';
  for (let v = Math.ceil(lo / ystep) * ystep; v <= hi; v += ystep) {
    ctx.strokeStyle = Math.abs(v) < 1e-9 ? '#94a3b8' : '#e2e8f0';
    ctx.beginPath();
    ctx.moveTo(m.left, py(v));
    ctx.lineTo(w - m.right, py(v));
    ctx.stroke();
    ctx.fillText(fmt(v), m.left - 4 * dpr, py(v));
  }
  const tstep = niceStep(duration, 6);
  ctx.textAlign = 'center';
  ctx.textBaseline = 'top';
  for (let t = 0; t <= duration + 1e-9; t += tstep) {
    ctx.strokeStyle = '#f1f5f9';
    ctx.beginPath();
    ctx.moveTo(px(t), m.top);
    ctx.lineTo(px(t), h - m.bottom);
    ctx.stroke();
    ctx.fillText(fmt(t), px(t), h - m.bottom + 3 * dpr);
  }
  ctx.fillStyle = '#334155';
  ctx.textAlign = 'right';
  ctx.textBaseline = 'bottom';
  ctx.fillText('time (s)', w - m.right, h - 1 * dpr);
  ctx.strokeStyle = '#cbd5e1';
  ctx.strokeRect(m.left, m.top, w - m.left - m.right, h - m.top - m.bottom);

  SERIES.forEach((series, k) => {
    ctx.strokeStyle = series.color;
    ctx.lineWidth = 1.8 * dpr;
    ctx.beginPath();
    velocities.forEach((v, t) => {
      const x = px((t + 0.5) / fps);
      if (t === 0) ctx.moveTo(x, py(v[k]));
      else ctx.lineTo(x, py(v[k]));
    });
    ctx.stroke();
  });
  // Legend along the top.
  let lx = m.left;
  ctx.font = `${11 * dpr}px system-ui, sans-serif`;
  ctx.textAlign = 'left';
  ctx.textBaseline = 'middle';
  for (const series of SERIES) {
    ctx.fillStyle = series.color;
    ctx.fillRect(lx, 9 * dpr, 14 * dpr, 3 * dpr);
    ctx.fillStyle = '#334155';
    ctx.fillText(series.name, lx + 18 * dpr, 11 * dpr);
    lx += ctx.measureText(series.name).width + 32 * dpr;
  }
  return n;
}

/** Geometry of the goal grid (GET /v1/models goal_grid; defaults: 14 m, 0.5 m cells). */
export class GridGeometry {
  constructor(sizeM = 14, cellM = 0.5) {
    this.size = sizeM;
    this.cell = cellM;
    this.side = Math.round(sizeM / cellM);
    this.half = sizeM / 2;
  }
  get cells() {
    return this.side * this.side;
  }
  rowCol(cell) {
    return { row: Math.floor(cell / this.side), col: cell % this.side };
  }
  /** World rectangle of a cell: col along x from -half, row along y from -half. */
  rect(cell) {
    const { row, col } = this.rowCol(cell);
    const x0 = -this.half + col * this.cell;
    const y0 = -this.half + row * this.cell;
    return { x0, x1: x0 + this.cell, y0, y1: y0 + this.cell };
  }
  cellAt(x, y) {
    const col = Math.floor((x + this.half) / this.cell);
    const row = Math.floor((y + this.half) / this.cell);
    if (col < 0 || row < 0 || col >= this.side || row >= this.side) return null;
    return row * this.side + col;
  }
  describe(cell) {
    const { row, col } = this.rowCol(cell);
    const r = this.rect(cell);
    return `cell ${cell} = row ${row} × ${this.side} + col ${col}: x ${fmt(r.x0)} … ${fmt(r.x1)} m (forward), y ${fmt(r.y0)} … ${fmt(r.y1)} m (left)`;
  }
}

/** The clickable goal grid with the target cell and, after a result, paths and end cells. */
export class GoalGridView {
  constructor(canvas, onPick) {
    this.canvas = canvas;
    this.geometry = new GridGeometry();
    this.target = null;
    this.hover = null;
    this.result = null;
    this.onPick = onPick;
    canvas.addEventListener('click', (e) => {
      const cell = this.cellFromEvent(e);
      if (cell !== null) this.onPick(cell);
    });
    canvas.addEventListener('mousemove', (e) => {
      const cell = this.cellFromEvent(e);
      if (cell !== this.hover) {
        this.hover = cell;
        canvas.title = cell === null ? '' : this.geometry.describe(cell);
        this.draw();
      }
    });
    canvas.addEventListener('mouseleave', () => {
      this.hover = null;
      this.draw();
    });
    canvas.addEventListener('keydown', (e) => {
      if (this.target === null) return;
      const { row, col } = this.geometry.rowCol(this.target);
      const side = this.geometry.side;
      const moves = { ArrowUp: [0, 1], ArrowDown: [0, -1], ArrowLeft: [1, 0], ArrowRight: [-1, 0] };
      const move = moves[e.key];
      if (!move) return;
      e.preventDefault();
      const r = Math.max(0, Math.min(side - 1, row + move[0]));
      const c = Math.max(0, Math.min(side - 1, col + move[1]));
      this.onPick(r * side + c);
    });
    new ResizeObserver(() => this.draw()).observe(canvas);
  }

  layout() {
    const dpr = window.devicePixelRatio || 1;
    const w = this.canvas.width;
    const h = this.canvas.height;
    const margin = 30 * dpr;
    const size = Math.min(w, h) - 2 * margin;
    const scale = size / this.geometry.size;
    return { dpr, margin, size, scale, cx: w / 2, cy: h / 2 };
  }

  cellFromEvent(e) {
    const r = this.canvas.getBoundingClientRect();
    const dpr = window.devicePixelRatio || 1;
    const { scale, cx, cy } = this.layout();
    const px = (e.clientX - r.left) * dpr;
    const py = (e.clientY - r.top) * dpr;
    return this.geometry.cellAt((cy - py) / scale, (cx - px) / scale);
  }

  setGeometry(sizeM, cellM) {
    this.geometry = new GridGeometry(sizeM, cellM);
    this.draw();
  }

  setTarget(cell) {
    this.target = cell;
    this.canvas.dataset.targetCell = String(cell);
    this.draw();
  }

  /** samples: [{path, goal: {cell, end_cell, reached}}] or null. */
  setResult(samples) {
    this.result = samples;
    this.draw();
  }

  draw() {
    const [ctx] = prepare(this.canvas);
    const { dpr, scale, cx, cy } = this.layout();
    const g = this.geometry;
    const sx = (y) => cx - y * scale;
    const sy = (x) => cy - x * scale;
    const fillCell = (cell, fill, stroke, width = 2) => {
      const r = g.rect(cell);
      const x = sx(r.y1);
      const y = sy(r.x1);
      if (fill) {
        ctx.fillStyle = fill;
        ctx.fillRect(x, y, g.cell * scale, g.cell * scale);
      }
      if (stroke) {
        ctx.strokeStyle = stroke;
        ctx.lineWidth = width * dpr;
        ctx.strokeRect(x, y, g.cell * scale, g.cell * scale);
      }
    };
    ctx.fillStyle = '#f8fafc';
    ctx.fillRect(sx(g.half), sy(g.half), g.size * scale, g.size * scale);
    if (this.hover !== null) fillCell(this.hover, '#e0e7ff');
    ctx.lineWidth = 1 * dpr;
    for (let k = 0; k <= g.side; k++) {
      const v = -g.half + k * g.cell;
      ctx.strokeStyle = Math.abs(v) < 1e-9 ? '#94a3b8' : k % 2 === 0 ? '#d4dae3' : '#e8ecf1';
      ctx.beginPath();
      ctx.moveTo(sx(-g.half), sy(v));
      ctx.lineTo(sx(g.half), sy(v));
      ctx.moveTo(sx(v), sy(-g.half));
      ctx.lineTo(sx(v), sy(g.half));
      ctx.stroke();
    }
    ctx.font = `${10 * dpr}px system-ui, sans-serif`;
    ctx.fillStyle = '#64748b';
    ctx.textAlign = 'right';
    ctx.textBaseline = 'middle';
    for (let v = -g.half; v <= g.half + 1e-9; v += 2) {
      ctx.fillText(fmt(v), sx(g.half) - 4 * dpr, sy(v));
    }
    ctx.textAlign = 'center';
    ctx.textBaseline = 'top';
    for (let v = -g.half; v <= g.half + 1e-9; v += 2) {
      ctx.fillText(fmt(v), sx(v), sy(-g.half) + 4 * dpr);
    }
    ctx.fillStyle = '#334155';
    ctx.font = `${11 * dpr}px system-ui, sans-serif`;
    ctx.textAlign = 'left';
    ctx.textBaseline = 'bottom';
    ctx.fillText('↑ x forward (m) · col', sx(g.half), sy(g.half) - 4 * dpr);
    ctx.textAlign = 'right';
    ctx.textBaseline = 'top';
    ctx.fillText('← y left (m) · row', sx(-g.half), sy(-g.half) + 16 * dpr);

    if (this.target !== null) fillCell(this.target, 'rgba(245, 158, 11, 0.55)', '#b45309', 2.5);
    const samples = this.result || [];
    samples.forEach((s, i) => {
      const color = PALETTE[i % PALETTE.length];
      if (s.goal && s.goal.end_cell !== null && s.goal.end_cell !== undefined) {
        fillCell(s.goal.end_cell, null, color, 3);
      }
      ctx.strokeStyle = color;
      ctx.lineWidth = 2.5 * dpr;
      ctx.beginPath();
      ctx.moveTo(sx(0), sy(0));
      for (const [x, y] of s.path) ctx.lineTo(sx(y), sy(x));
      ctx.stroke();
      if (s.path.length) {
        const [x, y, heading] = s.path[s.path.length - 1];
        ctx.lineWidth = 1.5 * dpr;
        poseMarker(ctx, sx(y), sy(x), heading, 9 * dpr, color, '#0f172a');
      }
    });
    ctx.lineWidth = 2 * dpr;
    poseMarker(ctx, sx(0), sy(0), 0, 10 * dpr, '#dcfce7', '#15803d');
    this.canvas.dataset.pathsDrawn = String(samples.length);
  }
}

/** One robot sample: header, path, velocity plot, facts and a .npy download. */
export class RobotSamplePanel {
  constructor(index, { onNpy, onCaption, geometry } = {}) {
    this.index = index;
    this.geometry = geometry;
    this.sample = { velocities: [], path: [] };
    this.color = PALETTE[index % PALETTE.length];
    this.title = el('h3', { text: `Sample ${index + 1}` });
    this.badges = el('span', { class: 'badges' });
    this.pathCanvas = el('canvas', {
      class: 'path',
      role: 'img',
      'aria-label': `Top-down path of sample ${index + 1}: x forward up the screen, y left to the left`,
      'data-testid': 'robot-path-canvas',
    });
    this.plotCanvas = el('canvas', {
      class: 'plot',
      role: 'img',
      'aria-label': `v_forward, v_left and yaw_rate of sample ${index + 1} over time`,
      'data-testid': 'robot-plot-canvas',
    });
    this.facts = el('p', { class: 'facts small muted' });
    this.npy = el('button', { type: 'button', class: 'secondary small-button', text: 'Download .npy (velocities)' });
    this.npy.addEventListener('click', () => onNpy && onNpy(this.index));
    this.caption = el('button', { type: 'button', class: 'secondary small-button', text: 'Caption this sample' });
    this.caption.addEventListener('click', () => onCaption && onCaption(this.index));
    this.caption.hidden = !onCaption;
    this.hasCaption = Boolean(onCaption);
    this.hasNpy = Boolean(onNpy);
    this.root = el(
      'article',
      {
        class: 'sample',
        'data-testid': 'robot-sample',
        'data-index': String(index),
        'data-path-points': '0',
        'data-velocity-frames': '0',
      },
      [
        el('header', {}, [el('span', { class: 'swatch', style: `background:${this.color}` }), this.title, this.badges]),
        this.pathCanvas,
        this.plotCanvas,
        this.facts,
        el('div', { class: 'sample-actions' }, [this.npy, this.caption]),
      ],
    );
    this.scheduled = false;
    new ResizeObserver(() => this.schedule()).observe(this.root);
  }

  set(sample, final) {
    this.sample = sample;
    this.final = final;
    this.schedule();
  }

  schedule() {
    if (this.scheduled) return;
    this.scheduled = true;
    requestAnimationFrame(() => {
      this.scheduled = false;
      this.render();
    });
  }

  render() {
    const s = this.sample;
    const path = s.path || [];
    const velocities = s.velocities || [];
    const extra = [];
    if (s.goal && this.geometry) {
      extra.push({ ...this.geometry.rect(s.goal.cell), fill: 'rgba(245, 158, 11, 0.45)', stroke: '#b45309' });
      if (s.goal.end_cell !== null && s.goal.end_cell !== undefined) {
        extra.push({ ...this.geometry.rect(s.goal.end_cell), stroke: this.color });
      }
    }
    const [points] = drawPaths(this.pathCanvas, [{ path, color: this.color }], extra);
    const frames = drawPlot(this.plotCanvas, velocities, s.fps || 20);
    this.root.dataset.pathPoints = String(points);
    this.root.dataset.velocityFrames = String(frames);
    this.root.dataset.gait = s.gait || '';
    this.root.dataset.final = String(Boolean(this.final));
    this.badges.replaceChildren();
    if (s.gait) this.badges.append(el('span', { class: 'badge', 'data-testid': 'robot-gait-badge', text: `gait: ${s.gait}` }));
    if (s.goal) {
      this.root.dataset.endCell = s.goal.end_cell === null || s.goal.end_cell === undefined ? '' : String(s.goal.end_cell);
      this.root.dataset.reached = String(s.goal.reached);
      this.badges.append(
        el('span', {
          class: `badge ${s.goal.reached ? 'ok' : 'bad'}`,
          text: s.goal.reached ? `reached cell ${s.goal.cell}` : `missed: ended in ${s.goal.end_cell ?? 'no cell (off the grid)'}`,
        }),
      );
    }
    if (!this.final) this.badges.append(el('span', { class: 'badge live', text: 'streaming' }));
    const end = s.end_pose || (path.length ? { x: path[path.length - 1][0], y: path[path.length - 1][1], heading: path[path.length - 1][2] } : null);
    const parts = [`${velocities.length} frames`, `${(velocities.length / (s.fps || 20)).toFixed(2)} s`];
    if (s.tokens) parts.push(`${s.tokens.length} tokens`);
    if (s.finish_reason) parts.push(`finish: ${s.finish_reason}`);
    if (end) parts.push(`end pose x ${end.x.toFixed(2)} m, y ${end.y.toFixed(2)} m, heading ${((end.heading * 180) / Math.PI).toFixed(0)}°`);
    this.facts.textContent = parts.join(' · ');
    this.npy.hidden = !this.hasNpy || !this.final || !velocities.length;
    this.caption.hidden = !this.hasCaption || !this.final || !velocities.length;
  }
}
