//! Procedural human poses: a handful of intuitive controls per frame (pelvis, heading, torso
//! bend, where the feet stand, how the arms are held) turned into the 22 SMPL joints with
//! two-bone inverse kinematics and [`Skeleton::forward_kinematics`].
//!
//! Body-frame vectors are x left, y up, z forward, like the skeleton's rest pose.

use motionglot_core::motion::human::{Joint, Pose, Quat, Skeleton, JOINT_COUNT};
use motionglot_core::motion::vec3::{add, cross, dot, lerp, norm, scale, sub, unit_if_longer};

pub(crate) const LEFT: usize = 0;
pub(crate) const RIGHT: usize = 1;

const PELVIS: usize = 0;
const SPINE: [usize; 3] = [3, 6, 9];
const NECK: usize = 12;
/// Hip, knee, ankle of the left and right leg.
const LEGS: [[usize; 3]; 2] = [[1, 4, 7], [2, 5, 8]];
/// Collar, shoulder, elbow, wrist of the left and right arm.
const ARMS: [[usize; 4]; 2] = [[13, 16, 18, 20], [14, 17, 19, 21]];
const DOWN: Joint = [0.0, -1.0, 0.0];
const FORWARD: Joint = [0.0, 0.0, 1.0];

/// Where a body stands on the floor: ground position (x, z) and heading (radians about +Y,
/// positive turns left).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub(crate) struct Root {
    pub x: f32,
    pub z: f32,
    pub yaw: f32,
}

impl Root {
    pub fn new(x: f32, z: f32, yaw: f32) -> Self {
        Self { x, z, yaw }
    }

    /// A body-frame point relative to the ground point under the root, in world coordinates.
    pub fn to_world(self, local: Joint) -> Joint {
        let p = Quat::from_yaw(self.yaw).rotate(local);
        [self.x + p[0], p[1], self.z + p[2]]
    }

    /// The root moved by a body-frame offset along the ground.
    pub fn moved(self, forward: f32, left: f32) -> Root {
        let p = self.to_world([left, 0.0, forward]);
        Root::new(p[0], p[2], self.yaw)
    }
}

/// Where an ankle should be (world) and which way its foot points.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct FootTarget {
    pub ankle: Joint,
    pub yaw: f32,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum ArmPose {
    /// Local rotations at the shoulder and the elbow (identity: hanging straight down).
    Joints { shoulder: Quat, elbow: Quat },
    /// The wrist at a body-frame point relative to the pelvis, the elbow bent towards `bend`
    /// (a body-frame direction).
    Reach { wrist: Joint, bend: Joint },
}

impl ArmPose {
    pub const HANGING: ArmPose = ArmPose::Joints {
        shoulder: Quat::IDENTITY,
        elbow: Quat::IDENTITY,
    };

    /// `weight` of the way from hanging (at `rest`, the hanging wrist) to reaching `target`.
    /// A fully hanging arm is given as joint angles: reaching for the hanging wrist itself
    /// sits at the limit of reach, where a millimetre of torso motion would bend the elbow.
    pub fn reach_from_rest(weight: f32, rest: Joint, target: Joint, bend: Joint) -> ArmPose {
        if weight <= 1e-3 {
            ArmPose::HANGING
        } else {
            ArmPose::Reach {
                wrist: lerp(rest, target, weight),
                bend,
            }
        }
    }
}

/// The controls of one frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct BodyFrame {
    /// World position of the pelvis joint.
    pub pelvis: Joint,
    pub yaw: f32,
    /// Local rotation of the pelvis (whole body after the heading).
    pub pelvis_tilt: Quat,
    /// Local rotation of each of the three spine joints.
    pub spine: Quat,
    pub neck: Quat,
    pub feet: [FootTarget; 2],
    pub arms: [ArmPose; 2],
}

impl BodyFrame {
    /// Standing upright at `root`, feet under the hips, arms hanging.
    pub fn standing(skeleton: &Skeleton, root: Root) -> BodyFrame {
        let hip = hip_width(skeleton);
        let foot = |x: f32| FootTarget {
            ankle: root.to_world([x, 0.0, 0.0]),
            yaw: root.yaw,
        };
        BodyFrame {
            pelvis: root.to_world([0.0, skeleton.pelvis_height(), 0.0]),
            yaw: root.yaw,
            pelvis_tilt: Quat::IDENTITY,
            spine: Quat::IDENTITY,
            neck: Quat::IDENTITY,
            feet: [foot(hip), foot(-hip)],
            arms: [ArmPose::HANGING; 2],
        }
    }

    /// The ground point and heading of the pelvis.
    pub fn root(&self) -> Root {
        Root::new(self.pelvis[0], self.pelvis[2], self.yaw)
    }

    /// A body-frame offset from the pelvis, in world coordinates.
    pub fn pelvis_to_world(&self, local: Joint) -> Joint {
        add(self.pelvis, Quat::from_yaw(self.yaw).rotate(local))
    }
}

/// Lateral distance of each hip joint from the pelvis.
pub(crate) fn hip_width(skeleton: &Skeleton) -> f32 {
    skeleton.bone_lengths()[LEGS[LEFT][0]]
}

/// Hip to ankle with the knee straight.
pub(crate) fn leg_length(skeleton: &Skeleton) -> f32 {
    let lengths = skeleton.bone_lengths();
    lengths[LEGS[LEFT][1]] + lengths[LEGS[LEFT][2]]
}

/// The wrist of a hanging arm, relative to the pelvis in the body frame (x towards the side
/// of `side`).
pub(crate) fn hanging_wrist(skeleton: &Skeleton, side: usize) -> Joint {
    let rest = skeleton.rest_pose();
    let wrist = rest[ARMS[side][3]];
    [wrist[0], wrist[1] - rest[PELVIS][1], wrist[2]]
}

/// The highest pelvis (up to `wanted`) from which each foot marked in `feet` is within a
/// straight leg's reach of its hip.
pub(crate) fn reachable_height(
    skeleton: &Skeleton,
    frame: &BodyFrame,
    feet: [bool; 2],
    wanted: f32,
) -> f32 {
    let hip = hip_width(skeleton);
    let leg = leg_length(skeleton);
    let orientation = Quat::from_yaw(frame.yaw) * frame.pelvis_tilt;
    [hip, -hip]
        .into_iter()
        .zip(frame.feet)
        .zip(feet)
        .filter(|(_, planted)| *planted)
        .map(|((x, foot), _)| {
            let offset = orientation.rotate([x, 0.0, 0.0]);
            let across = (frame.pelvis[0] + offset[0] - foot.ankle[0])
                .hypot(frame.pelvis[2] + offset[2] - foot.ankle[2]);
            foot.ankle[1] + (leg * leg - across * across).max(0.0).sqrt() - offset[1]
        })
        .fold(wanted, f32::min)
}

pub(crate) fn pitch(angle: f32) -> Quat {
    Quat::from_axis_angle([1.0, 0.0, 0.0], angle)
}

pub(crate) fn roll(angle: f32) -> Quat {
    Quat::from_axis_angle([0.0, 0.0, 1.0], angle)
}

pub(crate) fn twist(angle: f32) -> Quat {
    Quat::from_yaw(angle)
}

/// One spine joint's share of a whole-torso bend: forward `pitch`, sideways `roll` (positive
/// towards the body's right) and `twist` about the vertical.
pub(crate) fn spine_share(pitch_total: f32, roll_total: f32, twist_total: f32) -> Quat {
    let share = SPINE.len() as f32;
    twist(twist_total / share) * pitch(pitch_total / share) * roll(roll_total / share)
}

/// Joint positions of one frame.
pub(crate) fn pose(skeleton: &Skeleton, frame: &BodyFrame) -> Pose {
    let mut local = [Quat::IDENTITY; JOINT_COUNT];
    local[PELVIS] = frame.pelvis_tilt;
    for joint in SPINE {
        local[joint] = frame.spine;
    }
    local[NECK] = frame.neck;
    for (arm, pose) in ARMS.iter().zip(frame.arms) {
        if let ArmPose::Joints { shoulder, elbow } = pose {
            local[arm[1]] = shoulder;
            local[arm[2]] = elbow;
        }
    }
    // A first pass places the hips and shoulders, which the limbs hang from.
    let draft = skeleton.forward_kinematics(frame.pelvis, frame.yaw, &local);
    let lengths = skeleton.bone_lengths();
    let heading = Quat::from_yaw(frame.yaw);
    let pelvis_global = heading * frame.pelvis_tilt;
    let knee_bend = pelvis_global.rotate(FORWARD);
    for (leg, foot) in LEGS.iter().zip(frame.feet) {
        let [hip, knee, ankle] = *leg;
        let limb = two_bone(
            pelvis_global,
            draft[hip],
            foot.ankle,
            [lengths[knee], lengths[ankle]],
            knee_bend,
        );
        local[hip] = limb.upper;
        local[knee] = limb.lower;
        local[ankle] = limb.lower_global.inverse() * Quat::from_yaw(foot.yaw);
    }
    let chest = pelvis_global * frame.spine * frame.spine * frame.spine;
    for (arm, pose) in ARMS.iter().zip(frame.arms) {
        if let ArmPose::Reach { wrist, bend } = pose {
            let [collar, shoulder, elbow, hand] = *arm;
            let limb = two_bone(
                chest * local[collar],
                draft[shoulder],
                frame.pelvis_to_world(wrist),
                [lengths[elbow], lengths[hand]],
                heading.rotate(bend),
            );
            local[shoulder] = limb.upper;
            local[elbow] = limb.lower;
        }
    }
    skeleton.forward_kinematics(frame.pelvis, frame.yaw, &local)
}

struct Limb {
    upper: Quat,
    lower: Quat,
    lower_global: Quat,
}

/// Local rotations of a two-bone limb hanging (at rest) straight down from `root` whose end
/// should reach `target`, the middle joint bulging towards `bend`. Out-of-reach targets are
/// approached along the same line.
fn two_bone(parent: Quat, root: Joint, target: Joint, lengths: [f32; 2], bend: Joint) -> Limb {
    let [upper, lower] = lengths;
    let offset = sub(target, root);
    let distance = norm(offset);
    let along = limb_direction(offset).unwrap_or(DOWN);
    let reach = distance.clamp((upper - lower).abs() + 1e-4, upper + lower);
    let cos =
        ((upper * upper + reach * reach - lower * lower) / (2.0 * upper * reach)).clamp(-1.0, 1.0);
    let sin = (1.0 - cos * cos).max(0.0).sqrt();
    let across = limb_direction(sub(bend, scale(along, dot(bend, along))))
        .or_else(|| limb_direction(cross(along, [1.0, 0.0, 0.0])))
        .unwrap_or(FORWARD);
    let upper_dir = add(scale(along, cos), scale(across, sin));
    let middle = scale(upper_dir, upper);
    let lower_dir = limb_direction(sub(scale(along, reach), middle)).unwrap_or(along);
    let upper_global = Quat::between(DOWN, upper_dir);
    let lower_global = Quat::between(DOWN, lower_dir);
    Limb {
        upper: parent.inverse() * upper_global,
        lower: upper_global.inverse() * lower_global,
        lower_global,
    }
}

/// The direction of a limb vector, or `None` below a micrometre, where it is rounding noise
/// and the solver falls back to a default direction instead.
fn limb_direction(v: Joint) -> Option<Joint> {
    unit_if_longer(v, 1e-6)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn distance(a: Joint, b: Joint) -> f32 {
        norm(sub(a, b))
    }

    #[test]
    fn standing_frame_is_the_rest_pose() {
        let skeleton = Skeleton::default();
        let root = Root::new(0.0, 0.0, 0.0);
        let pose = pose(&skeleton, &BodyFrame::standing(&skeleton, root));
        for (a, b) in pose.iter().zip(skeleton.rest_pose()) {
            assert!(distance(*a, b) < 1e-5, "{a:?} vs {b:?}");
        }
    }

    #[test]
    fn feet_reach_their_targets_when_the_pelvis_drops_and_turns() {
        let skeleton = Skeleton::default();
        let root = Root::new(1.0, -2.0, 0.8);
        let mut frame = BodyFrame::standing(&skeleton, root);
        frame.pelvis = root.to_world([0.0, 0.55, -0.15]);
        frame.pelvis_tilt = pitch(0.3);
        frame.spine = spine_share(0.4, 0.1, 0.2);
        frame.feet[LEFT].ankle = root.to_world([0.12, 0.0, 0.1]);
        frame.arms[RIGHT] = ArmPose::Reach {
            wrist: [-0.3, 0.6, 0.2],
            bend: [-1.0, -1.0, 0.0],
        };
        let joints = pose(&skeleton, &frame);
        assert!(distance(joints[7], frame.feet[LEFT].ankle) < 1e-5);
        assert!(distance(joints[8], frame.feet[RIGHT].ankle) < 1e-5);
        assert!(
            joints[10][1].abs() < 1e-5 && joints[11][1].abs() < 1e-5,
            "feet flat"
        );
        assert!(distance(joints[21], frame.pelvis_to_world([-0.3, 0.6, 0.2])) < 1e-4);
        let knee_ahead = Quat::from_yaw(-root.yaw).rotate(sub(joints[4], joints[7]));
        assert!(knee_ahead[2] > 0.1, "knees bend forward: {knee_ahead:?}");
        let lengths = skeleton.bone_lengths();
        assert!((distance(joints[4], joints[1]) - lengths[4]).abs() < 1e-5);
    }

    #[test]
    fn root_offsets_follow_the_heading() {
        let root = Root::new(0.0, 0.0, std::f32::consts::FRAC_PI_2);
        let ahead = root.moved(1.0, 0.0);
        assert!((ahead.x - 1.0).abs() < 1e-6 && ahead.z.abs() < 1e-6);
    }
}
