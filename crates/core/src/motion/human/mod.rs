//! HumanML3D motion features (263 numbers per frame) and 22-joint SMPL poses.
//!
//! Conventions of the HumanML3D data: Y up, 20 frames per second, the body initially faces +Z
//! and X is the body's left, so a positive rotation about +Y turns the body to its left.
//! Feature clips travel as flat row-major `&[f32]` buffers of `frames * FEATURE_DIM` values
//! because that is the layout the model tensors produce.
//!
//! The two conversions are exact inverses on the frames they share:
//! `recover_from_ric(&joints_to_features(j)?)? == canonicalize(j)?[..j.len() - 1]` to float
//! precision.

use std::f64::consts::{PI, TAU};
use std::ops::{Mul, Range};

use thiserror::Error;

use super::vec3::{add, cross, dot, norm, scale, sub, unit, Vec3};

pub const JOINT_COUNT: usize = 22;
pub const FEATURE_DIM: usize = 263;
pub const FPS: f32 = 20.0;

/// A joint position (x, y, z) in metres.
pub type Joint = Vec3<f32>;
/// The 22 joint positions of one frame, in SMPL order.
pub type Pose = [Joint; JOINT_COUNT];

pub const JOINT_NAMES: [&str; JOINT_COUNT] = [
    "pelvis",
    "left_hip",
    "right_hip",
    "spine1",
    "left_knee",
    "right_knee",
    "spine2",
    "left_ankle",
    "right_ankle",
    "spine3",
    "left_foot",
    "right_foot",
    "neck",
    "left_collar",
    "right_collar",
    "head",
    "left_shoulder",
    "right_shoulder",
    "left_elbow",
    "right_elbow",
    "left_wrist",
    "right_wrist",
];

/// Parent-to-child chains. Each chain starts at a joint that an earlier chain (or the root)
/// already placed, so walking them in order always visits a parent before its children.
pub const KINEMATIC_CHAINS: [&[usize]; 5] = [
    &[0, 2, 5, 8, 11],
    &[0, 1, 4, 7, 10],
    &[0, 3, 6, 9, 12, 15],
    &[9, 14, 17, 19, 21],
    &[9, 13, 16, 18, 20],
];

/// Rest-pose direction of the bone that ends at each joint (the root has no bone).
pub const RAW_OFFSETS: [Joint; JOINT_COUNT] = [
    [0.0, 0.0, 0.0],
    [1.0, 0.0, 0.0],
    [-1.0, 0.0, 0.0],
    [0.0, 1.0, 0.0],
    [0.0, -1.0, 0.0],
    [0.0, -1.0, 0.0],
    [0.0, 1.0, 0.0],
    [0.0, -1.0, 0.0],
    [0.0, -1.0, 0.0],
    [0.0, 1.0, 0.0],
    [0.0, 0.0, 1.0],
    [0.0, 0.0, 1.0],
    [0.0, 1.0, 0.0],
    [1.0, 0.0, 0.0],
    [-1.0, 0.0, 0.0],
    [0.0, 0.0, 1.0],
    [0.0, -1.0, 0.0],
    [0.0, -1.0, 0.0],
    [0.0, -1.0, 0.0],
    [0.0, -1.0, 0.0],
    [0.0, -1.0, 0.0],
    [0.0, -1.0, 0.0],
];

/// Left ankle and left foot, the joints of the first two contact channels.
pub const LEFT_FOOT_JOINTS: [usize; 2] = [7, 10];
/// Right ankle and right foot, the joints of the last two contact channels.
pub const RIGHT_FOOT_JOINTS: [usize; 2] = [8, 11];
/// A foot joint is in contact when its squared displacement to the next frame is below this.
pub const FOOT_CONTACT_THRESHOLD: f32 = 0.002;

/// Root angular velocity about Y, stored as a half-angle per frame.
pub const ROOT_ANGULAR_VELOCITY: usize = 0;
/// Root (x, z) velocity in the root's heading frame.
pub const ROOT_LINEAR_VELOCITY: Range<usize> = 1..3;
pub const ROOT_HEIGHT: usize = 3;
/// Joints 1..21 relative to the root, in the heading frame.
pub const RIC_POSITIONS: Range<usize> = 4..67;
/// Local rotations of joints 1..21 as 6-D vectors.
pub const ROTATIONS_6D: Range<usize> = 67..193;
/// Frame-to-frame displacement of all 22 joints, in the heading frame.
pub const LOCAL_VELOCITIES: Range<usize> = 193..259;
/// Left ankle, left foot, right ankle, right foot.
pub const FOOT_CONTACTS: Range<usize> = 259..263;

/// Bone lengths (metres) of the default adult template, indexed by the joint the bone ends at.
/// Legs are 0.93 m from hip to floor so the pelvis stands 0.93 m high; the torso is longer
/// than SMPL's because the raw offsets put the collars level with spine3.
pub const ADULT_BONE_LENGTHS: [f32; JOINT_COUNT] = [
    0.0, 0.09, 0.09, 0.12, 0.44, 0.44, 0.14, 0.49, 0.49, 0.15, 0.13, 0.13, 0.14, 0.17, 0.17, 0.09,
    0.05, 0.05, 0.27, 0.27, 0.25, 0.25,
];

const LEFT_HIP: usize = 1;
const RIGHT_HIP: usize = 2;
const LEFT_SHOULDER: usize = 16;
const RIGHT_SHOULDER: usize = 17;
const FACING_SIGMA_FRAMES: f64 = 20.0;
/// scipy's `gaussian_filter1d` default, which HumanML3D relies on.
const GAUSSIAN_TRUNCATE: f64 = 4.0;
const DIRECTION_EPS: f64 = 1e-6;
const BONE_EPS: f32 = 1e-6;

#[derive(Debug, Clone, PartialEq, Error)]
pub enum HumanMotionError {
    #[error("feature buffer has {len} values, which is not a multiple of 263")]
    BadFeatureLength { len: usize },
    #[error("need at least {min} frames, got {frames}")]
    TooFewFrames { frames: usize, min: usize },
    #[error("frame {frame} contains a non-finite value")]
    NonFinite { frame: usize },
    #[error("frame {frame}: hips and shoulders give no horizontal facing direction")]
    DegenerateFacing { frame: usize },
    #[error("frame {frame}: the bone ending at joint {joint} has zero length")]
    DegenerateBone { frame: usize, joint: usize },
    #[error("bone length of joint {joint} must be finite and positive, got {length}")]
    InvalidBoneLength { joint: usize, length: f32 },
}

/// A rotation quaternion (w, x, y, z); the operations assume unit length.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Quat {
    pub w: f32,
    pub x: f32,
    pub y: f32,
    pub z: f32,
}

impl Quat {
    pub const IDENTITY: Quat = Quat::new(1.0, 0.0, 0.0, 0.0);

    pub const fn new(w: f32, x: f32, y: f32, z: f32) -> Self {
        Self { w, x, y, z }
    }

    /// Right-handed rotation by `angle` radians about `axis` (any length); a zero or
    /// non-finite axis gives the identity.
    pub fn from_axis_angle(axis: Joint, angle: f32) -> Self {
        let Some(axis) = unit(axis) else {
            return Self::IDENTITY;
        };
        let (sin, cos) = (angle / 2.0).sin_cos();
        Self::new(cos, axis[0] * sin, axis[1] * sin, axis[2] * sin)
    }

    /// Rotation about +Y; positive angles turn a body facing +Z towards its left (+X).
    pub fn from_yaw(angle: f32) -> Self {
        Self::from_axis_angle([0.0, 1.0, 0.0], angle)
    }

    /// The shortest-arc rotation taking the direction of `from` to the direction of `to`.
    /// Zero or non-finite vectors give the identity.
    pub fn between(from: Joint, to: Joint) -> Self {
        let (Some(a), Some(b)) = (unit(from), unit(to)) else {
            return Self::IDENTITY;
        };
        let cos = dot(a, b);
        if cos < -1.0 + 1e-6 {
            return half_turn_perpendicular_to(a);
        }
        let axis = cross(a, b);
        Self::new(1.0 + cos, axis[0], axis[1], axis[2]).normalized()
    }

    /// The conjugate, which is the inverse for unit quaternions.
    pub fn inverse(self) -> Self {
        Self::new(self.w, -self.x, -self.y, -self.z)
    }

    pub fn normalized(self) -> Self {
        let norm = (self.w * self.w + self.x * self.x + self.y * self.y + self.z * self.z).sqrt();
        if norm > 0.0 && norm.is_finite() {
            Self::new(self.w / norm, self.x / norm, self.y / norm, self.z / norm)
        } else {
            Self::IDENTITY
        }
    }

    pub fn rotate(self, v: Joint) -> Joint {
        // v + 2 (w (u x v) + u x (u x v)): the form HumanML3D uses, kept for bitwise-close parity.
        let u = [self.x, self.y, self.z];
        let uv = cross(u, v);
        let uuv = cross(u, uv);
        std::array::from_fn(|k| v[k] + 2.0 * (self.w * uv[k] + uuv[k]))
    }

    /// Row-major 3x3 rotation matrix.
    pub fn to_matrix(self) -> [[f32; 3]; 3] {
        let Self { w, x, y, z } = self;
        [
            [
                1.0 - 2.0 * (y * y + z * z),
                2.0 * (x * y - w * z),
                2.0 * (x * z + w * y),
            ],
            [
                2.0 * (x * y + w * z),
                1.0 - 2.0 * (x * x + z * z),
                2.0 * (y * z - w * x),
            ],
            [
                2.0 * (x * z - w * y),
                2.0 * (y * z + w * x),
                1.0 - 2.0 * (x * x + y * y),
            ],
        ]
    }

    /// The continuous 6-D representation: the matrix's first column, then its second.
    pub fn to_cont6d(self) -> [f32; 6] {
        let m = self.to_matrix();
        [m[0][0], m[1][0], m[2][0], m[0][1], m[1][1], m[2][1]]
    }

    pub fn to_array(self) -> [f32; 4] {
        [self.w, self.x, self.y, self.z]
    }
}

impl Mul for Quat {
    type Output = Quat;

    /// Hamilton product: `(a * b).rotate(v) == a.rotate(b.rotate(v))`.
    fn mul(self, r: Quat) -> Quat {
        let l = self;
        Quat::new(
            l.w * r.w - l.x * r.x - l.y * r.y - l.z * r.z,
            l.w * r.x + l.x * r.w + l.y * r.z - l.z * r.y,
            l.w * r.y - l.x * r.z + l.y * r.w + l.z * r.x,
            l.w * r.z + l.x * r.y - l.y * r.x + l.z * r.w,
        )
    }
}

/// Opposite directions have no unique shortest arc; any half turn about a perpendicular works.
fn half_turn_perpendicular_to(a: Joint) -> Quat {
    let helper = if a[0].abs() < 0.9 {
        [1.0, 0.0, 0.0]
    } else {
        [0.0, 1.0, 0.0]
    };
    unit(cross(a, helper)).map_or(Quat::IDENTITY, |axis| {
        Quat::new(0.0, axis[0], axis[1], axis[2])
    })
}

/// Root rotation and position of every frame, as HumanML3D's `recover_root_rot_pos` gives them.
#[derive(Debug, Clone, PartialEq)]
pub struct RootTrajectory {
    /// Rotation about Y that takes world directions into the root's heading frame.
    pub rotations: Vec<Quat>,
    pub positions: Vec<Joint>,
}

/// Root rotations and positions of a feature clip (flat, `frames * 263` values).
pub fn recover_root_rot_pos(features: &[f32]) -> Result<RootTrajectory, HumanMotionError> {
    let frames = validate_features(features)?;
    let rows: Vec<&[f32]> = features.chunks_exact(FEATURE_DIM).collect();
    let rotations = heading_rotations(rows[..frames - 1].iter().map(|r| r[ROOT_ANGULAR_VELOCITY]));
    let mut positions = Vec::with_capacity(frames);
    positions.push([0.0, rows[0][ROOT_HEIGHT], 0.0]);
    // f64 running sums keep long clips from drifting.
    let (mut x, mut z) = (0.0f64, 0.0f64);
    for (pair, rotation) in rows.windows(2).zip(&rotations[1..]) {
        let velocity = &pair[0][ROOT_LINEAR_VELOCITY];
        let step = rotation.inverse().rotate([velocity[0], 0.0, velocity[1]]);
        x += f64::from(step[0]);
        z += f64::from(step[2]);
        positions.push([x as f32, pair[1][ROOT_HEIGHT], z as f32]);
    }
    Ok(RootTrajectory {
        rotations,
        positions,
    })
}

/// Joint positions of a feature clip (flat, `frames * 263` values), one pose per frame.
pub fn recover_from_ric(features: &[f32]) -> Result<Vec<Pose>, HumanMotionError> {
    let root = recover_root_rot_pos(features)?;
    let poses = features
        .chunks_exact(FEATURE_DIM)
        .zip(root.rotations.iter().zip(&root.positions))
        .map(|(row, (rotation, position))| pose_from_ric(row, *rotation, *position))
        .collect();
    Ok(poses)
}

fn pose_from_ric(row: &[f32], rotation: Quat, root: Joint) -> Pose {
    let to_world = rotation.inverse();
    let mut pose = [root; JOINT_COUNT];
    for (joint, local) in pose[1..].iter_mut().zip(row[RIC_POSITIONS].chunks_exact(3)) {
        let p = to_world.rotate([local[0], local[1], local[2]]);
        *joint = [p[0] + root[0], p[1], p[2] + root[2]];
    }
    pose
}

fn validate_features(features: &[f32]) -> Result<usize, HumanMotionError> {
    if features.is_empty() {
        return Err(HumanMotionError::TooFewFrames { frames: 0, min: 1 });
    }
    if !features.len().is_multiple_of(FEATURE_DIM) {
        return Err(HumanMotionError::BadFeatureLength {
            len: features.len(),
        });
    }
    match features.iter().position(|v| !v.is_finite()) {
        Some(index) => Err(HumanMotionError::NonFinite {
            frame: index / FEATURE_DIM,
        }),
        None => Ok(features.len() / FEATURE_DIM),
    }
}

/// Root rotations from per-frame half-angle velocities: one more rotation than velocities.
/// The encoder sums the very f32 values it stores, so both directions get identical rotations.
fn heading_rotations(half_angles: impl IntoIterator<Item = f32>) -> Vec<Quat> {
    let mut angle = 0.0f64;
    let mut rotations = vec![heading_quat(angle)];
    for half in half_angles {
        angle += f64::from(half);
        rotations.push(heading_quat(angle));
    }
    rotations
}

fn heading_quat(half_angle: f64) -> Quat {
    Quat::new(half_angle.cos() as f32, 0.0, half_angle.sin() as f32, 0.0)
}

/// HumanML3D's normalisation: lowest joint of the clip on the floor (y = 0), the first frame's
/// root at x = z = 0, and the whole clip turned about Y so that the first frame faces +Z.
pub fn canonicalize(joints: &[Pose]) -> Result<Vec<Pose>, HumanMotionError> {
    let first = joints
        .first()
        .ok_or(HumanMotionError::TooFewFrames { frames: 0, min: 1 })?;
    check_finite(joints)?;
    let [fx, fz] = facing(first)
        .filter(|f| f[0].hypot(f[1]) > DIRECTION_EPS)
        .ok_or(HumanMotionError::DegenerateFacing { frame: 0 })?;
    let turn = Quat::from_yaw(-(fx.atan2(fz)) as f32);
    let floor = joints
        .iter()
        .flatten()
        .map(|p| p[1])
        .fold(f32::INFINITY, f32::min);
    let origin = [first[0][0], floor, first[0][2]];
    Ok(joints
        .iter()
        .map(|pose| pose.map(|p| turn.rotate(sub(p, origin))))
        .collect())
}

fn check_finite(joints: &[Pose]) -> Result<(), HumanMotionError> {
    match joints
        .iter()
        .position(|pose| pose.iter().flatten().any(|v| !v.is_finite()))
    {
        Some(frame) => Err(HumanMotionError::NonFinite { frame }),
        None => Ok(()),
    }
}

/// Horizontal facing (x, z) of a pose: up x across, with the across vector normalised first
/// (as HumanML3D does, so that smoothing weighs frames by how upright the body is).
fn facing(pose: &Pose) -> Option<[f64; 2]> {
    let across: [f64; 3] = std::array::from_fn(|k| {
        f64::from(pose[RIGHT_HIP][k]) - f64::from(pose[LEFT_HIP][k])
            + f64::from(pose[RIGHT_SHOULDER][k])
            - f64::from(pose[LEFT_SHOULDER][k])
    });
    let length = across.iter().map(|v| v * v).sum::<f64>().sqrt();
    (length > DIRECTION_EPS).then(|| [across[2] / length, -across[0] / length])
}

/// HumanML3D features of a clip of joint positions: N frames give N - 1 feature frames,
/// returned flat (`(N - 1) * 263` values). The clip is canonicalised first (see
/// [`canonicalize`]).
///
/// The root rotation follows the Gaussian-smoothed (sigma 20 frames) facing direction,
/// measured relative to frame 0 so that frame 0 is the identity without a jump at frame 1,
/// and frame-to-frame yaw changes are wrapped into (-pi, pi] so that the stored half-angle
/// (the arcsin of the relative rotation's y component) is exact.
pub fn joints_to_features(joints: &[Pose]) -> Result<Vec<f32>, HumanMotionError> {
    if joints.len() < 2 {
        return Err(HumanMotionError::TooFewFrames {
            frames: joints.len(),
            min: 2,
        });
    }
    let canonical = canonicalize(joints)?;
    let half_angles = root_half_angle_velocities(&canonical)?;
    let rotations = heading_rotations(half_angles.iter().copied());
    let mut features = Vec::with_capacity(half_angles.len() * FEATURE_DIM);
    for (frame, pair) in canonical.windows(2).enumerate() {
        let (now, next) = (&pair[0], &pair[1]);
        let rotation = rotations[frame];
        push_root(
            &mut features,
            half_angles[frame],
            now,
            next,
            rotations[frame + 1],
        );
        push_ric(&mut features, now, rotation);
        for local in &local_rotations(now, rotation, frame)?[1..] {
            features.extend(local.to_cont6d());
        }
        for (a, b) in now.iter().zip(next) {
            features.extend(rotation.rotate(sub(*b, *a)));
        }
        push_foot_contacts(&mut features, now, next);
    }
    Ok(features)
}

/// Per-frame yaw velocity of the root, as half-angles (one fewer than frames).
fn root_half_angle_velocities(canonical: &[Pose]) -> Result<Vec<f32>, HumanMotionError> {
    let forward = canonical
        .iter()
        .enumerate()
        .map(|(frame, pose)| facing(pose).ok_or(HumanMotionError::DegenerateFacing { frame }))
        .collect::<Result<Vec<_>, _>>()?;
    // Root rotation angle: the yaw that turns the smoothed facing into +Z.
    let yaws = smooth_nearest(&forward, FACING_SIGMA_FRAMES)
        .iter()
        .enumerate()
        .map(|(frame, &[x, z])| {
            if x.hypot(z) > DIRECTION_EPS {
                Ok(-(x.atan2(z)))
            } else {
                Err(HumanMotionError::DegenerateFacing { frame })
            }
        })
        .collect::<Result<Vec<_>, _>>()?;
    Ok(yaws
        .windows(2)
        .map(|w| (wrap_angle(w[1] - w[0]) / 2.0) as f32)
        .collect())
}

/// Into (-pi, pi].
fn wrap_angle(angle: f64) -> f64 {
    let wrapped = angle.rem_euclid(TAU);
    if wrapped > PI {
        wrapped - TAU
    } else {
        wrapped
    }
}

/// scipy's `gaussian_filter1d(.., sigma, mode="nearest")` along the frame axis.
fn smooth_nearest(values: &[[f64; 2]], sigma: f64) -> Vec<[f64; 2]> {
    let radius = (GAUSSIAN_TRUNCATE * sigma + 0.5) as usize;
    let weights: Vec<f64> = (0..=2 * radius)
        .map(|i| {
            let x = (i as f64 - radius as f64) / sigma;
            (-0.5 * x * x).exp()
        })
        .collect();
    let total: f64 = weights.iter().sum();
    let last = values.len().saturating_sub(1);
    (0..values.len())
        .map(|t| {
            let mut sum = [0.0, 0.0];
            for (i, weight) in weights.iter().enumerate() {
                let source = values[(t + i).saturating_sub(radius).min(last)];
                sum[0] += weight * source[0];
                sum[1] += weight * source[1];
            }
            [sum[0] / total, sum[1] / total]
        })
        .collect()
}

fn push_root(out: &mut Vec<f32>, half_angle: f32, now: &Pose, next: &Pose, next_rotation: Quat) {
    let step = next_rotation.rotate(sub(next[0], now[0]));
    out.extend([half_angle, step[0], step[2], now[0][1]]);
}

fn push_ric(out: &mut Vec<f32>, pose: &Pose, rotation: Quat) {
    let root = pose[0];
    for p in &pose[1..] {
        out.extend(rotation.rotate([p[0] - root[0], p[1], p[2] - root[2]]));
    }
}

fn push_foot_contacts(out: &mut Vec<f32>, now: &Pose, next: &Pose) {
    for &joint in LEFT_FOOT_JOINTS.iter().chain(&RIGHT_FOOT_JOINTS) {
        let d = sub(next[joint], now[joint]);
        let still = dot(d, d) < FOOT_CONTACT_THRESHOLD;
        out.push(if still { 1.0 } else { 0.0 });
    }
}

/// HumanML3D's inverse kinematics. The rotation stored at a joint is that of the bone ending
/// there: the shortest arc from its raw offset direction to its actual direction, relative to
/// the rotation accumulated along the chain. Every chain restarts from the root rotation, the
/// arm chains that branch off spine3 included, as the original does.
fn local_rotations(
    pose: &Pose,
    root: Quat,
    frame: usize,
) -> Result<[Quat; JOINT_COUNT], HumanMotionError> {
    let mut local = [Quat::IDENTITY; JOINT_COUNT];
    local[0] = root;
    for chain in KINEMATIC_CHAINS {
        let mut accumulated = root;
        for bone in chain.windows(2) {
            let (parent, child) = (bone[0], bone[1]);
            let direction = sub(pose[child], pose[parent]);
            let length = norm(direction);
            if length.is_nan() || length <= BONE_EPS {
                return Err(HumanMotionError::DegenerateBone {
                    frame,
                    joint: child,
                });
            }
            let global = Quat::between(RAW_OFFSETS[child], direction);
            local[child] = accumulated.inverse() * global;
            // accumulated * local[child] is `global` itself; using it avoids rounding drift.
            accumulated = global;
        }
    }
    Ok(local)
}

/// A body template for forward kinematics: bone lengths along [`RAW_OFFSETS`].
#[derive(Debug, Clone, PartialEq)]
pub struct Skeleton {
    bone_lengths: [f32; JOINT_COUNT],
}

impl Default for Skeleton {
    /// The adult template of [`ADULT_BONE_LENGTHS`] (pelvis 0.93 m above the floor).
    fn default() -> Self {
        Self {
            bone_lengths: ADULT_BONE_LENGTHS,
        }
    }
}

impl Skeleton {
    /// `bone_lengths[j]` is the length of the bone ending at joint `j`; entry 0 is ignored.
    pub fn new(bone_lengths: [f32; JOINT_COUNT]) -> Result<Self, HumanMotionError> {
        for (joint, &length) in bone_lengths.iter().enumerate().skip(1) {
            if !(length.is_finite() && length > 0.0) {
                return Err(HumanMotionError::InvalidBoneLength { joint, length });
            }
        }
        Ok(Self { bone_lengths })
    }

    pub fn bone_lengths(&self) -> &[f32; JOINT_COUNT] {
        &self.bone_lengths
    }

    /// Rest-pose vector from each joint's parent to the joint (zero for the root).
    pub fn offsets(&self) -> [Joint; JOINT_COUNT] {
        std::array::from_fn(|j| scale(RAW_OFFSETS[j], self.bone_lengths[j]))
    }

    /// Height of the pelvis above the lowest joint in the rest pose.
    pub fn pelvis_height(&self) -> f32 {
        let at_origin = self.forward_kinematics([0.0; 3], 0.0, &[Quat::IDENTITY; JOINT_COUNT]);
        -at_origin.iter().map(|p| p[1]).fold(f32::INFINITY, f32::min)
    }

    /// Standing at the origin, facing +Z, lowest joints on the floor, arms hanging down.
    pub fn rest_pose(&self) -> Pose {
        let root = [0.0, self.pelvis_height(), 0.0];
        self.forward_kinematics(root, 0.0, &[Quat::IDENTITY; JOINT_COUNT])
    }

    /// Joint positions from the pelvis position, a heading and per-joint local rotations.
    ///
    /// `local[j]` rotates everything below joint `j` about `j`, in the frame of its parent
    /// (SMPL's convention, not the bone convention of the 6-D features); `local[0]` turns the
    /// whole body after `root_yaw` (radians about +Y, positive turns left). At rest every
    /// joint frame is the body frame (X left, Y up, Z forward), so a negative angle about X
    /// swings a hanging limb forward while a positive one bends the torso forward. The
    /// rotations must be unit quaternions.
    pub fn forward_kinematics(
        &self,
        root: Joint,
        root_yaw: f32,
        local: &[Quat; JOINT_COUNT],
    ) -> Pose {
        let offsets = self.offsets();
        let mut global = [Quat::IDENTITY; JOINT_COUNT];
        global[0] = Quat::from_yaw(root_yaw) * local[0];
        let mut pose = [root; JOINT_COUNT];
        for chain in KINEMATIC_CHAINS {
            for bone in chain.windows(2) {
                let (parent, child) = (bone[0], bone[1]);
                pose[child] = add(pose[parent], global[parent].rotate(offsets[child]));
                global[child] = global[parent] * local[child];
            }
        }
        pose
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::{Path, PathBuf};

    fn fixture_dir() -> Option<PathBuf> {
        let in_repo = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/fixtures");
        if in_repo.is_dir() {
            return Some(in_repo);
        }
        std::env::var_os("MOTIONGLOT_FIXTURES")
            .map(PathBuf::from)
            .filter(|dir| dir.is_dir())
    }

    fn max_abs_diff(a: impl IntoIterator<Item = f32>, b: impl IntoIterator<Item = f32>) -> f32 {
        a.into_iter()
            .zip(b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f32::max)
    }

    fn flat_poses(poses: &[Pose]) -> Vec<f32> {
        poses.iter().flatten().flatten().copied().collect()
    }

    /// Walks forward at 1.1 m/s while turning left at 0.6 rad/s, arms swinging against the
    /// legs, starting off the origin and above the floor so that canonicalisation matters.
    fn walk_and_turn(frames: usize) -> Vec<Pose> {
        let skeleton = Skeleton::default();
        let dt = 1.0 / FPS;
        let (mut x, mut z, mut yaw) = (0.4f32, -1.3f32, 0.7f32);
        let pitch = |angle: f32| Quat::from_axis_angle([1.0, 0.0, 0.0], angle);
        let mut poses = Vec::with_capacity(frames);
        for t in 0..frames {
            let phase = std::f32::consts::TAU * t as f32 / FPS;
            let swing = phase.sin();
            let mut local = [Quat::IDENTITY; JOINT_COUNT];
            local[0] = Quat::from_axis_angle([0.0, 0.0, 1.0], 0.05 * swing);
            local[1] = pitch(-0.3 * swing);
            local[2] = pitch(0.3 * swing);
            local[4] = pitch(0.3 * (1.0 - phase.cos()));
            local[5] = pitch(0.3 * (1.0 + phase.cos()));
            local[3] = Quat::from_yaw(0.12 * swing);
            local[16] = pitch(0.4 * swing);
            local[17] = pitch(-0.4 * swing);
            local[18] = pitch(-0.3);
            local[19] = pitch(-0.3);
            let height = skeleton.pelvis_height() + 0.5 + 0.02 * (2.0 * phase).cos();
            poses.push(skeleton.forward_kinematics([x, height, z], yaw, &local));
            x += 1.1 * dt * yaw.sin();
            z += 1.1 * dt * yaw.cos();
            yaw += 0.6 * dt;
        }
        poses
    }

    #[test]
    fn recover_matches_humanml3d_fixture() {
        let Some(dir) = fixture_dir() else {
            eprintln!(
                "SKIP recover_matches_humanml3d_fixture: no ../shared/fixtures next to the crate \
                 and MOTIONGLOT_FIXTURES is unset"
            );
            return;
        };
        let path = dir.join("humanml3d_recover_from_ric.safetensors");
        let tensors = candle_core::safetensors::load(&path, &candle_core::Device::Cpu)
            .unwrap_or_else(|e| panic!("loading {}: {e}", path.display()));
        let get = |key: &str| -> Vec<f32> {
            tensors[key]
                .to_dtype(candle_core::DType::F32)
                .and_then(|t| t.flatten_all())
                .and_then(|t| t.to_vec1())
                .unwrap_or_else(|e| panic!("reading {key}: {e}"))
        };
        let features = get("features");
        assert_eq!(features.len(), 40 * FEATURE_DIM);

        let joints = recover_from_ric(&features).unwrap();
        assert_eq!(joints.len(), 40);
        assert!(max_abs_diff(flat_poses(&joints), get("joints")) < 1e-5);

        let root = recover_root_rot_pos(&features).unwrap();
        let quats = root.rotations.iter().flat_map(|q| q.to_array());
        assert!(max_abs_diff(quats, get("root_quat")) < 1e-5);
        let positions = root.positions.iter().flatten().copied();
        assert!(max_abs_diff(positions, get("root_pos")) < 1e-5);
    }

    #[test]
    fn features_round_trip_through_recover_from_ric() {
        for frames in [2, 72, 196] {
            let joints = walk_and_turn(frames);
            let features = joints_to_features(&joints).unwrap();
            assert_eq!(features.len(), (frames - 1) * FEATURE_DIM);
            let recovered = recover_from_ric(&features).unwrap();
            let expected = canonicalize(&joints).unwrap();
            assert_eq!(recovered.len(), frames - 1);
            let error = max_abs_diff(flat_poses(&recovered), flat_poses(&expected[..frames - 1]));
            assert!(error < 1e-5, "{frames} frames: round-trip error {error}");
        }
    }

    #[test]
    fn canonical_clip_starts_at_origin_on_floor_facing_z() {
        let canonical = canonicalize(&walk_and_turn(30)).unwrap();
        let [fx, fz] = facing(&canonical[0]).unwrap();
        assert!(fx.abs() < 1e-5 && fz > 0.0);
        assert!(canonical[0][0][0].abs() < 1e-6 && canonical[0][0][2].abs() < 1e-6);
        let floor = flat_poses(&canonical)
            .chunks(3)
            .map(|p| p[1])
            .fold(f32::INFINITY, f32::min);
        assert!(floor.abs() < 1e-6);
    }

    #[test]
    fn turning_left_gives_negative_root_angular_velocity() {
        let features = joints_to_features(&walk_and_turn(60)).unwrap();
        let total: f32 = features
            .chunks_exact(FEATURE_DIM)
            .map(|row| row[ROOT_ANGULAR_VELOCITY])
            .sum();
        assert!(total < -0.1, "half-angle sum {total}");
    }

    #[test]
    fn standing_still_has_contacts_height_and_identity_rotations() {
        let skeleton = Skeleton::default();
        let pose = skeleton.forward_kinematics(
            [1.0, skeleton.pelvis_height(), 2.0],
            1.2,
            &[Quat::IDENTITY; JOINT_COUNT],
        );
        let features = joints_to_features(&[pose; 10]).unwrap();
        for row in features.chunks_exact(FEATURE_DIM) {
            assert!(row[FOOT_CONTACTS].iter().all(|&c| c == 1.0));
            assert!((row[ROOT_HEIGHT] - 0.93).abs() < 1e-5);
            assert!(row[LOCAL_VELOCITIES].iter().all(|v| v.abs() < 1e-6));
            assert!(row[ROOT_LINEAR_VELOCITY].iter().all(|v| v.abs() < 1e-6));
            let identity = Quat::IDENTITY.to_cont6d();
            for rot in row[ROTATIONS_6D].chunks_exact(6) {
                assert!(max_abs_diff(rot.iter().copied(), identity) < 1e-5);
            }
        }
    }

    #[test]
    fn walking_root_height_is_plausible_and_feet_alternate() {
        let features = joints_to_features(&walk_and_turn(60)).unwrap();
        let rows: Vec<&[f32]> = features.chunks_exact(FEATURE_DIM).collect();
        assert!(rows.iter().all(|r| (0.7..1.1).contains(&r[ROOT_HEIGHT])));
        let moving = rows.iter().filter(|r| r[FOOT_CONTACTS][0] == 0.0).count();
        assert!(moving > 0 && moving < rows.len());
    }

    #[test]
    fn bad_features_are_rejected() {
        assert_eq!(
            recover_from_ric(&[0.0; FEATURE_DIM - 1]),
            Err(HumanMotionError::BadFeatureLength {
                len: FEATURE_DIM - 1
            })
        );
        assert_eq!(
            recover_from_ric(&[]),
            Err(HumanMotionError::TooFewFrames { frames: 0, min: 1 })
        );
        let mut features = vec![0.0; 3 * FEATURE_DIM];
        features[FEATURE_DIM * 2 + 10] = f32::NAN;
        assert_eq!(
            recover_root_rot_pos(&features),
            Err(HumanMotionError::NonFinite { frame: 2 })
        );
    }

    #[test]
    fn bad_joints_are_rejected() {
        let pose = Skeleton::default().rest_pose();
        assert_eq!(
            joints_to_features(&[pose]),
            Err(HumanMotionError::TooFewFrames { frames: 1, min: 2 })
        );
        let mut broken = pose;
        broken[5][1] = f32::INFINITY;
        assert_eq!(
            joints_to_features(&[pose, broken, pose]),
            Err(HumanMotionError::NonFinite { frame: 1 })
        );
        assert_eq!(
            joints_to_features(&[[[0.0; 3]; JOINT_COUNT]; 4]),
            Err(HumanMotionError::DegenerateFacing { frame: 0 })
        );
        let mut collapsed = pose;
        collapsed[4] = collapsed[1];
        assert_eq!(
            joints_to_features(&[collapsed, pose]),
            Err(HumanMotionError::DegenerateBone { frame: 0, joint: 4 })
        );
    }

    #[test]
    fn skeleton_template_is_plausible() {
        let skeleton = Skeleton::default();
        assert!((skeleton.pelvis_height() - 0.93).abs() < 1e-6);
        let rest = skeleton.rest_pose();
        let lowest = rest.iter().map(|p| p[1]).fold(f32::INFINITY, f32::min);
        assert!(lowest.abs() < 1e-6);
        assert!(rest[15][1] > 1.4 && rest[20][0] > 0.0 && rest[21][0] < 0.0);
        assert!(Skeleton::new([0.1; JOINT_COUNT]).is_ok());
        let mut lengths = ADULT_BONE_LENGTHS;
        lengths[7] = -0.2;
        assert_eq!(
            Skeleton::new(lengths),
            Err(HumanMotionError::InvalidBoneLength {
                joint: 7,
                length: -0.2
            })
        );
    }

    #[test]
    fn forward_kinematics_swings_limbs_the_documented_way() {
        let skeleton = Skeleton::default();
        let mut local = [Quat::IDENTITY; JOINT_COUNT];
        local[1] = Quat::from_axis_angle([1.0, 0.0, 0.0], -0.5);
        let pose = skeleton.forward_kinematics([0.0, 1.0, 0.0], 0.0, &local);
        assert!(pose[4][2] > 0.1, "left knee should move forward");
        let turned = skeleton.forward_kinematics([0.0; 3], std::f32::consts::FRAC_PI_2, &local);
        assert!(turned[4][0] > 0.1, "after a left turn forward is +X");
    }

    #[test]
    fn quaternion_helpers_agree() {
        let q = Quat::from_axis_angle([0.0, 0.0, 2.0], std::f32::consts::FRAC_PI_2);
        let v = q.rotate([1.0, 0.0, 0.0]);
        assert!(max_abs_diff(v, [0.0, 1.0, 0.0]) < 1e-6);
        assert!(max_abs_diff(q.inverse().rotate(v), [1.0, 0.0, 0.0]) < 1e-6);
        let p = Quat::from_yaw(0.3);
        assert!(max_abs_diff((p * q).rotate(v), p.rotate(q.rotate(v))) < 1e-6);
        let opposite = Quat::between([0.0, -1.0, 0.0], [0.0, 1.0, 0.0]);
        assert!(max_abs_diff(opposite.rotate([0.0, -1.0, 0.0]), [0.0, 1.0, 0.0]) < 1e-6);
        let arc = Quat::between([0.0, 0.0, 3.0], [1.0, 0.0, 1.0]);
        let expected = std::f32::consts::FRAC_1_SQRT_2;
        assert!(max_abs_diff(arc.rotate([0.0, 0.0, 1.0]), [expected, 0.0, expected]) < 1e-6);
        assert_eq!(Quat::between([0.0; 3], [1.0, 0.0, 0.0]), Quat::IDENTITY);
        let m = Quat::from_yaw(0.4).to_matrix();
        let rotated = Quat::from_yaw(0.4).rotate([1.0, 2.0, 3.0]);
        let by_matrix: Joint = std::array::from_fn(|r| dot(m[r], [1.0, 2.0, 3.0]));
        assert!(max_abs_diff(rotated, by_matrix) < 1e-6);
    }

    #[test]
    fn chains_visit_parents_first() {
        let mut placed = [false; JOINT_COUNT];
        placed[0] = true;
        for chain in KINEMATIC_CHAINS {
            assert!(placed[chain[0]]);
            for &joint in &chain[1..] {
                assert!(!placed[joint]);
                placed[joint] = true;
            }
        }
        assert!(placed.iter().all(|&p| p));
    }
}
