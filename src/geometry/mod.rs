//! Geometry: robot models and kinematics, tabletop scenes, the conditioning image, collision.
//! It knows no problem types (`check`), so `check` can read robots through it; pictures of
//! problems and samples are in [`crate::picture`].

pub mod collision;
pub mod distribution;
pub mod image;
pub mod robot;
pub mod scene;
pub mod yaml;
