//! Goal-reaching pairs: the goal-grid cell where a robot trajectory ends, paired with the
//! trajectory.

use serde::{Deserialize, Serialize};

use motionglot_core::motion::robot::{integrate, BodyVelocity, GoalGrid, Pose2, FPS};

use super::robot_commands::Gait;
use super::robot_set::RobotSample;
use super::splits::Split;
use super::DataError;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GoalSample {
    pub id: String,
    pub split: Split,
    /// The robot sample the trajectory comes from.
    pub robot_id: String,
    /// The goal cell of the end position (see [`GoalGrid`] for the cell order).
    pub cell: u32,
    /// End pose in the start frame (x forward, y left).
    pub end: Pose2,
    pub gait: Gait,
    pub frames: usize,
    #[serde(skip)]
    pub velocities: Vec<BodyVelocity>,
}

/// One goal pair per robot sample whose trajectory ends inside `grid`.
pub fn goal_samples(robot: &[RobotSample], grid: &GoalGrid) -> Result<Vec<GoalSample>, DataError> {
    let mut goals = Vec::with_capacity(robot.len());
    for sample in robot {
        let end = integrate(&sample.velocities, FPS, Pose2::default())?
            .last()
            .copied()
            .unwrap_or_default();
        if let Some(cell) = grid.cell_of(end.x, end.y) {
            goals.push(GoalSample {
                id: sample.id.replacen("robot", "goal", 1),
                split: sample.split,
                robot_id: sample.id.clone(),
                cell,
                end,
                gait: sample.program.gait,
                frames: sample.frames,
                velocities: sample.velocities.clone(),
            });
        }
    }
    Ok(goals)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::robot_set::generate_robot_samples;

    #[test]
    fn goals_are_the_cells_where_trajectories_end() {
        let grid = GoalGrid::default();
        let robot = generate_robot_samples(9, Split::Train, 120);
        let goals = goal_samples(&robot, &grid).unwrap();
        assert!(
            goals.len() > robot.len() / 2,
            "{} of {}",
            goals.len(),
            robot.len()
        );
        for goal in &goals {
            assert!(goal.cell < grid.cell_count());
            assert!(grid.contains(goal.cell, goal.end.x, goal.end.y));
            let source = robot.iter().find(|r| r.id == goal.robot_id).unwrap();
            assert_eq!(source.velocities, goal.velocities);
        }
        let standing = goals
            .iter()
            .filter(|g| g.end.x.hypot(g.end.y) < 0.25)
            .count();
        assert!(
            standing < goals.len(),
            "some goals must lie away from the start"
        );
    }
}
