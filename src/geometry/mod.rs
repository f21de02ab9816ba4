//! Geometry: robot models and kinematics, tabletop scenes, the conditioning image, collision.

pub mod robot;
pub mod scene;
