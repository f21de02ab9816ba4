//! Robot models read from URDF: the kinematic tree, joint limits and forward kinematics.
//!
//! Our own small FK over urdf-rs joints (the `k` crate pins other nalgebra/urdf-rs versions).

use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Translation3, Unit, UnitQuaternion, Vector3};

/// Why a robot model could not be loaded.
#[derive(Debug, thiserror::Error, miette::Diagnostic)]
pub enum RobotError {
    #[error("cannot read URDF {path}: {message}")]
    Read { path: PathBuf, message: String },
    #[error("URDF {path}: {message}")]
    Invalid { path: PathBuf, message: String },
}

/// How a joint moves its child link.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum JointMotion {
    Fixed,
    /// Rotation about the unit axis (revolute and continuous joints).
    Revolute {
        axis: Unit<Vector3<f64>>,
    },
    /// Translation along the unit axis.
    Prismatic {
        axis: Unit<Vector3<f64>>,
    },
}

/// A link of the kinematic tree and the joint that attaches it to its parent.
#[derive(Debug, Clone)]
pub struct Link {
    pub name: String,
    /// Parent link index; `None` for the root.
    pub parent: Option<usize>,
    /// Joint origin in the parent link frame.
    pub origin: Isometry3<f64>,
    pub motion: JointMotion,
    /// Index into the joint vector q for movable joints.
    pub q_index: Option<usize>,
}

/// A primitive collision shape in its link's frame, as URDF `<collision>` declares it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ShapeGeometry {
    /// Full side lengths along the local axes.
    Box {
        size: [f64; 3],
    },
    /// Axis along local z, centred on the origin; `length` is the full length.
    Cylinder {
        radius: f64,
        length: f64,
    },
    /// Cylinder part along local z with hemispherical caps; `length` excludes the caps.
    Capsule {
        radius: f64,
        length: f64,
    },
    Sphere {
        radius: f64,
    },
}

/// One collision shape of a link and where it sits in the link frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CollisionShape {
    pub origin: Isometry3<f64>,
    pub geometry: ShapeGeometry,
}

/// A robot: links in topological order (parents before children) and movable joints.
#[derive(Debug, Clone)]
pub struct Robot {
    pub name: String,
    pub source: PathBuf,
    pub links: Vec<Link>,
    /// Names of the movable joints, in q order.
    pub joint_names: Vec<String>,
    /// (lower, upper) of each movable joint; continuous joints get ±π.
    pub limits: Vec<(f64, f64)>,
    /// Collision shapes of each link, indexed like `links`.
    collision: Vec<Vec<CollisionShape>>,
}

/// Pose of a mobile base placed by an SE2 value: the root frame at (x, y) on the table-top
/// plane z = 0, turned by `theta` about z.
pub fn se2_to_isometry(x: f64, y: f64, theta: f64) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(x, y, 0.0),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), theta),
    )
}

/// Reads a link's `<collision>` elements; meshes are refused because the exact collision
/// check would otherwise ignore them silently.
fn link_collision(
    link: &urdf_rs::Link,
    invalid: &dyn Fn(String) -> RobotError,
) -> Result<Vec<CollisionShape>, RobotError> {
    let mut shapes = Vec::with_capacity(link.collision.len());
    for c in &link.collision {
        let geometry = match c.geometry {
            urdf_rs::Geometry::Box { ref size } => ShapeGeometry::Box { size: size.0 },
            urdf_rs::Geometry::Cylinder { radius, length } => {
                ShapeGeometry::Cylinder { radius, length }
            }
            urdf_rs::Geometry::Capsule { radius, length } => {
                ShapeGeometry::Capsule { radius, length }
            }
            urdf_rs::Geometry::Sphere { radius } => ShapeGeometry::Sphere { radius },
            urdf_rs::Geometry::Mesh { ref filename, .. } => {
                return Err(invalid(format!(
                    "link '{}': mesh collision geometry ({filename}) is not supported; \
                     approximate it with box, cylinder, capsule or sphere elements",
                    link.name
                )))
            }
        };
        let positive = match geometry {
            ShapeGeometry::Box { size } => size.iter().all(|&v| v > 0.0),
            ShapeGeometry::Cylinder { radius, length } => radius > 0.0 && length > 0.0,
            ShapeGeometry::Capsule { radius, length } => radius > 0.0 && length >= 0.0,
            ShapeGeometry::Sphere { radius } => radius > 0.0,
        };
        if !positive {
            return Err(invalid(format!(
                "link '{}': collision geometry must have positive dimensions, got {geometry:?}",
                link.name
            )));
        }
        shapes.push(CollisionShape {
            origin: origin_isometry(&c.origin),
            geometry,
        });
    }
    Ok(shapes)
}

fn vec3(v: &urdf_rs::Vec3) -> Vector3<f64> {
    Vector3::new(v[0], v[1], v[2])
}

/// A URDF `<origin xyz rpy>` as an isometry (rpy is fixed-axis roll, pitch, yaw).
pub fn origin_isometry(pose: &urdf_rs::Pose) -> Isometry3<f64> {
    let r = UnitQuaternion::from_euler_angles(pose.rpy[0], pose.rpy[1], pose.rpy[2]);
    Isometry3::from_parts(Translation3::from(vec3(&pose.xyz)), r)
}

impl Robot {
    /// Reads a URDF file.
    pub fn from_urdf_file(path: &Path) -> Result<Robot, RobotError> {
        let text = std::fs::read_to_string(path).map_err(|e| RobotError::Read {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        let urdf = urdf_rs::read_from_string(&text).map_err(|e| RobotError::Invalid {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        Self::from_urdf(&urdf, path)
    }

    /// Builds the kinematic tree of a parsed URDF.
    pub fn from_urdf(urdf: &urdf_rs::Robot, source: &Path) -> Result<Robot, RobotError> {
        let invalid = |message: String| RobotError::Invalid {
            path: source.to_path_buf(),
            message,
        };
        if urdf.links.is_empty() {
            return Err(invalid("the robot has no links".into()));
        }
        let names: Vec<&str> = urdf.links.iter().map(|l| l.name.as_str()).collect();
        let find = |n: &str| names.iter().position(|m| *m == n);
        // parent joint of each link
        let mut parent_joint: Vec<Option<usize>> = vec![None; names.len()];
        for (j, joint) in urdf.joints.iter().enumerate() {
            let child = find(&joint.child.link).ok_or_else(|| {
                invalid(format!(
                    "joint '{}' names unknown child link '{}'",
                    joint.name, joint.child.link
                ))
            })?;
            find(&joint.parent.link).ok_or_else(|| {
                invalid(format!(
                    "joint '{}' names unknown parent link '{}'",
                    joint.name, joint.parent.link
                ))
            })?;
            if parent_joint[child].is_some() {
                return Err(invalid(format!(
                    "link '{}' has two parent joints",
                    joint.child.link
                )));
            }
            parent_joint[child] = Some(j);
        }
        let roots: Vec<usize> = (0..names.len())
            .filter(|&i| parent_joint[i].is_none())
            .collect();
        if roots.len() != 1 {
            return Err(invalid(format!(
                "expected one root link, found {}",
                roots.len()
            )));
        }
        // breadth-first from the root: parents before children, movable joints in that order
        let mut order = vec![roots[0]];
        let mut index_of = vec![usize::MAX; names.len()];
        index_of[roots[0]] = 0;
        let mut links = vec![Link {
            name: names[roots[0]].to_string(),
            parent: None,
            origin: Isometry3::identity(),
            motion: JointMotion::Fixed,
            q_index: None,
        }];
        let mut joint_names = Vec::new();
        let mut limits = Vec::new();
        let mut k = 0;
        while k < order.len() {
            let parent = order[k];
            for (j, joint) in urdf.joints.iter().enumerate() {
                if find(&joint.parent.link) != Some(parent) {
                    continue;
                }
                let child = find(&joint.child.link).expect("checked above");
                if index_of[child] != usize::MAX {
                    return Err(invalid(format!(
                        "joint '{}' closes a kinematic loop",
                        joint.name
                    )));
                }
                debug_assert_eq!(parent_joint[child], Some(j));
                let axis = Unit::try_new(vec3(&joint.axis.xyz), 1e-9);
                let movable = |axis: Option<Unit<Vector3<f64>>>| {
                    axis.ok_or_else(|| invalid(format!("joint '{}' has a zero axis", joint.name)))
                };
                let (motion, limit) = match joint.joint_type {
                    urdf_rs::JointType::Revolute => (
                        JointMotion::Revolute { axis: movable(axis)? },
                        Some((joint.limit.lower, joint.limit.upper)),
                    ),
                    urdf_rs::JointType::Continuous => (
                        JointMotion::Revolute { axis: movable(axis)? },
                        Some((-std::f64::consts::PI, std::f64::consts::PI)),
                    ),
                    urdf_rs::JointType::Prismatic => (
                        JointMotion::Prismatic { axis: movable(axis)? },
                        Some((joint.limit.lower, joint.limit.upper)),
                    ),
                    urdf_rs::JointType::Fixed => (JointMotion::Fixed, None),
                    ref other => {
                        return Err(invalid(format!(
                            "joint '{}' has unsupported type {other:?} (use revolute, continuous, prismatic or fixed)",
                            joint.name
                        )))
                    }
                };
                let q_index = limit.map(|(lo, hi)| {
                    joint_names.push(joint.name.clone());
                    limits.push((lo, hi));
                    limits.len() - 1
                });
                if let Some((lo, hi)) = limit {
                    if lo.partial_cmp(&hi) != Some(std::cmp::Ordering::Less) && lo != hi {
                        return Err(invalid(format!(
                            "joint '{}' has lower limit {lo} above upper {hi}",
                            joint.name
                        )));
                    }
                }
                index_of[child] = links.len();
                order.push(child);
                links.push(Link {
                    name: names[child].to_string(),
                    parent: Some(index_of[parent]),
                    origin: origin_isometry(&joint.origin),
                    motion,
                    q_index,
                });
            }
            k += 1;
        }
        if links.len() != names.len() {
            return Err(invalid("some links are not connected to the root".into()));
        }
        let collision = order
            .iter()
            .map(|&i| link_collision(&urdf.links[i], &invalid))
            .collect::<Result<_, _>>()?;
        Ok(Robot {
            name: urdf.name.clone(),
            source: source.to_path_buf(),
            links,
            joint_names,
            limits,
            collision,
        })
    }

    /// A robot built in code (tests, synthetic arms): links in topological order, no
    /// collision shapes.
    pub fn from_links(
        name: String,
        source: PathBuf,
        links: Vec<Link>,
        joint_names: Vec<String>,
        limits: Vec<(f64, f64)>,
    ) -> Robot {
        let collision = vec![Vec::new(); links.len()];
        Robot {
            name,
            source,
            links,
            joint_names,
            limits,
            collision,
        }
    }

    /// Number of movable joints.
    pub fn dof(&self) -> usize {
        self.limits.len()
    }

    /// Collision shapes of every link (indexed like `links`), in link-local frames.
    pub fn collision_shapes(&self) -> &[Vec<CollisionShape>] {
        &self.collision
    }

    pub fn link_index(&self, name: &str) -> Option<usize> {
        self.links.iter().position(|l| l.name == name)
    }

    /// Poses of all links in the robot's root frame at joints `q`, written into `out`
    /// (resized once; no allocation when it already has the right length).
    pub fn forward_kinematics(&self, q: &[f64], out: &mut Vec<Isometry3<f64>>) {
        assert_eq!(q.len(), self.dof(), "joint vector has the wrong dimension");
        out.resize(self.links.len(), Isometry3::identity());
        for (i, link) in self.links.iter().enumerate() {
            let local =
                link.origin * joint_transform(link.motion, link.q_index.map_or(0.0, |k| q[k]));
            out[i] = match link.parent {
                Some(p) => out[p] * local,
                None => local,
            };
        }
    }
}

/// Transform produced by a joint at position `value`.
pub fn joint_transform(motion: JointMotion, value: f64) -> Isometry3<f64> {
    match motion {
        JointMotion::Fixed => Isometry3::identity(),
        JointMotion::Revolute { axis } => Isometry3::from_parts(
            Translation3::identity(),
            UnitQuaternion::from_axis_angle(&axis, value),
        ),
        JointMotion::Prismatic { axis } => Isometry3::from_parts(
            Translation3::from(axis.into_inner() * value),
            UnitQuaternion::identity(),
        ),
    }
}

/// The two-finger hand around a tool frame, read from the URDF: the links rigidly attached
/// to the frame (through fixed joints, and prismatic ones at their upper limit, i.e. open)
/// and, among their leaves, the two fingers farthest apart across the approach.
#[derive(Debug, Clone)]
pub struct Gripper {
    /// Approach direction in the tool frame: its z axis (the convention of every tool
    /// frame a `.cg` file declares).
    pub approach: Vector3<f64>,
    /// Unit axis from one finger to the other in the tool frame, across the approach;
    /// `None` when the hand has no two fingers.
    pub fingers: Option<Vector3<f64>>,
    /// Distance between the two fingers' frames across the approach (open), metres.
    pub opening: Option<f64>,
    /// Collision shapes of the hand's links in the tool frame.
    pub shapes: Vec<CollisionShape>,
}

impl Robot {
    /// The hand rigidly attached to link `tool` (see [`Gripper`]).
    pub fn gripper(&self, tool: usize) -> Gripper {
        let rigid = |l: &Link| matches!(l.motion, JointMotion::Fixed) || l.q_index.is_none();
        // the topmost link the tool is rigidly attached to
        let mut root = tool;
        while let Some(p) = self.links[root].parent {
            if !rigid(&self.links[root]) {
                break;
            }
            root = p;
        }
        // poses relative to `root` of the links attached to it through fixed or prismatic
        // joints (prismatic at the upper limit)
        let mut rel: Vec<Option<Isometry3<f64>>> = vec![None; self.links.len()];
        rel[root] = Some(Isometry3::identity());
        for (i, l) in self.links.iter().enumerate() {
            let (Some(p), true) = (l.parent, i != root) else {
                continue;
            };
            let Some(parent) = rel[p] else { continue };
            let motion = match (l.motion, l.q_index) {
                (JointMotion::Prismatic { .. }, Some(k)) => {
                    joint_transform(l.motion, self.limits[k].1)
                }
                (JointMotion::Fixed, _) | (_, None) => Isometry3::identity(),
                _ => continue,
            };
            rel[i] = Some(parent * l.origin * motion);
        }
        let tool_inv = rel[tool].unwrap_or_else(Isometry3::identity).inverse();
        let approach = Vector3::z();
        let has_child = |i: usize| self.links.iter().any(|l| l.parent == Some(i));
        let leaves: Vec<Vector3<f64>> = (0..self.links.len())
            .filter(|&i| i != tool && !has_child(i))
            .filter_map(|i| rel[i].map(|r| (tool_inv * r).translation.vector))
            .collect();
        let mut best: Option<(f64, Vector3<f64>)> = None;
        for (a, pa) in leaves.iter().enumerate() {
            for pb in &leaves[a + 1..] {
                let d = pa - pb;
                let across = d - approach * d.dot(&approach);
                let w = across.norm();
                if w > 1e-6 && best.is_none_or(|(bw, _)| w > bw) {
                    best = Some((w, across / w));
                }
            }
        }
        let shapes = (0..self.links.len())
            .filter_map(|i| rel[i].map(|r| (i, tool_inv * r)))
            .flat_map(|(i, pose)| {
                self.collision[i].iter().map(move |c| CollisionShape {
                    origin: pose * c.origin,
                    geometry: c.geometry,
                })
            })
            .collect();
        Gripper {
            approach,
            fingers: best.map(|b| b.1),
            opening: best.map(|b| b.0),
            shapes,
        }
    }
}

impl ShapeGeometry {
    /// Half extent of the shape along the unit direction `d` given in its own frame
    /// (its support distance from the centre).
    pub fn half_extent(&self, d: &Vector3<f64>) -> f64 {
        match *self {
            ShapeGeometry::Box { size } => (0..3).map(|k| d[k].abs() * size[k] / 2.0).sum(),
            ShapeGeometry::Cylinder { radius, length } => {
                d.z.abs() * length / 2.0 + radius * (1.0 - d.z * d.z).max(0.0).sqrt()
            }
            ShapeGeometry::Capsule { radius, length } => d.z.abs() * length / 2.0 + radius,
            ShapeGeometry::Sphere { radius } => radius,
        }
    }
}
