//! Quadruped motion as SE(2) body velocities, their integration into a planar path, command
//! limits, and the goal grid of the goal-reaching task.
//!
//! Frames are in the robot's start pose: x forward, y left, heading counter-clockwise (seen
//! from above) in radians. Motions are 20 frames per second, like the human data.

use serde::{Deserialize, Serialize};
use thiserror::Error;

pub const FPS: f32 = 20.0;
/// Numbers per frame of a robot motion: forward, left, yaw rate.
pub const VELOCITY_DIM: usize = 3;

#[derive(Debug, Clone, PartialEq, Error)]
pub enum RobotMotionError {
    #[error("frame rate must be finite and positive, got {0}")]
    InvalidFps(f32),
    #[error("frame {frame} has a non-finite velocity")]
    NonFiniteVelocity { frame: usize },
    #[error("the start pose must be finite")]
    NonFinitePose,
    #[error("velocity buffer has {len} values, which is not a multiple of 3")]
    BadVelocityLength { len: usize },
    #[error("velocity limit {name} must be finite and non-negative, got {value}")]
    InvalidLimit { name: &'static str, value: f32 },
    #[error(
        "goal grid of {size_m} m with {cell_m} m cells is not a whole, positive number of cells"
    )]
    InvalidGrid { size_m: f32, cell_m: f32 },
    #[error("goal cell {cell} is outside the grid of {count} cells")]
    CellOutOfRange { cell: u32, count: u32 },
}

/// One frame's body-frame velocity command, in the order of a ROS `geometry_msgs/Twist`
/// (linear.x, linear.y, angular.z) and of Spot's `synchro_velocity_command(v_x, v_y, v_rot)`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct BodyVelocity {
    /// m/s, positive forward.
    pub forward: f32,
    /// m/s, positive to the robot's left.
    pub left: f32,
    /// rad/s, positive counter-clockwise (turning left).
    pub yaw_rate: f32,
}

impl BodyVelocity {
    pub const ZERO: BodyVelocity = BodyVelocity::new(0.0, 0.0, 0.0);

    pub const fn new(forward: f32, left: f32, yaw_rate: f32) -> Self {
        Self {
            forward,
            left,
            yaw_rate,
        }
    }

    pub fn is_finite(&self) -> bool {
        self.forward.is_finite() && self.left.is_finite() && self.yaw_rate.is_finite()
    }

    pub fn to_array(self) -> [f32; VELOCITY_DIM] {
        [self.forward, self.left, self.yaw_rate]
    }
}

/// Velocities from a flat row-major `[frames, 3]` buffer, the layout the VQ-VAE decoder emits.
pub fn velocities_from_flat(values: &[f32]) -> Result<Vec<BodyVelocity>, RobotMotionError> {
    if !values.len().is_multiple_of(VELOCITY_DIM) {
        return Err(RobotMotionError::BadVelocityLength { len: values.len() });
    }
    Ok(values
        .chunks_exact(VELOCITY_DIM)
        .map(|v| BodyVelocity::new(v[0], v[1], v[2]))
        .collect())
}

/// The flat row-major `[frames, 3]` buffer the VQ-VAE encoder reads.
pub fn velocities_to_flat(velocities: &[BodyVelocity]) -> Vec<f32> {
    velocities.iter().flat_map(|v| v.to_array()).collect()
}

/// A planar pose in the start frame (x forward, y left, metres). The heading is not wrapped:
/// it is the total turn in radians (counter-clockwise positive), so two full turns read 4 pi.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Pose2 {
    pub x: f32,
    pub y: f32,
    pub heading: f32,
}

impl Pose2 {
    pub const fn new(x: f32, y: f32, heading: f32) -> Self {
        Self { x, y, heading }
    }

    fn is_finite(&self) -> bool {
        self.x.is_finite() && self.y.is_finite() && self.heading.is_finite()
    }
}

/// The pose at the end of each frame (one per velocity; `start` itself is not included).
///
/// Each velocity is held constant for its frame (1 / `fps` seconds) and integrated exactly on
/// SE(2), so the robot follows a circular arc, or a straight line when the yaw rate is zero.
pub fn integrate(
    velocities: &[BodyVelocity],
    fps: f32,
    start: Pose2,
) -> Result<Vec<Pose2>, RobotMotionError> {
    let mut pose = start;
    integrate_from(&mut pose, velocities, fps)
}

/// [`integrate`] continuing from a running pose, which is advanced to the last returned pose:
/// integrating a motion chunk by chunk gives bit-for-bit the poses of one call. On error the
/// pose is left unchanged.
pub fn integrate_from(
    pose: &mut Pose2,
    velocities: &[BodyVelocity],
    fps: f32,
) -> Result<Vec<Pose2>, RobotMotionError> {
    if !(fps.is_finite() && fps > 0.0) {
        return Err(RobotMotionError::InvalidFps(fps));
    }
    if !pose.is_finite() {
        return Err(RobotMotionError::NonFinitePose);
    }
    if let Some(frame) = velocities.iter().position(|v| !v.is_finite()) {
        return Err(RobotMotionError::NonFiniteVelocity { frame });
    }
    let dt = 1.0 / f64::from(fps);
    let path: Vec<Pose2> = velocities
        .iter()
        .scan(*pose, |current, v| {
            *current = step(*current, *v, dt);
            Some(*current)
        })
        .collect();
    if let Some(last) = path.last() {
        *pose = *last;
    }
    Ok(path)
}

/// One frame of constant twist. Computed in f64 from the f32 pose so that chunked and one-shot
/// integration round identically.
fn step(pose: Pose2, v: BodyVelocity, dt: f64) -> Pose2 {
    let turn = f64::from(v.yaw_rate) * dt;
    let (along, across) = arc_factors(turn);
    let (forward, left) = (f64::from(v.forward) * dt, f64::from(v.left) * dt);
    let dx = along * forward - across * left;
    let dy = across * forward + along * left;
    let heading = f64::from(pose.heading);
    let (sin, cos) = heading.sin_cos();
    Pose2::new(
        (f64::from(pose.x) + cos * dx - sin * dy) as f32,
        (f64::from(pose.y) + sin * dx + cos * dy) as f32,
        (heading + turn) as f32,
    )
}

/// sin(t) / t and (1 - cos t) / t, by their series near zero where the quotients cancel badly.
fn arc_factors(turn: f64) -> (f64, f64) {
    if turn.abs() < 1e-4 {
        let t2 = turn * turn;
        (1.0 - t2 / 6.0, turn / 2.0 - turn * t2 / 24.0)
    } else {
        (turn.sin() / turn, (1.0 - turn.cos()) / turn)
    }
}

/// Per-axis bounds on a velocity command (all magnitudes, non-negative).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct VelocityLimits {
    /// m/s forward.
    pub forward_max: f32,
    /// m/s backward (a magnitude).
    pub backward_max: f32,
    /// m/s to either side.
    pub lateral_max: f32,
    /// rad/s in either direction.
    pub yaw_rate_max: f32,
}

impl Default for VelocityLimits {
    /// Spot-like: 1.6 m/s forward is Spot's published top speed; 1.0 m/s backward, 1.0 m/s
    /// sideways and 1.5 rad/s of turn are this project's conservative choices, not vendor
    /// figures (the Spot SDK examples command 0.5 m/s and 0.8 rad/s).
    fn default() -> Self {
        Self {
            forward_max: 1.6,
            backward_max: 1.0,
            lateral_max: 1.0,
            yaw_rate_max: 1.5,
        }
    }
}

impl VelocityLimits {
    /// Checks limits read from a configuration; [`VelocityLimits::clamp`] does not panic on
    /// bad limits but their results are meaningless.
    pub fn validate(&self) -> Result<(), RobotMotionError> {
        let fields = [
            ("forward_max", self.forward_max),
            ("backward_max", self.backward_max),
            ("lateral_max", self.lateral_max),
            ("yaw_rate_max", self.yaw_rate_max),
        ];
        match fields
            .into_iter()
            .find(|(_, value)| !(value.is_finite() && *value >= 0.0))
        {
            Some((name, value)) => Err(RobotMotionError::InvalidLimit { name, value }),
            None => Ok(()),
        }
    }

    /// The command limited per axis, and whether anything changed. A non-finite component
    /// becomes 0 and counts as clamped: a robot must never receive it, and stopping that axis
    /// is the safe reading.
    pub fn clamp(&self, v: BodyVelocity) -> (BodyVelocity, bool) {
        let (forward, a) = clamp_axis(v.forward, -self.backward_max, self.forward_max);
        let (left, b) = clamp_axis(v.left, -self.lateral_max, self.lateral_max);
        let (yaw_rate, c) = clamp_axis(v.yaw_rate, -self.yaw_rate_max, self.yaw_rate_max);
        (BodyVelocity::new(forward, left, yaw_rate), a || b || c)
    }
}

/// Comparisons rather than `f32::clamp`, which panics when bad limits make `low > high`.
fn clamp_axis(value: f32, low: f32, high: f32) -> (f32, bool) {
    if !value.is_finite() {
        (0.0, true)
    } else if value > high {
        (high, true)
    } else if value < low {
        (low, true)
    } else {
        (value, false)
    }
}

/// The square goal grid of the goal-reaching task, centred on the start pose.
///
/// Defaults: 14 m x 14 m with 0.5 m cells, so 28 x 28 = 784 cells covering x (forward) and
/// y (left) in [-7, 7). Cell order: `cell = row * side + col`, where `col` counts cells along
/// x from -7 and `row` counts cells along y from -7; cell 0 is the back-right corner
/// (x, y near -7, -7), cell 27 the front-right, cell 756 the back-left and cell 783 the
/// front-left. The start pose lies at the corner shared by cells 377, 378, 405 and 406.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "GoalGridConfig")]
pub struct GoalGrid {
    size_m: f32,
    cell_m: f32,
    #[serde(skip_serializing)]
    side: u32,
}

#[derive(Deserialize)]
struct GoalGridConfig {
    size_m: f32,
    cell_m: f32,
}

impl TryFrom<GoalGridConfig> for GoalGrid {
    type Error = RobotMotionError;

    fn try_from(config: GoalGridConfig) -> Result<Self, Self::Error> {
        GoalGrid::new(config.size_m, config.cell_m)
    }
}

impl Default for GoalGrid {
    fn default() -> Self {
        Self {
            size_m: 14.0,
            cell_m: 0.5,
            side: 28,
        }
    }
}

impl GoalGrid {
    /// `size_m` must be a whole number of `cell_m` cells, at most 65535 per side so that the
    /// cell count fits a u32.
    pub fn new(size_m: f32, cell_m: f32) -> Result<Self, RobotMotionError> {
        let invalid = RobotMotionError::InvalidGrid { size_m, cell_m };
        if !(size_m.is_finite() && cell_m.is_finite() && size_m > 0.0 && cell_m > 0.0) {
            return Err(invalid);
        }
        let cells = f64::from(size_m) / f64::from(cell_m);
        let side = cells.round();
        if !(1.0..=65535.0).contains(&side) || (cells - side).abs() > 1e-4 {
            return Err(invalid);
        }
        Ok(Self {
            size_m,
            cell_m,
            side: side as u32,
        })
    }

    pub fn size_m(&self) -> f32 {
        self.size_m
    }

    pub fn cell_m(&self) -> f32 {
        self.cell_m
    }

    /// Cells per side.
    pub fn side(&self) -> u32 {
        self.side
    }

    pub fn cell_count(&self) -> u32 {
        self.side * self.side
    }

    /// The cell holding point (x, y), or `None` outside the grid (or for non-finite input).
    pub fn cell_of(&self, x: f32, y: f32) -> Option<u32> {
        let col = self.index_along(x)?;
        let row = self.index_along(y)?;
        Some(row * self.side + col)
    }

    /// Centre (x, y) of a cell.
    pub fn cell_center(&self, cell: u32) -> Result<(f32, f32), RobotMotionError> {
        if cell >= self.cell_count() {
            return Err(RobotMotionError::CellOutOfRange {
                cell,
                count: self.cell_count(),
            });
        }
        let centre = |index: u32| {
            let offset = (f64::from(index) + 0.5) * f64::from(self.cell_m);
            (offset - f64::from(self.size_m) / 2.0) as f32
        };
        Ok((centre(cell % self.side), centre(cell / self.side)))
    }

    /// Whether point (x, y) lies in `cell`.
    pub fn contains(&self, cell: u32, x: f32, y: f32) -> bool {
        self.cell_of(x, y) == Some(cell)
    }

    fn index_along(&self, coordinate: f32) -> Option<u32> {
        let half = f64::from(self.size_m) / 2.0;
        let from_edge = f64::from(coordinate) + half;
        if !(from_edge >= 0.0 && from_edge < f64::from(self.size_m)) {
            return None;
        }
        // The min guards a point a rounding error short of the far edge.
        let index = (from_edge / f64::from(self.cell_m)).floor() as u32;
        Some(index.min(self.side - 1))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f32::consts::{FRAC_PI_2, TAU};

    fn repeat(v: BodyVelocity, frames: usize) -> Vec<BodyVelocity> {
        vec![v; frames]
    }

    #[test]
    fn forward_motion_ends_ahead() {
        let path = integrate(
            &repeat(BodyVelocity::new(1.0, 0.0, 0.0), 20),
            FPS,
            Pose2::default(),
        )
        .unwrap();
        assert_eq!(path.len(), 20);
        let end = path[19];
        assert!((end.x - 1.0).abs() < 1e-5 && end.y.abs() < 1e-6 && end.heading == 0.0);
        assert!(
            (path[0].x - 0.05).abs() < 1e-6,
            "first pose is the end of frame 0"
        );
    }

    #[test]
    fn sideways_motion_follows_the_start_heading() {
        let start = Pose2::new(1.0, 2.0, FRAC_PI_2);
        let path = integrate(&repeat(BodyVelocity::new(0.0, 0.5, 0.0), 40), FPS, start).unwrap();
        let end = path[39];
        assert!((end.x - 0.0).abs() < 1e-5 && (end.y - 2.0).abs() < 1e-5);
    }

    #[test]
    fn turning_left_gives_positive_heading_and_left_drift() {
        let path = integrate(
            &repeat(BodyVelocity::new(0.5, 0.0, 0.8), 20),
            FPS,
            Pose2::default(),
        )
        .unwrap();
        let end = path[19];
        assert!((end.heading - 0.8).abs() < 1e-5);
        assert!(end.y > 0.0 && end.x > 0.0);
    }

    #[test]
    fn exact_arc_matches_the_circle() {
        // Radius 2 m, a quarter turn in 50 frames.
        let yaw_rate = FRAC_PI_2 / 2.5;
        let v = BodyVelocity::new(2.0 * yaw_rate, 0.0, yaw_rate);
        let end = integrate(&repeat(v, 50), FPS, Pose2::default()).unwrap()[49];
        assert!((end.x - 2.0).abs() < 1e-5 && (end.y - 2.0).abs() < 1e-5);
    }

    #[test]
    fn full_circle_returns_to_the_start() {
        let yaw_rate = TAU / 10.0;
        let v = BodyVelocity::new(yaw_rate, 0.0, yaw_rate);
        let start = Pose2::new(3.0, -1.0, 0.4);
        let end = integrate(&repeat(v, 200), FPS, start).unwrap()[199];
        assert!((end.x - start.x).abs() < 1e-4 && (end.y - start.y).abs() < 1e-4);
        assert!((end.heading - start.heading - TAU).abs() < 1e-4);
    }

    #[test]
    fn chunked_integration_equals_one_shot() {
        let velocities: Vec<BodyVelocity> = (0..97)
            .map(|t| {
                let t = t as f32 * 0.1;
                BodyVelocity::new(t.sin(), 0.3 * t.cos(), 0.5 - t * 0.05)
            })
            .collect();
        let start = Pose2::new(0.2, 0.1, -0.3);
        let one_shot = integrate(&velocities, FPS, start).unwrap();
        let mut running = start;
        let mut chunked = Vec::new();
        for chunk in velocities.chunks(4) {
            chunked.extend(integrate_from(&mut running, chunk, FPS).unwrap());
        }
        assert_eq!(chunked, one_shot);
        assert_eq!(running, *one_shot.last().unwrap());
    }

    #[test]
    fn bad_integration_input_is_rejected_without_moving_the_pose() {
        let mut pose = Pose2::new(1.0, 1.0, 0.0);
        let bad = [BodyVelocity::ZERO, BodyVelocity::new(f32::NAN, 0.0, 0.0)];
        assert_eq!(
            integrate_from(&mut pose, &bad, FPS),
            Err(RobotMotionError::NonFiniteVelocity { frame: 1 })
        );
        assert_eq!(pose, Pose2::new(1.0, 1.0, 0.0));
        assert_eq!(
            integrate(&[], 0.0, Pose2::default()),
            Err(RobotMotionError::InvalidFps(0.0))
        );
        assert_eq!(
            integrate(&[], FPS, Pose2::new(f32::INFINITY, 0.0, 0.0)),
            Err(RobotMotionError::NonFinitePose)
        );
        assert_eq!(integrate(&[], FPS, Pose2::default()), Ok(vec![]));
    }

    #[test]
    fn flat_buffers_round_trip() {
        let flat = [0.5, 0.0, 0.1, -0.2, 0.3, 0.0];
        let velocities = velocities_from_flat(&flat).unwrap();
        assert_eq!(velocities[1], BodyVelocity::new(-0.2, 0.3, 0.0));
        assert_eq!(velocities_to_flat(&velocities), flat);
        assert_eq!(
            velocities_from_flat(&[0.0; 4]),
            Err(RobotMotionError::BadVelocityLength { len: 4 })
        );
    }

    #[test]
    fn clamping_limits_each_axis_and_flags_it() {
        let limits = VelocityLimits::default();
        let inside = BodyVelocity::new(0.5, -0.2, 0.8);
        assert_eq!(limits.clamp(inside), (inside, false));
        let (v, clamped) = limits.clamp(BodyVelocity::new(3.0, 0.0, 0.0));
        assert!(clamped && v == BodyVelocity::new(1.6, 0.0, 0.0));
        let (v, clamped) = limits.clamp(BodyVelocity::new(-3.0, 2.0, -9.0));
        assert!(clamped && v == BodyVelocity::new(-1.0, 1.0, -1.5));
        let (v, clamped) = limits.clamp(BodyVelocity::new(0.4, f32::NAN, f32::INFINITY));
        assert!(clamped && v == BodyVelocity::new(0.4, 0.0, 0.0));
    }

    #[test]
    fn limits_are_validated() {
        assert_eq!(VelocityLimits::default().validate(), Ok(()));
        let bad = VelocityLimits {
            lateral_max: -1.0,
            ..VelocityLimits::default()
        };
        assert_eq!(
            bad.validate(),
            Err(RobotMotionError::InvalidLimit {
                name: "lateral_max",
                value: -1.0
            })
        );
        // Inverted limits must not panic.
        let _ = bad.clamp(BodyVelocity::new(0.0, 0.5, 0.0));
    }

    #[test]
    fn grid_cell_order_round_trips() {
        let grid = GoalGrid::default();
        assert_eq!((grid.side(), grid.cell_count()), (28, 784));
        for cell in 0..grid.cell_count() {
            let (x, y) = grid.cell_center(cell).unwrap();
            assert_eq!(grid.cell_of(x, y), Some(cell));
            assert!(grid.contains(cell, x, y));
        }
        assert_eq!(grid.cell_center(1).unwrap(), (-6.25, -6.75));
        assert_eq!(grid.cell_center(28).unwrap(), (-6.75, -6.25));
    }

    #[test]
    fn grid_corners_and_edges() {
        let grid = GoalGrid::default();
        assert_eq!(grid.cell_of(-7.0, -7.0), Some(0));
        assert_eq!(grid.cell_of(6.99, -7.0), Some(27));
        assert_eq!(grid.cell_of(-7.0, 6.99), Some(756));
        assert_eq!(grid.cell_of(6.99, 6.99), Some(783));
        assert_eq!(grid.cell_of(0.0, 0.0), Some(406));
        assert_eq!(grid.cell_of(-0.01, -0.01), Some(377));
        assert_eq!(grid.cell_of(7.0, 0.0), None);
        assert_eq!(grid.cell_of(0.0, -7.01), None);
        assert_eq!(grid.cell_of(f32::NAN, 0.0), None);
        assert!(!grid.contains(0, 0.0, 0.0));
        assert_eq!(
            grid.cell_center(784),
            Err(RobotMotionError::CellOutOfRange {
                cell: 784,
                count: 784
            })
        );
    }

    #[test]
    fn grid_is_configurable_and_validated() {
        let grid = GoalGrid::new(10.0, 1.0).unwrap();
        assert_eq!(grid.cell_count(), 100);
        assert_eq!(grid.cell_center(99).unwrap(), (4.5, 4.5));
        assert!(GoalGrid::new(14.0, 0.3).is_err());
        assert!(GoalGrid::new(14.0, 0.0).is_err());
        assert!(GoalGrid::new(f32::NAN, 0.5).is_err());
    }

    fn grid_from_config(size_m: f32, cell_m: f32) -> Result<GoalGrid, serde::de::value::Error> {
        let entries = [("size_m", size_m), ("cell_m", cell_m)].into_iter();
        GoalGrid::deserialize(serde::de::value::MapDeserializer::new(entries))
    }

    #[test]
    fn grid_deserialises_through_validation() {
        assert_eq!(grid_from_config(14.0, 0.5), Ok(GoalGrid::default()));
        assert!(grid_from_config(14.0, 0.3).is_err());
    }
}
