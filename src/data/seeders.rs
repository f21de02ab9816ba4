//! Seeders x̃ ~ P(τ): the paper's baselines. *Rand* draws each variable uniformly around a
//! reference set read from the scene; *Rand Data* returns a solution of another instance.
//! The sequential sampler that builds data from Rand lives in `generate`.

use std::collections::HashMap;
use std::sync::{Arc, Mutex};

use nalgebra::{
    Isometry3, Matrix3, Quaternion, Rotation3, Translation3, Unit, UnitQuaternion, Vector3,
};
use rand::seq::IndexedRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::check::problem::{
    Body, ConstraintKind, EntityId, Face, PoseExpr, Problem, RobotId, Sense, Support, VarId,
    VarType,
};
use crate::features::{Features, GRASP_FACE_MARGIN};
use crate::geometry::collision::{exact_signed_distance, link_shape, obstacle_shapes, PlacedShape};
use crate::geometry::robot::{se2_to_isometry, Gripper, Robot};
use crate::geometry::scene::{Obstacle, Scene};

/// Writes a seed for all of x into `out` (length `Problem::dim()`). A seeder that cannot
/// (a learned model whose networks fail) returns an error, which stops the run: a failing
/// seeder must never pass for one whose seeds merely project badly.
pub trait Seeder {
    fn seed(
        &mut self,
        scene: &Scene,
        rng: &mut ChaCha8Rng,
        out: &mut [f64],
    ) -> Result<(), SeedError>;
}

/// Why a seeder produced no seed.
#[derive(Debug, Clone, thiserror::Error)]
#[error("the {seeder} seeder failed: {message}")]
pub struct SeedError {
    pub seeder: String,
    pub message: String,
}

/// The robot models of a problem, index = `RobotId`.
pub fn load_robots(problem: &Problem) -> Result<Vec<Robot>, crate::geometry::robot::RobotError> {
    problem
        .robots
        .iter()
        .map(|r| Robot::from_urdf_file(&r.urdf))
        .collect()
}

/// Height of the workspace box over the table that Rand draws free poses from, metres.
pub const WORKSPACE_HEIGHT: f64 = 0.4;
/// Margin around the table where bases without a base area are drawn, metres.
pub const BASE_MARGIN: f64 = 0.6;
/// Forward-kinematics samples in the reach cloud of each robot frame that holds something.
pub const REACH_SAMPLES: usize = 16384;
/// A reach-cloud point within this distance of a position reaches it, metres.
pub const REACH_RADIUS: f64 = 0.1;
/// … with its approach (the frame's z axis) within this angle of the wanted one, radians.
pub const REACH_ANGLE: f64 = 0.8;
/// Reach-cloud points a held pose's reference needs near it, with a fitting approach,
/// for each robot that holds it: more than one keeps the references off the border of the
/// reachable set, where the projection seldom converges.
pub const REACH_DENSITY: usize = 3;
/// Reach-cloud points counted at most when comparing held poses' reach densities.
pub const DENSITY_CAP: usize = 24;
/// Held-pose draws that meet every check among which Rand keeps the one that its holders
/// reach most densely (the least dense holder counts).
pub const HELD_KEEP: usize = 8;
/// Draws of a held pose tried until one meets every check; then the best one is kept.
pub const HELD_TRIES: usize = 64;
/// Clearance Rand's references keep between two hands on one object, and of hands and
/// held objects over the table top, metres.
pub const CLEARANCE: f64 = 0.005;
/// Height range above its lowest admissible height in which a pose held over a region
/// (`above`) is drawn, metres.
pub const OVER_SPREAD: f64 = 0.15;
/// Half side of the cube around a coupled pose (`assembly`, `p == h`) in which its
/// partner's reference position is drawn, metres.
pub const NEAR_SPREAD: f64 = 0.08;

/// Where a robot's root stands when Rand asks what it reaches.
#[derive(Debug, Clone, PartialEq)]
enum Mount {
    /// A fixed robot: the scene's base pose of the robot named so.
    Scene(String),
    /// A mobile robot whose base variable is kept in this base area (any heading).
    Area(String),
    /// A mobile robot with a free base: it can stand anywhere, Rand assumes it reaches.
    Anywhere,
}

/// The positions and orientations a robot frame reaches: forward kinematics of joint
/// vectors drawn uniformly within the limits, in the robot's root frame, binned in cells
/// of [`REACH_RADIUS`] (fixed robots by position; mobile ones, whose heading is free, by
/// horizontal distance from the root and height).
#[derive(Debug)]
struct Cloud {
    pos: Vec<Vector3<f64>>,
    rot: Vec<UnitQuaternion<f64>>,
    /// The frame's z axis (the approach) of each sample.
    app: Vec<Vector3<f64>>,
    /// The approach in the sample's cylindrical frame about the root's z axis (radial,
    /// tangential, vertical), for mobile robots whose heading is free.
    cyl: Vec<Vector3<f64>>,
    grid: HashMap<[i32; 3], Vec<u32>>,
    mobile: bool,
}

fn cell(v: f64) -> i32 {
    (v / REACH_RADIUS).floor() as i32
}

impl Cloud {
    fn new(robot: &Robot, link: usize, mobile: bool) -> Cloud {
        let mut rng = ChaCha8Rng::seed_from_u64(0x5EED_C10D ^ link as u64);
        let mut q = vec![0.0; robot.dof()];
        let mut fk = Vec::new();
        let mut cloud = Cloud {
            pos: Vec::with_capacity(REACH_SAMPLES),
            rot: Vec::with_capacity(REACH_SAMPLES),
            app: Vec::with_capacity(REACH_SAMPLES),
            cyl: Vec::with_capacity(REACH_SAMPLES),
            grid: HashMap::new(),
            mobile,
        };
        for i in 0..REACH_SAMPLES {
            for (v, &(lo, hi)) in q.iter_mut().zip(&robot.limits) {
                *v = uniform(&mut rng, lo, hi);
            }
            robot.forward_kinematics(&q, &mut fk);
            let p = fk[link];
            let key = cloud.key(&p.translation.vector);
            cloud.grid.entry(key).or_default().push(i as u32);
            cloud.pos.push(p.translation.vector);
            cloud.rot.push(p.rotation);
            let a = p.rotation * Vector3::z();
            let (er, et) = radial(&p.translation.vector);
            cloud.cyl.push(Vector3::new(a.dot(&er), a.dot(&et), a.z));
            cloud.app.push(a);
        }
        cloud
    }

    fn key(&self, p: &Vector3<f64>) -> [i32; 3] {
        if self.mobile {
            [cell(p.xy().norm()), cell(p.z), 0]
        } else {
            [cell(p.x), cell(p.y), cell(p.z)]
        }
    }

    /// Calls `f` on the samples within [`REACH_RADIUS`] of `p` (root frame; for a mobile
    /// robot: of its horizontal distance, widened by `slack`, and height) until it
    /// returns true; whether one did.
    fn any_near(&self, p: &Vector3<f64>, slack: f64, mut f: impl FnMut(usize) -> bool) -> bool {
        let k = self.key(p);
        let wide = ((REACH_RADIUS + slack) / REACH_RADIUS).ceil() as i32;
        let (r0, r1, r2) = if self.mobile { (wide, 1, 0) } else { (1, 1, 1) };
        let rho = p.xy().norm();
        for a in -r0..=r0 {
            for b in -r1..=r1 {
                for c in -r2..=r2 {
                    let Some(list) = self.grid.get(&[k[0] + a, k[1] + b, k[2] + c]) else {
                        continue;
                    };
                    for &i in list {
                        let s = &self.pos[i as usize];
                        let close = if self.mobile {
                            (s.xy().norm() - rho).abs() <= REACH_RADIUS + slack
                                && (s.z - p.z).abs() <= REACH_RADIUS
                        } else {
                            (s - p).norm() <= REACH_RADIUS
                        };
                        if close && f(i as usize) {
                            return true;
                        }
                    }
                }
            }
        }
        false
    }
}

/// A robot frame that holds something, with its reach and its hand.
#[derive(Debug)]
struct Arm {
    robot: usize,
    link: String,
    cloud: Cloud,
    hand: Gripper,
    /// The hand's collision shapes in the tool frame and how far they reach from the tool
    /// frame's origin: built once, for [`hand_clears_obstacles`].
    hand_shapes: (Vec<PlacedShape>, f64),
}

/// Where a grasp holds its object.
#[derive(Debug, Clone, PartialEq)]
enum At {
    /// The object's start pose (the scene's).
    Start(String),
    /// An SE3 variable.
    Var(VarId),
    /// A constant pose (a `pose(...)` literal): known before anything is drawn.
    Fixed(Isometry3<f64>),
}

/// One pose equality `robot.frame(q[, base]) * t == at`.
#[derive(Debug, Clone)]
struct Hold {
    arm: usize,
    mount: Mount,
    grasp: Option<VarId>,
    at: At,
    /// What a `collision_free` constraint keeps the robot at `q` clear of and stands still:
    /// the hand must clear it where it holds.
    obstacles: Fixed,
}

/// The reference of a grasp variable (`grasp(object, t)`).
#[derive(Debug, Clone)]
struct GraspRef {
    object: String,
    /// The frame that holds it (the first pose equality that composes it).
    arm: Option<usize>,
    /// Where it holds the object.
    holds: Vec<Hold>,
    /// An earlier grasp of the same object by another hand, held at the same time.
    partner: Option<VarId>,
}

/// `above(object at v, region, clearance, margin)` on a held pose v.
#[derive(Debug, Clone)]
struct Over {
    region: String,
    clearance: f64,
    margin: f64,
}

/// Where Rand draws one variable from.
#[derive(Debug, Clone)]
enum Draw {
    /// Uniform within the joint limits.
    Joints(Vec<(f64, f64)>),
    /// Position in the workspace box over the table, uniform random rotation.
    FreePose,
    /// Resting on its support (the `place` reference): position in the support's top
    /// rectangle (a table region, or another object's top face at its start or, for
    /// `on = b at v`, at v's value, drawn before) at the resting face's half extent above
    /// it, random yaw, and of the two opposite faces that `face` names the one for which the
    /// hands that put it there (`holders`) have the most grasps they can reach with.
    OnRegion {
        support: SupportName,
        face: Face,
        object: String,
        holders: Vec<Hold>,
    },
    /// A pose held by robot frames (`robot.frame(q) * t == v`): the first holder's reach
    /// cloud composed with a reference of its grasp, kept when every other holder (and
    /// the holders of coupled poses, `also`) reaches it, the object and the hand clear the
    /// table, and the inequality constraints `checks` hold (those whose last variable in
    /// the draw's order it is); near the coupled pose `near` if any.
    Held {
        object: Option<String>,
        holders: Vec<Hold>,
        also: Vec<(usize, Mount)>,
        near: Option<VarId>,
        checks: Vec<usize>,
        /// The region an `above` on it holds it over: its position is drawn there.
        over: Option<Over>,
    },
    /// A grasp: one of the 24 axis-aligned rotations of the box in the tool frame that the
    /// hand's opening allows (and, with a partner, whose approach is opposite or
    /// perpendicular to the partner's, the hands clear of each other), preferring those
    /// reachable at the most holds; centred between the fingers.
    Grasp(GraspRef),
    /// Planar base in a base area, or around the table without one; uniform heading.
    Base { area: Option<String> },
    /// Each coordinate uniform in [−1, 1].
    Vector(usize),
}

/// (first hand's arm, second hand's arm, first grasp's rotation index).
type SecondKey = (usize, usize, usize);

/// What a holding pose equality reads: (robot, link, joints, base, grasp, where).
type HoldOf = (RobotId, String, VarId, Option<VarId>, Option<VarId>, At);

/// The *Rand* baseline.
#[derive(Debug, Clone)]
pub struct RandSeeder {
    /// (offset in x, how to draw) per variable, by `VarId`.
    draws: Vec<(usize, Draw)>,
    /// The order a full draw takes: every variable after those its reference reads.
    order: Vec<VarId>,
    /// Rank of each variable in `order`.
    rank: Vec<usize>,
    arms: Arc<Vec<Arm>>,
    /// The problem's features: a held pose's checks are its inequality constraints
    /// (`Draw::Held::checks`, indices into `problem.constraints`), by their one definition.
    features: Arc<Features>,
    /// The 24 rotations that map the box axes onto the tool frame's axes.
    rotations: Arc<Vec<UnitQuaternion<f64>>>,
    /// Second grasps the hands allow, by (the first hand's arm, the second's, the first
    /// grasp's rotation snapped to `rotations`): indices into `rotations`, computed on first use.
    allowed: Arc<Mutex<HashMap<SecondKey, Vec<usize>>>>,
}

/// The pose equality `robot.frame(q[, base]) * t == v` (either side, `* t` optional) with
/// `v` an SE3 variable or an object's start pose: (robot, link, base, t, where).
fn hold_of(problem: &Problem, kind: &ConstraintKind) -> Option<HoldOf> {
    let ConstraintKind::Pose { lhs, rhs } = kind else {
        return None;
    };
    let se3 = |v: VarId| matches!(problem.variables.get(v).map(|v| v.ty), Some(VarType::Se3));
    let frame = |e: &PoseExpr| match e {
        PoseExpr::Frame {
            robot,
            link,
            q,
            base,
        } => Some((*robot, link.clone(), *q, *base, None)),
        PoseExpr::Compose { a, b } => match (a.as_ref(), b.as_ref()) {
            (
                PoseExpr::Frame {
                    robot,
                    link,
                    q,
                    base,
                },
                PoseExpr::Var { var },
            ) if se3(*var) => Some((*robot, link.clone(), *q, *base, Some(*var))),
            _ => None,
        },
        _ => None,
    };
    let at = |e: &PoseExpr| match e {
        PoseExpr::Var { var } if se3(*var) => Some(At::Var(*var)),
        PoseExpr::Start { object } => problem
            .entities
            .get(*object)
            .map(|o| At::Start(o.name.clone())),
        PoseExpr::Literal { .. } => e.literal_isometry().map(At::Fixed),
        _ => None,
    };
    let (f, a) = match (frame(lhs), at(rhs)) {
        (Some(f), Some(a)) => (f, a),
        _ => (frame(rhs)?, at(lhs)?),
    };
    Some((f.0, f.1, f.2, f.3, f.4, a))
}

/// What reaching one hold adds to a grasp rotation's score; clearing the obstacles there
/// adds 1, so reach counts first (a grasp has fewer holds than this).
const HOLD_SCORE: usize = 16;

/// Scene bodies that do not move: obstacle groups, and objects at their start pose.
#[derive(Debug, Clone, Default)]
struct Fixed {
    groups: Vec<String>,
    objects: Vec<String>,
}

/// What some `collision_free` constraint keeps `robot` at joints `q` clear of and does not
/// move: its obstacle groups, and the objects it names at their start (`box_b`).
fn obstacles_of(problem: &Problem, robot: RobotId, q: VarId) -> Fixed {
    let mut out = Fixed::default();
    let name = |e: EntityId| problem.entities.get(e).map(|e| e.name.clone());
    let push = |list: &mut Vec<String>, n: Option<String>| {
        if let Some(n) = n.filter(|n| !list.contains(n)) {
            list.push(n);
        }
    };
    for c in &problem.constraints {
        let ConstraintKind::CollisionFree { bodies, .. } = &c.kind else {
            continue;
        };
        let mine = bodies
            .iter()
            .any(|b| matches!(b, Body::Robot { robot: r, q: bq, .. } if *r == robot && *bq == q));
        for b in bodies.iter().filter(|_| mine) {
            match b {
                Body::Obstacles { entity } => push(&mut out.groups, name(*entity)),
                Body::Object {
                    object,
                    pose: PoseExpr::Start { object: o },
                } if o == object => push(&mut out.objects, name(*object)),
                _ => {}
            }
        }
    }
    out
}

impl RandSeeder {
    /// Reads each variable's reference set from its type, the constraints that use it
    /// and the robot models of `features`, whose inequalities it checks its held poses on.
    pub fn new(features: &Features) -> RandSeeder {
        let problem = features.problem();
        let robots: Vec<Robot> = (0..problem.robots.len())
            .map(|r| features.robot(r).clone())
            .collect();
        let name = |e: usize| {
            problem
                .entities
                .get(e)
                .map_or(String::new(), |e| e.name.clone())
        };
        let nvar = problem.variables.len();
        let mut draws: Vec<(usize, Draw)> = problem
            .variables
            .iter()
            .map(|v| {
                let d = match v.ty {
                    VarType::Joints { robot } => {
                        Draw::Joints(robots.get(robot).map_or(Vec::new(), |r| r.limits.clone()))
                    }
                    VarType::Se3 => Draw::FreePose,
                    VarType::Se2 => Draw::Base { area: None },
                    VarType::R { n } => Draw::Vector(n),
                };
                (v.offset, d)
            })
            .collect();
        // sampling position of each variable: its sampler's index
        let sampled = |v: VarId| {
            problem
                .samplers
                .iter()
                .position(|s| s.outputs.contains(&v))
                .unwrap_or(problem.samplers.len())
        };
        let area_of = |base: VarId| {
            problem.constraints.iter().find_map(|c| match c.kind {
                ConstraintKind::InArea { base: b, area } if b == base => Some(name(area)),
                _ => None,
            })
        };
        // every pose equality that holds something, with its frame's reach and hand
        let mut arms: Vec<Arm> = Vec::new();
        let mut holds: Vec<Hold> = Vec::new();
        for c in &problem.constraints {
            let Some((robot, link, q, base, grasp, at)) = hold_of(problem, &c.kind) else {
                continue;
            };
            let (Some(model), decl) = (robots.get(robot), problem.robots.get(robot)) else {
                continue;
            };
            let Some(li) = model.link_index(&link) else {
                continue;
            };
            let mobile = decl.is_some_and(|d| d.mobile);
            let arm = match arms.iter().position(|a| a.robot == robot && a.link == link) {
                Some(a) => a,
                None => {
                    arms.push(Arm {
                        robot,
                        link: link.clone(),
                        cloud: Cloud::new(model, li, mobile),
                        hand_shapes: hand_shapes(&model.gripper(li)),
                        hand: model.gripper(li),
                    });
                    arms.len() - 1
                }
            };
            let mount = match (mobile, base) {
                (false, _) => Mount::Scene(decl.map_or(model.name.clone(), |d| d.name.clone())),
                (true, Some(b)) => area_of(b).map_or(Mount::Anywhere, Mount::Area),
                (true, None) => Mount::Anywhere,
            };
            holds.push(Hold {
                arm,
                mount,
                grasp,
                at,
                obstacles: obstacles_of(problem, robot, q),
            });
        }
        // grasps, and which of them hold an object another hand already holds
        let mut grasps: Vec<(VarId, usize)> = Vec::new(); // (t, object entity)
        for c in &problem.constraints {
            if let ConstraintKind::Grasp { rel, object } = c.kind {
                let mine: Vec<Hold> = holds
                    .iter()
                    .filter(|h| h.grasp == Some(rel))
                    .cloned()
                    .collect();
                if rel < nvar {
                    draws[rel].1 = Draw::Grasp(GraspRef {
                        object: name(object),
                        arm: mine.first().map(|h| h.arm),
                        holds: mine,
                        partner: None,
                    });
                    grasps.push((rel, object));
                }
            }
        }
        for &(t, object) in &grasps {
            let shares = |u: VarId| {
                let at = |g: VarId| holds.iter().filter(move |h| h.grasp == Some(g));
                at(t).any(|h| {
                    matches!(h.at, At::Var(_)) && at(u).any(|k| k.at == h.at && k.arm != h.arm)
                })
            };
            let partner = grasps
                .iter()
                .filter(|&&(u, o)| o == object && u != t && sampled(u) < sampled(t) && shares(u))
                .min_by_key(|&&(u, _)| sampled(u))
                .map(|g| g.0);
            if let Draw::Grasp(g) = &mut draws[t].1 {
                g.partner = partner;
            }
        }
        // placements, bases
        for c in &problem.constraints {
            match c.kind {
                ConstraintKind::Place {
                    pose,
                    object,
                    support,
                    face,
                    ..
                } if pose < nvar => {
                    draws[pose].1 = Draw::OnRegion {
                        support: match support {
                            Support::Region { region } => SupportName::Region(name(region)),
                            Support::Object { object, at: None } => {
                                SupportName::Object(name(object))
                            }
                            Support::Object {
                                object,
                                at: Some(at),
                            } => SupportName::Moved(name(object), at),
                        },
                        face,
                        object: name(object),
                        holders: holds
                            .iter()
                            .filter(|h| h.at == At::Var(pose))
                            .cloned()
                            .collect(),
                    }
                }
                ConstraintKind::InArea { base, area } if base < nvar => {
                    draws[base].1 = Draw::Base {
                        area: Some(name(area)),
                    }
                }
                _ => {}
            }
        }
        // poses held in the air: the holder whose grasp has no partner draws first
        let partnered: Vec<bool> = draws
            .iter()
            .map(|d| matches!(&d.1, Draw::Grasp(r) if r.partner.is_some()))
            .collect();
        let has_partner = |g: Option<VarId>| g.is_some_and(|g| partnered[g]);
        for v in 0..nvar {
            if !matches!(draws[v].1, Draw::FreePose) {
                continue;
            }
            let mut holders: Vec<Hold> = holds
                .iter()
                .filter(|h| h.at == At::Var(v))
                .cloned()
                .collect();
            if holders.is_empty() {
                continue;
            }
            holders.sort_by_key(|h| (has_partner(h.grasp), h.grasp.map_or(usize::MAX, sampled)));
            let object = holders[0].grasp.and_then(|g| match &draws[g].1 {
                Draw::Grasp(r) => Some(r.object.clone()),
                _ => None,
            });
            draws[v].1 = Draw::Held {
                object,
                holders,
                also: Vec::new(),
                near: None,
                checks: Vec::new(),
                over: None,
            };
        }
        // held over a region by `above`
        for c in &problem.constraints {
            if let ConstraintKind::Above {
                pose,
                region,
                clearance,
                margin,
                ..
            } = c.kind
            {
                if let Some((_, Draw::Held { over, .. })) = draws.get_mut(pose) {
                    *over = Some(Over {
                        region: name(region),
                        clearance,
                        margin,
                    });
                }
            }
        }
        // coupled held poses: the later one is drawn near the earlier, which the later's
        // holders must reach as well
        for c in &problem.constraints {
            let pair = match &c.kind {
                ConstraintKind::Assembly { pose_a, pose_b, .. } => Some((*pose_a, *pose_b)),
                ConstraintKind::Pose {
                    lhs: PoseExpr::Var { var: a },
                    rhs: PoseExpr::Var { var: b },
                } => Some((*a, *b)),
                _ => None,
            };
            let Some((a, b)) = pair else { continue };
            if a >= nvar || b >= nvar || a == b {
                continue;
            }
            let (first, second) = if sampled(b) < sampled(a) {
                (b, a)
            } else {
                (a, b)
            };
            let later: Vec<(usize, Mount)> = match &draws[second].1 {
                Draw::Held {
                    holders,
                    near: None,
                    ..
                } => holders.iter().map(|h| (h.arm, h.mount.clone())).collect(),
                _ => continue,
            };
            if let Draw::Held { also, .. } = &mut draws[first].1 {
                also.extend(later);
            } else {
                continue;
            }
            if let Draw::Held { near, .. } = &mut draws[second].1 {
                *near = Some(first);
            }
        }
        // the order of a full draw: a reference after the variables it reads
        let mut deps: Vec<Vec<VarId>> = vec![Vec::new(); nvar];
        for (v, (_, d)) in draws.iter().enumerate() {
            let grasp_reads = |g: &GraspRef, except: Option<VarId>| {
                let mut r: Vec<VarId> = g
                    .holds
                    .iter()
                    .filter_map(|h| match h.at {
                        At::Var(w) if Some(w) != except => Some(w),
                        _ => None,
                    })
                    .collect();
                r.extend(g.partner);
                r
            };
            deps[v] = match d {
                Draw::Grasp(g) => grasp_reads(g, None),
                Draw::Held { near, .. } => near.iter().copied().collect(),
                Draw::OnRegion {
                    holders, support, ..
                } => {
                    let mut r: Vec<VarId> = holders
                        .iter()
                        .filter_map(|h| h.grasp)
                        .flat_map(|g| match &draws[g].1 {
                            Draw::Grasp(r) => grasp_reads(r, Some(v)),
                            _ => Vec::new(),
                        })
                        .collect();
                    // on a moved object: after the pose it is moved to
                    if let SupportName::Moved(_, at) = support {
                        r.push(*at);
                    }
                    r
                }
                _ => Vec::new(),
            };
            deps[v].retain(|&w| w != v && w < nvar);
        }
        let mut order = Vec::with_capacity(nvar);
        let mut done = vec![false; nvar];
        while order.len() < nvar {
            let ready = (0..nvar)
                .filter(|&v| !done[v])
                .filter(|&v| deps[v].iter().all(|&w| done[w]))
                .min_by_key(|&v| (sampled(v), v));
            // a cycle (none of the rules makes one) is broken in sampling order
            let v = ready.unwrap_or_else(|| {
                (0..nvar)
                    .filter(|&v| !done[v])
                    .min_by_key(|&v| (sampled(v), v))
                    .expect("some variable is left")
            });
            done[v] = true;
            order.push(v);
        }
        let mut rank = vec![0; nvar];
        for (i, &v) in order.iter().enumerate() {
            rank[v] = i;
        }
        // inequality constraints that the variables drawn up to a held pose settle
        let ineq = |ci: usize| {
            let rows = features.rows(ci);
            !rows.is_empty() && rows.iter().all(|r| r.sense == Sense::Ineq)
        };
        let checked: Vec<(usize, VarId)> = problem
            .constraints
            .iter()
            .enumerate()
            .filter(|&(ci, _)| ineq(ci))
            .filter_map(|(ci, c)| {
                let last = *c.variables.iter().max_by_key(|&&v| rank.get(v).copied())?;
                matches!(draws.get(last), Some((_, Draw::Held { .. }))).then_some((ci, last))
            })
            .collect();
        for (ci, v) in checked {
            if let Some((_, Draw::Held { checks, .. })) = draws.get_mut(v) {
                checks.push(ci);
            }
        }
        RandSeeder {
            draws,
            order,
            rank,
            arms: Arc::new(arms),
            features: Arc::new(features.clone()),
            rotations: Arc::new(box_rotations()),
            allowed: Arc::new(Mutex::new(HashMap::new())),
        }
    }

    /// Draws only the listed variables into their slots of `out`, each after those its
    /// reference reads.
    pub fn seed_variables(
        &self,
        vars: &[VarId],
        scene: &Scene,
        rng: &mut ChaCha8Rng,
        out: &mut [f64],
    ) {
        let mut vars = vars.to_vec();
        vars.sort_by_key(|&v| self.rank[v]);
        for v in vars {
            self.draw_var(v, scene, rng, out);
        }
    }

    /// Draws every variable around its reference (Rand cannot fail).
    pub fn draw(&self, scene: &Scene, rng: &mut ChaCha8Rng, out: &mut [f64]) {
        for &v in &self.order {
            self.draw_var(v, scene, rng, out);
        }
    }

    fn draw_var(&self, v: VarId, scene: &Scene, rng: &mut ChaCha8Rng, x: &mut [f64]) {
        let (offset, draw) = &self.draws[v];
        let offset = *offset;
        match draw {
            Draw::OnRegion {
                support,
                face,
                object,
                holders,
            } => self.draw_on_support(v, support, *face, object, holders, scene, rng, x),
            Draw::Held {
                object,
                holders,
                also,
                near,
                checks,
                over,
            } => {
                let pose = self.draw_held(
                    v,
                    object.as_deref(),
                    holders,
                    also,
                    (*near, over.as_ref()),
                    checks,
                    scene,
                    rng,
                    x,
                );
                write_pose(&pose, &mut x[offset..offset + 7]);
            }
            Draw::Grasp(g) => {
                let pose = self.draw_grasp(g, scene, rng, x, None, None);
                write_pose(&pose, &mut x[offset..offset + 7]);
            }
            _ => draw_simple(draw, scene, rng, &mut x[offset..]),
        }
    }

    /// The pose stored at `at` (x or the scene); `trial` replaces one variable's.
    fn pose_at(
        &self,
        at: &At,
        scene: &Scene,
        x: &[f64],
        trial: Option<(VarId, &Isometry3<f64>)>,
    ) -> Option<Isometry3<f64>> {
        match at {
            At::Start(o) => scene.object(o).map(|o| o.start),
            At::Fixed(iso) => Some(*iso),
            At::Var(w) => match trial {
                Some((t, iso)) if t == *w => Some(*iso),
                _ => read_pose(&x[self.draws[*w].0..]),
            },
        }
    }

    /// Whether the arm, standing at `mount`, reaches the world position `p` with an
    /// approach `ok` accepts: `n` of its reach-cloud points do.
    fn reaches(
        &self,
        arm: usize,
        mount: &Mount,
        scene: &Scene,
        p: &Vector3<f64>,
        ok: &dyn Fn(&Vector3<f64>) -> bool,
        n: usize,
    ) -> bool {
        self.reach_count(arm, mount, scene, p, ok, n) >= n
    }

    /// How many of the arm's reach-cloud points reach `p` with an approach `ok` accepts,
    /// counted up to `n` (`n` for an arm that stands anywhere or in a missing area).
    fn reach_count(
        &self,
        arm: usize,
        mount: &Mount,
        scene: &Scene,
        p: &Vector3<f64>,
        ok: &dyn Fn(&Vector3<f64>) -> bool,
        n: usize,
    ) -> usize {
        let arm = &self.arms[arm];
        let mut found = 0;
        let mut ok = |a: &Vector3<f64>| {
            found += ok(a) as usize;
            found >= n
        };
        match mount {
            Mount::Anywhere => n,
            Mount::Scene(name) => {
                let base = scene
                    .robot_base(name)
                    .map_or_else(Isometry3::identity, |b| b.isometry());
                let local = base.inverse_transform_point(&(*p).into()).coords;
                let mut want = |a: &Vector3<f64>| ok(&(base.rotation * a));
                arm.cloud.any_near(&local, 0.0, |i| want(&arm.cloud.app[i]));
                found
            }
            Mount::Area(a) => {
                let Some(r) = scene.base_area(a) else {
                    return n;
                };
                let d = Vector3::new(p.x - r.center[0], p.y - r.center[1], 0.0);
                let slack = 0.5 * (r.size[0].hypot(r.size[1]));
                let target = Vector3::new(d.norm(), 0.0, p.z);
                let (er, et) = radial(&d);
                arm.cloud.any_near(&target, slack, |i| {
                    let c = arm.cloud.cyl[i];
                    ok(&(er * c.x + et * c.y + Vector3::z() * c.z))
                });
                found
            }
        }
    }

    /// Whether the hand at tool pose `tool` can hold the object there: it clears the table
    /// top and its arm reaches the pose with about that approach.
    fn can_hold(&self, hold: &Hold, tool: &Isometry3<f64>, scene: &Scene) -> bool {
        let hand = &self.arms[hold.arm].hand;
        if !hand_clears_table(hand, tool, scene) {
            return false;
        }
        let want = tool.rotation * hand.approach;
        let cos = REACH_ANGLE.cos();
        self.reaches(
            hold.arm,
            &hold.mount,
            scene,
            &tool.translation.vector,
            &|a| a.dot(&want) >= cos,
            1,
        )
    }

    /// The rotations of the box in the tool frame a grasp may take, and their score: how
    /// many of its holds (all but `skip`) each reaches ([`can_hold`](Self::can_hold)), then,
    /// between rotations that reach as many, at how many of those the hand also clears the
    /// obstacles its configuration must clear (`HOLD_SCORE` per hold reached, 1 per hold
    /// clear). Only the best-scoring ones are returned.
    fn grasp_options(
        &self,
        g: &GraspRef,
        scene: &Scene,
        x: &[f64],
        skip: Option<VarId>,
        trial: Option<(VarId, &Isometry3<f64>)>,
    ) -> (Vec<UnitQuaternion<f64>>, usize) {
        let size = scene.object(&g.object).map_or([0.05; 3], |o| o.size);
        let hand = g.arm.map(|a| &self.arms[a].hand);
        let mut options: Vec<UnitQuaternion<f64>> = self
            .rotations
            .iter()
            .filter(|r| match hand {
                Some(Gripper {
                    fingers: Some(f),
                    opening: Some(o),
                    ..
                }) => extent(&size, r, f) <= *o,
                _ => true,
            })
            .copied()
            .collect();
        if let (Some(p), Some(_)) = (g.partner, hand) {
            let other = match &self.draws[p].1 {
                Draw::Grasp(r) => r.arm,
                _ => None,
            };
            if let (Some(other), Some(first), Some(mine)) =
                (other, read_pose(&x[self.draws[p].0..]), g.arm)
            {
                let snapped = self.snap(&first.rotation);
                let allowed = self.allowed_second((other, mine, snapped));
                let allowed: Vec<UnitQuaternion<f64>> = options
                    .iter()
                    .filter(|r| allowed.contains(&self.snap(r)))
                    .copied()
                    .collect();
                if !allowed.is_empty() {
                    options = allowed;
                }
            }
        }
        let mut best = 0;
        let mut scored: Vec<(UnitQuaternion<f64>, usize)> = Vec::with_capacity(options.len());
        for r in options {
            let t = Isometry3::from_parts(Translation3::identity(), r);
            let score = g
                .holds
                .iter()
                .filter(|h| !matches!(h.at, At::Var(w) if Some(w) == skip))
                .filter_map(|h| {
                    let tool = self.pose_at(&h.at, scene, x, trial)? * t.inverse();
                    self.can_hold(h, &tool, scene).then(|| {
                        let hand = &self.arms[h.arm].hand_shapes;
                        let clear = hand_clears_obstacles(hand, &tool, scene, &h.obstacles);
                        HOLD_SCORE + usize::from(clear)
                    })
                })
                .sum();
            best = best.max(score);
            scored.push((r, score));
        }
        let list = scored
            .into_iter()
            .filter(|s| s.1 == best)
            .map(|s| s.0)
            .collect();
        (list, best)
    }

    /// Whether every grasp of `x` leaves its hand clear of the fixed bodies at each hold:
    /// the hand at the tool pose that the grasp and the held pose imply keeps
    /// [`CLEARANCE`] from what the holding configuration's `collision_free` keeps it clear of
    /// and does not move. No solution that keeps these grasps and held poses exists
    /// otherwise, whatever the joints.
    pub fn grasps_clear(&self, scene: &Scene, x: &[f64]) -> bool {
        self.draws.iter().all(|(o, d)| {
            let Draw::Grasp(g) = d else { return true };
            let Some(t) = read_pose(&x[*o..]) else {
                return true;
            };
            g.holds.iter().all(|h| {
                self.pose_at(&h.at, scene, x, None).is_none_or(|at| {
                    let arm = &self.arms[h.arm];
                    hand_clears_obstacles(
                        &arm.hand_shapes,
                        &(at * t.inverse()),
                        scene,
                        &h.obstacles,
                    )
                })
            })
        })
    }

    /// The index of the rotation in `rotations` closest to `r`.
    fn snap(&self, r: &UnitQuaternion<f64>) -> usize {
        (0..self.rotations.len())
            .max_by(|&a, &b| {
                let d = |i: usize| self.rotations[i].coords.dot(&r.coords).abs();
                d(a).total_cmp(&d(b))
            })
            .unwrap_or(0)
    }

    /// Rotations (indices) a second hand may grasp the box at when the first holds it at
    /// rotation `first` (an index): approach opposite or perpendicular to the first's,
    /// and the two hands, both centred on the box, clear of each other. Cached.
    fn allowed_second(&self, key: (usize, usize, usize)) -> Vec<usize> {
        if let Some(v) = self.allowed.lock().ok().and_then(|m| m.get(&key).cloned()) {
            return v;
        }
        let (other, hand, first) = (&self.arms[key.0].hand, &self.arms[key.1].hand, key.2);
        let ra = self.rotations[first];
        let a1 = ra.inverse() * other.approach;
        let ta = Isometry3::from_parts(Translation3::identity(), ra);
        let list: Vec<usize> = (0..self.rotations.len())
            .filter(|&i| {
                let r = self.rotations[i];
                let d = (r.inverse() * hand.approach).dot(&a1);
                (d < -0.99 || d.abs() < 0.01)
                    && hands_clear(
                        other,
                        &ta,
                        hand,
                        &Isometry3::from_parts(Translation3::identity(), r),
                    )
            })
            .collect();
        if let Ok(mut m) = self.allowed.lock() {
            m.insert(key, list.clone());
        }
        list
    }

    /// A grasp reference: a best rotation, the box centred between the fingers and
    /// uniform within the face margins along the other two tool axes.
    fn draw_grasp(
        &self,
        g: &GraspRef,
        scene: &Scene,
        rng: &mut ChaCha8Rng,
        x: &[f64],
        skip: Option<VarId>,
        trial: Option<(VarId, &Isometry3<f64>)>,
    ) -> Isometry3<f64> {
        let (options, _) = self.grasp_options(g, scene, x, skip, trial);
        self.grasp_from(g, &options, scene, rng, x)
    }

    /// A grasp at one of `options`, placed as [`RandSeeder::draw_grasp`] says.
    fn grasp_from(
        &self,
        g: &GraspRef,
        options: &[UnitQuaternion<f64>],
        scene: &Scene,
        rng: &mut ChaCha8Rng,
        x: &[f64],
    ) -> Isometry3<f64> {
        let size = scene.object(&g.object).map_or([0.05; 3], |o| o.size);
        let r = options
            .choose(rng)
            .copied()
            .unwrap_or_else(|| UnitQuaternion::from_quaternion(random_unit(rng)));
        let hand = g.arm.map(|a| &self.arms[a].hand);
        let partner = g.partner.and_then(|p| {
            let other = match &self.draws[p].1 {
                Draw::Grasp(o) => o.arm.map(|a| &self.arms[a].hand),
                _ => None,
            }?;
            Some((other, read_pose(&x[self.draws[p].0..])?))
        });
        let nominal = Isometry3::from_parts(Translation3::identity(), r);
        let Some(Gripper {
            fingers: Some(f), ..
        }) = hand
        else {
            let p = Vector3::from_fn(|k, _| uniform(rng, -size[k] / 2.0, size[k] / 2.0));
            return Isometry3::from_parts(Translation3::from(p), r);
        };
        let a = hand.map_or(Vector3::z(), |h| h.approach);
        let s = a.cross(f);
        for _ in 0..8 {
            let along = |d: &Vector3<f64>, rng: &mut ChaCha8Rng| {
                let h = (extent(&size, &r, d) / 2.0 - GRASP_FACE_MARGIN).max(0.0);
                uniform(rng, -h, h)
            };
            let p = a * along(&a, rng) + s * along(&s, rng);
            let t = Isometry3::from_parts(Translation3::from(p), r);
            match (partner, hand) {
                (Some((other, first)), Some(hand)) if !hands_clear(other, &first, hand, &t) => {}
                _ => return t,
            }
        }
        nominal
    }

    #[allow(clippy::too_many_arguments)]
    fn draw_held(
        &self,
        v: VarId,
        object: Option<&str>,
        holders: &[Hold],
        also: &[(usize, Mount)],
        (near, over): (Option<VarId>, Option<&Over>),
        checks: &[usize],
        scene: &Scene,
        rng: &mut ChaCha8Rng,
        x: &mut [f64],
    ) -> Isometry3<f64> {
        let src = &holders[0];
        let offset = self.draws[v].0;
        let grasp = src.grasp.and_then(|g| match &self.draws[g].1 {
            Draw::Grasp(r) => Some(r),
            _ => None,
        });
        let size = object.and_then(|o| scene.object(o)).map(|o| o.size);
        let anchor = near.and_then(|n| read_pose(&x[self.draws[n].0..]));
        let options = grasp.map_or_else(Vec::new, |g| {
            self.grasp_options(g, scene, x, Some(v), None).0
        });
        let mut best: Option<(usize, usize, Isometry3<f64>)> = None;
        let wanted = 3 + checks.len() + holders.len() - 1 + also.len();
        let bound = self.features.bind(scene);
        let mut ws = (!checks.is_empty()).then(|| self.features.workspace());
        let mut phi = Vec::new();
        let mut passed = 0;
        for _ in 0..HELD_TRIES {
            let tool = match anchor {
                Some(a) => {
                    // beside the coupled pose, on the side of this holder's root, held by a
                    // hand that approaches toward it (the two hands on opposite sides)
                    let root = self.mount_pose(&src.mount, scene, rng).translation.vector;
                    let d = root - a.translation.vector;
                    let dir = Vector3::new(d.x, d.y, 0.0)
                        .try_normalize(1e-9)
                        .unwrap_or_else(Vector3::x);
                    let p = a.translation.vector
                        + dir * uniform(rng, 0.0, NEAR_SPREAD)
                        + Vector3::from_fn(|_, _| uniform(rng, -NEAR_SPREAD, NEAR_SPREAD) / 2.0);
                    let rot = self
                        .rotation_near(src, scene, &p, -dir, rng)
                        .unwrap_or_else(|| UnitQuaternion::from_quaternion(random_unit(rng)));
                    Isometry3::from_parts(Translation3::from(p), rot)
                }
                None => match over {
                    Some(o) => self.tool_over(src, o, size, scene, rng),
                    None => self.tool_sample(src, scene, rng),
                },
            };
            let t = grasp.map_or_else(Isometry3::identity, |g| {
                self.grasp_from(g, &options, scene, rng, x)
            });
            let pose = tool * t;
            write_pose(&pose, &mut x[offset..offset + 7]);
            let mut score = 0;
            score += size.is_none_or(|s| lowest(&pose, &s) >= CLEARANCE) as usize;
            score += hand_clears_table(&self.arms[src.arm].hand, &tool, scene) as usize;
            let a0 = tool.rotation * self.arms[src.arm].hand.approach;
            let cos = REACH_ANGLE.cos();
            let mut density = self.reach_count(
                src.arm,
                &src.mount,
                scene,
                &tool.translation.vector,
                &|a| a.dot(&a0) >= cos,
                DENSITY_CAP,
            );
            score += (density >= REACH_DENSITY) as usize;
            if let Some(ws) = ws.as_mut() {
                for &c in checks {
                    phi.resize(self.features.rows(c).len(), 0.0);
                    self.features.eval(&[c], x, &bound, ws, &mut phi, None);
                    score += phi.iter().all(|&v| v <= 0.0) as usize;
                }
            }
            let a1 = tool.rotation * self.arms[src.arm].hand.approach;
            let p = pose.translation.vector;
            for h in &holders[1..] {
                let second = h.grasp.is_some_and(|g| {
                    matches!(&self.draws[g].1, Draw::Grasp(r) if r.partner.is_some() && r.partner == src.grasp)
                });
                let (cos, sin) = (REACH_ANGLE.cos(), REACH_ANGLE.sin());
                let ok =
                    |a: &Vector3<f64>| !second || a.dot(&a1) <= -cos || a.dot(&a1).abs() <= sin;
                let n = self.reach_count(h.arm, &h.mount, scene, &p, &ok, DENSITY_CAP);
                density = density.min(n);
                score += (n >= REACH_DENSITY) as usize;
            }
            for (arm, mount) in also {
                let n = self.reach_count(*arm, mount, scene, &p, &|_| true, DENSITY_CAP);
                density = density.min(n);
                score += (n >= REACH_DENSITY) as usize;
            }
            if best.is_none_or(|b| (score, density) > (b.0, b.1)) {
                best = Some((score, density, pose));
            }
            passed += (score == wanted) as usize;
            if passed >= HELD_KEEP {
                break;
            }
        }
        best.map_or_else(Isometry3::identity, |b| b.2)
    }

    /// A world pose of the holder's frame over the region of `over`: its position uniform
    /// where a box of `size` (its smallest side) still fits inside the region's edges, and
    /// from `clearance` plus the box's half diagonal up to [`OVER_SPREAD`] higher; its
    /// rotation one that the reach cloud has near there, approaching from above if it can.
    fn tool_over(
        &self,
        hold: &Hold,
        over: &Over,
        size: Option<[f64; 3]>,
        scene: &Scene,
        rng: &mut ChaCha8Rng,
    ) -> Isometry3<f64> {
        let Some(r) = scene.region(&over.region) else {
            return self.tool_sample(hold, scene, rng);
        };
        let size = size.unwrap_or([0.0; 3]);
        let least = size.iter().fold(f64::INFINITY, |a, &b| a.min(b));
        let half = |k: usize| (r.size[k] / 2.0 - over.margin - least / 2.0).max(0.0);
        let diagonal = (size[0].powi(2) + size[1].powi(2) + size[2].powi(2)).sqrt() / 2.0;
        let low = over.clearance + diagonal;
        let p = Vector3::new(
            r.center[0] + uniform(rng, -half(0), half(0)),
            r.center[1] + uniform(rng, -half(1), half(1)),
            uniform(rng, low, low + OVER_SPREAD),
        );
        match self.rotation_near(hold, scene, &p, -Vector3::z(), rng) {
            Some(rot) => Isometry3::from_parts(Translation3::from(p), rot),
            None => self.tool_sample(hold, scene, rng),
        }
    }

    /// A world pose of the holder's frame drawn from its reach cloud.
    fn tool_sample(&self, hold: &Hold, scene: &Scene, rng: &mut ChaCha8Rng) -> Isometry3<f64> {
        let cloud = &self.arms[hold.arm].cloud;
        let i = rng.random_range(0..cloud.pos.len());
        let local = Isometry3::from_parts(Translation3::from(cloud.pos[i]), cloud.rot[i]);
        self.mount_pose(&hold.mount, scene, rng) * local
    }

    /// Where the root stands: the scene's base, or a random pose in the base area (or
    /// around the table) with a uniform heading.
    fn mount_pose(&self, mount: &Mount, scene: &Scene, rng: &mut ChaCha8Rng) -> Isometry3<f64> {
        match mount {
            Mount::Scene(name) => scene
                .robot_base(name)
                .map_or_else(Isometry3::identity, |b| b.isometry()),
            Mount::Area(a) => {
                let mut b = [0.0; 3];
                draw_simple(
                    &Draw::Base {
                        area: Some(a.clone()),
                    },
                    scene,
                    rng,
                    &mut b,
                );
                se2_to_isometry(b[0], b[1], b[2])
            }
            Mount::Anywhere => {
                let mut b = [0.0; 3];
                draw_simple(&Draw::Base { area: None }, scene, rng, &mut b);
                se2_to_isometry(b[0], b[1], b[2])
            }
        }
    }

    /// The world orientation of a reach-cloud sample of the holder near world position
    /// `p`, one of the quarter whose approach is closest to `prefer`.
    fn rotation_near(
        &self,
        hold: &Hold,
        scene: &Scene,
        p: &Vector3<f64>,
        prefer: Vector3<f64>,
        rng: &mut ChaCha8Rng,
    ) -> Option<UnitQuaternion<f64>> {
        let cloud = &self.arms[hold.arm].cloud;
        // (sample, its approach in the world)
        let mut found: Vec<(usize, Vector3<f64>)> = Vec::new();
        let turn = |i: usize| -> UnitQuaternion<f64> { cloud.rot[i] };
        match &hold.mount {
            Mount::Scene(name) => {
                let base = scene
                    .robot_base(name)
                    .map_or_else(Isometry3::identity, |b| b.isometry());
                let local = base.inverse_transform_point(&(*p).into()).coords;
                cloud.any_near(&local, 0.0, |i| {
                    found.push((i, base.rotation * cloud.app[i]));
                    false
                });
                let best = best_quarter(&mut found, &prefer, rng)?;
                Some(base.rotation * turn(best))
            }
            Mount::Area(a) => {
                let r = scene.base_area(a)?;
                let d = Vector3::new(p.x - r.center[0], p.y - r.center[1], 0.0);
                let slack = 0.5 * r.size[0].hypot(r.size[1]);
                let (er, et) = radial(&d);
                cloud.any_near(&Vector3::new(d.norm(), 0.0, p.z), slack, |i| {
                    let c = cloud.cyl[i];
                    found.push((i, er * c.x + et * c.y + Vector3::z() * c.z));
                    false
                });
                let best = best_quarter(&mut found, &prefer, rng)?;
                let s = cloud.pos[best];
                let heading = d.y.atan2(d.x) - s.y.atan2(s.x);
                Some(UnitQuaternion::from_axis_angle(&Vector3::z_axis(), heading) * turn(best))
            }
            Mount::Anywhere => None,
        }
    }

    #[allow(clippy::too_many_arguments)]
    fn draw_on_support(
        &self,
        v: VarId,
        support: &SupportName,
        face: Face,
        object: &str,
        holders: &[Hold],
        scene: &Scene,
        rng: &mut ChaCha8Rng,
        x: &mut [f64],
    ) {
        let half_height = scene
            .object(object)
            .map_or(0.0, |o| o.size[face.axis] / 2.0);
        // a moved support: its pose in x (drawn or sampled before) and its size
        let moved = match support {
            SupportName::Moved(base, at) => {
                let offset = self.draws[*at].0;
                scene
                    .object(base)
                    .zip(read_pose(&x[offset..offset + 7]))
                    .map(|(o, pose)| (pose, o.size))
            }
            _ => None,
        };
        let (p, tilt) = match moved {
            // a point of its top face in its frame, the object's rotation on top of the
            // support's (so it sits on the top face however the support was put down)
            Some((pose, size)) => {
                let local = Vector3::new(
                    uniform(rng, -size[0] / 2.0, size[0] / 2.0),
                    uniform(rng, -size[1] / 2.0, size[1] / 2.0),
                    size[2] / 2.0 + half_height,
                );
                (
                    (pose * nalgebra::Point3::from(local)).coords,
                    Some(pose.rotation),
                )
            }
            // (a moved support not drawn yet is read at its start)
            None => (
                Self::on_fixed_support(support, half_height, scene, rng),
                None,
            ),
        };
        let yaw = UnitQuaternion::from_axis_angle(
            &Vector3::z_axis(),
            uniform(rng, -std::f64::consts::PI, std::f64::consts::PI),
        );
        let yaw = tilt.map_or(yaw, |t| t * yaw);
        let faces = face_down_rotations(face).map(|r| yaw * r);
        let mut scores = [0usize; 2];
        for (k, r) in faces.iter().enumerate() {
            let iso = Isometry3::from_parts(Translation3::from(p), *r);
            for h in holders {
                if let Some(Draw::Grasp(g)) = h.grasp.map(|g| &self.draws[g].1) {
                    scores[k] += self.grasp_options(g, scene, x, None, Some((v, &iso))).1;
                }
            }
        }
        let k = match scores[0].cmp(&scores[1]) {
            std::cmp::Ordering::Greater => 0,
            std::cmp::Ordering::Less => 1,
            std::cmp::Ordering::Equal if holders.is_empty() => 0,
            std::cmp::Ordering::Equal => rng.random_range(0..2),
        };
        let offset = self.draws[v].0;
        write_pose(
            &Isometry3::from_parts(Translation3::from(p), faces[k]),
            &mut x[offset..offset + 7],
        );
    }

    /// A point on a support that the problem does not move (a region, or an object at its
    /// start): uniform in its top rectangle, `half_height` above it.
    fn on_fixed_support(
        support: &SupportName,
        half_height: f64,
        scene: &Scene,
        rng: &mut ChaCha8Rng,
    ) -> Vector3<f64> {
        // the support's top rectangle: centre, full size, height and yaw
        let table = ([0.0, 0.0], scene.table.size, 0.0, 0.0);
        let (c, s, top, support_yaw) = match support {
            SupportName::Region(r) => scene
                .region(r)
                .map_or(table, |r| (r.center, r.size, 0.0, 0.0)),
            SupportName::Object(o) | SupportName::Moved(o, _) => {
                scene.object(o).map_or(table, |o| {
                    let t = o.start.translation.vector;
                    let (_, _, yaw) = o.start.rotation.euler_angles();
                    (
                        [t.x, t.y],
                        [o.size[0], o.size[1]],
                        t.z + o.size[2] / 2.0,
                        yaw,
                    )
                })
            }
        };
        let mut p = Vector3::new(
            uniform(rng, c[0] - s[0] / 2.0, c[0] + s[0] / 2.0),
            uniform(rng, c[1] - s[1] / 2.0, c[1] + s[1] / 2.0),
            top + half_height,
        );
        if support_yaw != 0.0 {
            // the rectangle turns with its object about the centre
            let centre = Vector3::new(c[0], c[1], p.z);
            p = centre
                + UnitQuaternion::from_axis_angle(&Vector3::z_axis(), support_yaw) * (p - centre);
        }
        p
    }
}

/// What a `place` rests its object on, by entity name.
#[derive(Debug, Clone)]
enum SupportName {
    Region(String),
    /// An object at its start pose.
    Object(String),
    /// An object at the value that a variable has when the reference is drawn.
    Moved(String, VarId),
}

/// The two box rotations that rest it on the faces `face` names (the face with outward
/// normal `+a` down, then `-a` down): identity and a half turn for the bottom, quarter
/// turns about another axis for a side.
fn face_down_rotations(face: Face) -> [UnitQuaternion<f64>; 2] {
    use std::f64::consts::{FRAC_PI_2, PI};
    let turn = |axis: Unit<Vector3<f64>>, a: f64| UnitQuaternion::from_axis_angle(&axis, a);
    match face.axis {
        // +x down: a quarter turn about y takes x to -z
        0 => [
            turn(Vector3::y_axis(), FRAC_PI_2),
            turn(Vector3::y_axis(), -FRAC_PI_2),
        ],
        // +y down: a quarter turn about x takes y to -z
        1 => [
            turn(Vector3::x_axis(), -FRAC_PI_2),
            turn(Vector3::x_axis(), FRAC_PI_2),
        ],
        // -z down (standing), then +z down (flipped)
        _ => [UnitQuaternion::identity(), turn(Vector3::x_axis(), PI)],
    }
}

impl Seeder for RandSeeder {
    fn seed(
        &mut self,
        scene: &Scene,
        rng: &mut ChaCha8Rng,
        out: &mut [f64],
    ) -> Result<(), SeedError> {
        self.draw(scene, rng, out);
        Ok(())
    }
}

impl<S: Seeder + ?Sized> Seeder for Box<S> {
    fn seed(
        &mut self,
        scene: &Scene,
        rng: &mut ChaCha8Rng,
        out: &mut [f64],
    ) -> Result<(), SeedError> {
        (**self).seed(scene, rng, out)
    }
}

impl<S: Seeder + ?Sized> Seeder for &mut S {
    fn seed(
        &mut self,
        scene: &Scene,
        rng: &mut ChaCha8Rng,
        out: &mut [f64],
    ) -> Result<(), SeedError> {
        (**self).seed(scene, rng, out)
    }
}

/// Most draws [`GraspChecked`] makes for one seed; the last is handed out unchecked.
pub const GRASP_CHECK_DRAWS: usize = 16;

/// A seeder whose seeds keep every hand clear where it holds its object
/// ([`RandSeeder::grasps_clear`]): a seed that fails is drawn again, up to
/// [`GRASP_CHECK_DRAWS`] times. Projection moves a seed only locally, so a grasp whose hand
/// sits in an obstacle at the pick does not become the other grasp of the box; this rejects
/// such seeds before they cost a projection.
pub struct GraspChecked<S> {
    inner: S,
    check: RandSeeder,
    /// Seeds drawn from `inner`, and those of them rejected.
    pub drawn: usize,
    pub rejected: usize,
}

impl<S: Seeder> GraspChecked<S> {
    /// `check` reads the holds of the problem (a [`RandSeeder`] of it).
    pub fn new(inner: S, check: RandSeeder) -> Self {
        Self {
            inner,
            check,
            drawn: 0,
            rejected: 0,
        }
    }
}

impl<S: Seeder> Seeder for GraspChecked<S> {
    fn seed(
        &mut self,
        scene: &Scene,
        rng: &mut ChaCha8Rng,
        out: &mut [f64],
    ) -> Result<(), SeedError> {
        for draw in 1..=GRASP_CHECK_DRAWS {
            self.inner.seed(scene, rng, out)?;
            self.drawn += 1;
            if draw == GRASP_CHECK_DRAWS || self.check.grasps_clear(scene, out) {
                break;
            }
            self.rejected += 1;
        }
        Ok(())
    }
}

/// Unit radial and tangential directions about the z axis at horizontal offset `d`.
fn radial(d: &Vector3<f64>) -> (Vector3<f64>, Vector3<f64>) {
    let er = Vector3::new(d.x, d.y, 0.0)
        .try_normalize(1e-12)
        .unwrap_or_else(Vector3::x);
    (er, Vector3::new(-er.y, er.x, 0.0))
}

/// A random one of the quarter of `found` (sample, approach) whose approach is closest
/// to `prefer`.
fn best_quarter(
    found: &mut [(usize, Vector3<f64>)],
    prefer: &Vector3<f64>,
    rng: &mut ChaCha8Rng,
) -> Option<usize> {
    found.sort_unstable_by(|a, b| b.1.dot(prefer).total_cmp(&a.1.dot(prefer)));
    let n = found.len().div_ceil(4);
    found[..n].choose(rng).map(|f| f.0)
}

/// The 24 proper rotations that permute the axes (with signs).
fn box_rotations() -> Vec<UnitQuaternion<f64>> {
    let perms = [
        [0, 1, 2],
        [0, 2, 1],
        [1, 0, 2],
        [1, 2, 0],
        [2, 0, 1],
        [2, 1, 0],
    ];
    let mut out = Vec::with_capacity(24);
    for p in perms {
        for signs in 0..8 {
            let mut m = Matrix3::zeros();
            for (i, &row) in p.iter().enumerate() {
                m[(row, i)] = if signs & (1 << i) != 0 { -1.0 } else { 1.0 };
            }
            if m.determinant() > 0.0 {
                out.push(UnitQuaternion::from_rotation_matrix(
                    &Rotation3::from_matrix_unchecked(m),
                ));
            }
        }
    }
    out
}

/// Extent of a box of full sizes `size` at rotation `r` along the unit direction `d`.
fn extent(size: &[f64; 3], r: &UnitQuaternion<f64>, d: &Vector3<f64>) -> f64 {
    (0..3)
        .map(|k| size[k] * (r * Vector3::ith(k, 1.0)).dot(d).abs())
        .sum()
}

/// Height of the lowest point of a box of full sizes `size` at `pose`.
fn lowest(pose: &Isometry3<f64>, size: &[f64; 3]) -> f64 {
    pose.translation.z - extent(size, &pose.rotation.inverse(), &Vector3::z()) / 2.0
}

/// Whether every shape of the hand at tool pose `tool` that stands over the table top
/// stays [`CLEARANCE`] above it.
fn hand_clears_table(hand: &Gripper, tool: &Isometry3<f64>, scene: &Scene) -> bool {
    let [len, wid] = scene.table.size;
    hand.shapes.iter().all(|s| {
        let at = tool * s.origin;
        let c = at.translation.vector;
        let over = c.x.abs() <= len / 2.0 && c.y.abs() <= wid / 2.0;
        !over
            || c.z
                - s.geometry
                    .half_extent(&(at.rotation.inverse() * Vector3::z()))
                >= CLEARANCE
    })
}

/// A hand's collision shapes in its tool frame, and the largest distance any of them reaches
/// from the tool frame's origin (a bound: centre distance plus the half extents' sum).
fn hand_shapes(hand: &Gripper) -> (Vec<PlacedShape>, f64) {
    let reach = hand
        .shapes
        .iter()
        .map(|s| {
            s.origin.translation.vector.norm()
                + (0..3)
                    .map(|k| s.geometry.half_extent(&Vector3::ith(k, 1.0)))
                    .sum::<f64>()
        })
        .fold(0.0, f64::max);
    (hand.shapes.iter().map(link_shape).collect(), reach)
}

/// Whether the hand (its [`hand_shapes`]) at tool pose `tool` keeps [`CLEARANCE`] from every
/// box of `fixed`: the obstacle groups, and the objects at their start (exact geometry; boxes
/// beyond the hand's reach are skipped).
fn hand_clears_obstacles(
    (shapes, reach): &(Vec<PlacedShape>, f64),
    tool: &Isometry3<f64>,
    scene: &Scene,
    fixed: &Fixed,
) -> bool {
    let at = tool.translation.vector;
    let objects = scene
        .objects
        .iter()
        .filter(|o| fixed.objects.contains(&o.name))
        .map(|o| {
            let p = o.start.translation.vector;
            Obstacle {
                center: [p.x, p.y, p.z],
                size: o.size,
                yaw: o.start.rotation.euler_angles().2,
            }
        });
    let near: Vec<Obstacle> = scene
        .obstacles
        .iter()
        .filter(|(name, _)| fixed.groups.contains(name))
        .flat_map(|(_, boxes)| boxes.iter().cloned())
        .chain(objects)
        .filter(|o| {
            let half = Vector3::from(o.size).norm() / 2.0;
            (Vector3::from(o.center) - at).norm() <= reach + half + CLEARANCE
        })
        .collect();
    if near.is_empty() {
        return true;
    }
    let placed: Vec<PlacedShape> = shapes
        .iter()
        .map(|(local, shape)| (tool * local, shape.clone()))
        .collect();
    exact_signed_distance(&placed, &obstacle_shapes(&near)) > CLEARANCE
}

/// Whether two hands holding one box, at grasps `ta` and `tb` (the box in each tool
/// frame), keep [`CLEARANCE`] apart (exact geometry of their collision shapes).
fn hands_clear(a: &Gripper, ta: &Isometry3<f64>, b: &Gripper, tb: &Isometry3<f64>) -> bool {
    let place = |h: &Gripper, t: &Isometry3<f64>| -> Vec<PlacedShape> {
        let tool = t.inverse();
        h.shapes
            .iter()
            .map(|s| {
                let (local, shape) = link_shape(s);
                (tool * local, shape)
            })
            .collect()
    };
    exact_signed_distance(&place(a, ta), &place(b, tb)) > CLEARANCE
}

fn read_pose(c: &[f64]) -> Option<Isometry3<f64>> {
    let q = Quaternion::new(c[3], c[4], c[5], c[6]);
    let n = q.norm();
    (n > 1e-9 && c[..7].iter().all(|v| v.is_finite())).then(|| {
        Isometry3::from_parts(
            Translation3::new(c[0], c[1], c[2]),
            UnitQuaternion::new_unchecked(q / n),
        )
    })
}

fn write_pose(p: &Isometry3<f64>, out: &mut [f64]) {
    let t = p.translation.vector;
    let q = p.rotation;
    let s = if q.w < 0.0 { -1.0 } else { 1.0 };
    out[..7].copy_from_slice(&[t.x, t.y, t.z, s * q.w, s * q.i, s * q.j, s * q.k]);
}

fn random_unit(rng: &mut ChaCha8Rng) -> Quaternion<f64> {
    let mut q = [0.0; 4];
    random_quaternion(rng, &mut q);
    Quaternion::new(q[0], q[1], q[2], q[3])
}

fn uniform(rng: &mut ChaCha8Rng, lo: f64, hi: f64) -> f64 {
    if hi > lo {
        rng.random_range(lo..hi)
    } else {
        lo
    }
}

/// A uniformly distributed unit quaternion (w x y z), by normalizing a 4-D Gaussian.
pub fn random_quaternion(rng: &mut ChaCha8Rng, out: &mut [f64]) {
    use rand_distr::{Distribution, StandardNormal};
    loop {
        let q: [f64; 4] = std::array::from_fn(|_| StandardNormal.sample(rng));
        let n = q.iter().map(|v| v * v).sum::<f64>().sqrt();
        if n > 1e-6 {
            let s = if q[0] < 0.0 { -1.0 / n } else { 1.0 / n };
            for (o, v) in out.iter_mut().zip(q) {
                *o = v * s;
            }
            return;
        }
    }
}

/// The draws that read nothing but the scene.
fn draw_simple(draw: &Draw, scene: &Scene, rng: &mut ChaCha8Rng, out: &mut [f64]) {
    let [len, wid] = scene.table.size;
    match draw {
        Draw::Joints(limits) => {
            for (o, &(lo, hi)) in out.iter_mut().zip(limits) {
                *o = uniform(rng, lo, hi);
            }
        }
        Draw::FreePose => {
            out[0] = uniform(rng, -len / 2.0, len / 2.0);
            out[1] = uniform(rng, -wid / 2.0, wid / 2.0);
            out[2] = uniform(rng, 0.0, WORKSPACE_HEIGHT);
            random_quaternion(rng, &mut out[3..7]);
        }
        Draw::Base { area } => {
            let (c, s) = area.as_deref().and_then(|a| scene.base_area(a)).map_or(
                (
                    [0.0, 0.0],
                    [len + 2.0 * BASE_MARGIN, wid + 2.0 * BASE_MARGIN],
                ),
                |r| (r.center, r.size),
            );
            out[0] = uniform(rng, c[0] - s[0] / 2.0, c[0] + s[0] / 2.0);
            out[1] = uniform(rng, c[1] - s[1] / 2.0, c[1] + s[1] / 2.0);
            out[2] = uniform(rng, -std::f64::consts::PI, std::f64::consts::PI);
        }
        Draw::Vector(n) => {
            for o in &mut out[..*n] {
                *o = uniform(rng, -1.0, 1.0);
            }
        }
        Draw::OnRegion { .. } | Draw::Held { .. } | Draw::Grasp(_) => {}
    }
}

/// The *Rand Data* baseline: the solution of another instance, drawn uniformly from a
/// dataset.
#[derive(Debug, Clone)]
pub struct RandDataSeeder {
    solutions: Vec<Vec<f64>>,
}

impl RandDataSeeder {
    /// None when there are no solutions to draw from.
    pub fn new(solutions: Vec<Vec<f64>>) -> Option<RandDataSeeder> {
        (!solutions.is_empty()).then_some(RandDataSeeder { solutions })
    }
}

impl Seeder for RandDataSeeder {
    fn seed(
        &mut self,
        _scene: &Scene,
        rng: &mut ChaCha8Rng,
        out: &mut [f64],
    ) -> Result<(), SeedError> {
        let x = self
            .solutions
            .choose(rng)
            .expect("non-empty by construction");
        out.copy_from_slice(x);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn random_quaternions_are_unit_with_nonnegative_w_and_spread() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut q = [0.0; 4];
        let mut mean_abs_x = 0.0;
        for _ in 0..2000 {
            random_quaternion(&mut rng, &mut q);
            let n: f64 = q.iter().map(|v| v * v).sum();
            assert!((n - 1.0).abs() < 1e-12);
            assert!(q[0] >= 0.0);
            mean_abs_x += q[1].abs() / 2000.0;
        }
        // E|x| of a uniform unit quaternion is 1/π·(8/3)/2 ≈ 0.42; a biased draw is far off
        assert!((mean_abs_x - 0.424).abs() < 0.03, "{mean_abs_x}");
    }

    #[test]
    fn rand_data_returns_one_of_its_solutions() {
        let sols = vec![vec![1.0, 2.0], vec![3.0, 4.0]];
        let mut s = RandDataSeeder::new(sols.clone()).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let scene = crate::data::tests::empty_scene(0);
        let mut out = [0.0; 2];
        let mut seen = [false; 2];
        for _ in 0..50 {
            s.seed(&scene, &mut rng, &mut out).unwrap();
            let i = sols
                .iter()
                .position(|x| x[..] == out[..])
                .expect("a dataset solution");
            seen[i] = true;
        }
        assert_eq!(seen, [true, true]);
        assert!(RandDataSeeder::new(Vec::new()).is_none());
    }
}

#[cfg(test)]
mod graph_tests;
