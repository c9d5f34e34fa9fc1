// A 3-D viewer of 22-joint skeleton motions on a 2-D canvas: a perspective camera orbiting a
// target, a ground grid, the pelvis trajectory on the ground, and playback controls.

import { KINEMATIC_CHAINS, FPS } from './formats.js';

const LEFT = new Set([1, 4, 7, 10, 13, 16, 18, 20]);
const RIGHT = new Set([2, 5, 8, 11, 14, 17, 19, 21]);
const COLORS = { left: '#2563eb', right: '#dc2626', center: '#334155' };
const BONES = [];
for (const chain of KINEMATIC_CHAINS) {
  for (let i = 1; i < chain.length; i++) BONES.push([chain[i - 1], chain[i]]);
}
const NEAR = 0.05;
const FOV = (45 * Math.PI) / 180;

function sub(a, b) {
  return [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
}
function dot(a, b) {
  return a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
}
function cross(a, b) {
  return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
}
function normalize(a) {
  const n = Math.hypot(a[0], a[1], a[2]) || 1;
  return [a[0] / n, a[1] / n, a[2] / n];
}

function el(tag, attrs = {}, children = []) {
  const node = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (k === 'text') node.textContent = v;
    else if (v !== null && v !== undefined) node.setAttribute(k, v);
  }
  for (const child of children) node.append(child);
  return node;
}

/** A viewer with its own controls, appended to `container`; `testid` prefixes data-testids. */
export class SkeletonViewer {
  constructor(container, testid) {
    this.joints = [];
    this.fps = FPS;
    this.frame = 0;
    this.time = 0;
    this.playing = false;
    this.speed = 1;
    this.live = false;
    this.yaw = (35 * Math.PI) / 180;
    this.pitch = (18 * Math.PI) / 180;
    this.zoom = 1;
    this.bounds = null;
    this.last = 0;
    this.pending = false;

    this.canvas = el('canvas', {
      class: 'skeleton',
      tabindex: '0',
      role: 'img',
      'aria-label': 'Skeleton animation: drag to orbit, mouse wheel to zoom, arrow keys to turn, double-click to reset the view',
      'data-testid': `${testid}-canvas`,
      'data-frames': '0',
      'data-frame': '0',
      'data-bones-drawn': '0',
    });
    this.play = el('button', { type: 'button', class: 'secondary play', 'data-testid': `${testid}-play`, text: 'Play' });
    this.slider = el('input', {
      type: 'range',
      min: '0',
      max: '0',
      value: '0',
      step: '1',
      'aria-label': 'Frame',
      'data-testid': `${testid}-scrub`,
    });
    this.speedSelect = el('select', { 'aria-label': 'Playback speed', 'data-testid': `${testid}-speed` });
    for (const s of [0.25, 0.5, 1, 2]) {
      const option = el('option', { value: String(s), text: `${s}×` });
      if (s === 1) option.selected = true;
      this.speedSelect.append(option);
    }
    this.followBox = el('input', { type: 'checkbox', 'data-testid': `${testid}-follow` });
    this.followBox.addEventListener('change', () => this.requestDraw());
    const follow = el('label', { class: 'inline follow small' }, [this.followBox, document.createTextNode(' follow')]);
    this.readout = el('span', { class: 'readout small muted', 'data-testid': `${testid}-readout`, text: 'no motion' });
    this.root = el('div', { class: 'viewer' }, [
      this.canvas,
      el('div', { class: 'controls' }, [this.play, this.slider, this.speedSelect, follow, this.readout]),
    ]);
    container.append(this.root);

    this.play.addEventListener('click', () => this.setPlaying(!this.playing));
    this.slider.addEventListener('input', () => {
      this.setPlaying(false);
      this.live = false;
      this.seek(Number(this.slider.value));
    });
    this.speedSelect.addEventListener('change', () => {
      this.speed = Number(this.speedSelect.value);
    });
    this.bindOrbit();
    new ResizeObserver(() => this.resize()).observe(this.canvas);
    this.resize();
  }

  bindOrbit() {
    const c = this.canvas;
    let drag = null;
    c.addEventListener('pointerdown', (e) => {
      drag = { x: e.clientX, y: e.clientY, yaw: this.yaw, pitch: this.pitch };
      c.setPointerCapture(e.pointerId);
    });
    c.addEventListener('pointermove', (e) => {
      if (!drag) return;
      this.yaw = drag.yaw - (e.clientX - drag.x) * 0.01;
      this.pitch = Math.max(-0.15, Math.min(1.5, drag.pitch + (e.clientY - drag.y) * 0.01));
      this.requestDraw();
    });
    const end = () => {
      drag = null;
    };
    c.addEventListener('pointerup', end);
    c.addEventListener('pointercancel', end);
    c.addEventListener(
      'wheel',
      (e) => {
        e.preventDefault();
        this.zoom = Math.max(0.3, Math.min(4, this.zoom * Math.exp(e.deltaY * 0.001)));
        this.requestDraw();
      },
      { passive: false },
    );
    c.addEventListener('dblclick', () => {
      this.yaw = (35 * Math.PI) / 180;
      this.pitch = (18 * Math.PI) / 180;
      this.zoom = 1;
      this.requestDraw();
    });
    c.addEventListener('keydown', (e) => {
      const step = 0.1;
      if (e.key === 'ArrowLeft') this.yaw += step;
      else if (e.key === 'ArrowRight') this.yaw -= step;
      else if (e.key === 'ArrowUp') this.pitch = Math.min(1.5, this.pitch + step);
      else if (e.key === 'ArrowDown') this.pitch = Math.max(-0.15, this.pitch - step);
      else if (e.key === '+' || e.key === '=') this.zoom = Math.max(0.3, this.zoom / 1.1);
      else if (e.key === '-') this.zoom = Math.min(4, this.zoom * 1.1);
      else if (e.key === ' ') this.setPlaying(!this.playing);
      else return;
      e.preventDefault();
      this.requestDraw();
    });
  }

  resize() {
    const dpr = window.devicePixelRatio || 1;
    const w = Math.max(1, Math.round(this.canvas.clientWidth * dpr));
    const h = Math.max(1, Math.round(this.canvas.clientHeight * dpr));
    if (this.canvas.width !== w || this.canvas.height !== h) {
      this.canvas.width = w;
      this.canvas.height = h;
    }
    this.draw();
  }

  /** Shows a whole motion (replacing what was there), paused at `frame`. */
  setMotion(joints, fps = FPS, { autoplay = true } = {}) {
    this.joints = joints || [];
    this.fps = fps || FPS;
    this.live = false;
    this.bounds = null;
    this.updateSlider();
    this.seek(0);
    this.setPlaying(autoplay && this.joints.length > 1);
  }

  /** Streaming: frames `start ..` arrived; the view follows the newest frame. */
  putFrames(start, frames) {
    for (let i = 0; i < frames.length; i++) this.joints[start + i] = frames[i];
    this.bounds = null;
    this.live = true;
    this.setPlaying(false);
    this.updateSlider();
    this.seek(this.joints.length - 1);
  }

  clear() {
    this.setMotion([], FPS, { autoplay: false });
  }

  updateSlider() {
    this.slider.max = String(Math.max(0, this.joints.length - 1));
    this.canvas.dataset.frames = String(this.joints.length);
  }

  seek(frame) {
    const last = Math.max(0, this.joints.length - 1);
    this.frame = Math.max(0, Math.min(last, Math.round(frame)));
    this.time = this.frame / this.fps;
    this.slider.value = String(this.frame);
    this.requestDraw();
  }

  setPlaying(playing) {
    this.playing = playing && this.joints.length > 1;
    this.play.textContent = this.playing ? 'Pause' : 'Play';
    this.play.setAttribute('aria-pressed', String(this.playing));
    if (this.playing && !this.looping) {
      if (this.frame >= this.joints.length - 1) this.seek(0);
      this.last = performance.now();
      this.looping = true;
      requestAnimationFrame((t) => this.tick(t));
    }
  }

  tick(now) {
    if (!this.playing) {
      this.looping = false;
      return;
    }
    const dt = Math.min(0.25, (now - this.last) / 1000);
    this.last = now;
    const duration = this.joints.length / this.fps;
    this.time = (this.time + dt * this.speed) % duration;
    const frame = Math.min(this.joints.length - 1, Math.floor(this.time * this.fps));
    if (frame !== this.frame) {
      this.frame = frame;
      this.slider.value = String(frame);
      this.draw();
    }
    requestAnimationFrame((t) => this.tick(t));
  }

  requestDraw() {
    if (this.pending) return;
    this.pending = true;
    requestAnimationFrame(() => {
      this.pending = false;
      this.draw();
    });
  }

  computeBounds() {
    let minX = Infinity;
    let maxX = -Infinity;
    let minZ = Infinity;
    let maxZ = -Infinity;
    let floor = Infinity;
    let top = -Infinity;
    for (const pose of this.joints) {
      if (!pose) continue;
      for (const [x, y, z] of pose) {
        minX = Math.min(minX, x);
        maxX = Math.max(maxX, x);
        minZ = Math.min(minZ, z);
        maxZ = Math.max(maxZ, z);
        floor = Math.min(floor, y);
        top = Math.max(top, y);
      }
    }
    if (!Number.isFinite(minX)) return { cx: 0, cz: 0, extent: 1, floor: 0, top: 1.8 };
    return {
      cx: (minX + maxX) / 2,
      cz: (minZ + maxZ) / 2,
      extent: Math.max(maxX - minX, maxZ - minZ, top - floor, 1),
      floor,
      top,
    };
  }

  camera(w, h) {
    const b = this.bounds;
    const pose = this.joints[this.frame];
    // Following keeps the pelvis in the middle at a distance that frames one body.
    const follow = this.followBox.checked && pose;
    const target = follow
      ? [pose[0][0], b.floor + (b.top - b.floor) * 0.45, pose[0][2]]
      : [b.cx, b.floor + (b.top - b.floor) * 0.45, b.cz];
    const extent = follow ? Math.max(1, b.top - b.floor) : b.extent;
    const distance = (1.05 * extent + 1.3) * this.zoom;
    const eye = [
      target[0] + distance * Math.cos(this.pitch) * Math.sin(this.yaw),
      target[1] + distance * Math.sin(this.pitch),
      target[2] + distance * Math.cos(this.pitch) * Math.cos(this.yaw),
    ];
    const forward = normalize(sub(target, eye));
    const right = normalize(cross(forward, [0, 1, 0]));
    const up = cross(right, forward);
    const focal = h / 2 / Math.tan(FOV / 2);
    return { eye, forward, right, up, focal, w, h };
  }

  /** Camera-space coordinates of a world point. */
  view(cam, p) {
    const v = sub(p, cam.eye);
    return [dot(v, cam.right), dot(v, cam.up), dot(v, cam.forward)];
  }

  project(cam, v) {
    return [cam.w / 2 + (cam.focal * v[0]) / v[2], cam.h / 2 - (cam.focal * v[1]) / v[2]];
  }

  /** A world segment clipped to the near plane, in screen space; null when behind. */
  segment(cam, a, b) {
    let va = this.view(cam, a);
    let vb = this.view(cam, b);
    if (va[2] < NEAR && vb[2] < NEAR) return null;
    if (va[2] < NEAR || vb[2] < NEAR) {
      const t = (NEAR - va[2]) / (vb[2] - va[2]);
      const clip = [va[0] + t * (vb[0] - va[0]), va[1] + t * (vb[1] - va[1]), NEAR];
      if (va[2] < NEAR) va = clip;
      else vb = clip;
    }
    return { a: this.project(cam, va), b: this.project(cam, vb), depth: (va[2] + vb[2]) / 2 };
  }

  draw() {
    const ctx = this.canvas.getContext('2d');
    const w = this.canvas.width;
    const h = this.canvas.height;
    const dpr = window.devicePixelRatio || 1;
    const sky = ctx.createLinearGradient(0, 0, 0, h);
    sky.addColorStop(0, '#f8fafc');
    sky.addColorStop(1, '#e2e8f0');
    ctx.fillStyle = sky;
    ctx.fillRect(0, 0, w, h);
    if (!this.bounds) this.bounds = this.computeBounds();
    const b = this.bounds;
    const cam = this.camera(w, h);

    // Ground grid, 0.5 m cells around the motion.
    const half = Math.ceil((b.extent / 2 + 1.5) * 2) / 2;
    const x0 = Math.round(b.cx * 2) / 2;
    const z0 = Math.round(b.cz * 2) / 2;
    // (The grid stays put when following, so the ground visibly moves under the body.)
    ctx.lineWidth = 1 * dpr;
    const whole = (v) => Math.abs(v - Math.round(v)) < 1e-6;
    for (let k = -half; k <= half + 1e-9; k += 0.5) {
      for (const [a, c, major] of [
        [[x0 + k, b.floor, z0 - half], [x0 + k, b.floor, z0 + half], whole(x0 + k)],
        [[x0 - half, b.floor, z0 + k], [x0 + half, b.floor, z0 + k], whole(z0 + k)],
      ]) {
        ctx.strokeStyle = major ? '#b4bfcd' : '#d8dee6';
        const s = this.segment(cam, a, c);
        if (!s) continue;
        ctx.beginPath();
        ctx.moveTo(s.a[0], s.a[1]);
        ctx.lineTo(s.b[0], s.b[1]);
        ctx.stroke();
      }
    }
    // World axes at the origin: X (the body's initial left) and Z (its initial facing).
    for (const [end, color] of [
      [[0.5, b.floor, 0], '#ef4444'],
      [[0, b.floor, 0.5], '#3b82f6'],
    ]) {
      const s = this.segment(cam, [0, b.floor, 0], end);
      if (!s) continue;
      ctx.strokeStyle = color;
      ctx.lineWidth = 2 * dpr;
      ctx.beginPath();
      ctx.moveTo(s.a[0], s.a[1]);
      ctx.lineTo(s.b[0], s.b[1]);
      ctx.stroke();
    }

    const frames = this.joints.filter(Boolean);
    // Root trajectory on the ground: all of it faint, the part played so far stronger.
    let trajectoryPoints = 0;
    if (frames.length > 1) {
      for (const [upto, color, width] of [
        [this.joints.length - 1, '#94a3b8', 2],
        [this.frame, '#0f766e', 3],
      ]) {
        ctx.strokeStyle = color;
        ctx.lineWidth = width * dpr;
        ctx.beginPath();
        let started = false;
        for (let t = 1; t <= upto; t++) {
          const p = this.joints[t - 1];
          const q = this.joints[t];
          if (!p || !q) continue;
          const s = this.segment(cam, [p[0][0], b.floor, p[0][2]], [q[0][0], b.floor, q[0][2]]);
          if (!s) {
            started = false;
            continue;
          }
          if (!started) ctx.moveTo(s.a[0], s.a[1]);
          ctx.lineTo(s.b[0], s.b[1]);
          started = true;
          if (color === '#94a3b8') trajectoryPoints++;
        }
        ctx.stroke();
      }
    }
    this.canvas.dataset.trajectorySegments = String(trajectoryPoints);

    const pose = this.joints[this.frame];
    let bonesDrawn = 0;
    if (pose) {
      // Shadow of the pelvis on the ground.
      const shadow = this.view(cam, [pose[0][0], b.floor, pose[0][2]]);
      if (shadow[2] > NEAR) {
        const [sx, sy] = this.project(cam, shadow);
        ctx.fillStyle = 'rgba(15, 23, 42, 0.18)';
        ctx.beginPath();
        ctx.ellipse(sx, sy, (cam.focal * 0.25) / shadow[2], (cam.focal * 0.08) / shadow[2], 0, 0, Math.PI * 2);
        ctx.fill();
      }
      const segments = [];
      for (const [p, c] of BONES) {
        const s = this.segment(cam, pose[p], pose[c]);
        if (!s) continue;
        s.color = LEFT.has(c) ? COLORS.left : RIGHT.has(c) ? COLORS.right : COLORS.center;
        segments.push(s);
      }
      segments.sort((x, y) => y.depth - x.depth);
      ctx.lineCap = 'round';
      for (const s of segments) {
        ctx.strokeStyle = s.color;
        ctx.lineWidth = Math.max(2 * dpr, (cam.focal * 0.045) / s.depth);
        ctx.beginPath();
        ctx.moveTo(s.a[0], s.a[1]);
        ctx.lineTo(s.b[0], s.b[1]);
        ctx.stroke();
        bonesDrawn++;
      }
      pose.forEach((p, j) => {
        const v = this.view(cam, p);
        if (v[2] < NEAR) return;
        const [sx, sy] = this.project(cam, v);
        const r = Math.max(2 * dpr, (cam.focal * (j === 15 ? 0.085 : 0.03)) / v[2]);
        ctx.fillStyle = j === 15 ? '#f8fafc' : '#0f172a';
        ctx.strokeStyle = '#0f172a';
        ctx.lineWidth = 1.5 * dpr;
        ctx.beginPath();
        ctx.arc(sx, sy, r, 0, Math.PI * 2);
        ctx.fill();
        if (j === 15) ctx.stroke();
      });
    }
    this.canvas.dataset.frame = String(this.frame);
    this.canvas.dataset.bonesDrawn = String(bonesDrawn);

    ctx.fillStyle = '#475569';
    ctx.font = `${12 * dpr}px system-ui, sans-serif`;
    ctx.textBaseline = 'top';
    ctx.fillText('Y up · grid 0.5 m · red X, blue Z', 8 * dpr, 8 * dpr);
    const n = this.joints.length;
    const text = n
      ? `frame ${this.frame + 1} / ${n} · ${(this.frame / this.fps).toFixed(2)} s of ${(n / this.fps).toFixed(2)} s${this.live ? ' · streaming' : ''}`
      : 'no motion';
    this.readout.textContent = text;
  }
}
