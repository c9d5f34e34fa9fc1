//! Joint positions to HumanML3D features: canonicalisation of the clip, the smoothed root
//! heading, and HumanML3D's inverse kinematics for the 6-D rotations.

use std::f64::consts::{PI, TAU};

use super::layout::{
    heading_rotations, FOOT_CONTACT_THRESHOLD, LEFT_FOOT_JOINTS, RIGHT_FOOT_JOINTS,
};
use super::skeleton::{
    KINEMATIC_CHAINS, LEFT_HIP, LEFT_SHOULDER, RAW_OFFSETS, RIGHT_HIP, RIGHT_SHOULDER,
};
use super::{HumanMotionError, Pose, Quat, FEATURE_DIM, JOINT_COUNT};
use crate::motion::vec3::{dot, norm, sub};

const FACING_SIGMA_FRAMES: f64 = 20.0;
/// scipy's `gaussian_filter1d` default, which HumanML3D relies on.
const GAUSSIAN_TRUNCATE: f64 = 4.0;
const DIRECTION_EPS: f64 = 1e-6;
const BONE_EPS: f32 = 1e-6;

/// HumanML3D's normalisation: lowest joint of the clip on the floor (y = 0), the first frame's
/// root at x = z = 0, and the whole clip turned about Y so that the first frame faces +Z.
pub fn canonicalize(joints: &[Pose]) -> Result<Vec<Pose>, HumanMotionError> {
    let first = joints
        .first()
        .ok_or(HumanMotionError::TooFewFrames { frames: 0, min: 1 })?;
    check_finite(joints)?;
    let [fx, fz] = nearest_facings(joints)[0];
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

/// The horizontal facing of each frame, taken from the nearest frame (itself first, the earlier
/// one on ties) whose hips and shoulders give one; +Z when no frame does. HumanML3D divides by
/// zero on such frames (all joints at one point, a body lying along the vertical); any finite
/// clip gets features here, and clips HumanML3D can orient are unaffected.
fn nearest_facings(poses: &[Pose]) -> Vec<[f64; 2]> {
    let horizontal: Vec<Option<[f64; 2]>> = poses
        .iter()
        .map(|pose| facing(pose).filter(|f| f[0].hypot(f[1]) > DIRECTION_EPS))
        .collect();
    let mut before = vec![None; poses.len()];
    let mut last = None;
    for (i, f) in horizontal.iter().enumerate() {
        last = f.map(|f| (i, f)).or(last);
        before[i] = last;
    }
    let mut after = None;
    let mut nearest = vec![[0.0, 1.0]; poses.len()];
    for i in (0..poses.len()).rev() {
        after = horizontal[i].map(|f| (i, f)).or(after);
        nearest[i] = match (before[i], after) {
            (Some((b, fb)), Some((a, fa))) => {
                if i - b <= a - i {
                    fb
                } else {
                    fa
                }
            }
            (Some((_, f)), None) | (None, Some((_, f))) => f,
            (None, None) => [0.0, 1.0],
        };
    }
    nearest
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
    let half_angles = root_half_angle_velocities(&canonical);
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
        for local in &local_rotations(now, rotation)[1..] {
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
fn root_half_angle_velocities(canonical: &[Pose]) -> Vec<f32> {
    let fallback = nearest_facings(canonical);
    let forward: Vec<[f64; 2]> = canonical
        .iter()
        .zip(&fallback)
        .map(|(pose, &nearest)| facing(pose).unwrap_or(nearest))
        .collect();
    // Root rotation angle: the yaw that turns the smoothed facing into +Z (where facings that
    // cancel out leave no direction, the frame's own).
    let yaws: Vec<f64> = smooth_nearest(&forward, FACING_SIGMA_FRAMES)
        .iter()
        .zip(&fallback)
        .map(|(&[x, z], &[fx, fz])| {
            if x.hypot(z) > DIRECTION_EPS {
                -(x.atan2(z))
            } else {
                -(fx.atan2(fz))
            }
        })
        .collect();
    yaws.windows(2)
        .map(|w| (wrap_angle(w[1] - w[0]) / 2.0) as f32)
        .collect()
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
/// A bone of zero length has no direction: it carries no rotation of its own (identity).
fn local_rotations(pose: &Pose, root: Quat) -> [Quat; JOINT_COUNT] {
    let mut local = [Quat::IDENTITY; JOINT_COUNT];
    local[0] = root;
    for chain in KINEMATIC_CHAINS {
        let mut accumulated = root;
        for bone in chain.windows(2) {
            let (parent, child) = (bone[0], bone[1]);
            let direction = sub(pose[child], pose[parent]);
            let length = norm(direction);
            if length.is_nan() || length <= BONE_EPS {
                continue;
            }
            let global = Quat::between(RAW_OFFSETS[child], direction);
            local[child] = accumulated.inverse() * global;
            // accumulated * local[child] is `global` itself; using it avoids rounding drift.
            accumulated = global;
        }
    }
    local
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::motion::human::layout::{
        FOOT_CONTACTS, LOCAL_VELOCITIES, ROOT_ANGULAR_VELOCITY, ROOT_HEIGHT, ROOT_LINEAR_VELOCITY,
        ROTATIONS_6D,
    };
    use crate::motion::human::testing::{flat_poses, max_abs_diff};
    use crate::motion::human::{recover_from_ric, Skeleton, FPS};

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
    }

    #[test]
    fn poses_humanml3d_cannot_orient_still_get_features() {
        let pose = Skeleton::default().rest_pose();
        let features = |clip: &[Pose]| {
            let flat = joints_to_features(clip).unwrap();
            assert!(flat.iter().all(|v| v.is_finite()));
            flat
        };
        // All joints at one point: no facing anywhere, no bone direction.
        assert_eq!(
            features(&[[[0.0; 3]; JOINT_COUNT]; 4]).len(),
            3 * FEATURE_DIM
        );
        // A zero-length bone carries no rotation of its own: its 6-D rotation is the identity.
        let mut collapsed = pose;
        collapsed[4] = collapsed[1];
        let flat = features(&[collapsed, pose]);
        let knee = ROTATIONS_6D.start + (4 - 1) * 6;
        let identity = Quat::IDENTITY.to_cont6d();
        assert!(max_abs_diff(flat[knee..knee + 6].iter().copied(), identity) < 1e-6);
        // A frame that cannot be oriented takes the facing of its nearest neighbour (the
        // earlier one on a tie).
        let clip = walk_and_turn(6);
        let mut stacked = clip.clone();
        stacked[2] = [clip[2][0]; JOINT_COUNT];
        assert_eq!(features(&stacked).len(), 5 * FEATURE_DIM);
        assert_eq!(nearest_facings(&stacked)[2], nearest_facings(&clip)[1]);
    }
}
