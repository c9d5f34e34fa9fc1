//! Helpers shared by the unit tests of the human-motion modules.

use super::Pose;

pub(super) fn max_abs_diff(
    a: impl IntoIterator<Item = f32>,
    b: impl IntoIterator<Item = f32>,
) -> f32 {
    a.into_iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

pub(super) fn flat_poses(poses: &[Pose]) -> Vec<f32> {
    poses.iter().flatten().flatten().copied().collect()
}
