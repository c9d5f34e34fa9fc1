//! BVH export of 22-joint SMPL motions, and a BVH reader that turns files back into joint
//! positions.
//!
//! Conventions of the files [`to_bvh`] writes, chosen so that Blender's importer reads them
//! with its default options:
//! - Axes are HumanML3D's (Y up, the body initially facing +Z, X the body's left), which is
//!   also the usual BVH convention: Blender's default import (forward -Z, up Y) shows the body
//!   facing the front view.
//! - Lengths are metres (import at scale 1 for metres in Blender). Angles are degrees.
//! - The hierarchy is the SMPL tree named by [`JOINT_NAMES`]: the pelvis is the ROOT with
//!   six channels, every other joint has three rotation channels, and the leaves (head,
//!   wrists, feet) end in End Sites. The ROOT's OFFSET is zero and its position channels are
//!   the pelvis's world position, so importers that add the offset and importers that replace
//!   it agree.
//! - A channel list `A B C` means the joint's rotation is `R_A * R_B * R_C` (column vectors,
//!   right-handed), the reading of Blender and of the Biovision format. The pelvis uses
//!   `Yrotation Zrotation Xrotation`: heading outermost, so turning never approaches gimbal
//!   lock, which for this order needs the body rolled 90 degrees onto its side. The other
//!   joints use `Zrotation Yrotation Xrotation`: flexion about X innermost, so that sitting,
//!   squatting, elbows and knees bent past 90 degrees, and the near-90-degree collar and neck
//!   rotations that SMPL data needs against the raw offset directions stay clear of gimbal
//!   lock, which for this order needs a 90-degree turn about the joint's own Y axis.
//! - Euler angles are unwrapped frame to frame, so a turn of several revolutions is a smooth
//!   curve instead of jumping from 180 to -180 degrees.

use std::f64::consts::{PI, TAU};
use std::fmt::Write as _;

use thiserror::Error;

use super::human::{Pose, JOINT_COUNT, JOINT_NAMES, KINEMATIC_CHAINS, RAW_OFFSETS};
use super::vec3::{self, add, cross, distance_squared, dot, norm, scale, sub, unit};

/// Rotation axes of the pelvis channels, outermost first.
pub const ROOT_ROTATION_ORDER: [Axis; 3] = [Axis::Y, Axis::Z, Axis::X];
/// Rotation axes of the channels of every joint but the pelvis, outermost first.
pub const JOINT_ROTATION_ORDER: [Axis; 3] = [Axis::Z, Axis::Y, Axis::X];

const PELVIS: usize = 0;
/// Bones shorter than this (metres) have no direction to fit a rotation to.
const BONE_EPS: f64 = 1e-6;
/// End Sites continue the last bone of a chain by this fraction of its length. Joint
/// positions say nothing about them; they only give importers a tip for the leaf bones.
const END_SITE_FRACTION: f64 = 0.5;
/// Below this cosine of the middle Euler angle the outer and inner axes coincide to within
/// 1e-7 rad, and splitting the rotation between them becomes noise.
const GIMBAL_EPS: f64 = 1e-7;
/// Error messages quote at most this many characters of an offending token.
const QUOTE_CHARS: usize = 32;

/// The rig fit and the rotation maths run in f64.
type Vec3 = vec3::Vec3<f64>;
/// Row-major rotation matrix acting on column vectors.
type Mat3 = [[f64; 3]; 3];

const IDENTITY: Mat3 = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];

#[derive(Debug, Clone, PartialEq, Error)]
pub enum BvhError {
    #[error("a motion needs at least one frame")]
    NoFrames,
    #[error("frame rate must be finite and positive, got {fps}")]
    InvalidFps { fps: f32 },
    #[error("frame {frame}: joint {joint} has a non-finite coordinate")]
    NonFinite { frame: usize, joint: usize },
    #[error("frame {frame}: the bone ending at joint {joint} has zero length")]
    DegenerateBone { frame: usize, joint: usize },
    #[error("line {line}: expected {expected}, found `{found}`")]
    Syntax {
        line: usize,
        expected: &'static str,
        found: String,
    },
    #[error("the file ends where {expected} was expected")]
    UnexpectedEnd { expected: &'static str },
    #[error("the hierarchy declares no channels")]
    NoChannels,
    #[error("frame time must be finite and positive, got {frame_time}")]
    InvalidFrameTime { frame_time: f64 },
    #[error("{frames} frames of {channels} channels do not match the {values} motion values")]
    FrameData {
        frames: usize,
        channels: usize,
        values: usize,
    },
    #[error("the file has no joint named `{name}`")]
    MissingJoint { name: &'static str },
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Axis {
    X,
    Y,
    Z,
}

impl Axis {
    fn index(self) -> usize {
        match self {
            Axis::X => 0,
            Axis::Y => 1,
            Axis::Z => 2,
        }
    }
}

/// One BVH motion channel: a translation or a rotation (degrees) along or about an axis.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Channel {
    Position(Axis),
    Rotation(Axis),
}

impl Channel {
    const ALL: [Channel; 6] = [
        Channel::Position(Axis::X),
        Channel::Position(Axis::Y),
        Channel::Position(Axis::Z),
        Channel::Rotation(Axis::X),
        Channel::Rotation(Axis::Y),
        Channel::Rotation(Axis::Z),
    ];

    /// The name a BVH file uses, e.g. `Zrotation`.
    pub fn name(self) -> &'static str {
        match self {
            Channel::Position(Axis::X) => "Xposition",
            Channel::Position(Axis::Y) => "Yposition",
            Channel::Position(Axis::Z) => "Zposition",
            Channel::Rotation(Axis::X) => "Xrotation",
            Channel::Rotation(Axis::Y) => "Yrotation",
            Channel::Rotation(Axis::Z) => "Zrotation",
        }
    }

    /// Case-insensitive, as Blender reads channel names.
    fn parse(token: &str) -> Option<Channel> {
        Self::ALL
            .into_iter()
            .find(|channel| channel.name().eq_ignore_ascii_case(token))
    }
}

/// A BVH file of the 22 SMPL joints, with the conventions of the module documentation.
///
/// Bone offsets come from the clip itself and are in metres: each bone's offset has the
/// clip's mean length of that bone. Bones that are the only child of their joint point along
/// HumanML3D's raw offset direction ([`RAW_OFFSETS`]), so that a motion built from those
/// directions has identity rotations at rest. The children of the two branching joints
/// (hips and spine1 under the pelvis, neck and collars under spine3) keep the clip's mean
/// direction seen from their parent's frame instead: these bones never change their
/// directions relative to one another, so pointing them along the raw directions (all at
/// right angles) would move the hips and shoulders of SMPL bodies by several centimetres.
/// For a clip whose branches match the raw directions both choices are the same.
///
/// Rotations come from inverse kinematics on the joint positions. A joint with one child
/// turns, relative to its parent's accumulated rotation, by the shortest arc that takes the
/// rest offset of the child bone onto the bone's actual direction; so bones carry no twist
/// that the positions do not show. A branching joint takes the rotation that best fits all
/// its child bones at once (least squares on the child positions, Horn's quaternion method),
/// which fixes its twist. Leaves have zero rotation channels. Joint positions come back
/// exactly (to float and print precision) whenever the clip keeps its bone lengths and
/// branch shapes, which holds for every motion of a rigid skeleton.
///
/// The frame time is `1 / fps` seconds. Errors: no frames, a frame rate that is not finite
/// and positive, non-finite coordinates, and bones of zero length in any frame.
pub fn to_bvh(joints: &[Pose], fps: f32) -> Result<String, BvhError> {
    validate(joints, fps)?;
    let poses: Vec<[Vec3; JOINT_COUNT]> = joints
        .iter()
        .map(|pose| pose.map(|p| p.map(f64::from)))
        .collect();
    let rig = Rig::fit(&poses);

    // About 11 characters for each of the 69 values of a frame.
    let mut out = String::with_capacity(4096 + poses.len() * 69 * 11);
    out.push_str("HIERARCHY\n");
    rig.write_joint(&mut out, PELVIS, 0);
    // Writing into a String cannot fail.
    let _ = writeln!(
        out,
        "MOTION\nFrames: {}\nFrame Time: {}",
        poses.len(),
        1.0 / f64::from(fps)
    );

    let mut previous: [Option<Vec3>; JOINT_COUNT] = [None; JOINT_COUNT];
    for pose in &poses {
        let local = rig.local_rotations(pose);
        let mut values = Vec::with_capacity(3 + 3 * JOINT_COUNT);
        values.extend(pose[PELVIS]);
        for &joint in &rig.order {
            let angles = euler_angles(local[joint], rotation_order(joint), previous[joint]);
            previous[joint] = Some(angles);
            values.extend(angles.map(f64::to_degrees));
        }
        push_numbers(&mut out, &values);
        out.push('\n');
    }
    Ok(out)
}

fn validate(joints: &[Pose], fps: f32) -> Result<(), BvhError> {
    if joints.is_empty() {
        return Err(BvhError::NoFrames);
    }
    if !(fps.is_finite() && fps > 0.0) {
        return Err(BvhError::InvalidFps { fps });
    }
    let parent = smpl_parents();
    for (frame, pose) in joints.iter().enumerate() {
        if let Some(joint) = pose.iter().position(|p| p.iter().any(|v| !v.is_finite())) {
            return Err(BvhError::NonFinite { frame, joint });
        }
        for (joint, parent) in parent.iter().enumerate() {
            let Some(parent) = *parent else { continue };
            let bone = sub(pose[joint].map(f64::from), pose[parent].map(f64::from));
            if norm(bone) <= BONE_EPS {
                return Err(BvhError::DegenerateBone { frame, joint });
            }
        }
    }
    Ok(())
}

fn rotation_order(joint: usize) -> [Axis; 3] {
    if joint == PELVIS {
        ROOT_ROTATION_ORDER
    } else {
        JOINT_ROTATION_ORDER
    }
}

fn smpl_parents() -> [Option<usize>; JOINT_COUNT] {
    let mut parent = [None; JOINT_COUNT];
    for chain in KINEMATIC_CHAINS {
        for bone in chain.windows(2) {
            parent[bone[1]] = Some(bone[0]);
        }
    }
    parent
}

/// The SMPL tree with the rest geometry of one clip.
struct Rig {
    parent: [Option<usize>; JOINT_COUNT],
    /// In increasing joint order, which is also the order of the BVH hierarchy.
    children: [Vec<usize>; JOINT_COUNT],
    /// Depth-first, parents before children: the order of the hierarchy and of the channels.
    order: Vec<usize>,
    /// Rest vector from each joint's parent to the joint, in the parent's frame.
    offsets: [Vec3; JOINT_COUNT],
}

impl Rig {
    fn fit(poses: &[[Vec3; JOINT_COUNT]]) -> Self {
        let parent = smpl_parents();
        let mut children: [Vec<usize>; JOINT_COUNT] = std::array::from_fn(|_| Vec::new());
        for (joint, parent) in parent.iter().enumerate() {
            if let Some(parent) = *parent {
                children[parent].push(joint);
            }
        }
        let mut order = Vec::with_capacity(JOINT_COUNT);
        let mut stack = vec![PELVIS];
        while let Some(joint) = stack.pop() {
            order.push(joint);
            stack.extend(children[joint].iter().rev());
        }

        let frames = poses.len() as f64;
        let bone = |pose: &[Vec3; JOINT_COUNT], joint: usize| {
            parent[joint].map_or([0.0; 3], |p| sub(pose[joint], pose[p]))
        };
        let lengths: [f64; JOINT_COUNT] = std::array::from_fn(|joint| {
            poses
                .iter()
                .map(|pose| norm(bone(pose, joint)))
                .sum::<f64>()
                / frames
        });
        let raw = |joint: usize| RAW_OFFSETS[joint].map(f64::from);
        let mut offsets: [Vec3; JOINT_COUNT] =
            std::array::from_fn(|joint| scale(raw(joint), lengths[joint]));

        for kids in children.iter().filter(|kids| kids.len() > 1) {
            // Each frame's branch orientation comes from fitting the raw directions; the
            // child directions seen from it, averaged, are the rest directions.
            let mut sums = vec![[0.0; 3]; kids.len()];
            for pose in poses {
                let directions: Vec<Vec3> = kids
                    .iter()
                    .map(|&kid| unit(bone(pose, kid)).unwrap_or([0.0; 3]))
                    .collect();
                let frame =
                    best_fit_rotation(kids.iter().map(|&kid| raw(kid)).zip(directions.clone()));
                for (sum, direction) in sums.iter_mut().zip(&directions) {
                    *sum = add(*sum, mul_vec(transpose(frame), *direction));
                }
            }
            for (&kid, sum) in kids.iter().zip(&sums) {
                let direction = unit(*sum).unwrap_or(raw(kid));
                offsets[kid] = scale(direction, lengths[kid]);
            }
        }

        Self {
            parent,
            children,
            order,
            offsets,
        }
    }

    /// Each joint's rotation relative to its parent (the world for the pelvis).
    fn local_rotations(&self, pose: &[Vec3; JOINT_COUNT]) -> [Mat3; JOINT_COUNT] {
        let mut global = [IDENTITY; JOINT_COUNT];
        let mut local = [IDENTITY; JOINT_COUNT];
        for &joint in &self.order {
            let parent_rotation = self.parent[joint].map_or(IDENTITY, |p| global[p]);
            let to_parent = transpose(parent_rotation);
            let seen_from_parent = |kid: usize| mul_vec(to_parent, sub(pose[kid], pose[joint]));
            let rotation = match self.children[joint].as_slice() {
                [] => IDENTITY,
                &[kid] => shortest_arc(self.offsets[kid], seen_from_parent(kid)),
                kids => best_fit_rotation(
                    kids.iter()
                        .map(|&kid| (self.offsets[kid], seen_from_parent(kid))),
                ),
            };
            local[joint] = rotation;
            global[joint] = mul(parent_rotation, rotation);
        }
        local
    }

    fn write_joint(&self, out: &mut String, joint: usize, depth: usize) {
        let indent = "\t".repeat(depth);
        let keyword = if depth == 0 { "ROOT" } else { "JOINT" };
        let _ = writeln!(out, "{indent}{keyword} {}\n{indent}{{", JOINT_NAMES[joint]);
        let _ = write!(out, "{indent}\tOFFSET ");
        push_numbers(out, &self.offsets[joint]);
        let mut channels = Vec::with_capacity(6);
        if joint == PELVIS {
            channels.extend([Axis::X, Axis::Y, Axis::Z].map(Channel::Position));
        }
        channels.extend(rotation_order(joint).map(Channel::Rotation));
        let _ = write!(out, "\n{indent}\tCHANNELS {}", channels.len());
        for channel in channels {
            let _ = write!(out, " {}", channel.name());
        }
        out.push('\n');
        for &kid in &self.children[joint] {
            self.write_joint(out, kid, depth + 1);
        }
        if self.children[joint].is_empty() {
            let _ = write!(out, "{indent}\tEnd Site\n{indent}\t{{\n{indent}\t\tOFFSET ");
            push_numbers(out, &scale(self.offsets[joint], END_SITE_FRACTION));
            let _ = writeln!(out, "\n{indent}\t}}");
        }
        let _ = writeln!(out, "{indent}}}");
    }
}

/// Space-separated, six decimals: micrometres and microdegrees, far below what the joint
/// positions resolve, without the exponents that some BVH readers reject.
fn push_numbers(out: &mut String, values: &[f64]) {
    for (i, value) in values.iter().enumerate() {
        if i > 0 {
            out.push(' ');
        }
        let start = out.len();
        let _ = write!(out, "{value:.6}");
        // "-0.000000" reads oddly and round-trips to the same value as "0.000000".
        let negative_zero = out[start..]
            .bytes()
            .all(|b| matches!(b, b'-' | b'0' | b'.'))
            && out.as_bytes().get(start) == Some(&b'-');
        if negative_zero {
            out.remove(start);
        }
    }
}

/// Euler angles (radians, outermost axis first) with `R = R_a(angles[0]) R_b(angles[1])
/// R_c(angles[2])` for `order = [a, b, c]` (three different axes). Of the two solutions and
/// their 2-pi shifts it returns the one closest to `previous`, or the one with the middle
/// angle in [-pi/2, pi/2] when there is no previous frame.
fn euler_angles(m: Mat3, order: [Axis; 3], previous: Option<Vec3>) -> Vec3 {
    let [i, j, k] = order.map(Axis::index);
    // +1 when (i, j, k) is a cyclic permutation of (x, y, z).
    let s = if (j + 3 - i) % 3 == 1 { 1.0 } else { -1.0 };
    let cos_middle = m[i][i].hypot(m[i][j]);
    let middle = (s * m[i][k]).atan2(cos_middle);
    let angles = if cos_middle > GIMBAL_EPS {
        [
            (-s * m[j][k]).atan2(m[k][k]),
            middle,
            (-s * m[i][j]).atan2(m[i][i]),
        ]
    } else {
        // Outer and inner axes coincide, so only their combined turn is known: keep the
        // previous inner angle and give the rest to the outer axis. Axis j is left alone by
        // the middle rotation, so column j of R R_k(-inner) is the outer rotation of e_j.
        let inner = previous.map_or(0.0, |p| p[2]);
        let outer = mul(m, axis_rotation(order[2], -inner));
        [(s * outer[k][j]).atan2(outer[j][j]), middle, inner]
    };
    let Some(previous) = previous else {
        return angles;
    };
    let [a, b, c] = angles;
    // R_i(a + pi) R_j(pi - b) R_k(c + pi) is the same rotation.
    [angles, [a + PI, PI - b, c + PI]]
        .map(|candidate| {
            let shifted: Vec3 = std::array::from_fn(|n| nearest_turn(candidate[n], previous[n]));
            (distance_squared(shifted, previous), shifted)
        })
        .into_iter()
        .min_by(|x, y| x.0.total_cmp(&y.0))
        .map_or(angles, |(_, shifted)| shifted)
}

/// `angle` plus the whole number of turns that brings it closest to `reference`.
fn nearest_turn(angle: f64, reference: f64) -> f64 {
    angle + TAU * ((reference - angle) / TAU).round()
}

fn axis_rotation(axis: Axis, angle: f64) -> Mat3 {
    let (sin, cos) = angle.sin_cos();
    match axis {
        Axis::X => [[1.0, 0.0, 0.0], [0.0, cos, -sin], [0.0, sin, cos]],
        Axis::Y => [[cos, 0.0, sin], [0.0, 1.0, 0.0], [-sin, 0.0, cos]],
        Axis::Z => [[cos, -sin, 0.0], [sin, cos, 0.0], [0.0, 0.0, 1.0]],
    }
}

/// The smallest rotation taking the direction of `from` onto the direction of `to`.
fn shortest_arc(from: Vec3, to: Vec3) -> Mat3 {
    let (Some(a), Some(b)) = (unit(from), unit(to)) else {
        return IDENTITY;
    };
    let cos = dot(a, b);
    if cos < -1.0 + 1e-12 {
        // Opposite directions: every half turn about a perpendicular axis is shortest.
        let helper = if a[0].abs() < 0.9 {
            [1.0, 0.0, 0.0]
        } else {
            [0.0, 1.0, 0.0]
        };
        let axis = unit(cross(a, helper)).unwrap_or([0.0, 0.0, 1.0]);
        return quat_to_matrix([0.0, axis[0], axis[1], axis[2]]);
    }
    let axis = cross(a, b);
    quat_to_matrix([1.0 + cos, axis[0], axis[1], axis[2]])
}

/// The rotation R maximising the sum of `target . (R rest)` over the pairs, which minimises
/// the summed squared distances `|R rest - target|^2` (Horn 1987: the quaternion is the
/// eigenvector of the largest eigenvalue of a symmetric 4x4 matrix).
fn best_fit_rotation(pairs: impl IntoIterator<Item = (Vec3, Vec3)>) -> Mat3 {
    let mut s = [[0.0; 3]; 3];
    for (rest, target) in pairs {
        for (row, r) in s.iter_mut().zip(rest) {
            for (entry, t) in row.iter_mut().zip(target) {
                *entry += r * t;
            }
        }
    }
    let [[xx, xy, xz], [yx, yy, yz], [zx, zy, zz]] = s;
    let n = [
        [xx + yy + zz, yz - zy, zx - xz, xy - yx],
        [yz - zy, xx - yy - zz, xy + yx, zx + xz],
        [zx - xz, xy + yx, -xx + yy - zz, yz + zy],
        [xy - yx, zx + xz, yz + zy, -xx - yy + zz],
    ];
    quat_to_matrix(dominant_eigenvector(n))
}

/// Cyclic Jacobi sweeps; for a 4x4 matrix a handful reach double precision.
fn dominant_eigenvector(mut a: [[f64; 4]; 4]) -> [f64; 4] {
    let mut v = [
        [1.0, 0.0, 0.0, 0.0],
        [0.0, 1.0, 0.0, 0.0],
        [0.0, 0.0, 1.0, 0.0],
        [0.0, 0.0, 0.0, 1.0],
    ];
    for _ in 0..32 {
        let mut off_diagonal = 0.0;
        let mut total = 0.0;
        for (p, row) in a.iter().enumerate() {
            for (q, value) in row.iter().enumerate() {
                total += value * value;
                if p != q {
                    off_diagonal += value * value;
                }
            }
        }
        if off_diagonal <= 1e-30 * total {
            break;
        }
        for p in 0..3 {
            for q in p + 1..4 {
                if a[p][q] == 0.0 {
                    continue;
                }
                let theta = (a[q][q] - a[p][p]) / (2.0 * a[p][q]);
                let t = theta.signum() / (theta.abs() + theta.mul_add(theta, 1.0).sqrt());
                let c = 1.0 / t.mul_add(t, 1.0).sqrt();
                let s = t * c;
                for row in a.iter_mut() {
                    let (kp, kq) = (row[p], row[q]);
                    row[p] = c * kp - s * kq;
                    row[q] = s * kp + c * kq;
                }
                let (row_p, row_q) = (a[p], a[q]);
                for (k, (&pk, &qk)) in row_p.iter().zip(&row_q).enumerate() {
                    a[p][k] = c * pk - s * qk;
                    a[q][k] = s * pk + c * qk;
                }
                for row in v.iter_mut() {
                    let (kp, kq) = (row[p], row[q]);
                    row[p] = c * kp - s * kq;
                    row[q] = s * kp + c * kq;
                }
            }
        }
    }
    let best = (0..4)
        .max_by(|&x, &y| a[x][x].total_cmp(&a[y][y]))
        .unwrap_or(0);
    v.map(|row| row[best])
}

/// Rotation matrix of the quaternion (w, x, y, z), which need not be normalised.
fn quat_to_matrix(q: [f64; 4]) -> Mat3 {
    let length = q.iter().map(|v| v * v).sum::<f64>().sqrt();
    if !(length > 0.0 && length.is_finite()) {
        return IDENTITY;
    }
    let [w, x, y, z] = q.map(|v| v / length);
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

/// One joint of a parsed BVH hierarchy.
#[derive(Debug, Clone, PartialEq)]
pub struct BvhJoint {
    pub name: String,
    /// Index of the parent in [`Bvh::joints`]; parents come before their children.
    pub parent: Option<usize>,
    pub offset: [f64; 3],
    pub channels: Vec<Channel>,
    /// Offset of the End Site, for joints that have one.
    pub end_site: Option<[f64; 3]>,
}

/// A parsed BVH file: hierarchy, frame time and the channel values of every frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Bvh {
    joints: Vec<BvhJoint>,
    frame_time: f64,
    channel_count: usize,
    /// Frame after frame, `channel_count` values each.
    values: Vec<f64>,
}

impl Bvh {
    /// Reads a BVH file of any skeleton (one ROOT). Keywords and channel names are
    /// case-insensitive; the motion values may be split across lines in any way, but their
    /// number must be the frame count times the channel count.
    pub fn parse(text: &str) -> Result<Self, BvhError> {
        let mut tokens = Tokens::new(text);
        tokens.keyword("HIERARCHY")?;
        tokens.keyword("ROOT")?;
        let mut joints: Vec<BvhJoint> = Vec::new();
        // Joints whose closing brace is still to come. An explicit stack rather than
        // recursion, so that deeply nested input cannot overflow the call stack.
        let mut open: Vec<usize> = Vec::new();
        let mut name = tokens.next("a joint name")?.1;
        'hierarchy: loop {
            tokens.keyword("{")?;
            tokens.keyword("OFFSET")?;
            let offset = tokens.vec3()?;
            tokens.keyword("CHANNELS")?;
            let count = tokens.count("a channel count")?;
            let mut channels = Vec::new();
            for _ in 0..count {
                let (line, token) = tokens.next("a channel name")?;
                channels.push(
                    Channel::parse(token).ok_or_else(|| syntax(line, "a channel name", token))?,
                );
            }
            joints.push(BvhJoint {
                name: name.to_owned(),
                parent: open.last().copied(),
                offset,
                channels,
                end_site: None,
            });
            open.push(joints.len() - 1);
            loop {
                const ITEM: &str = "JOINT, End Site or `}`";
                let (line, token) = tokens.next(ITEM)?;
                if token.eq_ignore_ascii_case("JOINT") {
                    name = tokens.next("a joint name")?.1;
                    continue 'hierarchy;
                } else if token.eq_ignore_ascii_case("End") {
                    tokens.keyword("Site")?;
                    tokens.keyword("{")?;
                    tokens.keyword("OFFSET")?;
                    let end_site = tokens.vec3()?;
                    tokens.keyword("}")?;
                    if let Some(joint) = open.last().and_then(|&j| joints.get_mut(j)) {
                        joint.end_site = Some(end_site);
                    }
                } else if token == "}" {
                    open.pop();
                    if open.is_empty() {
                        break 'hierarchy;
                    }
                } else {
                    return Err(syntax(line, ITEM, token));
                }
            }
        }

        tokens.keyword("MOTION")?;
        tokens.keyword("Frames:")?;
        let frames = tokens.count("a frame count")?;
        tokens.keyword("Frame")?;
        tokens.keyword("Time:")?;
        let frame_time = tokens.number("a frame time")?;
        if frame_time <= 0.0 {
            return Err(BvhError::InvalidFrameTime { frame_time });
        }
        let channel_count: usize = joints.iter().map(|joint| joint.channels.len()).sum();
        if channel_count == 0 {
            return Err(BvhError::NoChannels);
        }
        let mut values = Vec::new();
        while let Some(value) = tokens.try_number("a motion value")? {
            values.push(value);
        }
        if frames.checked_mul(channel_count) != Some(values.len()) {
            return Err(BvhError::FrameData {
                frames,
                channels: channel_count,
                values: values.len(),
            });
        }
        Ok(Self {
            joints,
            frame_time,
            channel_count,
            values,
        })
    }

    /// Joints in file order, which is also the order of their channels in each frame.
    pub fn joints(&self) -> &[BvhJoint] {
        &self.joints
    }

    /// Seconds per frame.
    pub fn frame_time(&self) -> f64 {
        self.frame_time
    }

    pub fn channel_count(&self) -> usize {
        self.channel_count
    }

    pub fn frame_count(&self) -> usize {
        self.values.len() / self.channel_count
    }

    /// The channel values of each frame, in file order.
    pub fn frames(&self) -> impl Iterator<Item = &[f64]> + '_ {
        self.values.chunks_exact(self.channel_count)
    }

    /// World positions of every joint (file order) in every frame, by forward kinematics.
    ///
    /// A joint sits at its parent's position plus its offset turned by the parent's
    /// accumulated rotation; its own rotation is the product of its rotation channels in
    /// file order. Position channels replace the offset's coordinate on their axis, so the
    /// root's position channels are its world position, as Blender reads them.
    pub fn joint_positions(&self) -> Vec<Vec<[f64; 3]>> {
        self.frames()
            .map(|frame| {
                let mut values = frame.iter().copied();
                let mut positions: Vec<Vec3> = Vec::with_capacity(self.joints.len());
                let mut rotations: Vec<Mat3> = Vec::with_capacity(self.joints.len());
                for joint in &self.joints {
                    let mut translation = joint.offset;
                    let mut rotation = IDENTITY;
                    for channel in &joint.channels {
                        let value = values.next().unwrap_or(0.0);
                        match channel {
                            Channel::Position(axis) => translation[axis.index()] = value,
                            Channel::Rotation(axis) => {
                                rotation = mul(rotation, axis_rotation(*axis, value.to_radians()));
                            }
                        }
                    }
                    let parent = joint
                        .parent
                        .and_then(|p| Some((*positions.get(p)?, *rotations.get(p)?)));
                    let (position, global) = match parent {
                        Some((origin, frame)) => (
                            add(origin, mul_vec(frame, translation)),
                            mul(frame, rotation),
                        ),
                        None => (translation, rotation),
                    };
                    positions.push(position);
                    rotations.push(global);
                }
                positions
            })
            .collect()
    }

    /// The 22 SMPL joint positions of every frame, found by their [`JOINT_NAMES`].
    pub fn to_poses(&self) -> Result<Vec<Pose>, BvhError> {
        let mut index = [0; JOINT_COUNT];
        for (slot, name) in index.iter_mut().zip(JOINT_NAMES) {
            *slot = self
                .joints
                .iter()
                .position(|joint| joint.name == name)
                .ok_or(BvhError::MissingJoint { name })?;
        }
        Ok(self
            .joint_positions()
            .iter()
            .map(|positions| index.map(|i| positions[i].map(|v| v as f32)))
            .collect())
    }
}

fn syntax(line: usize, expected: &'static str, found: &str) -> BvhError {
    BvhError::Syntax {
        line,
        expected,
        found: found.chars().take(QUOTE_CHARS).collect(),
    }
}

/// Whitespace-separated tokens with their 1-based line numbers.
struct Tokens<'a> {
    tokens: Vec<(usize, &'a str)>,
    next: usize,
}

impl<'a> Tokens<'a> {
    fn new(text: &'a str) -> Self {
        let tokens = text
            .lines()
            .enumerate()
            .flat_map(|(i, line)| line.split_whitespace().map(move |token| (i + 1, token)))
            .collect();
        Self { tokens, next: 0 }
    }

    fn next(&mut self, expected: &'static str) -> Result<(usize, &'a str), BvhError> {
        let token = self
            .tokens
            .get(self.next)
            .copied()
            .ok_or(BvhError::UnexpectedEnd { expected })?;
        self.next += 1;
        Ok(token)
    }

    fn keyword(&mut self, word: &'static str) -> Result<(), BvhError> {
        let (line, token) = self.next(word)?;
        if token.eq_ignore_ascii_case(word) {
            Ok(())
        } else {
            Err(syntax(line, word, token))
        }
    }

    fn number(&mut self, expected: &'static str) -> Result<f64, BvhError> {
        self.try_number(expected)?
            .ok_or(BvhError::UnexpectedEnd { expected })
    }

    /// `None` at the end of the file; non-finite numbers are errors.
    fn try_number(&mut self, expected: &'static str) -> Result<Option<f64>, BvhError> {
        let Some(&(line, token)) = self.tokens.get(self.next) else {
            return Ok(None);
        };
        self.next += 1;
        match token.parse::<f64>() {
            Ok(value) if value.is_finite() => Ok(Some(value)),
            _ => Err(syntax(line, expected, token)),
        }
    }

    fn count(&mut self, expected: &'static str) -> Result<usize, BvhError> {
        let (line, token) = self.next(expected)?;
        token.parse().map_err(|_| syntax(line, expected, token))
    }

    fn vec3(&mut self) -> Result<Vec3, BvhError> {
        const COORDINATE: &str = "an offset coordinate";
        Ok([
            self.number(COORDINATE)?,
            self.number(COORDINATE)?,
            self.number(COORDINATE)?,
        ])
    }
}

fn mul(a: Mat3, b: Mat3) -> Mat3 {
    std::array::from_fn(|r| std::array::from_fn(|c| (0..3).map(|k| a[r][k] * b[k][c]).sum()))
}

fn mul_vec(m: Mat3, v: Vec3) -> Vec3 {
    m.map(|row| dot(row, v))
}

fn transpose(m: Mat3) -> Mat3 {
    std::array::from_fn(|r| std::array::from_fn(|c| m[c][r]))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::motion::human::{Joint, Quat, Skeleton, ADULT_BONE_LENGTHS, FPS};

    const TOLERANCE: f32 = 1e-3;

    fn max_error(a: &[Pose], b: &[Pose]) -> f32 {
        assert_eq!(a.len(), b.len());
        a.iter()
            .flatten()
            .flatten()
            .zip(b.iter().flatten().flatten())
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f32::max)
    }

    fn reconstruct(joints: &[Pose]) -> (Bvh, Vec<Pose>) {
        let bvh = Bvh::parse(&to_bvh(joints, FPS).unwrap()).unwrap();
        let poses = bvh.to_poses().unwrap();
        (bvh, poses)
    }

    fn turn(axis: Joint, angle: f32) -> Quat {
        Quat::from_axis_angle(axis, angle)
    }

    /// Local rotations on every joint and about every axis, twists included, for a body that
    /// walks a circle at 1.2 m/s while turning 2 rad/s (more than two revolutions in 150
    /// frames) and bobs up and down.
    fn walk_in_circles(frames: usize) -> Vec<[Quat; JOINT_COUNT]> {
        (0..frames)
            .map(|t| {
                let phase = std::f32::consts::TAU * t as f32 / FPS;
                let (s, c) = phase.sin_cos();
                let mut local = [Quat::IDENTITY; JOINT_COUNT];
                local[0] = turn([0.3, 0.2, 1.0], 0.2 * s);
                local[1] = turn([1.0, 0.3, 0.2], -0.7 * s);
                local[2] = turn([1.0, -0.2, 0.4], 0.7 * s);
                local[3] = turn([0.2, 1.0, 0.1], 0.3 * c);
                local[4] = turn([1.0, 0.0, 0.1], 0.6 * (1.0 - c));
                local[5] = turn([1.0, 0.1, 0.0], 0.6 * (1.0 + c));
                local[6] = turn([0.0, 0.2, 1.0], 0.2 * s);
                local[7] = turn([1.0, 1.0, 0.0], 0.4 * s);
                local[8] = turn([1.0, -0.5, 0.3], -0.4 * c);
                local[9] = turn([0.1, 1.0, 0.0], 0.5 * s);
                local[12] = turn([1.0, 0.2, 0.0], 0.3 * c);
                local[13] = turn([0.0, 0.3, 1.0], 0.2 * s);
                local[14] = turn([0.2, 0.0, 1.0], -0.2 * c);
                local[15] = turn([0.0, 1.0, 0.0], 0.8 * s);
                local[16] = turn([0.3, 0.1, 1.0], 1.3 * s);
                local[17] = turn([1.0, 0.2, -0.6], 1.1 * c);
                local[18] = turn([1.0, 0.3, 0.0], -1.2 - 0.8 * s);
                local[19] = turn([1.0, -0.1, 0.2], -2.0 * (1.0 + c) / 2.0);
                local[20] = turn([0.0, 0.0, 1.0], 0.5 * c);
                local[21] = turn([1.0, 0.0, 0.0], 0.5 * s);
                local
            })
            .collect()
    }

    fn procedural_motion(frames: usize) -> Vec<Pose> {
        let skeleton = Skeleton::default();
        let dt = 1.0 / FPS;
        let (mut x, mut z, mut yaw) = (0.4f32, -1.3f32, 0.7f32);
        walk_in_circles(frames)
            .iter()
            .enumerate()
            .map(|(t, local)| {
                let bob = 0.03 * (std::f32::consts::TAU * 2.0 * t as f32 / FPS).cos();
                let pose = skeleton.forward_kinematics([x, 0.93 + bob, z], yaw, local);
                x += 1.2 * dt * yaw.sin();
                z += 1.2 * dt * yaw.cos();
                yaw += 2.0 * dt;
                pose
            })
            .collect()
    }

    #[test]
    fn procedural_motion_round_trips() {
        let joints = procedural_motion(150);
        let (bvh, poses) = reconstruct(&joints);
        assert_eq!(bvh.frame_count(), 150);
        let error = max_error(&poses, &joints);
        eprintln!("procedural motion: max reconstruction error {error:e} m");
        assert!(error < TOLERANCE, "reconstruction error {error} m");
    }

    #[test]
    fn rest_pose_round_trips_with_zero_rotations() {
        let rest = Skeleton::default().rest_pose();
        let (bvh, poses) = reconstruct(&[rest; 3]);
        let error = max_error(&poses, &[rest; 3]);
        eprintln!("rest pose: max reconstruction error {error:e} m");
        assert!(error < TOLERANCE, "reconstruction error {error} m");
        for frame in bvh.frames() {
            let root = [0.0, f64::from(rest[0][1]), 0.0];
            assert!(distance_squared(frame[..3].try_into().unwrap(), root) < 1e-12);
            assert!(frame[3..].iter().all(|&angle| angle == 0.0), "{frame:?}");
        }
    }

    #[test]
    fn header_matches_the_motion() {
        let joints = procedural_motion(41);
        let text = to_bvh(&joints, FPS).unwrap();
        let bvh = Bvh::parse(&text).unwrap();
        assert_eq!(bvh.frame_count(), 41);
        assert_eq!(bvh.frame_time(), 0.05);
        assert_eq!(bvh.joints().len(), JOINT_COUNT);
        assert_eq!(bvh.channel_count(), 6 + 3 * 21);
        let mut names: Vec<&str> = bvh.joints().iter().map(|j| j.name.as_str()).collect();
        assert_eq!(names[0], "pelvis");
        names.sort_unstable();
        let mut expected = JOINT_NAMES.to_vec();
        expected.sort_unstable();
        assert_eq!(names, expected);

        let parents = smpl_parents();
        for joint in bvh.joints() {
            let smpl = JOINT_NAMES.iter().position(|n| *n == joint.name).unwrap();
            let parent = joint.parent.map(|p| bvh.joints()[p].name.as_str());
            assert_eq!(parent, parents[smpl].map(|p| JOINT_NAMES[p]));
            let leaf = [10, 11, 15, 20, 21].contains(&smpl);
            assert_eq!(joint.end_site.is_some(), leaf, "{}", joint.name);
            let rotations: Vec<Channel> = rotation_order(smpl).map(Channel::Rotation).into();
            if smpl == PELVIS {
                assert_eq!(joint.offset, [0.0; 3]);
                assert_eq!(
                    joint.channels[..3],
                    [Axis::X, Axis::Y, Axis::Z].map(Channel::Position)
                );
                assert_eq!(joint.channels[3..], rotations[..]);
            } else {
                assert_eq!(joint.channels, rotations);
            }
        }

        // Blender's importer reads line by line: one statement per line, one frame per line.
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(
            lines[..4],
            [
                "HIERARCHY",
                "ROOT pelvis",
                "{",
                "\tOFFSET 0.000000 0.000000 0.000000"
            ]
        );
        let motion = lines.iter().position(|l| *l == "MOTION").unwrap();
        assert_eq!(lines[motion + 1], "Frames: 41");
        assert_eq!(lines[motion + 2], "Frame Time: 0.05");
        assert_eq!(lines.len(), motion + 3 + 41);
        for line in &lines[motion + 3..] {
            assert_eq!(line.split(' ').count(), 69);
        }
        for (i, line) in lines[..motion].iter().enumerate() {
            let words: Vec<&str> = line.split_whitespace().collect();
            match words[0] {
                "ROOT" | "JOINT" => assert_eq!(lines[i + 1].trim(), "{"),
                "End" => assert_eq!(words, ["End", "Site"]),
                "{" | "}" => assert_eq!(words.len(), 1),
                "OFFSET" => assert_eq!(words.len(), 4),
                "CHANNELS" => assert_eq!(words.len(), 2 + words[1].parse::<usize>().unwrap()),
                "HIERARCHY" => assert_eq!(i, 0),
                other => panic!("unexpected line start {other}"),
            }
        }
        assert!(lines[motion + 3..]
            .iter()
            .all(|line| line.bytes().all(|b| b" -.0123456789".contains(&b))));
    }

    #[test]
    fn offsets_are_mean_bone_lengths_along_raw_directions() {
        let mut lengths = ADULT_BONE_LENGTHS;
        lengths[4] = 0.51;
        lengths[13] = 0.21;
        let skeleton = Skeleton::new(lengths).unwrap();
        let joints: Vec<Pose> = walk_in_circles(30)
            .iter()
            .map(|local| skeleton.forward_kinematics([0.0, 1.0, 0.0], 0.3, local))
            .collect();
        let (bvh, poses) = reconstruct(&joints);
        assert!(max_error(&poses, &joints) < TOLERANCE);
        for joint in &bvh.joints()[1..] {
            let smpl = JOINT_NAMES.iter().position(|n| *n == joint.name).unwrap();
            let expected = RAW_OFFSETS[smpl].map(|d| f64::from(d * lengths[smpl]));
            let error = distance_squared(joint.offset, expected).sqrt();
            assert!(
                error < 1e-5,
                "{}: {:?} vs {expected:?}",
                joint.name,
                joint.offset
            );
        }
    }

    /// Forward kinematics with arbitrary rest offsets, for bodies shaped like SMPL's.
    fn free_forward_kinematics(
        offsets: &[Joint; JOINT_COUNT],
        root: Joint,
        local: &[Quat; JOINT_COUNT],
    ) -> Pose {
        let mut global = [Quat::IDENTITY; JOINT_COUNT];
        global[0] = local[0];
        let mut pose = [root; JOINT_COUNT];
        for chain in KINEMATIC_CHAINS {
            for bone in chain.windows(2) {
                let (parent, child) = (bone[0], bone[1]);
                let step = global[parent].rotate(offsets[child]);
                pose[child] = std::array::from_fn(|k| pose[parent][k] + step[k]);
                global[child] = global[parent] * local[child];
            }
        }
        pose
    }

    /// Approximate SMPL neutral rest joints (T pose): the hips sit 8 cm below the pelvis and
    /// the collars 11 cm above spine3, far from the raw directions' right angles.
    const SMPL_REST: [Joint; JOINT_COUNT] = [
        [-0.002, -0.241, 0.029],
        [0.059, -0.322, 0.032],
        [-0.060, -0.331, 0.032],
        [0.004, -0.114, 0.000],
        [0.104, -0.704, 0.019],
        [-0.105, -0.708, 0.015],
        [0.009, 0.024, 0.029],
        [0.087, -1.114, -0.026],
        [-0.087, -1.118, -0.020],
        [0.002, 0.078, 0.030],
        [0.120, -1.172, 0.093],
        [-0.121, -1.172, 0.097],
        [0.000, 0.288, -0.015],
        [0.077, 0.191, 0.002],
        [-0.081, 0.189, -0.005],
        [0.007, 0.390, 0.035],
        [0.172, 0.228, -0.016],
        [-0.177, 0.228, -0.020],
        [0.429, 0.213, -0.039],
        [-0.431, 0.215, -0.038],
        [0.678, 0.222, -0.046],
        [-0.681, 0.223, -0.045],
    ];

    fn smpl_like_motion(frames: usize) -> Vec<Pose> {
        let parents = smpl_parents();
        let offsets: [Joint; JOINT_COUNT] = std::array::from_fn(|j| {
            parents[j].map_or([0.0; 3], |p| {
                std::array::from_fn(|k| SMPL_REST[j][k] - SMPL_REST[p][k])
            })
        });
        walk_in_circles(frames)
            .iter()
            .enumerate()
            .map(|(t, local)| {
                let mut local = *local;
                local[0] = Quat::from_yaw(0.1 * t as f32) * local[0];
                free_forward_kinematics(&offsets, [0.02 * t as f32, 0.9, 0.0], &local)
            })
            .collect()
    }

    #[test]
    fn smpl_shaped_body_round_trips() {
        let joints = smpl_like_motion(60);
        let (bvh, poses) = reconstruct(&joints);
        let error = max_error(&poses, &joints);
        eprintln!("SMPL-shaped body: max reconstruction error {error:e} m");
        assert!(error < TOLERANCE, "reconstruction error {error} m");
        let left_hip = bvh.joints().iter().find(|j| j.name == "left_hip").unwrap();
        assert!(
            left_hip.offset[1] < -0.07,
            "hips keep their height {:?}",
            left_hip.offset
        );
    }

    #[test]
    fn jittery_joints_stay_close() {
        // Generated motions do not keep their bone lengths exactly; 5 mm of jitter per
        // coordinate is worse than the models' typical output.
        let mut seed = 0x2545_f491_4f6c_dd1d_u64;
        let mut noise = || {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            (seed >> 40) as f32 / (1u64 << 24) as f32 * 0.01 - 0.005
        };
        let joints: Vec<Pose> = smpl_like_motion(60)
            .iter()
            .map(|pose| pose.map(|p| p.map(|v| v + noise())))
            .collect();
        let (_, poses) = reconstruct(&joints);
        let error = max_error(&poses, &joints);
        let mean = poses
            .iter()
            .flatten()
            .zip(joints.iter().flatten())
            .map(|(a, b)| {
                let d: Vec3 = std::array::from_fn(|k| f64::from(a[k] - b[k]));
                norm(d)
            })
            .sum::<f64>()
            / (60 * JOINT_COUNT) as f64;
        eprintln!("5 mm jitter: max coordinate error {error:e} m, mean joint error {mean:e} m");
        assert!(error < 0.05, "reconstruction error {error} m");
    }

    #[test]
    fn gimbal_lock_poses_round_trip() {
        let skeleton = Skeleton::default();
        let half_pi = std::f32::consts::FRAC_PI_2;
        let mut frames = Vec::new();
        for t in 0..20 {
            // Through the singular angles of both orders: the pelvis rolls onto its side and
            // an ankle turns 90 degrees about its own Y axis.
            let angle = half_pi * (t as f32 / 10.0);
            let mut local = [Quat::IDENTITY; JOINT_COUNT];
            local[0] = turn([0.0, 0.0, 1.0], angle) * turn([1.0, 0.0, 0.0], 0.1);
            local[7] = turn([0.0, 1.0, 0.0], angle);
            local[10] = turn([1.0, 0.0, 0.0], 0.2);
            local[16] = turn([0.0, 1.0, 0.0], half_pi) * turn([1.0, 0.0, 0.0], angle);
            local[18] = turn([1.0, 0.0, 0.0], -2.0 * angle);
            frames.push(skeleton.forward_kinematics([0.0, 1.0, 0.0], 0.3 * t as f32, &local));
        }
        let (_, poses) = reconstruct(&frames);
        let error = max_error(&poses, &frames);
        eprintln!("gimbal-lock poses: max reconstruction error {error:e} m");
        assert!(error < TOLERANCE, "reconstruction error {error} m");
    }

    #[test]
    fn heading_is_unwrapped_across_turns() {
        let joints = procedural_motion(150);
        let (bvh, _) = reconstruct(&joints);
        let yaw: Vec<f64> = bvh.frames().map(|frame| frame[3]).collect();
        assert!(yaw.windows(2).all(|w| (w[1] - w[0]).abs() < 30.0));
        assert!(
            yaw[149] - yaw[0] > 720.0,
            "turned {} degrees",
            yaw[149] - yaw[0]
        );
        for frame in bvh.frames().collect::<Vec<_>>().windows(2) {
            for (a, b) in frame[0][3..].iter().zip(&frame[1][3..]) {
                assert!((a - b).abs() < 90.0, "{a} -> {b}");
            }
        }
    }

    fn compose(order: [Axis; 3], angles: Vec3) -> Mat3 {
        (0..3).fold(IDENTITY, |m, n| mul(m, axis_rotation(order[n], angles[n])))
    }

    fn matrix_error(a: Mat3, b: Mat3) -> f64 {
        a.iter()
            .flatten()
            .zip(b.iter().flatten())
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f64::max)
    }

    #[test]
    fn euler_angles_rebuild_the_rotation_in_every_order() {
        let axes = [Axis::X, Axis::Y, Axis::Z];
        let mut orders = Vec::new();
        for a in axes {
            for b in axes {
                for c in axes {
                    if a != b && b != c && a != c {
                        orders.push([a, b, c]);
                    }
                }
            }
        }
        assert_eq!(orders.len(), 6);
        let half_pi = std::f64::consts::FRAC_PI_2;
        let samples = [
            [0.3, -0.4, 1.2],
            [-2.9, 1.1, 3.0],
            [0.2, half_pi, -0.7],
            [1.0, -half_pi, 0.4],
            [0.1, half_pi - 1e-9, 0.2],
            [0.0, 0.0, 0.0],
            [PI, 0.0, -PI],
        ];
        for order in orders {
            for angles in samples {
                let m = compose(order, angles);
                let found = euler_angles(m, order, None);
                assert!(found[1].abs() <= half_pi + 1e-12);
                assert!(
                    matrix_error(compose(order, found), m) < 1e-9,
                    "{order:?} {angles:?}"
                );
                let [a, b, c] = angles;
                let alternate = compose(order, [a + PI, PI - b, c + PI]);
                assert!(matrix_error(alternate, m) < 1e-12, "{order:?}");
                let near = euler_angles(m, order, Some([a + 4.0 * PI, b, c - 2.0 * PI]));
                assert!(matrix_error(compose(order, near), m) < 1e-9);
                if (b.abs() - half_pi).abs() > 1e-6 {
                    assert!(distance_squared(near, [a + 4.0 * PI, b, c - 2.0 * PI]) < 1e-18);
                } else {
                    // In gimbal lock the inner angle stays where the previous frame had it.
                    assert!(
                        (near[2] - (c - 2.0 * PI)).abs() < 1e-12,
                        "{order:?} {near:?}"
                    );
                }
            }
        }
    }

    #[test]
    fn rotation_fits_recover_known_rotations() {
        let truth = compose([Axis::Z, Axis::Y, Axis::X], [0.7, -1.1, 2.5]);
        let rest = [[1.0, 0.0, 0.0], [-1.0, 0.2, 0.0], [0.0, 1.0, 0.3]];
        let fit = best_fit_rotation(rest.map(|r| (r, mul_vec(truth, r))));
        assert!(matrix_error(fit, truth) < 1e-12);
        let half_turn = compose([Axis::Y, Axis::Z, Axis::X], [PI, 0.0, 0.0]);
        let fit = best_fit_rotation(rest.map(|r| (r, mul_vec(half_turn, r))));
        assert!(matrix_error(fit, half_turn) < 1e-12);

        let arc = shortest_arc([0.0, -2.0, 0.0], [0.0, 0.0, 1.0]);
        assert!(matrix_error(arc, axis_rotation(Axis::X, -std::f64::consts::FRAC_PI_2)) < 1e-12);
        let opposite = shortest_arc([0.0, 1.0, 0.0], [0.0, -3.0, 0.0]);
        assert!(distance_squared(mul_vec(opposite, [0.0, 1.0, 0.0]), [0.0, -1.0, 0.0]) < 1e-24);
    }

    #[test]
    fn reader_follows_the_blender_channel_convention() {
        // Zrotation 90 then Xrotation 90 means R = Rz(90) Rx(90), which takes +Y to +Z;
        // the opposite product would give -X.
        let text = "HIERARCHY\nROOT hips\n{\n OFFSET 5 5 5\n CHANNELS 6 Xposition Yposition \
                    Zposition Zrotation Xrotation Yrotation\n JOINT spine\n {\n  OFFSET 0 1 0\n  \
                    CHANNELS 3 zrotation xrotation yrotation\n  End Site\n  {\n   OFFSET 0 1 0\n  \
                    }\n }\n}\nMOTION\nFrames: 2\nFrame Time: 0.1\n1 2 3 0 0 0 0 0 0\n\
                    1 2 3 90 90 0\n0 0 0\n";
        let bvh = Bvh::parse(text).unwrap();
        assert_eq!(bvh.frame_count(), 2);
        assert_eq!(bvh.joints()[1].end_site, Some([0.0, 1.0, 0.0]));
        let positions = bvh.joint_positions();
        assert_eq!(positions[0][0], [1.0, 2.0, 3.0]);
        assert_eq!(positions[0][1], [1.0, 3.0, 3.0]);
        let spine = positions[1][1];
        assert!(
            distance_squared(spine, [1.0, 2.0, 4.0]) < 1e-24,
            "{spine:?}"
        );
        assert_eq!(
            bvh.to_poses(),
            Err(BvhError::MissingJoint { name: "pelvis" })
        );
    }

    #[test]
    fn bad_motions_are_rejected() {
        let rest = Skeleton::default().rest_pose();
        assert_eq!(to_bvh(&[], FPS), Err(BvhError::NoFrames));
        for fps in [0.0, -20.0, f32::NAN, f32::INFINITY] {
            assert!(matches!(
                to_bvh(&[rest], fps),
                Err(BvhError::InvalidFps { .. })
            ));
        }
        let mut broken = rest;
        broken[5][2] = f32::NAN;
        assert_eq!(
            to_bvh(&[rest, rest, broken], FPS),
            Err(BvhError::NonFinite { frame: 2, joint: 5 })
        );
        let mut collapsed = rest;
        collapsed[4] = collapsed[1];
        assert_eq!(
            to_bvh(&[rest, collapsed], FPS),
            Err(BvhError::DegenerateBone { frame: 1, joint: 4 })
        );
        assert_eq!(
            to_bvh(&[[[0.0; 3]; JOINT_COUNT]], FPS),
            Err(BvhError::DegenerateBone { frame: 0, joint: 1 })
        );
    }

    #[test]
    fn malformed_files_are_rejected() {
        let text = to_bvh(&procedural_motion(2), FPS).unwrap();
        let motion = text.find("MOTION").unwrap();
        // Every cut inside the hierarchy is an error, and no cut anywhere panics.
        for (cut, _) in text.char_indices() {
            let result = Bvh::parse(&text[..cut]);
            if cut < motion + 20 {
                assert!(result.is_err(), "a file cut at {cut} parsed");
            }
        }
        let replace = |from: &str, to: &str| Bvh::parse(&text.replacen(from, to, 1));
        assert!(matches!(
            replace("Frames: 2", "Frames: 3"),
            Err(BvhError::FrameData {
                frames: 3,
                channels: 69,
                values: 138
            })
        ));
        assert!(matches!(
            replace("Frames: 2", "Frames: 18446744073709551615"),
            Err(BvhError::FrameData { .. })
        ));
        assert!(matches!(
            replace("Frames: 2", "Frames: -1"),
            Err(BvhError::Syntax {
                expected: "a frame count",
                ..
            })
        ));
        assert!(matches!(
            replace("Frame Time: 0.05", "Frame Time: 0"),
            Err(BvhError::InvalidFrameTime { .. })
        ));
        assert!(matches!(
            replace("Xposition", "Wposition"),
            Err(BvhError::Syntax {
                line: 5,
                expected: "a channel name",
                ..
            })
        ));
        assert!(matches!(
            replace("HIERARCHY", "HIERARCH"),
            Err(BvhError::Syntax { line: 1, .. })
        ));
        let last_value = text.trim_end().rsplit(' ').next().unwrap();
        let end = text.trim_end().len() - last_value.len();
        let nan = format!("{}NaN\n", &text[..end]);
        assert!(matches!(
            Bvh::parse(&nan),
            Err(BvhError::Syntax {
                expected: "a motion value",
                ..
            })
        ));
        let long = format!("{}{}\n", &text[..end], "x".repeat(10_000));
        match Bvh::parse(&long) {
            Err(BvhError::Syntax { found, .. }) => assert_eq!(found.len(), QUOTE_CHARS),
            other => panic!("{other:?}"),
        }
        let no_channels =
            "HIERARCHY\nROOT a\n{\nOFFSET 0 0 0\nCHANNELS 0\n}\nMOTION\nFrames: 5\nFrame Time: 1\n";
        assert_eq!(Bvh::parse(no_channels), Err(BvhError::NoChannels));
        let deep = format!(
            "HIERARCHY\nROOT a\n{}",
            "{\nOFFSET 0 0 0\nCHANNELS 0\nJOINT b\n".repeat(100_000)
        );
        assert!(matches!(
            Bvh::parse(&deep),
            Err(BvhError::UnexpectedEnd { .. })
        ));
    }
}
