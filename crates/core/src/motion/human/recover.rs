//! Features back to joint positions: HumanML3D's `recover_root_rot_pos` and `recover_from_ric`.

use super::layout::{
    heading_rotations, RIC_POSITIONS, ROOT_ANGULAR_VELOCITY, ROOT_HEIGHT, ROOT_LINEAR_VELOCITY,
};
use super::{HumanMotionError, Joint, Pose, Quat, FEATURE_DIM, JOINT_COUNT};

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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::motion::human::testing::{flat_poses, max_abs_diff};
    use crate::test_support::fixtures_dir;

    #[test]
    fn recover_matches_humanml3d_fixture() {
        let Some(dir) = fixtures_dir() else { return };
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
}
