//! Analytic constraint features φ(x; τ) of a compiled problem.
//!
//! Every built-in [`ConstraintKind`] has one definition: an arm of `Plan::define` (kinds.rs)
//! written over a [`real::Real`] scalar, which gives its row labels, its f64 values, its
//! exact Jacobian w.r.t. the stored coordinates of x (dual numbers; [`Features::eval`], the
//! projection's hot path: no allocation once a [`Workspace`] is warm) and its batched,
//! differentiable rows in candle ([`Features::violation_batch`], the analytic term of the
//! training loss). Collision rows share their distances the same way (collision.rs), and
//! algebraic rows are a tape with two evaluations (expr.rs). Rows follow the paper's
//! convention: equality rows vanish on the manifold, inequality rows are `<= 0` there.

mod batch;
mod bound;
pub mod check;
mod collision;
pub mod cover;
pub(crate) mod expr;
#[cfg(test)]
mod fixtures;
mod kin;
mod kinds;
mod real;
mod record;
pub mod spheres;
mod verdict;

use nalgebra::{Isometry3, Matrix3};

pub use batch::SceneBatch;
pub use bound::BoundScene;
pub use collision::{FAR, SPHERE_EXCESS_BOUND};
pub use kinds::{ASSEMBLY_FACE_MARGIN, GRASP_FACE_MARGIN};
pub use spheres::{LinkSpheres, RobotSpheres, SpheresError};
pub use verdict::{verdict, ConstraintVerdict, Tolerances, Verdict};

use crate::check::problem::{
    Body, Cmp, ConstraintKind, EntityId, EntityKind, Face, PoseExpr, Problem, RobotId, Sense,
    Support, VarId, VarType,
};
use crate::geometry::collision::RobotGeometry;
use crate::geometry::robot::{Robot, RobotError};
use crate::geometry::scene::Scene;

use collision::{BodyPlan, PairPlan};
use expr::Tape;
use kin::{Kinematics, PoseJet, Twist};

/// Why the features of a problem could not be built.
#[derive(Debug, thiserror::Error, miette::Diagnostic)]
pub enum FeatureError {
    #[error(transparent)]
    Robot(#[from] RobotError),
    #[error(transparent)]
    Spheres(#[from] SpheresError),
    #[error("robot '{robot}': {message}")]
    RobotModel { robot: String, message: String },
    /// The gripper a grasp constraint needs (its geometry comes from the URDF).
    #[error("constraint '{constraint}': {hand}")]
    Hand {
        constraint: String,
        hand: Box<HandError>,
    },
    #[error("scene {number}: {message}")]
    Scene { number: u64, message: String },
    /// A built-in kind whose derivatives would run over more slots than the replay carries.
    #[error(
        "constraint '{constraint}' reads {slots} input coordinates (poses count six); at most \
         {max} are supported"
    )]
    TooManyInputs {
        constraint: String,
        slots: usize,
        max: usize,
    },
}

/// Why a variable is always in a constraint's locals.
pub(crate) const LISTED: &str = "the checker lists every variable a constraint reads";

/// Why no gripper shape serves a grasp variable (the grasp feature reads the hand's
/// opening and axes from its URDF).
#[derive(Debug, thiserror::Error)]
pub enum HandError {
    #[error(
        "no robot frame holds '{variable}' (as in `robot.gripper(q) * {variable} == …`), so \
         no gripper says how wide the grasp may be"
    )]
    NoHolder { variable: String },
    #[error(
        "the hand at link '{link}' of robot '{robot}' has no two fingers (no prismatic \
         finger joints below it in the URDF), so it cannot hold '{variable}'"
    )]
    NoFingers {
        variable: String,
        robot: String,
        link: String,
    },
    /// `first` and `second` describe each hand (link, robot, opening, finger axis).
    #[error(
        "'{variable}' is held by {first} and by {second}: one grasp feature cannot serve \
         both; use a grasp variable per hand"
    )]
    MixedHands {
        variable: String,
        first: String,
        second: String,
    },
}

/// One row of a constraint's features.
#[derive(Debug, Clone, PartialEq)]
pub struct Row {
    pub sense: Sense,
    pub label: String,
}

/// Where a variable's coordinates sit in a constraint's local coordinates and in x.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Slot {
    pub local: usize,
    pub global: usize,
}

/// The constraint's variables, concatenated: its local coordinates.
#[derive(Debug, Clone)]
pub(crate) struct Locals {
    /// (variable, local offset, global offset, dimension)
    pub vars: Vec<(VarId, usize, usize, usize)>,
    pub dim: usize,
}

impl Locals {
    fn new(problem: &Problem, vars: &[VarId]) -> Locals {
        let mut out = Vec::new();
        let mut dim = 0;
        for &v in vars {
            let var = &problem.variables[v];
            out.push((v, dim, var.offset, var.dim));
            dim += var.dim;
        }
        Locals { vars: out, dim }
    }

    pub fn local(&self, var: VarId) -> Option<usize> {
        self.vars.iter().find(|e| e.0 == var).map(|e| e.1)
    }

    fn slot(&self, var: VarId) -> Option<Slot> {
        self.vars.iter().find(|e| e.0 == var).map(|e| Slot {
            local: e.1,
            global: e.2,
        })
    }
}

/// A pose expression with its variables resolved to slots.
#[derive(Debug, Clone)]
pub(crate) enum PosePlan {
    Se3(Slot),
    Se2(Slot),
    /// Start pose of a scene object.
    Start(EntityId),
    Frame {
        robot: RobotId,
        link: usize,
        q: Slot,
        base: Option<Slot>,
    },
    Compose(Box<PosePlan>, Box<PosePlan>),
    Inverse(Box<PosePlan>),
    /// A pose literal.
    Const(Isometry3<f64>),
}

impl PosePlan {
    /// Scratch pose jets its evaluation needs.
    fn depth(&self) -> usize {
        match self {
            PosePlan::Compose(a, b) => a.depth().max(b.depth() + 1),
            PosePlan::Inverse(a) => a.depth(),
            _ => 1,
        }
    }

    /// Calls `f` on the slot of every variable it reads.
    pub(crate) fn visit_slots(&self, f: &mut impl FnMut(&Slot)) {
        match self {
            PosePlan::Se3(s) | PosePlan::Se2(s) => f(s),
            PosePlan::Frame { q, base, .. } => {
                f(q);
                if let Some(b) = base {
                    f(b);
                }
            }
            PosePlan::Compose(a, b) => {
                a.visit_slots(f);
                b.visit_slots(f);
            }
            PosePlan::Inverse(a) => a.visit_slots(f),
            PosePlan::Start(_) | PosePlan::Const(_) => {}
        }
    }

    /// Whether no variable moves it (a scene pose, a literal).
    pub(crate) fn is_static(&self) -> bool {
        match self {
            PosePlan::Start(_) | PosePlan::Const(_) => true,
            PosePlan::Compose(a, b) => a.is_static() && b.is_static(),
            PosePlan::Inverse(a) => a.is_static(),
            _ => false,
        }
    }
}

/// What a `place` rests its object on.
#[derive(Debug, Clone)]
pub(crate) enum SupportPlan {
    /// A region of the table top: its frame is the region centre at z = 0, world-aligned.
    Region(EntityId),
    /// The top face of an object at its start pose.
    Object(EntityId),
    /// The top face of an object at an SE3 variable of the problem (`on = b at v`).
    Moved(EntityId, Slot),
}

/// A hand's axes as columns (side, fingers, approach), with the finger axis' sign (a
/// two-finger hand is symmetric) chosen to stay nearest the tool frame: the identity for a
/// hand whose fingers lie along the tool frame's ±y.
fn hand_axes(fingers: nalgebra::Vector3<f64>, approach: nalgebra::Vector3<f64>) -> Matrix3<f64> {
    // URDF round-off (π written to 12 digits) is not a turn of the hand
    let fingers = fingers
        .map(|c| if c.abs() < 1e-9 { 0.0 } else { c })
        .normalize();
    let axes =
        |f: nalgebra::Vector3<f64>| Matrix3::from_columns(&[f.cross(&approach), f, approach]);
    let (plus, minus) = (axes(fingers), axes(-fingers));
    let (tp, tm) = (plus.trace(), minus.trace());
    if tp > tm + 1e-12 || ((tp - tm).abs() <= 1e-12 && fingers.x >= 0.0) {
        plus
    } else {
        minus
    }
}

/// A two-finger hand as the grasp feature reads it: opening (metres) and axes
/// ([`hand_axes`]).
type HandShape = (f64, Matrix3<f64>);

/// What a constraint evaluates, resolved once.
#[derive(Debug, Clone)]
pub(crate) enum Plan {
    Pose {
        lhs: PosePlan,
        rhs: PosePlan,
    },
    Grasp {
        rel: Slot,
        object: EntityId,
        /// The holding gripper's opening (metres), from its URDF ([`Robot::gripper`]).
        opening: f64,
        /// The gripper's axes in its tool frame as columns: side (fingers × approach),
        /// fingers, approach. The rows are written in this frame, so a hand whose fingers
        /// lie along the tool frame's x is graded like one whose fingers lie along y.
        hand: Matrix3<f64>,
    },
    Place {
        pose: Slot,
        object: EntityId,
        support: SupportPlan,
        /// The box face that rests on the support (its sign only names the rows: the box
        /// is symmetric).
        face: Face,
        /// How far the footprint stays inside the support's top, metres.
        margin: f64,
        /// The supporting object's name, for the row labels.
        support_name: String,
    },
    JointLimits {
        q: Slot,
        /// (joint name, lower, upper) per joint.
        joints: Vec<(String, f64, f64)>,
    },
    Collision {
        bodies: Vec<BodyPlan>,
        pairs: Vec<PairPlan>,
        margin: f64,
    },
    Assembly {
        a: Slot,
        object_a: EntityId,
        b: Slot,
        object_b: EntityId,
    },
    InArea {
        base: Slot,
        area: EntityId,
    },
    Above {
        pose: Slot,
        object: EntityId,
        region: EntityId,
        /// How high the box's lowest corner stays above the table, metres.
        clearance: f64,
        /// How far every corner stays inside the region's edges, seen from above, metres.
        margin: f64,
        /// The region's name, for the row labels.
        region_name: String,
    },
    Algebraic {
        tape: Tape,
    },
}

#[derive(Debug, Clone)]
pub(crate) struct Compiled {
    pub name: String,
    pub locals: Locals,
    pub rows: Vec<Row>,
    pub plan: Plan,
    /// A built-in kind's definition recorded as a tape (its Jacobian's evaluation).
    pub recorded: Option<record::Recorded>,
}

impl Compiled {
    /// Why a `place`'s footprint cannot lie inside its support's top in any orientation, if
    /// it cannot: the footprint is at least its short side wide in every direction, so a
    /// short side (plus both margins) longer than the top's short side never fits. (A long
    /// footprint that fits only diagonally is not caught here; its scenes just fail.) An
    /// `above`'s box is likewise at least its smallest side wide seen from above.
    fn footprint_misfit(&self, problem: &Problem, scene: &BoundScene) -> Option<String> {
        if let Plan::Above {
            object,
            region,
            margin,
            ..
        } = &self.plan
        {
            // seen from above, a box is at least its smallest side wide in every direction
            let size = scene.object(*object)?.size;
            let (_, half) = kinds::rect_center_half(scene, *region);
            let least = size.iter().fold(f64::INFINITY, |a, &b| a.min(b));
            let room = 2.0 * half[0].min(half[1]);
            return (least + 2.0 * margin > room).then(|| {
                format!(
                    "'{}' ({:.3} x {:.3} x {:.3} m, margin {margin} m) cannot be held over \
                     region '{}' ({:.3} x {:.3} m)",
                    problem.entities[*object].name,
                    size[0],
                    size[1],
                    size[2],
                    problem.entities[*region].name,
                    2.0 * half[0],
                    2.0 * half[1]
                )
            });
        }
        let Plan::Place {
            object,
            support,
            face,
            margin,
            ..
        } = &self.plan
        else {
            return None;
        };
        let size = scene.object(*object)?.size;
        let half = Plan::support_half(support, scene);
        let object = &problem.entities[*object].name;
        let (b, c) = ((face.axis + 1) % 3, (face.axis + 2) % 3);
        let foot = size[b].min(size[c]) + 2.0 * margin;
        let room = 2.0 * half[0].min(half[1]);
        let (what, name) = match support {
            SupportPlan::Region(e) => ("region", &problem.entities[*e].name),
            SupportPlan::Object(e) | SupportPlan::Moved(e, _) => {
                ("the top of", &problem.entities[*e].name)
            }
        };
        (foot > room).then(|| {
            format!(
                "the footprint of '{object}' ({:.3} x {:.3} m, margin {margin} m) cannot fit \
                 inside {what} '{name}' ({:.3} x {:.3} m)",
                size[b],
                size[c],
                2.0 * half[0],
                2.0 * half[1]
            )
        })
    }
}

/// The features of one problem, built once and shared by every evaluation.
#[derive(Debug, Clone)]
pub struct Features {
    problem: Problem,
    robots: Vec<Kinematics>,
    /// Exact link geometry (URDF collision elements) for the verdict.
    geometry: Vec<RobotGeometry>,
    spheres: Vec<collision::SphereModel>,
    constraints: Vec<Compiled>,
}

/// Reusable scratch memory of [`Features::eval`]: make one per thread with
/// [`Features::workspace`]; evaluation then allocates nothing.
#[derive(Debug, Clone)]
pub struct Workspace {
    jets: Vec<PoseJet>,
    body_jets: [PoseJet; 2],
    fk: [Vec<Isometry3<f64>>; 2],
    /// Link poses of the configurations read so far ([`kin::FkCache`]).
    fk_cache: kin::FkCache,
    fk_scratch: Vec<Isometry3<f64>>,
    centers: [Vec<[f64; 3]>; 2],
    /// World centres of the bounding balls of a robot's sphere groups, per slot, and
    /// whether a group's sphere centres are placed yet.
    group_centers: [Vec<[f64; 3]>; 2],
    placed: [Vec<bool>; 2],
    /// Boxes of the other body of a collision row (obstacles, table), placed once per row run.
    boxes: Vec<collision::PlacedBox>,
    link_jet: Vec<Twist>,
    link_jet2: Vec<Twist>,
    local_jac: Vec<f64>,
    tape_val: Vec<f64>,
    tape_grad: Vec<f64>,
    /// World coordinates of a tape's pose terms and their gradients ([`expr::PoseValues`]).
    tape_poses: expr::PoseValues,
    /// Rows of a built-in kind's values, and the replay of its recorded definition.
    values: Vec<f64>,
    replay: record::Replay,
    /// Columns of every pose jet (the widest constraint's local coordinates).
    jet_columns: usize,
    /// Collision rows whose value lies below this get a zero Jacobian row and may report
    /// any value below it.
    row_floor: f64,
}

impl Workspace {
    /// From now on, collision rows (inequalities) whose value is below `floor` get a zero
    /// Jacobian row instead of their exact one, and report some value below `floor` (a
    /// lower bound on the distance suffices, so far pairs are not measured). A solver that
    /// reads only rows near activity saves most of the collision work this way;
    /// `f64::NEG_INFINITY` (the default) keeps every row exact.
    pub fn set_row_floor(&mut self, floor: f64) {
        self.row_floor = floor;
    }
}

impl Features {
    /// Builds the features of `problem` from its robots (index = [`RobotId`]) and their
    /// sphere models.
    pub fn new(
        problem: &Problem,
        robots: Vec<Robot>,
        spheres: Vec<RobotSpheres>,
    ) -> Result<Features, FeatureError> {
        if robots.len() != problem.robots.len() || spheres.len() != problem.robots.len() {
            return Err(FeatureError::RobotModel {
                robot: String::new(),
                message: format!(
                    "the problem declares {} robots, got {} models and {} sphere sets",
                    problem.robots.len(),
                    robots.len(),
                    spheres.len()
                ),
            });
        }
        let mut kin = Vec::new();
        let mut models = Vec::new();
        let mut geometry = Vec::new();
        for ((decl, robot), sph) in problem.robots.iter().zip(robots).zip(spheres) {
            if robot.dof() != decl.dof {
                return Err(FeatureError::RobotModel {
                    robot: decl.name.clone(),
                    message: format!(
                        "the problem expects {} joints, {} has {}",
                        decl.dof,
                        robot.source.display(),
                        robot.dof()
                    ),
                });
            }
            models.push(collision::SphereModel::new(&robot, &sph)?);
            geometry.push(RobotGeometry::new(&robot));
            kin.push(Kinematics::new(robot, decl.name.clone(), decl.mobile));
        }
        let mut features = Features {
            problem: problem.clone(),
            robots: kin,
            geometry,
            spheres: models,
            constraints: Vec::new(),
        };
        for c in &problem.constraints {
            let compiled = features.compile(c)?;
            features.constraints.push(compiled);
        }
        Ok(features)
    }

    /// Reads every robot's URDF and the sphere YAML beside it (`panda.urdf` ->
    /// `panda.spheres.yaml`).
    pub fn load(problem: &Problem) -> Result<Features, FeatureError> {
        let mut robots = Vec::new();
        let mut spheres = Vec::new();
        for decl in &problem.robots {
            let robot = Robot::from_urdf_file(&decl.urdf)?;
            let path = RobotSpheres::path_for_urdf(&decl.urdf);
            spheres.push(RobotSpheres::from_yaml_file(&path, &robot)?);
            robots.push(robot);
        }
        Features::new(problem, robots, spheres)
    }

    pub fn problem(&self) -> &Problem {
        &self.problem
    }

    /// The rows of constraint `constraint` (index into `problem.constraints`).
    pub fn rows(&self, constraint: usize) -> &[Row] {
        &self.constraints[constraint].rows
    }

    pub fn row_count(&self, constraints: &[usize]) -> usize {
        constraints
            .iter()
            .map(|&c| self.constraints[c].rows.len())
            .sum()
    }

    /// Indices of all constraints, in declaration order.
    pub fn all(&self) -> Vec<usize> {
        (0..self.constraints.len()).collect()
    }

    /// The sphere model of robot `robot`: (link index, centre in the link frame, radius).
    pub fn robot_spheres(
        &self,
        robot: RobotId,
    ) -> impl Iterator<Item = (usize, [f64; 3], f64)> + '_ {
        self.spheres[robot].iter()
    }

    /// World pose of link `link` of robot `robot` at joints `q` with the root at `base`, and
    /// with `jac` (one entry per joint) its geometric Jacobian: per joint, the world velocity
    /// of the link origin and the world angular velocity. The projection's IK building block.
    pub fn link_pose(
        &self,
        robot: RobotId,
        link: usize,
        q: &[f64],
        base: &Isometry3<f64>,
        ws: &mut Workspace,
        jac: Option<&mut [[f64; 6]]>,
    ) -> Isometry3<f64> {
        let k = &self.robots[robot];
        let fk = &mut ws.fk_scratch[..k.robot.links.len()];
        k.fk(q, base, fk);
        if let Some(j) = jac {
            j.fill([0.0; 6]);
            k.link_jacobian(link, fk, 0, None, j);
        }
        fk[link]
    }

    /// The robot models, index = [`RobotId`].
    pub fn robot(&self, robot: RobotId) -> &Robot {
        &self.robots[robot].robot
    }

    pub fn workspace(&self) -> Workspace {
        let n = self
            .constraints
            .iter()
            .map(|c| c.locals.dim)
            .max()
            .unwrap_or(0);
        let depth = self
            .constraints
            .iter()
            .map(|c| match &c.plan {
                Plan::Pose { lhs, rhs } => lhs.depth().max(rhs.depth() + 1),
                Plan::Collision { bodies, .. } => {
                    bodies.iter().map(|b| b.depth()).max().unwrap_or(0)
                }
                Plan::Algebraic { tape } => {
                    tape.poses.iter().map(PosePlan::depth).max().unwrap_or(0)
                }
                _ => 2,
            })
            .max()
            .unwrap_or(2)
            .max(2);
        let links = self
            .robots
            .iter()
            .map(|r| r.robot.links.len())
            .max()
            .unwrap_or(0);
        let spheres = self
            .spheres
            .iter()
            .map(|s| s.len())
            .max()
            .unwrap_or(0)
            .max(8);
        let groups = self
            .spheres
            .iter()
            .map(|s| s.groups().len())
            .max()
            .unwrap_or(0);
        let rows = self
            .constraints
            .iter()
            .map(|c| c.rows.len())
            .max()
            .unwrap_or(0);
        let fk = || vec![Isometry3::identity(); links];
        Workspace {
            jets: (0..depth).map(|_| PoseJet::new(n)).collect(),
            body_jets: [PoseJet::new(n), PoseJet::new(n)],
            fk: [fk(), fk()],
            fk_cache: kin::FkCache::default(),
            fk_scratch: fk(),
            centers: [vec![[0.0; 3]; spheres], vec![[0.0; 3]; spheres]],
            group_centers: [vec![[0.0; 3]; groups], vec![[0.0; 3]; groups]],
            placed: [vec![false; groups], vec![false; groups]],
            boxes: Vec::with_capacity(8),
            link_jet: vec![[0.0; 6]; n],
            link_jet2: vec![[0.0; 6]; n],
            local_jac: vec![0.0; rows * n],
            tape_val: Vec::new(),
            tape_grad: Vec::new(),
            tape_poses: expr::PoseValues::default(),
            values: Vec::with_capacity(rows),
            replay: record::Replay::default(),
            jet_columns: n,
            row_floor: f64::NEG_INFINITY,
        }
    }

    /// `scene` with the problem's entities and fixed robot bases resolved, for evaluation.
    pub fn bind<'s>(&self, scene: &'s Scene) -> BoundScene<'s> {
        BoundScene::new(&self.problem, scene)
    }

    /// Binds `scene` into `bound` in place, reusing its memory.
    pub fn rebind(&self, bound: &mut BoundScene<'static>, scene: &Scene) {
        bound.rebind(&self.problem, scene);
    }

    /// Evaluates the rows of `constraints` (in that order) at `x` in `scene` into `phi`
    /// (raw: equality rows are 0 when satisfied, inequality rows `<= 0`). With `jac`, also
    /// writes their Jacobian, row-major `rows × problem.dim()`, w.r.t. the stored coordinates
    /// of x. Rows that need a scene entity the scene lacks are NaN ([`Features::check_scene`]
    /// reports that as an error).
    pub fn eval(
        &self,
        constraints: &[usize],
        x: &[f64],
        scene: &BoundScene,
        ws: &mut Workspace,
        phi: &mut [f64],
        mut jac: Option<&mut [f64]>,
    ) {
        let dim = self.problem.dim();
        assert_eq!(x.len(), dim, "x has the wrong dimension");
        assert_eq!(
            phi.len(),
            self.row_count(constraints),
            "phi has the wrong length"
        );
        let mut row = 0;
        for &ci in constraints {
            let c = &self.constraints[ci];
            let nr = c.rows.len();
            let n = c.locals.dim;
            let out = &mut phi[row..row + nr];
            match jac.as_deref_mut() {
                None => self.eval_constraint(c, x, scene, ws, out, None),
                Some(j) => {
                    let mut local = std::mem::take(&mut ws.local_jac);
                    let lj = &mut local[..nr * n];
                    lj.fill(0.0);
                    self.eval_constraint(c, x, scene, ws, out, Some(lj));
                    let rows = &mut j[row * dim..(row + nr) * dim];
                    rows.fill(0.0);
                    for r in 0..nr {
                        for &(_, lo, go, d) in &c.locals.vars {
                            rows[r * dim + go..r * dim + go + d]
                                .copy_from_slice(&lj[r * n + lo..r * n + lo + d]);
                        }
                    }
                    ws.local_jac = local;
                }
            }
            row += nr;
        }
    }

    /// The coordinates of x that constraint `constraint` reads, in the order of its
    /// Jacobian's columns in [`Features::eval_local`].
    pub fn columns(&self, constraint: usize) -> Vec<usize> {
        self.constraints[constraint]
            .locals
            .vars
            .iter()
            .flat_map(|&(_, _, global, d)| global..global + d)
            .collect()
    }

    /// As [`Features::eval`], with each constraint's Jacobian over its own coordinates only
    /// ([`Features::columns`]): `jac` holds, constraint after constraint, its rows ×
    /// columns row-major. The projection's layout: full rows would be mostly zeros.
    pub fn eval_local(
        &self,
        constraints: &[usize],
        x: &[f64],
        scene: &BoundScene,
        ws: &mut Workspace,
        phi: &mut [f64],
        jac: &mut [f64],
    ) {
        assert_eq!(x.len(), self.problem.dim(), "x has the wrong dimension");
        let (mut row, mut at) = (0, 0);
        for &ci in constraints {
            let c = &self.constraints[ci];
            let (nr, n) = (c.rows.len(), c.locals.dim);
            let lj = &mut jac[at..at + nr * n];
            lj.fill(0.0);
            self.eval_constraint(c, x, scene, ws, &mut phi[row..row + nr], Some(lj));
            row += nr;
            at += nr * n;
        }
        assert_eq!(row, phi.len(), "phi has the wrong length");
        assert_eq!(at, jac.len(), "jac has the wrong length");
    }

    /// Checks that `scene` holds every entity and robot base the constraints read.
    pub fn check_scene(&self, scene: &Scene) -> Result<(), FeatureError> {
        let missing = |what: String| FeatureError::Scene {
            number: scene.number,
            message: format!("the scene has no {what}"),
        };
        let bound = self.bind(scene);
        for (i, e) in self.problem.entities.iter().enumerate() {
            // an obstacle set the scene does not list is empty
            if e.kind != EntityKind::Obstacles && !bound.holds(i) {
                return Err(missing(format!("{:?} '{}'", e.kind, e.name).to_lowercase()));
            }
        }
        for (i, r) in self.robots.iter().enumerate() {
            if !r.mobile && bound.fixed_base(i).is_none() {
                return Err(missing(format!("base for the fixed robot '{}'", r.name)));
            }
        }
        for c in &self.constraints {
            if let Some(message) = c.footprint_misfit(&self.problem, &bound) {
                return Err(FeatureError::Scene {
                    number: scene.number,
                    message: format!("constraint '{}': {message}", c.name),
                });
            }
        }
        Ok(())
    }

    /// The gripper that holds grasp variable `t`: the hand at the robot frame `f` of a pose
    /// equality `robot.f(q…) * t == …` (either side), read from its URDF. Returns its opening
    /// and its axes (see [`Plan::Grasp`]). Every hand holding `t` must be the same shape (one
    /// grasp feature serves them all).
    fn grasp_hand(&self, t: VarId) -> Result<HandShape, HandError> {
        let name = &self.problem.variables[t].name;
        let mut found: Vec<(usize, String, Option<HandShape>)> = Vec::new();
        for c in &self.problem.constraints {
            let ConstraintKind::Pose { lhs, rhs } = &c.kind else {
                continue;
            };
            for side in [lhs, rhs] {
                let PoseExpr::Compose { a, b } = side else {
                    continue;
                };
                let (PoseExpr::Frame { robot, link, .. }, PoseExpr::Var { var }) =
                    (a.as_ref(), b.as_ref())
                else {
                    continue;
                };
                if *var != t {
                    continue;
                }
                let model = &self.robots[*robot].robot;
                let tool = model
                    .link_index(link)
                    .expect("the checker resolved frame links in the URDF");
                let hand = model.gripper(tool);
                let shape = hand
                    .opening
                    .zip(hand.fingers)
                    .map(|(opening, fingers)| (opening, hand_axes(fingers, hand.approach)));
                found.push((*robot, link.clone(), shape));
            }
        }
        let Some((robot, link, shape)) = found.first().cloned() else {
            return Err(HandError::NoHolder {
                variable: name.clone(),
            });
        };
        let robot_name = &self.robots[robot].name;
        let (opening, axes) = shape.ok_or_else(|| HandError::NoFingers {
            variable: name.clone(),
            robot: robot_name.clone(),
            link: link.clone(),
        })?;
        let same = |s: &Option<HandShape>| {
            s.is_some_and(|(o, a)| o == opening && (a - axes).abs().max() < 1e-9)
        };
        if let Some((r, l, other)) = found.iter().find(|f| !same(&f.2)) {
            let describe = |s: &Option<HandShape>| match s {
                None => "no two fingers".to_string(),
                Some((o, a)) => format!(
                    "opening {o} m, fingers along [{:.3}, {:.3}, {:.3}] of its tool frame",
                    a[(0, 1)],
                    a[(1, 1)],
                    a[(2, 1)]
                ),
            };
            return Err(HandError::MixedHands {
                variable: name.clone(),
                first: format!(
                    "the hand at '{link}' of '{robot_name}' ({})",
                    describe(&shape)
                ),
                second: format!(
                    "the one at '{l}' of '{}' ({})",
                    self.robots[*r].name,
                    describe(other)
                ),
            });
        }
        Ok((opening, axes))
    }

    fn compile(&self, c: &crate::check::problem::Constraint) -> Result<Compiled, FeatureError> {
        let err = |hand: HandError| FeatureError::Hand {
            constraint: c.name.clone(),
            hand: Box::new(hand),
        };
        let locals = Locals::new(&self.problem, &c.variables);
        // the checker typed every argument and listed every variable a constraint reads
        let slot = |v: VarId| locals.slot(v).expect(LISTED);
        let ineq = |label: &str| Row {
            sense: Sense::Ineq,
            label: label.to_string(),
        };
        let plan = match &c.kind {
            ConstraintKind::Pose { lhs, rhs } => Plan::Pose {
                lhs: self.pose_plan(lhs, &locals),
                rhs: self.pose_plan(rhs, &locals),
            },
            ConstraintKind::Grasp { rel, object } => {
                let (opening, hand) = self.grasp_hand(*rel).map_err(err)?;
                Plan::Grasp {
                    rel: slot(*rel),
                    object: *object,
                    opening,
                    hand,
                }
            }
            ConstraintKind::Place {
                pose,
                object,
                support,
                face,
                margin,
            } => {
                let (support, base) = match *support {
                    Support::Region { region } => (SupportPlan::Region(region), region),
                    Support::Object { object: base, at } => match at {
                        Some(v) => (SupportPlan::Moved(base, slot(v)), base),
                        None => (SupportPlan::Object(base), base),
                    },
                };
                Plan::Place {
                    pose: slot(*pose),
                    object: *object,
                    support,
                    face: *face,
                    margin: *margin,
                    support_name: self.problem.entities[base].name.clone(),
                }
            }
            ConstraintKind::JointLimits { q } => {
                let VarType::Joints { robot } = self.problem.variables[*q].ty else {
                    unreachable!("the checker gives joint_limits a joint vector")
                };
                let k = &self.robots[robot].robot;
                let joints = k
                    .joint_names
                    .iter()
                    .zip(&k.limits)
                    .map(|(name, &(lo, hi))| (name.clone(), lo, hi))
                    .collect();
                Plan::JointLimits {
                    q: slot(*q),
                    joints,
                }
            }
            ConstraintKind::CollisionFree { bodies, margin } => {
                let bodies: Vec<BodyPlan> =
                    bodies.iter().map(|b| self.body_plan(b, &locals)).collect();
                let pairs = collision::pairs(&bodies, &self.spheres);
                Plan::Collision {
                    bodies,
                    pairs,
                    margin: *margin,
                }
            }
            ConstraintKind::Assembly {
                pose_a,
                object_a,
                pose_b,
                object_b,
            } => Plan::Assembly {
                a: slot(*pose_a),
                object_a: *object_a,
                b: slot(*pose_b),
                object_b: *object_b,
            },
            ConstraintKind::InArea { base, area } => Plan::InArea {
                base: slot(*base),
                area: *area,
            },
            ConstraintKind::Above {
                pose,
                object,
                region,
                clearance,
                margin,
            } => Plan::Above {
                pose: slot(*pose),
                object: *object,
                region: *region,
                clearance: *clearance,
                margin: *margin,
                region_name: self.problem.entities[*region].name.clone(),
            },
            ConstraintKind::Algebraic { lhs, rhs, .. } => {
                let plan_of = |p: &PoseExpr| self.pose_plan(p, &locals);
                Plan::Algebraic {
                    tape: Tape::build(&self.problem, &locals, &plan_of, lhs, rhs),
                }
            }
        };
        let (rows, recorded) = match (&plan, &c.kind) {
            (Plan::Collision { bodies, pairs, .. }, _) => {
                let rows = pairs
                    .iter()
                    .map(|p| ineq(&collision::pair_label(p, bodies, self)))
                    .collect();
                (rows, None)
            }
            (Plan::Algebraic { tape }, ConstraintKind::Algebraic { cmp, .. }) => {
                let sense = match cmp {
                    Cmp::Eq => Sense::Eq,
                    Cmp::Le => Sense::Ineq,
                };
                let rows = (0..tape.rows())
                    .map(|i| Row {
                        sense,
                        label: format!("row {i}"),
                    })
                    .collect();
                (rows, None)
            }
            _ => {
                let (recorded, rows) = record::Recorded::of(&plan, &locals);
                if recorded.slots() > record::MAX_SLOTS {
                    return Err(FeatureError::TooManyInputs {
                        constraint: c.name.clone(),
                        slots: recorded.slots(),
                        max: record::MAX_SLOTS,
                    });
                }
                (rows, Some(recorded))
            }
        };
        Ok(Compiled {
            name: c.name.clone(),
            locals,
            rows,
            plan,
            recorded,
        })
    }

    /// The plan of a pose term the checker typed (its variables, robots and links exist).
    fn pose_plan(&self, e: &PoseExpr, locals: &Locals) -> PosePlan {
        match e {
            PoseExpr::Var { var } => {
                let s = locals.slot(*var).expect(LISTED);
                match self.problem.variables[*var].ty {
                    VarType::Se2 => PosePlan::Se2(s),
                    _ => PosePlan::Se3(s),
                }
            }
            PoseExpr::Start { object } => PosePlan::Start(*object),
            PoseExpr::Frame {
                robot,
                link,
                q,
                base,
            } => {
                let (q, base) = Self::robot_args(*q, *base, locals);
                let link = self.robots[*robot]
                    .robot
                    .link_index(link)
                    .expect("the checker resolved frame links in the URDF");
                PosePlan::Frame {
                    robot: *robot,
                    link,
                    q,
                    base,
                }
            }
            PoseExpr::Compose { a, b } => PosePlan::Compose(
                Box::new(self.pose_plan(a, locals)),
                Box::new(self.pose_plan(b, locals)),
            ),
            PoseExpr::Inverse { a } => PosePlan::Inverse(Box::new(self.pose_plan(a, locals))),
            PoseExpr::Literal { .. } => {
                PosePlan::Const(e.literal_isometry().expect("a literal has a pose"))
            }
        }
    }

    /// Slots of a robot's joint vector and (for mobile robots) its SE2 base.
    fn robot_args(q: VarId, base: Option<VarId>, locals: &Locals) -> (Slot, Option<Slot>) {
        let slot = |v: VarId| locals.slot(v).expect(LISTED);
        (slot(q), base.map(slot))
    }

    fn body_plan(&self, b: &Body, locals: &Locals) -> BodyPlan {
        match b {
            Body::Robot { robot, q, base } => {
                let (q, base) = Self::robot_args(*q, *base, locals);
                BodyPlan::Robot {
                    robot: *robot,
                    q,
                    base,
                }
            }
            Body::Object { object, pose } => BodyPlan::Object {
                entity: *object,
                pose: self.pose_plan(pose, locals),
            },
            Body::Obstacles { entity } => BodyPlan::Obstacles(*entity),
            Body::Table { .. } => BodyPlan::Table,
        }
    }
}

#[cfg(test)]
mod tests;
