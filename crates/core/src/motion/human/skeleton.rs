//! The SMPL skeleton of HumanML3D: joint names, the parent-to-child chains, the rest-pose bone
//! directions, the adult template's bone lengths and forward kinematics over them.

use super::{HumanMotionError, Joint, Pose, Quat, JOINT_COUNT};
use crate::motion::vec3::{add, scale};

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

/// Bone lengths (metres) of the default adult template, indexed by the joint the bone ends at.
/// Legs are 0.93 m from hip to floor so the pelvis stands 0.93 m high; the torso is longer
/// than SMPL's because the raw offsets put the collars level with spine3.
pub const ADULT_BONE_LENGTHS: [f32; JOINT_COUNT] = [
    0.0, 0.09, 0.09, 0.12, 0.44, 0.44, 0.14, 0.49, 0.49, 0.15, 0.13, 0.13, 0.14, 0.17, 0.17, 0.09,
    0.05, 0.05, 0.27, 0.27, 0.25, 0.25,
];

pub(super) const LEFT_HIP: usize = 1;
pub(super) const RIGHT_HIP: usize = 2;
pub(super) const LEFT_SHOULDER: usize = 16;
pub(super) const RIGHT_SHOULDER: usize = 17;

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
