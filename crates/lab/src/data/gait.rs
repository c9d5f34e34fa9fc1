//! Walking, running and stepping turns along a root path, with planted feet: each foot stands
//! still on the floor for the stance part of every gait cycle (so it never slides) and swings
//! along a low arc to its next footprint, which lies under its hip at mid-stance. The pelvis
//! sinks where a straight leg could not reach a planted foot, which gives the familiar bob.

use std::f32::consts::TAU;

use motionglot_core::motion::human::{Skeleton, FPS};

use super::body::{
    hip_width, pitch, reachable_height, spine_share, twist, ArmPose, BodyFrame, FootTarget, Root,
    LEFT, RIGHT,
};
use super::curves::raised_cosine;

/// How a gait looks.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct GaitStyle {
    /// Gait cycles (two steps) per second.
    pub cadence: f32,
    /// Share of a cycle each foot stands on the floor; below 0.5 the gait has flight phases.
    pub duty: f32,
    /// Swing-foot clearance (m).
    pub lift: f32,
    /// Pelvis height while moving (m).
    pub height: f32,
    /// Shoulder swing amplitude (rad); negative swings the arms the other way (backwards gait).
    pub arm_swing: f32,
    /// Elbow flexion while moving (rad).
    pub elbow: f32,
    /// Forward lean of the torso (rad).
    pub lean: f32,
    /// Seconds over which the style fades in at the start and out at the end.
    pub ramp: f32,
}

/// A footprint: where and when a foot stands still.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Plant {
    from: f32,
    to: f32,
    x: f32,
    z: f32,
    yaw: f32,
}

/// Standing time after the last footprint lands, so that every clip ends at rest.
const SETTLE_S: f32 = 0.3;
const MAX_CYCLES: usize = 64;
const PELVIS_TWIST_PER_SWING: f32 = 0.25;
const SWAY_M: f32 = 0.02;

/// Frames of a body following `path` (one root per frame, starting and ending at rest) with
/// the given gait, then standing until both feet are down.
pub(crate) fn locomotion(skeleton: &Skeleton, path: &[Root], style: &GaitStyle) -> Vec<BodyFrame> {
    let Some(first) = path.first().copied() else {
        return Vec::new();
    };
    let moving = (path.len() - 1) as f32 / FPS;
    let hip = hip_width(skeleton);
    let feet = [
        plants(path, style, hip, 0.0),
        plants(path, style, -hip, 0.5),
    ];
    let last_landing = feet
        .iter()
        .filter_map(|plants| plants.last().map(|p| p.from))
        .fold(moving, f32::max);
    let end = last_landing.max(moving) + SETTLE_S;
    let frames = (end * FPS).ceil() as usize + 1;
    let standing = skeleton.pelvis_height();
    (0..frames)
        .map(|frame| {
            let t = frame as f32 / FPS;
            let root = root_at(path, t).unwrap_or(first);
            let envelope = raised_cosine(t / style.ramp) * raised_cosine((end - t) / style.ramp);
            let phase = TAU * style.cadence * t;
            let body_twist = -PELVIS_TWIST_PER_SWING * style.arm_swing * envelope * phase.cos();
            let sway = SWAY_M * envelope * (phase - TAU * style.duty / 2.0).cos();
            let targets = [
                foot_at(&feet[LEFT], t, style.lift),
                foot_at(&feet[RIGHT], t, style.lift),
            ];
            let mut frame = BodyFrame::standing(skeleton, root);
            frame.pelvis = root.to_world([sway, 0.0, 0.0]);
            frame.pelvis_tilt = twist(body_twist);
            frame.spine = spine_share(style.lean * envelope, 0.0, -body_twist);
            frame.feet = targets.map(|(target, _)| target);
            let wanted = standing - (standing - style.height) * envelope;
            let planted = targets.map(|(_, planted)| planted);
            frame.pelvis[1] = reachable_height(skeleton, &frame, planted, wanted);
            let swing = style.arm_swing * envelope * phase.cos();
            let elbow = pitch(-style.elbow * envelope);
            frame.arms = [
                ArmPose::Joints {
                    shoulder: pitch(swing),
                    elbow,
                },
                ArmPose::Joints {
                    shoulder: pitch(-swing),
                    elbow,
                },
            ];
            frame
        })
        .collect()
}

/// The root at time `t`, between frames by interpolation, held at the ends.
fn root_at(path: &[Root], t: f32) -> Option<Root> {
    let last = path.len().checked_sub(1)?;
    let position = (t * FPS).clamp(0.0, last as f32);
    let index = (position.floor() as usize).min(last);
    let next = (index + 1).min(last);
    let s = position - index as f32;
    let (a, b) = (path[index], path[next]);
    Some(Root::new(
        a.x + (b.x - a.x) * s,
        a.z + (b.z - a.z) * s,
        a.yaw + (b.yaw - a.yaw) * s,
    ))
}

/// Footprints of one foot: where it starts, one per stance phase under its hip at
/// mid-stance, and a last one under its hip at the end of the path.
fn plants(path: &[Root], style: &GaitStyle, hip_x: f32, phase_offset: f32) -> Vec<Plant> {
    let moving = path.len().saturating_sub(1) as f32 / FPS;
    let under = |t: f32, from: f32, to: f32| {
        let root = root_at(path, t).unwrap_or_default();
        let p = root.to_world([hip_x, 0.0, 0.0]);
        Plant {
            from,
            to,
            x: p[0],
            z: p[2],
            yaw: root.yaw,
        }
    };
    let mut plants = vec![under(0.0, f32::NEG_INFINITY, 0.0)];
    let period = 1.0 / style.cadence.max(0.1);
    let stance = style.duty * period;
    for cycle in 0..MAX_CYCLES {
        let from = (cycle as f32 - phase_offset) * period;
        let to = from + stance;
        if to <= 0.0 {
            continue;
        }
        if from <= 0.0 {
            plants[0].to = to;
            continue;
        }
        let middle = 0.5 * (from + to);
        if middle >= moving {
            plants.push(under(moving, from, f32::INFINITY));
            break;
        }
        plants.push(under(middle, from, to));
    }
    plants
}

/// Where a foot is at time `t`, and whether it is planted.
fn foot_at(plants: &[Plant], t: f32, lift: f32) -> (FootTarget, bool) {
    let planted = |p: &Plant| {
        (
            FootTarget {
                ankle: [p.x, 0.0, p.z],
                yaw: p.yaw,
            },
            true,
        )
    };
    for pair in plants.windows(2) {
        let (a, b) = (&pair[0], &pair[1]);
        if t <= a.to {
            return planted(a);
        }
        if t < b.from {
            let s = (t - a.to) / (b.from - a.to);
            let e = raised_cosine(s);
            let ankle = [
                a.x + (b.x - a.x) * e,
                lift * (std::f32::consts::PI * s).sin(),
                a.z + (b.z - a.z) * e,
            ];
            return (
                FootTarget {
                    ankle,
                    yaw: a.yaw + (b.yaw - a.yaw) * e,
                },
                false,
            );
        }
    }
    plants.last().map_or(
        (
            FootTarget {
                ankle: [0.0; 3],
                yaw: 0.0,
            },
            true,
        ),
        planted,
    )
}

/// Speed profile of a walk or run: eases up from rest and back down over `ramp` seconds.
fn speed_profile(speed: f32, seconds: f32, ramp: f32) -> Vec<f32> {
    let frames = (seconds * FPS).round().max(2.0) as usize;
    let total = (frames - 1) as f32 / FPS;
    (0..frames)
        .map(|frame| {
            let t = frame as f32 / FPS;
            speed * raised_cosine(t / ramp) * raised_cosine((total - t) / ramp)
        })
        .collect()
}

/// A straight path at `speed` m/s along the heading (negative walks backwards).
pub(crate) fn straight_path(start: Root, speed: f32, seconds: f32, ramp: f32) -> Vec<Root> {
    let mut root = start;
    speed_profile(speed, seconds, ramp)
        .into_iter()
        .map(|v| {
            let now = root;
            root = root.moved(v / FPS, 0.0);
            now
        })
        .collect()
}

/// Once around a circle of `radius` m at `speed` m/s, turning left for a positive `turn_sign`.
pub(crate) fn circle_path(
    start: Root,
    speed: f32,
    radius: f32,
    turn_sign: f32,
    ramp: f32,
) -> Vec<Root> {
    let cruise = TAU * radius / speed.max(0.1);
    let speeds = speed_profile(speed, cruise + ramp, ramp);
    let travelled: f32 = speeds.iter().sum::<f32>() / FPS;
    // Rescaled so that the heading comes round exactly once.
    let turn_per_metre = turn_sign * TAU / travelled.max(1e-3);
    let mut root = start;
    speeds
        .into_iter()
        .map(|v| {
            let now = root;
            let step = v / FPS;
            let turn = step * turn_per_metre;
            root.yaw += turn / 2.0;
            root = root.moved(step, 0.0);
            root.yaw += turn / 2.0;
            now
        })
        .collect()
}

/// Turning in place by `angle` radians over `seconds`.
pub(crate) fn turn_path(start: Root, angle: f32, seconds: f32) -> Vec<Root> {
    let frames = (seconds * FPS).round().max(2.0) as usize;
    (0..frames)
        .map(|frame| {
            let s = frame as f32 / (frames - 1) as f32;
            Root::new(start.x, start.z, start.yaw + angle * raised_cosine(s))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::body::pose;
    use motionglot_core::motion::vec3::{norm, sub};

    const WALK: GaitStyle = GaitStyle {
        cadence: 1.1,
        duty: 0.58,
        lift: 0.07,
        height: 0.9,
        arm_swing: 0.35,
        elbow: 0.25,
        lean: 0.05,
        ramp: 0.6,
    };

    #[test]
    fn planted_feet_do_not_slide_and_the_walk_ends_at_rest() {
        let skeleton = Skeleton::default();
        let path = straight_path(Root::default(), 1.2, 4.0, 0.6);
        let frames = locomotion(&skeleton, &path, &WALK);
        let poses: Vec<_> = frames.iter().map(|f| pose(&skeleton, f)).collect();
        let mut planted_frames = 0;
        for (pair, frame_pair) in poses.windows(2).zip(frames.windows(2)) {
            for ankle in [7, 8] {
                let moved = norm(sub(pair[1][ankle], pair[0][ankle]));
                if pair[0][ankle][1].abs() < 1e-5 && pair[1][ankle][1].abs() < 1e-5 {
                    planted_frames += 1;
                    assert!(moved < 1e-4, "planted ankle moved {moved}");
                }
            }
            assert!(frame_pair[0].pelvis[1] > 0.75);
        }
        assert!(planted_frames > poses.len());
        let last = poses.last().unwrap();
        let end = path.last().unwrap();
        let expected = pose(&skeleton, &BodyFrame::standing(&skeleton, *end));
        for (a, b) in last.iter().zip(expected) {
            assert!(norm(sub(*a, b)) < 1e-3);
        }
        assert!(end.z > 3.0, "walked {}", end.z);
    }

    #[test]
    fn circles_come_back_round() {
        let path = circle_path(Root::default(), 1.0, 1.0, 1.0, 0.6);
        let end = path.last().unwrap();
        assert!((end.yaw - TAU).abs() < 0.05, "{}", end.yaw);
        assert!(end.x.hypot(end.z) < 0.1, "{end:?}");
    }
}
