//! The SMPL tree with the rest geometry of one clip, and the per-frame joint rotations that
//! inverse kinematics finds on it.

use super::rotation::{best_fit_rotation, matmul, rotate, shortest_arc, transpose, Mat3, IDENTITY};
use super::PELVIS;
use crate::motion::human::{JOINT_COUNT, KINEMATIC_CHAINS, RAW_OFFSETS};
use crate::motion::vec3::{add, norm, scale, sub, unit, Vec3};

/// Each joint's parent in the SMPL tree; the pelvis has none.
pub(super) fn smpl_parents() -> [Option<usize>; JOINT_COUNT] {
    let mut parent = [None; JOINT_COUNT];
    for chain in KINEMATIC_CHAINS {
        for bone in chain.windows(2) {
            parent[bone[1]] = Some(bone[0]);
        }
    }
    parent
}

/// The SMPL tree with the rest geometry of one clip.
pub(super) struct Rig {
    parent: [Option<usize>; JOINT_COUNT],
    /// In increasing joint order, which is also the order of the BVH hierarchy.
    pub(super) children: [Vec<usize>; JOINT_COUNT],
    /// Depth-first, parents before children: the order of the hierarchy and of the channels.
    pub(super) order: Vec<usize>,
    /// Rest vector from each joint's parent to the joint, in the parent's frame.
    pub(super) offsets: [Vec3<f64>; JOINT_COUNT],
}

impl Rig {
    pub(super) fn fit(poses: &[[Vec3<f64>; JOINT_COUNT]]) -> Self {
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
        let bone = |pose: &[Vec3<f64>; JOINT_COUNT], joint: usize| {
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
        let mut offsets: [Vec3<f64>; JOINT_COUNT] =
            std::array::from_fn(|joint| scale(raw(joint), lengths[joint]));

        for kids in children.iter().filter(|kids| kids.len() > 1) {
            // Each frame's branch orientation comes from fitting the raw directions; the
            // child directions seen from it, averaged, are the rest directions.
            let mut sums = vec![[0.0; 3]; kids.len()];
            for pose in poses {
                let directions: Vec<Vec3<f64>> = kids
                    .iter()
                    .map(|&kid| unit(bone(pose, kid)).unwrap_or([0.0; 3]))
                    .collect();
                let frame =
                    best_fit_rotation(kids.iter().map(|&kid| raw(kid)).zip(directions.clone()));
                for (sum, direction) in sums.iter_mut().zip(&directions) {
                    *sum = add(*sum, rotate(transpose(frame), *direction));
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
    pub(super) fn local_rotations(&self, pose: &[Vec3<f64>; JOINT_COUNT]) -> [Mat3; JOINT_COUNT] {
        let mut global = [IDENTITY; JOINT_COUNT];
        let mut local = [IDENTITY; JOINT_COUNT];
        for &joint in &self.order {
            let parent_rotation = self.parent[joint].map_or(IDENTITY, |p| global[p]);
            let to_parent = transpose(parent_rotation);
            let seen_from_parent = |kid: usize| rotate(to_parent, sub(pose[kid], pose[joint]));
            let rotation = match self.children[joint].as_slice() {
                [] => IDENTITY,
                &[kid] => shortest_arc(self.offsets[kid], seen_from_parent(kid)),
                kids => best_fit_rotation(
                    kids.iter()
                        .map(|&kid| (self.offsets[kid], seen_from_parent(kid))),
                ),
            };
            local[joint] = rotation;
            global[joint] = matmul(parent_rotation, rotation);
        }
        local
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::motion::bvh::testing::{max_error, reconstruct, walk_in_circles, TOLERANCE};
    use crate::motion::human::{Joint, Pose, Quat, Skeleton, ADULT_BONE_LENGTHS, JOINT_NAMES};
    use crate::motion::vec3::distance_squared;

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
                pose[child] = add(pose[parent], step);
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
            parents[j].map_or([0.0; 3], |p| sub(SMPL_REST[j], SMPL_REST[p]))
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
                let d: Vec3<f64> = std::array::from_fn(|k| f64::from(a[k] - b[k]));
                norm(d)
            })
            .sum::<f64>()
            / (60 * JOINT_COUNT) as f64;
        eprintln!("5 mm jitter: max coordinate error {error:e} m, mean joint error {mean:e} m");
        assert!(error < 0.05, "reconstruction error {error} m");
    }
}
