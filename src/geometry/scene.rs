//! A problem instance τ: one tabletop scene. World frame: origin at the centre of the table
//! top, z up, x along the table's long side. Lengths in metres, angles in radians.
//!
//! Scenes are drawn from a [`crate::geometry::distribution`] (YAML beside the `.cg`);
//! a scene is a deterministic function of (distribution, scene number).

use nalgebra::Isometry3;
use serde::{Deserialize, Serialize};

/// The table top: a box whose top face is the plane z = 0.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Table {
    /// Length along x and width along y (2:1, like the image).
    pub size: [f64; 2],
    /// Thickness below z = 0 (for collision).
    pub thickness: f64,
}

/// A movable box: its full side lengths and its start pose (centre of the box).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SceneObject {
    pub name: String,
    pub size: [f64; 3],
    pub start: Isometry3<f64>,
}

/// An axis-aligned rectangle on the table (goal region, base area): centre and full size.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Rect {
    pub name: String,
    pub center: [f64; 2],
    pub size: [f64; 2],
}

/// A box obstacle standing on the table: centre, full size and yaw about z.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Obstacle {
    pub center: [f64; 3],
    pub size: [f64; 3],
    pub yaw: f64,
}

/// Where a fixed-base robot stands: planar pose (x, y, yaw) of its root link at z = `z`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RobotBase {
    pub name: String,
    pub pose: [f64; 3],
    pub z: f64,
}

/// One instance τ.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Scene {
    /// The scene number it was generated from.
    pub number: u64,
    pub table: Table,
    pub objects: Vec<SceneObject>,
    pub regions: Vec<Rect>,
    /// Obstacles of each `obstacles` entity, by entity name.
    pub obstacles: Vec<(String, Vec<Obstacle>)>,
    pub base_areas: Vec<Rect>,
    /// Bases of the fixed-base robots.
    pub robot_bases: Vec<RobotBase>,
}

impl Scene {
    /// A table with nothing on it: a placeholder until a solver is given a real scene.
    pub fn empty() -> Scene {
        Scene {
            number: 0,
            table: Table {
                size: [1.0, 0.5],
                thickness: 0.05,
            },
            objects: Vec::new(),
            regions: Vec::new(),
            obstacles: Vec::new(),
            base_areas: Vec::new(),
            robot_bases: Vec::new(),
        }
    }

    pub fn object(&self, name: &str) -> Option<&SceneObject> {
        self.objects.iter().find(|o| o.name == name)
    }

    pub fn region(&self, name: &str) -> Option<&Rect> {
        self.regions.iter().find(|r| r.name == name)
    }

    pub fn base_area(&self, name: &str) -> Option<&Rect> {
        self.base_areas.iter().find(|r| r.name == name)
    }

    pub fn obstacles(&self, name: &str) -> &[Obstacle] {
        self.obstacles
            .iter()
            .find(|(n, _)| n == name)
            .map_or(&[], |(_, o)| o.as_slice())
    }

    pub fn robot_base(&self, name: &str) -> Option<&RobotBase> {
        self.robot_bases.iter().find(|b| b.name == name)
    }
}

impl RobotBase {
    /// Pose of the robot's root link in the world.
    pub fn isometry(&self) -> Isometry3<f64> {
        Isometry3::from_parts(
            nalgebra::Translation3::new(self.pose[0], self.pose[1], self.z),
            nalgebra::UnitQuaternion::from_euler_angles(0.0, 0.0, self.pose[2]),
        )
    }
}
