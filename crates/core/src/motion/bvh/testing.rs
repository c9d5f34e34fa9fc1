//! Motions and helpers shared by the unit tests of the BVH modules.

use super::{to_bvh, Bvh};
use crate::motion::human::{Joint, Pose, Quat, Skeleton, FPS, JOINT_COUNT};

pub(super) const TOLERANCE: f32 = 1e-3;

pub(super) fn max_error(a: &[Pose], b: &[Pose]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .flatten()
        .flatten()
        .zip(b.iter().flatten().flatten())
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

pub(super) fn reconstruct(joints: &[Pose]) -> (Bvh, Vec<Pose>) {
    let bvh = Bvh::parse(&to_bvh(joints, FPS).unwrap()).unwrap();
    let poses = bvh.to_poses().unwrap();
    (bvh, poses)
}

pub(super) fn turn(axis: Joint, angle: f32) -> Quat {
    Quat::from_axis_angle(axis, angle)
}

/// Local rotations on every joint and about every axis, twists included, for a body that
/// walks a circle at 1.2 m/s while turning 2 rad/s (more than two revolutions in 150
/// frames) and bobs up and down.
pub(super) fn walk_in_circles(frames: usize) -> Vec<[Quat; JOINT_COUNT]> {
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

pub(super) fn procedural_motion(frames: usize) -> Vec<Pose> {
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
