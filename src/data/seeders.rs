//! Seeders x̃ ~ P(τ): the paper's baselines. *Rand* draws each variable uniformly around a
//! reference set read from the scene; *Rand Data* returns a solution of another instance.
//! The sequential sampler that builds data from Rand lives in `generate`.

use rand::seq::IndexedRandom;
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use crate::check::problem::{ConstraintKind, Problem, VarId, VarType};
use crate::geometry::robot::Robot;
use crate::geometry::scene::Scene;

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
/// Largest tilt of Rand's top-down grasp reference, radians.
pub const GRASP_TILT: f64 = 0.5;
/// Margin around the table where bases without a base area are drawn, metres.
pub const BASE_MARGIN: f64 = 0.6;
/// Height range over the table of Rand's in-the-air reference, metres: near the
/// shoulder height of a Panda mounted at table-top height, where both arms reach.
pub const HANDOVER_HEIGHT: (f64, f64) = (0.2, 0.4);
/// Half extent of the in-the-air reference around the two areas' midpoint, metres.
pub const HANDOVER_SPREAD: f64 = 0.1;

/// Where Rand draws one variable from.
#[derive(Debug, Clone, PartialEq)]
enum Draw {
    /// Uniform within the joint limits.
    Joints(Vec<(f64, f64)>),
    /// Position in the workspace box over the table, uniform random rotation.
    FreePose,
    /// Upright on the table inside a region (the `place` reference): position in the
    /// rectangle at half the object's height, random yaw. `flipped`: upside down (the
    /// `place` constraint allows either), for an object put down by the second hand of a
    /// handover, which holds it from the side opposite the first hand's top-down grasp.
    OnRegion {
        region: String,
        object: String,
        flipped: bool,
    },
    /// Object pose in the gripper (the `grasp` reference): centre within the box's half
    /// sizes of the TCP; rotation such that, with the object at its start pose, the
    /// gripper approaches from above (TCP z down) with a uniform yaw and a tilt of up to
    /// [`GRASP_TILT`]. The `nth` grasp of the same object (two grippers on one box, as in
    /// a handover) is tilted a further 90° per earlier grasp, so the hands approach from
    /// different sides.
    InGripper { object: String, nth: usize },
    /// The second grasp of an object already held (a handover): the hands face each
    /// other, this approach opposite the earlier grasp's (the variable at `other`'s
    /// offset) with the fingers crossed at 90°, so the two hands clear each other on a
    /// small box. Centre within the box's half sizes.
    OppositeGrasp { object: String, other: usize },
    /// A pose held in the air by a mobile robot standing in base area `from`, met by the
    /// robot standing in `to` (handover, assembly): between the two areas at
    /// [`HANDOVER_HEIGHT`] over the table, rotated such that the holder's top-down
    /// reference grasp (any yaw) makes its gripper approach horizontally toward `to`.
    InTheAir {
        object: String,
        from: String,
        to: String,
    },
    /// Planar base in a base area, or around the table without one; uniform heading.
    Base { area: Option<String> },
    /// Each coordinate uniform in [−1, 1].
    Vector(usize),
}

/// The *Rand* baseline.
#[derive(Debug, Clone)]
pub struct RandSeeder {
    /// (offset in x, how to draw) per variable, by `VarId`.
    draws: Vec<(usize, Draw)>,
}

impl RandSeeder {
    /// Reads each variable's reference set from its type and the constraints that use it.
    /// `robots[i]` is the model of `problem.robots[i]`.
    pub fn new(problem: &Problem, robots: &[Robot]) -> RandSeeder {
        let name = |e: usize| problem.entities[e].name.clone();
        let mut draws: Vec<(usize, Draw)> = problem
            .variables
            .iter()
            .map(|v| {
                let d = match v.ty {
                    VarType::Joints { robot } => Draw::Joints(robots[robot].limits.clone()),
                    VarType::Se3 => Draw::FreePose,
                    VarType::Se2 => Draw::Base { area: None },
                    VarType::R { n } => Draw::Vector(n),
                };
                (v.offset, d)
            })
            .collect();
        let mut grasps = Vec::new();
        for c in &problem.constraints {
            match &c.kind {
                ConstraintKind::Place {
                    pose,
                    object,
                    region,
                } => {
                    draws[*pose].1 = Draw::OnRegion {
                        region: name(*region),
                        object: name(*object),
                        flipped: false,
                    }
                }
                ConstraintKind::Grasp { rel, object } => {
                    let earlier = grasps.iter().find(|&&(o, _)| o == *object).map(|g| g.1);
                    let nth = grasps.iter().filter(|&&(o, _)| o == *object).count();
                    grasps.push((*object, *rel));
                    draws[*rel].1 = match (earlier, held_in_the_air(problem, *rel)) {
                        (Some(other), true) => Draw::OppositeGrasp {
                            object: name(*object),
                            other: problem.variables[other].offset,
                        },
                        _ => Draw::InGripper {
                            object: name(*object),
                            nth,
                        },
                    }
                }
                ConstraintKind::InArea { base, area } => {
                    draws[*base].1 = Draw::Base {
                        area: Some(name(*area)),
                    }
                }
                _ => {}
            }
        }
        for (v, draw) in draws.clone().iter().enumerate() {
            if !matches!(draw.1, Draw::OnRegion { .. }) {
                continue;
            }
            let opposite = problem
                .constraints
                .iter()
                .filter_map(|c| holder_of(&c.kind, v, &grasps))
                .any(|(_, t, _)| matches!(draws[t].1, Draw::OppositeGrasp { .. }));
            if let Draw::OnRegion { flipped, .. } = &mut draws[v].1 {
                *flipped = opposite;
            }
        }
        for (v, object, from, to) in in_the_air(problem, &grasps) {
            if matches!(draws[v].1, Draw::FreePose) {
                draws[v].1 = Draw::InTheAir {
                    object: name(object),
                    from: name(from),
                    to: name(to),
                };
            }
        }
        RandSeeder { draws }
    }

    /// Draws only the listed variables into their slots of `out`.
    pub fn seed_variables(
        &self,
        vars: &[VarId],
        scene: &Scene,
        rng: &mut ChaCha8Rng,
        out: &mut [f64],
    ) {
        for &v in vars {
            let (offset, draw) = &self.draws[v];
            draw_into(draw, scene, rng, out, *offset);
        }
    }
}

impl RandSeeder {
    /// Draws every variable around its reference (Rand cannot fail).
    pub fn draw(&self, scene: &Scene, rng: &mut ChaCha8Rng, out: &mut [f64]) {
        for (offset, draw) in &self.draws {
            draw_into(draw, scene, rng, out, *offset);
        }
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

/// The mobile robot's base variable and the grasp variable of a pose constraint
/// `robot.frame(q, base) * t == v` (either side), where `t` is in `grasps`.
fn holder_of(
    kind: &ConstraintKind,
    v: VarId,
    grasps: &[(usize, VarId)],
) -> Option<(VarId, VarId, usize)> {
    use crate::check::problem::PoseExpr;
    let ConstraintKind::Pose { lhs, rhs } = kind else {
        return None;
    };
    let held = match (lhs, rhs) {
        (h, PoseExpr::Var { var }) | (PoseExpr::Var { var }, h) if *var == v => h,
        _ => return None,
    };
    let PoseExpr::Compose { a, b } = held else {
        return None;
    };
    match (a.as_ref(), b.as_ref()) {
        (
            PoseExpr::Frame {
                base: Some(base), ..
            },
            PoseExpr::Var { var: t },
        ) => grasps.iter().find(|g| g.1 == *t).map(|g| (*base, *t, g.0)),
        _ => None,
    }
}

/// Whether grasp variable `t` holds its object at some pose variable in the air (the
/// pose is not placed on a region).
fn held_in_the_air(problem: &Problem, t: VarId) -> bool {
    problem.constraints.iter().any(|c| match &c.kind {
        ConstraintKind::Pose { lhs, rhs } => {
            let uses_t = |e: &crate::check::problem::PoseExpr| {
                matches!(e, crate::check::problem::PoseExpr::Compose { b, .. }
                    if matches!(b.as_ref(), crate::check::problem::PoseExpr::Var { var } if *var == t))
            };
            let free_var = |e: &crate::check::problem::PoseExpr| match e {
                crate::check::problem::PoseExpr::Var { var } => !problem
                    .constraints
                    .iter()
                    .any(|c| matches!(c.kind, ConstraintKind::Place { pose, .. } if pose == *var)),
                _ => false,
            };
            (uses_t(lhs) && free_var(rhs)) || (uses_t(rhs) && free_var(lhs))
        }
        _ => false,
    })
}

/// SE3 variables held in the air by a mobile robot in a base area, with the object, the
/// holder's area and another base area (the one the other robot stands in). The holder
/// is the robot whose grasp of the object comes first.
fn in_the_air(problem: &Problem, grasps: &[(usize, VarId)]) -> Vec<(VarId, usize, usize, usize)> {
    let area_of = |base: VarId| {
        problem.constraints.iter().find_map(|c| match c.kind {
            ConstraintKind::InArea { base: b, area } if b == base => Some(area),
            _ => None,
        })
    };
    let mut found = Vec::new();
    for (v, var) in problem.variables.iter().enumerate() {
        if !matches!(var.ty, VarType::Se3) {
            continue;
        }
        let mut holders: Vec<(VarId, VarId, usize)> = problem
            .constraints
            .iter()
            .filter_map(|c| holder_of(&c.kind, v, grasps))
            .collect();
        holders.sort_by_key(|h| grasps.iter().position(|g| g.1 == h.1));
        let Some(&(base, _, object)) = holders.first() else {
            continue;
        };
        let Some(from) = area_of(base) else { continue };
        let to = problem.constraints.iter().find_map(|c| match c.kind {
            ConstraintKind::InArea { area, .. } if area != from => Some(area),
            _ => None,
        });
        if let Some(to) = to {
            found.push((v, object, from, to));
        }
    }
    found
}

fn draw_into(draw: &Draw, scene: &Scene, rng: &mut ChaCha8Rng, x: &mut [f64], offset: usize) {
    let [len, wid] = scene.table.size;
    let (before, out) = x.split_at_mut(offset);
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
        Draw::OnRegion {
            region,
            object,
            flipped,
        } => {
            let (c, s) = scene
                .region(region)
                .map_or(([0.0, 0.0], [len, wid]), |r| (r.center, r.size));
            out[0] = uniform(rng, c[0] - s[0] / 2.0, c[0] + s[0] / 2.0);
            out[1] = uniform(rng, c[1] - s[1] / 2.0, c[1] + s[1] / 2.0);
            out[2] = scene.object(object).map_or(0.0, |o| o.size[2] / 2.0);
            let yaw = uniform(rng, -std::f64::consts::PI, std::f64::consts::PI);
            let (c, s) = ((yaw / 2.0).cos(), (yaw / 2.0).sin());
            if *flipped {
                // Rz(yaw) · Rx(π)
                out[3..7].copy_from_slice(&[0.0, c, s, 0.0]);
            } else {
                out[3..7].copy_from_slice(&[c, 0.0, 0.0, s]);
            }
            if out[3] < 0.0 {
                out[3..7].iter_mut().for_each(|v| *v = -*v);
            }
        }
        Draw::InGripper { object, nth } => {
            use nalgebra::{UnitQuaternion, Vector3};
            let obj = scene.object(object);
            let size = obj.map_or([0.05; 3], |o| o.size);
            for k in 0..3 {
                out[k] = uniform(rng, -size[k] / 2.0, size[k] / 2.0);
            }
            let start = obj.map_or(UnitQuaternion::identity(), |o| o.start.rotation);
            let yaw = uniform(rng, -std::f64::consts::PI, std::f64::consts::PI);
            let tilt_axis = uniform(rng, -std::f64::consts::PI, std::f64::consts::PI);
            let side = *nth as f64 * std::f64::consts::FRAC_PI_2;
            let tilt = UnitQuaternion::from_scaled_axis(
                Vector3::new(tilt_axis.cos(), tilt_axis.sin(), 0.0)
                    * (side + uniform(rng, 0.0, GRASP_TILT)),
            );
            let down = UnitQuaternion::from_euler_angles(std::f64::consts::PI, 0.0, 0.0);
            let tcp = UnitQuaternion::from_euler_angles(0.0, 0.0, yaw) * down * tilt;
            let t = tcp.inverse() * start;
            let s = if t.w < 0.0 { -1.0 } else { 1.0 };
            out[3..7].copy_from_slice(&[s * t.w, s * t.i, s * t.j, s * t.k]);
        }
        Draw::OppositeGrasp { object, other } => {
            use nalgebra::{Matrix3, Quaternion, Rotation3, UnitQuaternion};
            let size = scene.object(object).map_or([0.05; 3], |o| o.size);
            for k in 0..3 {
                out[k] = uniform(rng, -size[k] / 2.0, size[k] / 2.0);
            }
            let q = &before[other + 3..other + 7];
            let earlier = UnitQuaternion::from_quaternion(Quaternion::new(q[0], q[1], q[2], q[3]));
            // this TCP in the earlier one's frame: z opposite, y along the earlier x
            let m = Rotation3::from_matrix_unchecked(Matrix3::new(
                0.0, 1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, -1.0,
            ));
            let t = UnitQuaternion::from_rotation_matrix(&m).inverse() * earlier;
            let s = if t.w < 0.0 { -1.0 } else { 1.0 };
            out[3..7].copy_from_slice(&[s * t.w, s * t.i, s * t.j, s * t.k]);
        }
        Draw::InTheAir { object, from, to } => {
            use nalgebra::{UnitQuaternion, Vector3};
            let (a, b) = (
                scene.base_area(from).map_or([0.0, 0.0], |r| r.center),
                scene.base_area(to).map_or([0.0, 0.0], |r| r.center),
            );
            let mid = [(a[0] + b[0]) / 2.0, (a[1] + b[1]) / 2.0];
            out[0] = uniform(rng, mid[0] - HANDOVER_SPREAD, mid[0] + HANDOVER_SPREAD);
            out[1] = uniform(rng, mid[1] - HANDOVER_SPREAD, mid[1] + HANDOVER_SPREAD);
            out[2] = uniform(rng, HANDOVER_HEIGHT.0, HANDOVER_HEIGHT.1);
            let heading = (b[1] - a[1]).atan2(b[0] - a[0]);
            // TCP z horizontal along the heading, any roll about it
            let approach = UnitQuaternion::from_euler_angles(0.0, 0.0, heading)
                * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), std::f64::consts::FRAC_PI_2);
            let roll = uniform(rng, -std::f64::consts::PI, std::f64::consts::PI);
            let start = scene
                .object(object)
                .map_or(UnitQuaternion::identity(), |o| o.start.rotation);
            let down = UnitQuaternion::from_euler_angles(std::f64::consts::PI, 0.0, 0.0);
            let r = approach * UnitQuaternion::from_euler_angles(0.0, 0.0, roll) * down * start;
            let s = if r.w < 0.0 { -1.0 } else { 1.0 };
            out[3..7].copy_from_slice(&[s * r.w, s * r.i, s * r.j, s * r.k]);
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

    fn rotation(x: &[f64]) -> nalgebra::UnitQuaternion<f64> {
        nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(x[3], x[4], x[5], x[6]))
    }

    #[test]
    fn handover_reference_faces_the_hands_and_flips_the_placement() {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
        let plan = crate::compile_file(&root.join("problems/handover.cg")).expect("compiles");
        let problem = &plan.problem;
        let robots = load_robots(problem).expect("robots load");
        let dist = crate::geometry::distribution::SceneDistribution::from_yaml_file(&problem.scene)
            .expect("scene distribution");
        let offset = |n: &str| {
            problem
                .variables
                .iter()
                .find(|v| v.name == n)
                .expect("variable")
                .offset
        };
        let (h, p, tl, tr) = (offset("h"), offset("p"), offset("tl"), offset("tr"));
        let mut seeder = RandSeeder::new(problem, &robots);
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let mut x = vec![0.0; problem.dim()];
        let up = nalgebra::Vector3::z();
        for n in 0..20 {
            let scene = dist.generate(n).expect("scene");
            seeder.draw(&scene, &mut rng, &mut x);
            // h between the base areas (centres at x = ±0.75), at a height both arms reach
            assert!(
                x[h].abs() <= HANDOVER_SPREAD + 1e-12 && x[h + 1].abs() <= HANDOVER_SPREAD + 1e-12
            );
            assert!((HANDOVER_HEIGHT.0..=HANDOVER_HEIGHT.1).contains(&x[h + 2]));
            let left = rotation(&x[h..]) * rotation(&x[tl..]).inverse();
            let right = rotation(&x[h..]) * rotation(&x[tr..]).inverse();
            let (zl, zr) = (left * up, right * up);
            // the left hand approaches toward the right base, within the grasp tilt
            assert!(zl.x > GRASP_TILT.cos() - 1e-9, "scene {n}: {zl:?}");
            // the hands face each other, the fingers crossed
            assert!((zl.dot(&zr) + 1.0).abs() < 1e-9);
            assert!(
                ((left * nalgebra::Vector3::x()).dot(&(right * nalgebra::Vector3::y())) - 1.0)
                    .abs()
                    < 1e-9
            );
            // the right hand puts the box down upside down, approaching it from above
            assert!((rotation(&x[p..]) * up).z < -1.0 + 1e-9);
            let place = rotation(&x[p..]) * rotation(&x[tr..]).inverse();
            assert!((place * up).z < -(GRASP_TILT.cos()) + 1e-9, "scene {n}");
        }
    }
}
