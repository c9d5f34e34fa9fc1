//! Motion representations and conversions: HumanML3D features and joints, robot velocities,
//! paths and goal cells.

pub mod bvh;
pub mod human;
pub mod robot;
