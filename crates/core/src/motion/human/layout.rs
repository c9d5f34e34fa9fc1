//! What the 263 numbers of a HumanML3D feature frame mean, and how the root's heading channel
//! integrates into rotations (one function for both directions, so that they agree bit for bit).

use std::ops::Range;

use super::Quat;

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

/// Root rotations from per-frame half-angle velocities: one more rotation than velocities.
/// The encoder sums the very f32 values it stores, so both directions get identical rotations.
pub(super) fn heading_rotations(half_angles: impl IntoIterator<Item = f32>) -> Vec<Quat> {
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
