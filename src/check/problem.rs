//! The checked problem: every name resolved to an index, every type known.
//!
//! This is the contract between the front end (`syntax`, `check`) and everything after it
//! (`graph`, `features`, `project`, `learn`). Indices are positions in the `Problem`'s vectors.

use std::path::PathBuf;

use serde::Serialize;

use crate::syntax::Span;

/// Index of a robot in [`Problem::robots`].
pub type RobotId = usize;
/// Index of a scene entity in [`Problem::entities`].
pub type EntityId = usize;
/// Index of a variable in [`Problem::variables`].
pub type VarId = usize;

/// A compiled `.cg` file.
#[derive(Debug, Clone, Serialize)]
pub struct Problem {
    pub name: String,
    /// The `.cg` file it came from.
    pub source: PathBuf,
    /// The scene distribution (YAML), resolved relative to the `.cg` file.
    pub scene: PathBuf,
    pub robots: Vec<RobotDecl>,
    pub entities: Vec<Entity>,
    pub variables: Vec<Variable>,
    pub constraints: Vec<Constraint>,
    /// Samplers in the order the file declares them, which is the sampling order.
    pub samplers: Vec<Sampler>,
}

/// A robot model the problem uses.
#[derive(Debug, Clone, Serialize)]
pub struct RobotDecl {
    pub name: String,
    /// URDF file, resolved relative to the `.cg` file.
    pub urdf: PathBuf,
    /// Mobile robots have a planar base placed by an `SE2` variable.
    pub mobile: bool,
    /// Number of movable joints in the URDF (the dimension of `joints(robot)`).
    pub dof: usize,
    /// Named frames: (alias used in the `.cg`, URDF link name).
    pub frames: Vec<(String, String)>,
    pub span: Span,
}

/// What kind of scene entity a name denotes. A scene generator randomizes these.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum EntityKind {
    /// The table top; the scene's world frame sits at its centre, on its surface.
    Table,
    /// A movable box with a size and a start pose.
    Object,
    /// A rectangular goal/placement region on the table.
    Region,
    /// A varying number of box obstacles.
    Obstacles,
    /// A rectangular area where a mobile robot's base may stand.
    BaseArea,
}

#[derive(Debug, Clone, Serialize)]
pub struct Entity {
    pub name: String,
    pub kind: EntityKind,
    pub span: Span,
}

/// The type of a variable; it fixes the variable's dimension and manifold.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum VarType {
    /// Rigid pose, stored as x y z qw qx qy qz (unit quaternion).
    Se3,
    /// Planar pose, stored as x y θ.
    Se2,
    /// Euclidean vector of the given dimension.
    R { n: usize },
    /// The movable joints of a robot.
    Joints { robot: RobotId },
}

#[derive(Debug, Clone, Serialize)]
pub struct Variable {
    pub name: String,
    pub ty: VarType,
    /// Number of stored coordinates (7 for SE3, 3 for SE2, n, or the robot's dof).
    pub dim: usize,
    /// Position of the first coordinate in the full assignment vector x.
    pub offset: usize,
    pub span: Span,
}

/// Whether a constraint row must vanish or be non-positive.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Sense {
    Eq,
    Ineq,
}

/// A named constraint of the problem.
#[derive(Debug, Clone, Serialize)]
pub struct Constraint {
    pub name: String,
    pub kind: ConstraintKind,
    /// The variables it depends on, in first-use order, without repeats.
    pub variables: Vec<VarId>,
    pub span: Span,
}

/// A pose-valued term: composition of variables, scene poses and robot frames.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "pose", rename_all = "snake_case")]
pub enum PoseExpr {
    /// An `SE3` variable, or an `SE2` variable lifted to a planar pose on the floor.
    Var {
        var: VarId,
    },
    /// The start pose of a scene object (part of τ).
    Start {
        object: EntityId,
    },
    /// A robot frame by forward kinematics at joints `q` (and base `base` for mobile robots).
    Frame {
        robot: RobotId,
        /// URDF link name.
        link: String,
        q: VarId,
        base: Option<VarId>,
    },
    Compose {
        a: Box<PoseExpr>,
        b: Box<PoseExpr>,
    },
    Inverse {
        a: Box<PoseExpr>,
    },
    /// A constant pose `pose(x, y, z, roll, pitch, yaw)`: metres and radians; the rotation
    /// is `Rz(yaw) · Ry(pitch) · Rx(roll)` (fixed axes x, then y, then z).
    Literal {
        position: [f64; 3],
        rpy: [f64; 3],
    },
}

/// What a [`Expr::PoseCoordinate`] reads of its pose: the origin, or a local axis's world
/// direction (a column of the rotation matrix).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum PosePart {
    Position,
    AxisX,
    AxisY,
    AxisZ,
}

impl PosePart {
    /// The part for local axis `m` (0 = x, 1 = y, 2 = z).
    pub fn axis(m: usize) -> PosePart {
        [PosePart::AxisX, PosePart::AxisY, PosePart::AxisZ][m]
    }

    /// 0 for the position, 1 + m for local axis m: which three of a pose's twelve world
    /// coordinates (origin, then the three axes) it reads.
    pub fn block(self) -> usize {
        self as usize
    }
}

/// The rotation of `pose(…, roll, pitch, yaw)`.
pub fn rpy_rotation(rpy: [f64; 3]) -> nalgebra::UnitQuaternion<f64> {
    nalgebra::UnitQuaternion::from_euler_angles(rpy[0], rpy[1], rpy[2])
}

impl PoseExpr {
    /// The pose of a literal (`None` for every other term).
    pub fn literal_isometry(&self) -> Option<nalgebra::Isometry3<f64>> {
        match self {
            PoseExpr::Literal { position, rpy } => Some(nalgebra::Isometry3::from_parts(
                nalgebra::Translation3::new(position[0], position[1], position[2]),
                rpy_rotation(*rpy),
            )),
            _ => None,
        }
    }
}

/// What a `place` rests an object on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(tag = "on", rename_all = "snake_case")]
pub enum Support {
    /// A region of the table top (z = 0).
    Region { region: EntityId },
    /// The top (+z) face of another object: at its start pose (`on = b`, an object the
    /// problem does not move) or at the pose variable `at` (`on = b at v`, where the problem
    /// has put it). `at` is left out of the JSON when absent, so plans without it keep their
    /// hash.
    Object {
        object: EntityId,
        #[serde(skip_serializing_if = "Option::is_none")]
        at: Option<VarId>,
    },
}

/// The face of a box that rests on the support: its outward normal is `±` box axis `axis`
/// (0 = x, 1 = y, 2 = z). A box is symmetric, so `+a` and `-a` rest it the same way; the
/// sign is kept only to print what the file says.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct Face {
    pub axis: usize,
    pub positive: bool,
}

impl Face {
    /// The default: the box stands on its bottom (-z) face.
    pub const BOTTOM: Face = Face {
        axis: 2,
        positive: false,
    };
}

impl Support {
    /// The region, when the support is one.
    pub fn region(&self) -> Option<EntityId> {
        match self {
            Support::Region { region } => Some(*region),
            Support::Object { .. } => None,
        }
    }
}

/// Comparison of an algebraic constraint. `>=` is stored as `<=` with sides swapped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Cmp {
    Eq,
    Le,
}

/// Built-in scalar functions of the algebraic language.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Func {
    Sqrt,
    Sin,
    Cos,
    Abs,
    Min,
    Max,
    Norm,
    Dot,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum BinOp {
    Add,
    Sub,
    Mul,
    Div,
}

/// A scalar of the scene (part of τ) that an expression reads, resolved by the checker
/// against the entity's kind: the one table of scene fields. It serializes as its name in
/// the language (`size.x`), so plan hashes and module signatures read it as written.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SceneField {
    /// An object's `size.x|y|z` (axis 0-2).
    ObjectSize(usize),
    /// An object's start pose `start.x … start.qz`: coordinate 0-6 of x y z qw qx qy qz.
    ObjectStart(usize),
    /// A region's or base area's `center.x|y`.
    Center(usize),
    /// A region's, base area's or the table's `size.x|y`.
    Size(usize),
    /// The table's `thickness`.
    TableThickness,
    /// The table's `height`: its top is the plane z = 0.
    TableHeight,
}

impl SceneField {
    /// Coordinate names of an object's start pose, in stored order.
    pub const START: [&'static str; 7] = ["x", "y", "z", "qw", "qx", "qy", "qz"];
    const AXES: [&'static str; 3] = ["x", "y", "z"];

    /// The field as the language writes it after `entity.`.
    pub fn name(self) -> String {
        match self {
            SceneField::ObjectSize(i) | SceneField::Size(i) => format!("size.{}", Self::AXES[i]),
            SceneField::ObjectStart(i) => format!("start.{}", Self::START[i]),
            SceneField::Center(i) => format!("center.{}", Self::AXES[i]),
            SceneField::TableThickness => "thickness".into(),
            SceneField::TableHeight => "height".into(),
        }
    }
}

impl Serialize for SceneField {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(&self.name())
    }
}

/// A scalar-or-vector algebraic expression; `dim` is checked at compile time.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "expr", rename_all = "snake_case")]
pub enum Expr {
    Const {
        value: f64,
    },
    /// Coordinates `start..start+len` of a variable (`p.x`, `p.pos`, `q1[3]`, `q1`).
    Slice {
        var: VarId,
        start: usize,
        len: usize,
    },
    /// A scalar property of the scene (`box.size.x`, `goal.center.y`, `table.height`).
    SceneValue {
        entity: EntityId,
        field: SceneField,
    },
    Vector {
        items: Vec<Expr>,
    },
    Neg {
        a: Box<Expr>,
    },
    Binary {
        op: BinOp,
        a: Box<Expr>,
        b: Box<Expr>,
    },
    Call {
        func: Func,
        args: Vec<Expr>,
    },
    /// World coordinate `row` (0 = x, 1 = y, 2 = z) of a pose term's origin or of one of its
    /// local axes (`axis(panda.gripper(q), z).x`, `(panda.gripper(q) * t).pos`): evaluated
    /// by the pose kinematics, for terms that are not a bare variable or start pose.
    PoseCoordinate {
        pose: PoseExpr,
        of: PosePart,
        row: usize,
    },
}

/// Something that can collide.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "body", rename_all = "snake_case")]
pub enum Body {
    /// A robot's collision spheres at joints `q` (and base `base`).
    Robot {
        robot: RobotId,
        q: VarId,
        base: Option<VarId>,
    },
    /// A scene object (box) placed at a pose.
    Object { object: EntityId, pose: PoseExpr },
    /// All obstacle boxes of the scene.
    Obstacles { entity: EntityId },
    /// The table top (robots may not go below it).
    Table { entity: EntityId },
}

/// The built-in constraint kinds and their resolved arguments.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum ConstraintKind {
    /// Kinematic coupling: two poses are equal (6 equality rows: position and rotation).
    Pose { lhs: PoseExpr, rhs: PoseExpr },
    /// Two-finger grasp: `rel` is the object's pose in the gripper frame.
    Grasp { rel: VarId, object: EntityId },
    /// The object at `pose` rests on `face` on a support, its footprint (the corners of that
    /// face) at least `margin` inside the support's top (a region of the table, or another
    /// object's top face).
    Place {
        pose: VarId,
        object: EntityId,
        support: Support,
        face: Face,
        margin: f64,
    },
    /// Joint limits of the robot whose joints `q` are.
    JointLimits { q: VarId },
    /// Every pair of listed bodies keeps `margin` metres apart (scene-scene pairs are skipped).
    CollisionFree { bodies: Vec<Body>, margin: f64 },
    /// Assembly: object `a` at `pose_a` and `b` at `pose_b` are perpendicular and in stable
    /// face contact (a T shape).
    Assembly {
        pose_a: VarId,
        object_a: EntityId,
        pose_b: VarId,
        object_b: EntityId,
    },
    /// A mobile base stands inside a base area.
    InArea { base: VarId, area: EntityId },
    /// The object at `pose` is held over a region: every corner of the box lies over the
    /// region, at least `margin` inside its edges, and at least `clearance` above the table.
    Above {
        pose: VarId,
        object: EntityId,
        region: EntityId,
        clearance: f64,
        margin: f64,
    },
    /// An algebraic equality or inequality, row-wise over the sides' common dimension.
    Algebraic { lhs: Expr, cmp: Cmp, rhs: Expr },
}

/// Image channels a sampler may receive, in the image's channel order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Channel {
    Depth = 0,
    Start = 1,
    Goal = 2,
    Obstacles = 3,
}

/// One step of the sampling order: which variables it samples, from what.
#[derive(Debug, Clone, Serialize)]
pub struct Sampler {
    pub outputs: Vec<VarId>,
    pub given: Vec<VarId>,
    /// Sorted, without repeats.
    pub channels: Vec<Channel>,
    /// The entities `start(..)` and `goal(..)` name, where the line names them (sorted);
    /// the plan fills in the defaults.
    pub shows: Vec<(Channel, Vec<EntityId>)>,
    /// Objects the `obstacles` channel draws at a pose an earlier line samples
    /// (`obstacles(box_a at pa)`), sorted.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub placed: Vec<(EntityId, VarId)>,
    pub span: Span,
}

impl Problem {
    /// A problem with nothing declared yet (the checker fills it; pictures of a bare scene
    /// use it as is).
    pub fn empty(name: String, source: PathBuf) -> Problem {
        Problem {
            name,
            source,
            scene: PathBuf::new(),
            robots: Vec::new(),
            entities: Vec::new(),
            variables: Vec::new(),
            constraints: Vec::new(),
            samplers: Vec::new(),
        }
    }

    /// Total dimension of the assignment vector x.
    pub fn dim(&self) -> usize {
        self.variables.iter().map(|v| v.dim).sum()
    }

    pub fn variable(&self, name: &str) -> Option<VarId> {
        self.variables.iter().position(|v| v.name == name)
    }

    pub fn entity(&self, name: &str) -> Option<EntityId> {
        self.entities.iter().position(|e| e.name == name)
    }
}

impl ConstraintKind {
    /// The kind's name as written in `.cg` files and in the plan JSON.
    pub fn name(&self) -> &'static str {
        match self {
            ConstraintKind::Pose { .. } => "pose",
            ConstraintKind::Grasp { .. } => "grasp",
            ConstraintKind::Place { .. } => "place",
            ConstraintKind::JointLimits { .. } => "joint_limits",
            ConstraintKind::CollisionFree { .. } => "collision_free",
            ConstraintKind::Assembly { .. } => "assembly",
            ConstraintKind::InArea { .. } => "in_area",
            ConstraintKind::Above { .. } => "above",
            ConstraintKind::Algebraic { .. } => "algebraic",
        }
    }

    /// Which row senses its features have: equality rows, inequality rows, or both.
    pub fn senses(&self) -> &'static [Sense] {
        const EQ: &[Sense] = &[Sense::Eq];
        const INEQ: &[Sense] = &[Sense::Ineq];
        const BOTH: &[Sense] = &[Sense::Eq, Sense::Ineq];
        match self {
            ConstraintKind::Pose { .. } => EQ,
            ConstraintKind::Grasp { .. }
            | ConstraintKind::Place { .. }
            | ConstraintKind::Assembly { .. } => BOTH,
            ConstraintKind::JointLimits { .. }
            | ConstraintKind::CollisionFree { .. }
            | ConstraintKind::InArea { .. }
            | ConstraintKind::Above { .. } => INEQ,
            ConstraintKind::Algebraic { cmp: Cmp::Eq, .. } => EQ,
            ConstraintKind::Algebraic { cmp: Cmp::Le, .. } => INEQ,
        }
    }

    pub fn has_equalities(&self) -> bool {
        self.senses().contains(&Sense::Eq)
    }

    pub fn has_inequalities(&self) -> bool {
        self.senses().contains(&Sense::Ineq)
    }

    /// The variables it depends on, in first-use order, without repeats.
    pub fn variables(&self) -> Vec<VarId> {
        let mut out = Vec::new();
        let mut add = |v: VarId| {
            if !out.contains(&v) {
                out.push(v);
            }
        };
        match self {
            ConstraintKind::Pose { lhs, rhs } => {
                lhs.visit_vars(&mut add);
                rhs.visit_vars(&mut add);
            }
            ConstraintKind::Grasp { rel, .. } => add(*rel),
            ConstraintKind::Place { pose, support, .. } => {
                add(*pose);
                if let Support::Object { at: Some(v), .. } = support {
                    add(*v);
                }
            }
            ConstraintKind::JointLimits { q } => add(*q),
            ConstraintKind::CollisionFree { bodies, .. } => {
                for b in bodies {
                    match b {
                        Body::Robot { q, base, .. } => {
                            add(*q);
                            if let Some(b) = base {
                                add(*b);
                            }
                        }
                        Body::Object { pose, .. } => pose.visit_vars(&mut add),
                        Body::Obstacles { .. } | Body::Table { .. } => {}
                    }
                }
            }
            ConstraintKind::Assembly { pose_a, pose_b, .. } => {
                add(*pose_a);
                add(*pose_b);
            }
            ConstraintKind::InArea { base, .. } => add(*base),
            ConstraintKind::Above { pose, .. } => add(*pose),
            ConstraintKind::Algebraic { lhs, rhs, .. } => {
                lhs.visit_vars(&mut add);
                rhs.visit_vars(&mut add);
            }
        }
        out
    }
}

impl PoseExpr {
    /// Calls `f` on every object whose start pose the term uses.
    pub fn visit_starts(&self, f: &mut impl FnMut(EntityId)) {
        match self {
            PoseExpr::Start { object } => f(*object),
            PoseExpr::Compose { a, b } => {
                a.visit_starts(f);
                b.visit_starts(f);
            }
            PoseExpr::Inverse { a } => a.visit_starts(f),
            PoseExpr::Var { .. } | PoseExpr::Frame { .. } | PoseExpr::Literal { .. } => {}
        }
    }

    /// Calls `f` on every variable the term uses, left to right.
    pub fn visit_vars(&self, f: &mut impl FnMut(VarId)) {
        match self {
            PoseExpr::Var { var } => f(*var),
            PoseExpr::Start { .. } | PoseExpr::Literal { .. } => {}
            PoseExpr::Frame { q, base, .. } => {
                f(*q);
                if let Some(b) = base {
                    f(*b);
                }
            }
            PoseExpr::Compose { a, b } => {
                a.visit_vars(f);
                b.visit_vars(f);
            }
            PoseExpr::Inverse { a } => a.visit_vars(f),
        }
    }
}

impl Expr {
    /// Number of rows the expression evaluates to. A scalar operand of `*` or `/` is broadcast;
    /// `sqrt sin cos abs min max` act elementwise; `norm` and `dot` give one row.
    pub fn dim(&self) -> usize {
        match self {
            Expr::Const { .. } | Expr::SceneValue { .. } | Expr::PoseCoordinate { .. } => 1,
            Expr::Slice { len, .. } => *len,
            Expr::Vector { items } => items.len(),
            Expr::Neg { a } => a.dim(),
            Expr::Binary { a, b, .. } => a.dim().max(b.dim()),
            Expr::Call { func, args } => match func {
                Func::Norm | Func::Dot => 1,
                _ => args.first().map_or(1, Expr::dim),
            },
        }
    }

    /// Calls `f` on every variable the expression uses, left to right.
    pub fn visit_vars(&self, f: &mut impl FnMut(VarId)) {
        match self {
            Expr::Const { .. } | Expr::SceneValue { .. } => {}
            Expr::Slice { var, .. } => f(*var),
            Expr::Vector { items } | Expr::Call { args: items, .. } => {
                for i in items {
                    i.visit_vars(f);
                }
            }
            Expr::Neg { a } => a.visit_vars(f),
            Expr::Binary { a, b, .. } => {
                a.visit_vars(f);
                b.visit_vars(f);
            }
            Expr::PoseCoordinate { pose, .. } => pose.visit_vars(f),
        }
    }
}
