//! Motion representations and conversions: HumanML3D features and joints, robot velocities,
//! paths and goal cells, and the 3-D vector helpers they share.

pub mod bvh;
pub mod human;
pub mod robot;
pub mod vec3;
