//! Exact collision geometry: robot links, boxes and the table as parry shapes in the world,
//! and the signed distance between two bodies. This is the verdict's ground truth (the
//! features use sphere models); the nalgebra ↔ parry boundary lives only here.
//!
//! A body is a list of placed convex shapes. Its signed distance to another body is the
//! smallest pairwise value: the gap when they are apart, minus the penetration depth of the
//! deepest pair when they overlap.

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use parry3d_f64::query::{self, ClosestPoints};
pub use parry3d_f64::shape::SharedShape;

use super::robot::{Robot, ShapeGeometry};
use super::scene::{Obstacle, Scene, SceneObject, Table};

/// One convex shape placed in the world.
pub type PlacedShape = (Isometry3<f64>, SharedShape);

/// A parry shape for a URDF primitive and the rotation that puts parry's axis
/// (y for cylinders) on the URDF's axis (z).
fn parry_shape(g: &ShapeGeometry) -> (SharedShape, Isometry3<f64>) {
    let y_to_z = Isometry3::rotation(Vector3::x() * std::f64::consts::FRAC_PI_2);
    match *g {
        ShapeGeometry::Box { size } => (
            SharedShape::cuboid(size[0] / 2.0, size[1] / 2.0, size[2] / 2.0),
            Isometry3::identity(),
        ),
        ShapeGeometry::Cylinder { radius, length } => {
            (SharedShape::cylinder(length / 2.0, radius), y_to_z)
        }
        ShapeGeometry::Capsule { radius, length } => (
            SharedShape::capsule_z(length / 2.0, radius),
            Isometry3::identity(),
        ),
        ShapeGeometry::Sphere { radius } => (SharedShape::ball(radius), Isometry3::identity()),
    }
}

/// A URDF collision element as a parry shape placed in its link's frame.
pub fn link_shape(c: &super::robot::CollisionShape) -> PlacedShape {
    let (shape, axis) = parry_shape(&c.geometry);
    (c.origin * axis, shape)
}

/// A robot's collision shapes, built once, placed at any (q, base) without rebuilding them.
#[derive(Debug, Clone)]
pub struct RobotGeometry {
    robot: Robot,
    /// (link index, shape pose in the link frame, shape)
    shapes: Vec<(usize, Isometry3<f64>, SharedShape)>,
    poses: Vec<Isometry3<f64>>,
}

impl RobotGeometry {
    pub fn new(robot: &Robot) -> RobotGeometry {
        let mut shapes = Vec::new();
        for (link, list) in robot.collision_shapes().iter().enumerate() {
            for c in list {
                let (shape, axis) = parry_shape(&c.geometry);
                shapes.push((link, c.origin * axis, shape));
            }
        }
        RobotGeometry {
            robot: robot.clone(),
            shapes,
            poses: Vec::new(),
        }
    }

    pub fn robot(&self) -> &Robot {
        &self.robot
    }

    /// World shapes of every link at joints `q` with the root at `base`, written into `out`.
    pub fn place_into(&mut self, q: &[f64], base: &Isometry3<f64>, out: &mut Vec<PlacedShape>) {
        self.robot.forward_kinematics(q, &mut self.poses);
        out.clear();
        for (link, local, shape) in &self.shapes {
            out.push((base * self.poses[*link] * local, shape.clone()));
        }
    }

    /// World shapes of the links selected by `keep(link name)`, e.g. to leave out the
    /// fingers when checking the object they hold.
    pub fn place_links(
        &mut self,
        q: &[f64],
        base: &Isometry3<f64>,
        keep: impl Fn(&str) -> bool,
    ) -> Vec<PlacedShape> {
        self.robot.forward_kinematics(q, &mut self.poses);
        self.shapes
            .iter()
            .filter(|(link, _, _)| keep(&self.robot.links[*link].name))
            .map(|(link, local, shape)| (base * self.poses[*link] * local, shape.clone()))
            .collect()
    }

    pub fn place(&mut self, q: &[f64], base: &Isometry3<f64>) -> Vec<PlacedShape> {
        let mut out = Vec::with_capacity(self.shapes.len());
        self.place_into(q, base, &mut out);
        out
    }
}

/// A box of full side lengths `size` centred at `pose`.
pub fn box_at(size: [f64; 3], pose: Isometry3<f64>) -> PlacedShape {
    (
        pose,
        SharedShape::cuboid(size[0] / 2.0, size[1] / 2.0, size[2] / 2.0),
    )
}

/// A scene object (box) at `pose` (its centre), e.g. a placement or its start pose.
pub fn object_at(object: &SceneObject, pose: Isometry3<f64>) -> PlacedShape {
    box_at(object.size, pose)
}

/// Obstacle boxes in the world.
pub fn obstacle_shapes(obstacles: &[Obstacle]) -> Vec<PlacedShape> {
    obstacles
        .iter()
        .map(|o| {
            let pose = Isometry3::from_parts(
                Translation3::new(o.center[0], o.center[1], o.center[2]),
                UnitQuaternion::from_axis_angle(&Vector3::z_axis(), o.yaw),
            );
            box_at(o.size, pose)
        })
        .collect()
}

/// Every obstacle of every obstacles entity of the scene.
pub fn scene_obstacle_shapes(scene: &Scene) -> Vec<PlacedShape> {
    scene
        .obstacles
        .iter()
        .flat_map(|(_, boxes)| obstacle_shapes(boxes))
        .collect()
}

/// The table: a slab whose top face is z = 0.
pub fn table_shape(table: &Table) -> PlacedShape {
    box_at(
        [table.size[0], table.size[1], table.thickness],
        Isometry3::translation(0.0, 0.0, -table.thickness / 2.0),
    )
}

/// Signed distance of two convex placed shapes: the gap, or minus the penetration depth.
/// A pair parry cannot handle counts as colliding (−∞), so the verdict never passes it.
///
/// The gap comes from `closest_points`, not `query::distance`: in parry 0.25 the latter
/// overestimates the gap between two cuboids that are offset sideways (dimforge/parry#431).
pub fn shape_signed_distance(a: &PlacedShape, b: &PlacedShape) -> f64 {
    match query::closest_points(&a.0, a.1.as_ref(), &b.0, b.1.as_ref(), f64::MAX) {
        Ok(ClosestPoints::WithinMargin(p1, p2)) => return (p1 - p2).norm(),
        Ok(ClosestPoints::Intersecting) => {}
        Ok(ClosestPoints::Disjoint) => return f64::INFINITY,
        Err(_) => return f64::NEG_INFINITY,
    }
    match query::contact(&a.0, a.1.as_ref(), &b.0, b.1.as_ref(), 0.0) {
        Ok(Some(c)) => c.dist.min(0.0),
        Ok(None) => 0.0,
        Err(_) => f64::NEG_INFINITY,
    }
}

/// The closest (or deepest) pair of two bodies: (signed distance, index in a, index in b).
/// `None` when either body is empty.
pub fn closest_pair(a: &[PlacedShape], b: &[PlacedShape]) -> Option<(f64, usize, usize)> {
    let boxes_b: Vec<_> = b.iter().map(|s| s.1.compute_aabb(&s.0)).collect();
    let mut best: Option<(f64, usize, usize)> = None;
    for (i, sa) in a.iter().enumerate() {
        let box_a = sa.1.compute_aabb(&sa.0);
        for (j, sb) in b.iter().enumerate() {
            // the gap between bounding boxes bounds the shapes' gap from below
            let lower = (box_a.mins - boxes_b[j].maxs)
                .sup(&(boxes_b[j].mins - box_a.maxs))
                .sup(&Vector3::zeros())
                .norm();
            if best.is_some_and(|(d, _, _)| lower >= d) {
                continue;
            }
            let d = shape_signed_distance(sa, sb);
            if best.is_none_or(|(bd, _, _)| d < bd) {
                best = Some((d, i, j));
            }
        }
    }
    best
}

/// Exact signed distance between two bodies; +∞ when either is empty (nothing to hit).
pub fn exact_signed_distance(a: &[PlacedShape], b: &[PlacedShape]) -> f64 {
    closest_pair(a, b).map_or(f64::INFINITY, |(d, _, _)| d)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cube(half: f64, x: f64, y: f64, z: f64) -> PlacedShape {
        box_at([2.0 * half; 3], Isometry3::translation(x, y, z))
    }

    fn ball(r: f64, x: f64, y: f64, z: f64) -> PlacedShape {
        (Isometry3::translation(x, y, z), SharedShape::ball(r))
    }

    #[test]
    fn two_boxes_apart_and_overlapping() {
        let a = cube(0.5, 0.0, 0.0, 0.0);
        assert!((shape_signed_distance(&a, &cube(0.5, 1.5, 0.0, 0.0)) - 0.5).abs() < 1e-9);
        assert!((shape_signed_distance(&a, &cube(0.5, 0.8, 0.0, 0.0)) + 0.2).abs() < 1e-9);
        // diagonal offset: the gap is between edges, √(0.2² + 0.2²)
        let d = shape_signed_distance(&a, &cube(0.5, 1.2, 1.2, 0.0));
        assert!((d - 0.08f64.sqrt()).abs() < 1e-9, "{d}");
        // sideways offset, both argument orders: the gap is 0.2 along x
        let b = cube(0.5, 1.2, 0.3, 0.0);
        assert!((shape_signed_distance(&a, &b) - 0.2).abs() < 1e-9);
        assert!((shape_signed_distance(&b, &a) - 0.2).abs() < 1e-9);
        // a box turned 45° about z, edge first, reaches x = 1.2 − 0.5·√2 = 0.493: 7 mm into a
        let turned = box_at(
            [1.0; 3],
            Isometry3::new(
                Vector3::new(1.2, 0.1, 0.0),
                Vector3::z() * std::f64::consts::FRAC_PI_4,
            ),
        );
        let d = shape_signed_distance(&a, &turned);
        assert!((d - (0.7 - 0.5 * 2f64.sqrt())).abs() < 1e-9, "{d}");
    }

    #[test]
    fn sphere_and_box() {
        let b = cube(0.1, 0.0, 0.0, 0.0);
        assert!((shape_signed_distance(&ball(0.1, 0.3, 0.0, 0.0), &b) - 0.1).abs() < 1e-9);
        // nearest to the box edge at (0.1, 0.1): √0.02 − 0.05
        let d = shape_signed_distance(&ball(0.05, 0.2, 0.2, 0.0), &b);
        assert!((d - (0.02f64.sqrt() - 0.05)).abs() < 1e-9, "{d}");
        // a box turned 45° reaches x = 0.1·√2 with its edge
        let turned = box_at(
            [0.2; 3],
            Isometry3::rotation(Vector3::z() * std::f64::consts::FRAC_PI_4),
        );
        let d = shape_signed_distance(&ball(0.05, 0.3, 0.0, 0.0), &turned);
        assert!((d - (0.3 - 0.02f64.sqrt() - 0.05)).abs() < 1e-9, "{d}");
        // sphere centre 0.05 inside the face: penetration 0.05 + radius 0.1
        let d = shape_signed_distance(&ball(0.1, 0.05, 0.0, 0.0), &b);
        assert!((d + 0.15).abs() < 1e-6, "{d}");
    }

    #[test]
    fn bodies_take_the_closest_pair() {
        let a = vec![cube(0.1, 0.0, 0.0, 0.0), cube(0.1, 1.0, 0.0, 0.0)];
        let b = vec![ball(0.1, 3.0, 0.0, 0.0), ball(0.1, 1.5, 0.0, 0.0)];
        let (d, i, j) = closest_pair(&a, &b).unwrap();
        assert_eq!((i, j), (1, 1));
        assert!((d - 0.3).abs() < 1e-9);
        assert_eq!(exact_signed_distance(&a, &[]), f64::INFINITY);
    }

    #[test]
    fn cylinders_stand_along_z() {
        let g = ShapeGeometry::Cylinder {
            radius: 0.05,
            length: 0.4,
        };
        let (shape, axis) = parry_shape(&g);
        let cyl = (axis, shape);
        // 0.2 above the top face, and 0.25 beside the side
        let above = shape_signed_distance(&cyl, &ball(0.01, 0.0, 0.0, 0.41));
        assert!((above - 0.2).abs() < 1e-9, "{above}");
        let beside = shape_signed_distance(&cyl, &ball(0.01, 0.31, 0.0, 0.0));
        assert!((beside - 0.25).abs() < 1e-9, "{beside}");
    }
}
