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
//!
//! Submodules: `skeleton` (the SMPL joint tree, its rest directions, forward kinematics),
//! `quat` (the rotation quaternion), `layout` (what the 263 numbers of a frame mean), `encode`
//! (joints to features) and `recover` (features to joints).

mod encode;
mod layout;
mod quat;
mod recover;
mod skeleton;

use thiserror::Error;

use super::vec3::Vec3;

pub use encode::{canonicalize, joints_to_features};
pub use layout::{
    FOOT_CONTACTS, FOOT_CONTACT_THRESHOLD, LEFT_FOOT_JOINTS, LOCAL_VELOCITIES, RIC_POSITIONS,
    RIGHT_FOOT_JOINTS, ROOT_ANGULAR_VELOCITY, ROOT_HEIGHT, ROOT_LINEAR_VELOCITY, ROTATIONS_6D,
};
pub use quat::Quat;
pub use recover::{recover_from_ric, recover_root_rot_pos, RootTrajectory};
pub use skeleton::{Skeleton, ADULT_BONE_LENGTHS, JOINT_NAMES, KINEMATIC_CHAINS, RAW_OFFSETS};

pub const JOINT_COUNT: usize = 22;
pub const FEATURE_DIM: usize = 263;
pub const FPS: f32 = 20.0;

/// A joint position (x, y, z) in metres.
pub type Joint = Vec3<f32>;
/// The 22 joint positions of one frame, in SMPL order.
pub type Pose = [Joint; JOINT_COUNT];

#[derive(Debug, Clone, PartialEq, Error)]
pub enum HumanMotionError {
    #[error("feature buffer has {len} values, which is not a multiple of 263")]
    BadFeatureLength { len: usize },
    #[error("need at least {min} frames, got {frames}")]
    TooFewFrames { frames: usize, min: usize },
    #[error("frame {frame} contains a non-finite value")]
    NonFinite { frame: usize },
    #[error("bone length of joint {joint} must be finite and positive, got {length}")]
    InvalidBoneLength { joint: usize, length: f32 },
}

#[cfg(test)]
mod testing;
