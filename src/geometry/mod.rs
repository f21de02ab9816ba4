//! Geometry: robot models and kinematics, tabletop scenes, the conditioning image, collision.

pub mod collision;
pub mod distribution;
pub mod draw;
pub mod image;
pub mod robot;
pub mod scene;
pub mod yaml;
