//! The BVH exporter: hierarchy from the fitted rig, then one line of channel values per frame
//! (see the module documentation of `bvh` for the conventions).

use std::fmt::Write as _;

use super::rig::{smpl_parents, Rig};
use super::rotation::euler_angles;
use super::{rotation_order, Axis, BvhError, Channel, PELVIS};
use crate::motion::human::{Pose, JOINT_COUNT, JOINT_NAMES};
use crate::motion::vec3::{norm, scale, sub, Vec3};

/// Bones shorter than this (metres) have no direction to fit a rotation to.
const BONE_EPS: f64 = 1e-6;
/// End Sites continue the last bone of a chain by this fraction of its length. Joint
/// positions say nothing about them; they only give importers a tip for the leaf bones.
const END_SITE_FRACTION: f64 = 0.5;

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
///
/// [`RAW_OFFSETS`]: crate::motion::human::RAW_OFFSETS
pub fn to_bvh(joints: &[Pose], fps: f32) -> Result<String, BvhError> {
    validate(joints, fps)?;
    let poses: Vec<[Vec3<f64>; JOINT_COUNT]> = joints
        .iter()
        .map(|pose| pose.map(|p| p.map(f64::from)))
        .collect();
    let rig = Rig::fit(&poses);

    // About 11 characters for each of the 69 values of a frame.
    let mut out = String::with_capacity(4096 + poses.len() * 69 * 11);
    out.push_str("HIERARCHY\n");
    write_joint(&mut out, &rig, PELVIS, 0);
    // Writing into a String cannot fail.
    let _ = writeln!(
        out,
        "MOTION\nFrames: {}\nFrame Time: {}",
        poses.len(),
        1.0 / f64::from(fps)
    );

    let mut previous: [Option<Vec3<f64>>; JOINT_COUNT] = [None; JOINT_COUNT];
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

/// The hierarchy block of `joint` and, nested inside it, of everything below it.
fn write_joint(out: &mut String, rig: &Rig, joint: usize, depth: usize) {
    let indent = "\t".repeat(depth);
    let keyword = if depth == 0 { "ROOT" } else { "JOINT" };
    let _ = writeln!(out, "{indent}{keyword} {}\n{indent}{{", JOINT_NAMES[joint]);
    let _ = write!(out, "{indent}\tOFFSET ");
    push_numbers(out, &rig.offsets[joint]);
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
    for &kid in &rig.children[joint] {
        write_joint(out, rig, kid, depth + 1);
    }
    if rig.children[joint].is_empty() {
        let _ = write!(out, "{indent}\tEnd Site\n{indent}\t{{\n{indent}\t\tOFFSET ");
        push_numbers(out, &scale(rig.offsets[joint], END_SITE_FRACTION));
        let _ = writeln!(out, "\n{indent}\t}}");
    }
    let _ = writeln!(out, "{indent}}}");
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::motion::bvh::testing::{max_error, procedural_motion, reconstruct, turn, TOLERANCE};
    use crate::motion::bvh::Bvh;
    use crate::motion::human::{Quat, Skeleton, FPS, JOINT_NAMES};
    use crate::motion::vec3::distance_squared;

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
}
