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
//!
//! Submodules: `write` (the exporter), `rig` (the skeleton and rest offsets fitted to a clip,
//! and the joint rotations that inverse kinematics finds on it), `rotation` (rotation matrices,
//! Euler angles and rotation fits in f64) and `read` (the parser and forward kinematics).
//!
//! [`JOINT_NAMES`]: crate::motion::human::JOINT_NAMES

mod read;
mod rig;
mod rotation;
mod write;

use thiserror::Error;

pub use read::{Bvh, BvhJoint};
pub use write::to_bvh;

/// Rotation axes of the pelvis channels, outermost first.
pub const ROOT_ROTATION_ORDER: [Axis; 3] = [Axis::Y, Axis::Z, Axis::X];
/// Rotation axes of the channels of every joint but the pelvis, outermost first.
pub const JOINT_ROTATION_ORDER: [Axis; 3] = [Axis::Z, Axis::Y, Axis::X];

const PELVIS: usize = 0;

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

fn rotation_order(joint: usize) -> [Axis; 3] {
    if joint == PELVIS {
        ROOT_ROTATION_ORDER
    } else {
        JOINT_ROTATION_ORDER
    }
}

#[cfg(test)]
mod testing;
