// Motion file formats, read and written in the page: NumPy .npy (v1.0 written; v1-3 read),
// BVH (the hierarchy the server's exporter writes, read by forward kinematics) and JSON.

/** The 22 SMPL joints, in the order of the API's joints arrays (crates/core/src/motion/human/skeleton.rs). */
export const JOINT_NAMES = [
  'pelvis', 'left_hip', 'right_hip', 'spine1', 'left_knee', 'right_knee', 'spine2',
  'left_ankle', 'right_ankle', 'spine3', 'left_foot', 'right_foot', 'neck', 'left_collar',
  'right_collar', 'head', 'left_shoulder', 'right_shoulder', 'left_elbow', 'right_elbow',
  'left_wrist', 'right_wrist',
];
export const JOINT_COUNT = 22;

/** Parent-to-child chains: right leg, left leg, spine and head, right arm, left arm. */
export const KINEMATIC_CHAINS = [
  [0, 2, 5, 8, 11],
  [0, 1, 4, 7, 10],
  [0, 3, 6, 9, 12, 15],
  [9, 14, 17, 19, 21],
  [9, 13, 16, 18, 20],
];

export const FPS = 20;

export class FormatError extends Error {
  constructor(message) {
    super(message);
    this.name = 'FormatError';
  }
}

// ---------------------------------------------------------------- .npy

/** A little-endian float32 .npy file (format v1.0) of `shape` from the flat `values`. */
export function encodeNpy(values, shape) {
  const count = shape.reduce((a, b) => a * b, 1);
  if (values.length !== count) throw new FormatError(`npy: ${values.length} values for shape ${shape}`);
  const shapeText = shape.length === 1 ? `(${shape[0]},)` : `(${shape.join(', ')})`;
  let header = `{'descr': '<f4', 'fortran_order': False, 'shape': ${shapeText}, }`;
  // Magic (6) + version (2) + length (2) + header + '\n' is padded to a multiple of 64.
  const unpadded = 10 + header.length + 1;
  header += ' '.repeat((64 - (unpadded % 64)) % 64) + '\n';
  const bytes = new Uint8Array(10 + header.length + count * 4);
  bytes.set([0x93, 0x4e, 0x55, 0x4d, 0x50, 0x59, 1, 0], 0); // \x93NUMPY 1.0
  new DataView(bytes.buffer).setUint16(8, header.length, true);
  for (let i = 0; i < header.length; i++) bytes[10 + i] = header.charCodeAt(i);
  const data = new DataView(bytes.buffer, 10 + header.length);
  for (let i = 0; i < count; i++) data.setFloat32(i * 4, values[i], true);
  return bytes;
}

/** Parses a .npy file of floats (f4 or f8, either byte order, C order): {shape, data}. */
export function decodeNpy(buffer) {
  const bytes = new Uint8Array(buffer);
  const magic = [0x93, 0x4e, 0x55, 0x4d, 0x50, 0x59];
  if (bytes.length < 10 || magic.some((b, i) => bytes[i] !== b)) {
    throw new FormatError('not a .npy file (the magic string \\x93NUMPY is missing)');
  }
  const view = new DataView(bytes.buffer, bytes.byteOffset, bytes.byteLength);
  const major = bytes[6];
  let headerLength;
  let start;
  if (major === 1) {
    headerLength = view.getUint16(8, true);
    start = 10;
  } else if (major === 2 || major === 3) {
    headerLength = view.getUint32(8, true);
    start = 12;
  } else {
    throw new FormatError(`.npy format version ${major} is not supported`);
  }
  const header = new TextDecoder('latin1').decode(bytes.subarray(start, start + headerLength));
  const descr = /'descr'\s*:\s*'([^']*)'/.exec(header);
  const fortran = /'fortran_order'\s*:\s*(True|False)/.exec(header);
  const shapeMatch = /'shape'\s*:\s*\(([^)]*)\)/.exec(header);
  if (!descr || !fortran || !shapeMatch) throw new FormatError('.npy header is malformed');
  if (fortran[1] === 'True') throw new FormatError('.npy arrays in Fortran order are not supported');
  const shape = shapeMatch[1]
    .split(',')
    .map((s) => s.trim())
    .filter((s) => s !== '')
    .map(Number);
  const kind = /^([<>|=])([fi])(\d)$/.exec(descr[1]);
  if (!kind || !['f4', 'f8'].includes(kind[2] + kind[3])) {
    throw new FormatError(`.npy dtype ${descr[1]} is not supported (use float32 or float64)`);
  }
  const little = kind[1] !== '>';
  const size = Number(kind[3]);
  const count = shape.reduce((a, b) => a * b, 1);
  const offset = start + headerLength;
  if (bytes.length - offset < count * size) throw new FormatError('.npy data is shorter than its shape');
  const data = new Float64Array(count);
  for (let i = 0; i < count; i++) {
    data[i] = size === 4 ? view.getFloat32(offset + i * 4, little) : view.getFloat64(offset + i * 8, little);
  }
  return { shape, data };
}

/** Joints [T][22][3] as the flat float list of an npy [T, 22, 3]. */
export function jointsToNpy(joints) {
  const flat = new Float32Array(joints.length * JOINT_COUNT * 3);
  let k = 0;
  for (const pose of joints) for (const joint of pose) for (const v of joint) flat[k++] = v;
  return encodeNpy(flat, [joints.length, JOINT_COUNT, 3]);
}

/** Velocities [T][3] as an npy [T, 3]. */
export function velocitiesToNpy(velocities) {
  const flat = new Float32Array(velocities.length * 3);
  velocities.forEach((v, i) => flat.set(v, i * 3));
  return encodeNpy(flat, [velocities.length, 3]);
}

// ---------------------------------------------------------------- validation

function checkFinite(values, what) {
  for (const v of values) {
    if (typeof v !== 'number' || !Number.isFinite(v)) throw new FormatError(`${what} contains a value that is not a finite number`);
  }
}

function checkJoints(joints, source) {
  if (!Array.isArray(joints) || joints.length === 0) throw new FormatError(`${source}: no frames`);
  joints.forEach((pose, t) => {
    if (!Array.isArray(pose) || pose.length !== JOINT_COUNT) {
      throw new FormatError(`${source}: frame ${t} has ${Array.isArray(pose) ? pose.length : 'no'} joints, expected 22`);
    }
    pose.forEach((joint, j) => {
      if (!Array.isArray(joint) || joint.length !== 3) throw new FormatError(`${source}: frame ${t}, joint ${j} is not [x, y, z]`);
      checkFinite(joint, source);
    });
  });
  return joints;
}

function checkVelocities(velocities, source) {
  if (!Array.isArray(velocities) || velocities.length === 0) throw new FormatError(`${source}: no frames`);
  velocities.forEach((v, t) => {
    if (!Array.isArray(v) || v.length !== 3) throw new FormatError(`${source}: frame ${t} is not [v_forward, v_left, yaw_rate]`);
    checkFinite(v, source);
  });
  return velocities;
}

// ---------------------------------------------------------------- uploads

/** Human joints [T][22][3] from an uploaded file: .bvh, .npy [T,22,3] (or [T,66]) or .json. */
export async function readHumanFile(file) {
  const name = file.name.toLowerCase();
  if (name.endsWith('.npy')) {
    const { shape, data } = decodeNpy(await file.arrayBuffer());
    const ok = (shape.length === 3 && shape[1] === JOINT_COUNT && shape[2] === 3) || (shape.length === 2 && shape[1] === 66);
    if (!ok) throw new FormatError(`${file.name}: shape (${shape.join(', ')}), expected (frames, 22, 3)`);
    checkFinite(data, file.name);
    const joints = [];
    for (let t = 0; t < shape[0]; t++) {
      const pose = [];
      for (let j = 0; j < JOINT_COUNT; j++) {
        const k = (t * JOINT_COUNT + j) * 3;
        pose.push([data[k], data[k + 1], data[k + 2]]);
      }
      joints.push(pose);
    }
    return { joints: checkJoints(joints, file.name), fps: FPS, format: 'npy' };
  }
  const text = await file.text();
  if (name.endsWith('.bvh') || /^\s*HIERARCHY/i.test(text)) {
    const bvh = parseBvh(text);
    return { joints: checkJoints(bvhToJoints(bvh), file.name), fps: 1 / bvh.frameTime, format: 'bvh' };
  }
  let json;
  try {
    json = JSON.parse(text);
  } catch (err) {
    throw new FormatError(`${file.name}: not BVH, .npy or JSON (${err.message})`);
  }
  const joints = Array.isArray(json)
    ? json
    : json.joints || (json.samples && json.samples[0] && json.samples[0].joints);
  return { joints: checkJoints(joints, file.name), fps: FPS, format: 'json' };
}

/** Robot velocities [T][3] from an uploaded .npy [T,3] or .json file. */
export async function readRobotFile(file) {
  const name = file.name.toLowerCase();
  if (name.endsWith('.npy')) {
    const { shape, data } = decodeNpy(await file.arrayBuffer());
    if (shape.length !== 2 || shape[1] !== 3) throw new FormatError(`${file.name}: shape (${shape.join(', ')}), expected (frames, 3)`);
    checkFinite(data, file.name);
    const velocities = [];
    for (let t = 0; t < shape[0]; t++) velocities.push([data[3 * t], data[3 * t + 1], data[3 * t + 2]]);
    return { velocities: checkVelocities(velocities, file.name), format: 'npy' };
  }
  let json;
  try {
    json = JSON.parse(await file.text());
  } catch (err) {
    throw new FormatError(`${file.name}: not .npy or JSON (${err.message})`);
  }
  const velocities = Array.isArray(json)
    ? json
    : json.velocities || (json.samples && json.samples[0] && json.samples[0].velocities);
  return { velocities: checkVelocities(velocities, file.name), format: 'json' };
}

// ---------------------------------------------------------------- BVH

const AXIS = { x: 0, y: 1, z: 2 };

/** Parses a BVH file: {joints: [{name, parent, offset, channels}], frameTime, frames}. */
export function parseBvh(text) {
  const tokens = text.split(/\s+/).filter((t) => t !== '');
  let i = 0;
  const next = (what) => {
    if (i >= tokens.length) throw new FormatError(`BVH: the file ends where ${what} was expected`);
    return tokens[i++];
  };
  const keyword = (word) => {
    const t = next(word);
    if (t.toLowerCase() !== word.toLowerCase()) throw new FormatError(`BVH: expected ${word}, found "${t.slice(0, 32)}"`);
  };
  const number = (what) => {
    const t = next(what);
    const v = Number(t);
    if (!Number.isFinite(v)) throw new FormatError(`BVH: expected ${what}, found "${t.slice(0, 32)}"`);
    return v;
  };
  keyword('HIERARCHY');
  keyword('ROOT');
  const joints = [];
  const open = [];
  let name = next('a joint name');
  outer: for (;;) {
    keyword('{');
    keyword('OFFSET');
    const offset = [number('an offset'), number('an offset'), number('an offset')];
    keyword('CHANNELS');
    const count = number('a channel count');
    const channels = [];
    for (let c = 0; c < count; c++) {
      const t = next('a channel name');
      const m = /^([xyz])(position|rotation)$/i.exec(t);
      if (!m) throw new FormatError(`BVH: "${t.slice(0, 32)}" is not a channel name`);
      channels.push({ axis: AXIS[m[1].toLowerCase()], rotation: m[2].toLowerCase() === 'rotation' });
    }
    joints.push({ name, parent: open.length ? open[open.length - 1] : null, offset, channels });
    open.push(joints.length - 1);
    for (;;) {
      const t = next('JOINT, End Site or }');
      if (t.toLowerCase() === 'joint') {
        name = next('a joint name');
        continue outer;
      } else if (t.toLowerCase() === 'end') {
        keyword('Site');
        keyword('{');
        keyword('OFFSET');
        number('an offset');
        number('an offset');
        number('an offset');
        keyword('}');
      } else if (t === '}') {
        open.pop();
        if (open.length === 0) break outer;
      } else {
        throw new FormatError(`BVH: expected JOINT, End Site or }, found "${t.slice(0, 32)}"`);
      }
    }
  }
  keyword('MOTION');
  keyword('Frames:');
  const frameCount = number('a frame count');
  keyword('Frame');
  keyword('Time:');
  const frameTime = number('a frame time');
  if (!(frameTime > 0)) throw new FormatError('BVH: the frame time must be positive');
  const channelCount = joints.reduce((n, j) => n + j.channels.length, 0);
  if (channelCount === 0) throw new FormatError('BVH: the hierarchy declares no channels');
  const values = tokens.slice(i).map(Number);
  if (values.length !== frameCount * channelCount) {
    throw new FormatError(`BVH: ${frameCount} frames of ${channelCount} channels do not match the ${values.length} motion values`);
  }
  checkFinite(values, 'BVH motion data');
  const frames = [];
  for (let f = 0; f < frameCount; f++) frames.push(values.slice(f * channelCount, (f + 1) * channelCount));
  return { joints, frameTime, frames };
}

function axisRotation(axis, degrees) {
  const a = (degrees * Math.PI) / 180;
  const c = Math.cos(a);
  const s = Math.sin(a);
  if (axis === 0) return [1, 0, 0, 0, c, -s, 0, s, c];
  if (axis === 1) return [c, 0, s, 0, 1, 0, -s, 0, c];
  return [c, -s, 0, s, c, 0, 0, 0, 1];
}

function mul3(a, b) {
  const r = new Array(9);
  for (let i = 0; i < 3; i++) {
    for (let j = 0; j < 3; j++) r[3 * i + j] = a[3 * i] * b[j] + a[3 * i + 1] * b[3 + j] + a[3 * i + 2] * b[6 + j];
  }
  return r;
}

function apply3(m, v) {
  return [
    m[0] * v[0] + m[1] * v[1] + m[2] * v[2],
    m[3] * v[0] + m[4] * v[1] + m[5] * v[2],
    m[6] * v[0] + m[7] * v[1] + m[8] * v[2],
  ];
}

/**
 * World positions of every BVH joint in every frame (file order). A channel list `A B C` is
 * the rotation R_A R_B R_C (column vectors); position channels replace the offset's
 * coordinate; a joint sits at its parent's position plus its offset turned by the parent's
 * accumulated rotation.
 */
export function bvhPositions(bvh) {
  return bvh.frames.map((frame) => {
    let k = 0;
    const positions = [];
    const rotations = [];
    for (const joint of bvh.joints) {
      const translation = joint.offset.slice();
      let rotation = [1, 0, 0, 0, 1, 0, 0, 0, 1];
      for (const channel of joint.channels) {
        const value = frame[k++];
        if (channel.rotation) rotation = mul3(rotation, axisRotation(channel.axis, value));
        else translation[channel.axis] = value;
      }
      if (joint.parent === null) {
        positions.push(translation);
        rotations.push(rotation);
      } else {
        const origin = positions[joint.parent];
        const step = apply3(rotations[joint.parent], translation);
        positions.push([origin[0] + step[0], origin[1] + step[1], origin[2] + step[2]]);
        rotations.push(mul3(rotations[joint.parent], rotation));
      }
    }
    return positions;
  });
}

/** The 22 SMPL joints [T][22][3] of a parsed BVH, found by their names. */
export function bvhToJoints(bvh) {
  const index = JOINT_NAMES.map((name) => {
    const i = bvh.joints.findIndex((j) => j.name === name);
    if (i < 0) throw new FormatError(`BVH: the file has no joint named "${name}" (expected the 22 SMPL joints)`);
    return i;
  });
  return bvhPositions(bvh).map((positions) => index.map((i) => positions[i]));
}

// ---------------------------------------------------------------- robot path

function sinc(t) {
  return Math.abs(t) < 1e-4 ? 1 - (t * t) / 6 : Math.sin(t) / t;
}

function cosc(t) {
  return Math.abs(t) < 1e-4 ? t / 2 - (t * t * t) / 24 : (1 - Math.cos(t)) / t;
}

/** (x, y, heading) at each frame end, integrating a constant twist per frame on SE(2). */
export function integratePath(velocities, fps = FPS) {
  const dt = 1 / fps;
  let x = 0;
  let y = 0;
  let heading = 0;
  return velocities.map(([vf, vl, w]) => {
    const turn = w * dt;
    const a = sinc(turn);
    const b = cosc(turn);
    const dx = (vf * a - vl * b) * dt;
    const dy = (vf * b + vl * a) * dt;
    const c = Math.cos(heading);
    const s = Math.sin(heading);
    x += c * dx - s * dy;
    y += s * dx + c * dy;
    heading += turn;
    return [x, y, heading];
  });
}
