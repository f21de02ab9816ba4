//! Batched, differentiable evaluation of the features in candle: the built-in kinds' one
//! definition (kinds.rs) run on a candle scalar, on `[B, n_x]` assignments and a batch of
//! scenes. Scalars are `[B, 1]` tensors, per-sphere quantities `[B, S, 1]` and per-primitive
//! ones `[B, 1, P]`; constants are folded before they reach candle, so forward kinematics
//! costs a few hundred small tensor operations.

use candle_core::{DType, Device, Result, Tensor};

use crate::check::problem::{EntityId, EntityKind, Problem, Sense};
use crate::geometry::scene::Scene;

use super::collision::{box_distance, sphere_distance, BodyPlan, PairPlan, FAR};
use super::kinds::{Reads, Rows};
use super::real::{Pose, Quat, Real, V3};
use super::BoundScene;
use super::{Features, Plan, PosePlan, Slot};

/// A scalar of the batched evaluation: a folded constant or a tensor.
#[derive(Debug, Clone)]
enum Sc {
    C(f64),
    T(Tensor),
}

use Sc::{C, T};

impl Real for Sc {
    type Error = candle_core::Error;

    fn c(v: f64) -> Sc {
        C(v)
    }

    fn add(&self, o: &Sc) -> Result<Sc> {
        Ok(match (self, o) {
            (C(a), C(b)) => C(a + b),
            (C(a), T(t)) | (T(t), C(a)) if *a == 0.0 => T(t.clone()),
            (C(a), T(t)) | (T(t), C(a)) => T(t.affine(1.0, *a)?),
            (T(a), T(b)) => T(a.broadcast_add(b)?),
        })
    }

    fn mul(&self, o: &Sc) -> Result<Sc> {
        Ok(match (self, o) {
            (C(a), C(b)) => C(a * b),
            (C(a), T(_)) | (T(_), C(a)) if *a == 0.0 => C(0.0),
            (C(a), T(t)) | (T(t), C(a)) if *a == 1.0 => T(t.clone()),
            (C(a), T(t)) | (T(t), C(a)) => T(t.affine(*a, 0.0)?),
            (T(a), T(b)) => T(a.broadcast_mul(b)?),
        })
    }

    fn scale(&self, s: f64) -> Result<Sc> {
        self.mul(&C(s))
    }

    fn neg(&self) -> Result<Sc> {
        self.map(|a| -a, Tensor::neg)
    }

    fn abs(&self) -> Result<Sc> {
        self.map(f64::abs, Tensor::abs)
    }

    fn relu(&self) -> Result<Sc> {
        self.map(|v| v.max(0.0), Tensor::relu)
    }

    /// sqrt with a zero gradient (not NaN) where its argument is 0.
    fn sqrt(&self) -> Result<Sc> {
        match self {
            C(a) => Ok(C(f64::sqrt(*a))),
            T(t) => {
                let pos = t.gt(0.0)?;
                let safe = pos.where_cond(t, &t.ones_like()?)?;
                Ok(T(pos.where_cond(&safe.sqrt()?, &t.zeros_like()?)?))
            }
        }
    }

    fn sin(&self) -> Result<Sc> {
        self.map(f64::sin, Tensor::sin)
    }

    fn cos(&self) -> Result<Sc> {
        self.map(f64::cos, Tensor::cos)
    }

    fn ge(&self, o: &Sc) -> Result<Sc> {
        Ok(match (self, o) {
            (C(a), C(b)) => C(if a >= b { 1.0 } else { 0.0 }),
            (T(a), C(b)) => T(a.ge(*b)?.to_dtype(a.dtype())?),
            (C(a), T(b)) => T(b.le(*a)?.to_dtype(b.dtype())?),
            (T(a), T(b)) => T(a.broadcast_ge(b)?.to_dtype(a.dtype())?),
        })
    }
}

impl Sc {
    fn map(&self, f: fn(f64) -> f64, g: fn(&Tensor) -> Result<Tensor>) -> Result<Sc> {
        Ok(match self {
            C(a) => C(f(*a)),
            T(t) => T(g(t)?),
        })
    }

    /// A `[B, 1]` (or broadcast) tensor of this value.
    fn tensor(&self, like: &Tensor) -> Result<Tensor> {
        match self {
            C(a) => Tensor::full(*a, (like.dim(0)?, 1), like.device())?.to_dtype(like.dtype()),
            T(t) => Ok(t.clone()),
        }
    }

    fn unsqueeze(&self, dim: usize) -> Result<Sc> {
        Ok(match self {
            C(a) => C(*a),
            T(t) => T(t.unsqueeze(dim)?),
        })
    }

    /// The same values outside the autograd graph.
    fn detach(&self) -> Sc {
        match self {
            C(a) => C(*a),
            T(t) => T(t.detach()),
        }
    }
}

type PoseT = Pose<Sc>;

/// Sphere centres `[B, S]` and radii `[1, S]` of a robot body.
type SphereSet = (V3<Sc>, Tensor);

impl V3<Sc> {
    fn unsqueeze(&self, dim: usize) -> Result<V3<Sc>> {
        Ok(V3([
            self.0[0].unsqueeze(dim)?,
            self.0[1].unsqueeze(dim)?,
            self.0[2].unsqueeze(dim)?,
        ]))
    }
}

impl Quat<Sc> {
    fn unsqueeze(&self, dim: usize) -> Result<Quat<Sc>> {
        let [w, x, y, z] = &self.0;
        Ok(Quat([
            w.unsqueeze(dim)?,
            x.unsqueeze(dim)?,
            y.unsqueeze(dim)?,
            z.unsqueeze(dim)?,
        ]))
    }
}

impl PoseT {
    fn unsqueeze(&self, dim: usize) -> Result<PoseT> {
        Ok(PoseT {
            p: self.p.unsqueeze(dim)?,
            q: self.q.unsqueeze(dim)?,
        })
    }
}

/// One column `[B, 1]` per value of each scene in the batch.
fn column(values: impl Iterator<Item = f64>, dtype: DType, device: &Device) -> Result<Tensor> {
    let v: Vec<f64> = values.collect();
    let n = v.len();
    Tensor::from_vec(v, (n, 1), device)?.to_dtype(dtype)
}

#[derive(Debug, Clone)]
struct BoxT {
    pose: PoseT,
    half: V3<Sc>,
}

impl BoxT {
    /// Position, rotation and half size as ten scalars (see [`BoxT::from_parts`]).
    fn parts(&self) -> [&Sc; 10] {
        let (p, q, h) = (&self.pose.p.0, &self.pose.q.0, &self.half.0);
        [
            &p[0], &p[1], &p[2], &q[0], &q[1], &q[2], &q[3], &h[0], &h[1], &h[2],
        ]
    }

    fn from_parts(v: [Sc; 10]) -> BoxT {
        let [p0, p1, p2, q0, q1, q2, q3, h0, h1, h2] = v;
        BoxT {
            pose: PoseT {
                p: V3([p0, p1, p2]),
                q: Quat([q0, q1, q2, q3]),
            },
            half: V3([h0, h1, h2]),
        }
    }

    fn unsqueeze(&self, dim: usize) -> Result<BoxT> {
        Ok(BoxT {
            pose: self.pose.unsqueeze(dim)?,
            half: self.half.unsqueeze(dim)?,
        })
    }

    fn detach(&self) -> BoxT {
        BoxT::from_parts(self.parts().map(Sc::detach))
    }
}

/// What the sphere side of a collision row is measured against: spheres `[B, P]` with radii
/// `[1, P]`, or boxes `[B, 1]` each with a distance offset (0, or 2·FAR for a padded slot).
enum Primitives {
    Spheres(V3<Sc>, Tensor),
    Boxes(Vec<(BoxT, Sc)>),
}

/// The scenes of a batch as tensors (obstacle lists padded to the batch's largest count).
#[derive(Debug, Clone)]
pub struct SceneBatch {
    scenes: Vec<BoundScene<'static>>,
    dtype: DType,
    device: Device,
    /// (object, size, start pose)
    objects: Vec<(EntityId, V3<Sc>, PoseT)>,
    /// (region or area, centre, half size)
    rects: Vec<(EntityId, [Sc; 2], [Sc; 2])>,
    /// (obstacle set, boxes, padding offset per slot: 0 or 2·FAR)
    obstacles: Vec<(EntityId, Vec<(BoxT, Tensor)>)>,
    table: BoxT,
    /// Root pose of each fixed-base robot (by problem robot index; None for mobile ones).
    bases: Vec<Option<PoseT>>,
}

impl SceneBatch {
    /// Tensors of `scenes` for the entities `problem` declares; fails naming the scene that
    /// lacks an entity or a fixed robot's base.
    pub fn new(
        scenes: &[&Scene],
        problem: &Problem,
        dtype: DType,
        device: &Device,
    ) -> Result<SceneBatch> {
        let col =
            |f: &dyn Fn(&Scene) -> f64| T_(column(scenes.iter().map(|s| f(s)), dtype, device));
        let missing = |s: &Scene, what: &str| {
            candle_core::Error::Msg(format!("scene {}: no {what}", s.number))
        };
        let mut objects = Vec::new();
        let mut rects = Vec::new();
        let mut obstacles = Vec::new();
        for (id, e) in problem.entities.iter().enumerate() {
            match e.kind {
                EntityKind::Object => {
                    for s in scenes {
                        s.object(&e.name)
                            .ok_or_else(|| missing(s, &format!("object '{}'", e.name)))?;
                    }
                    let get = |s: &Scene| s.object(&e.name).expect("checked").clone();
                    let size = v3r([0, 1, 2].map(|i| col(&|s| get(s).size[i])))?;
                    let p = v3r([0, 1, 2].map(|i| col(&|s| get(s).start.translation.vector[i])))?;
                    let q = [0, 1, 2, 3].map(|i| {
                        col(&|s| {
                            let r = get(s).start.rotation;
                            [r.w, r.i, r.j, r.k][i]
                        })
                    });
                    let q = Quat(try4(q)?);
                    objects.push((id, size, PoseT { p, q }));
                }
                EntityKind::Region | EntityKind::BaseArea => {
                    let get = |s: &Scene| match e.kind {
                        EntityKind::Region => s.region(&e.name).cloned(),
                        _ => s.base_area(&e.name).cloned(),
                    };
                    for s in scenes {
                        get(s)
                            .ok_or_else(|| missing(s, &format!("region or area '{}'", e.name)))?;
                    }
                    let c = [0, 1].map(|i| col(&|s| get(s).expect("checked").center[i]));
                    let h = [0, 1].map(|i| col(&|s| get(s).expect("checked").size[i] / 2.0));
                    rects.push((id, try2(c)?, try2(h)?));
                }
                EntityKind::Obstacles => {
                    let m = scenes
                        .iter()
                        .map(|s| s.obstacles(&e.name).len())
                        .max()
                        .unwrap_or(0);
                    let mut slots = Vec::new();
                    for k in 0..m {
                        let get = |s: &Scene| s.obstacles(&e.name).get(k).cloned();
                        let val = |f: &dyn Fn(&crate::geometry::scene::Obstacle) -> f64| {
                            col(&|s| get(s).map_or(0.0, |o| f(&o)))
                        };
                        let pose = PoseT::planar(
                            val(&|o| o.center[0])?,
                            val(&|o| o.center[1])?,
                            &val(&|o| o.yaw)?,
                            val(&|o| o.center[2])?,
                        )?;
                        let half = V3([
                            val(&|o| o.size[0] / 2.0)?,
                            val(&|o| o.size[1] / 2.0)?,
                            val(&|o| o.size[2] / 2.0)?,
                        ]);
                        let pad = column(
                            scenes
                                .iter()
                                .map(|s| if get(s).is_some() { 0.0 } else { 2.0 * FAR }),
                            dtype,
                            device,
                        )?;
                        slots.push((BoxT { pose, half }, pad));
                    }
                    obstacles.push((id, slots));
                }
                EntityKind::Table => {}
            }
        }
        let table = BoxT {
            pose: PoseT {
                p: V3([C(0.0), C(0.0), col(&|s| -s.table.thickness / 2.0)?]),
                q: Quat([C(1.0), C(0.0), C(0.0), C(0.0)]),
            },
            half: V3([
                col(&|s| s.table.size[0] / 2.0)?,
                col(&|s| s.table.size[1] / 2.0)?,
                col(&|s| s.table.thickness / 2.0)?,
            ]),
        };
        let mut bases = Vec::new();
        for r in &problem.robots {
            if r.mobile {
                bases.push(None);
                continue;
            }
            for s in scenes {
                s.robot_base(&r.name)
                    .ok_or_else(|| missing(s, &format!("base for robot '{}'", r.name)))?;
            }
            let b = |i: usize| {
                col(&|s| {
                    let b = s.robot_base(&r.name).expect("checked");
                    [b.pose[0], b.pose[1], b.pose[2], b.z][i]
                })
            };
            bases.push(Some(PoseT::planar(b(0)?, b(1)?, &b(2)?, b(3)?)?));
        }
        Ok(SceneBatch {
            scenes: scenes
                .iter()
                .map(|s| BoundScene::new(problem, s).into_owned())
                .collect(),
            dtype,
            device: device.clone(),
            objects,
            rects,
            obstacles,
            table,
            bases,
        })
    }

    pub fn len(&self) -> usize {
        self.scenes.len()
    }

    pub fn is_empty(&self) -> bool {
        self.scenes.is_empty()
    }

    fn object(&self, e: EntityId) -> &(EntityId, V3<Sc>, PoseT) {
        self.objects
            .iter()
            .find(|o| o.0 == e)
            .expect("objects of the problem are in the batch")
    }

    fn rect(&self, e: EntityId) -> &(EntityId, [Sc; 2], [Sc; 2]) {
        self.rects
            .iter()
            .find(|o| o.0 == e)
            .expect("regions of the problem are in the batch")
    }
}

/// Wraps a tensor result as a scalar result.
#[allow(non_snake_case)]
fn T_(t: Result<Tensor>) -> Result<Sc> {
    t.map(T)
}

fn try2(a: [Result<Sc>; 2]) -> Result<[Sc; 2]> {
    let [a, b] = a;
    Ok([a?, b?])
}

fn try4(a: [Result<Sc>; 4]) -> Result<[Sc; 4]> {
    let [a, b, c, d] = a;
    Ok([a?, b?, c?, d?])
}

fn v3r(a: [Result<Sc>; 3]) -> Result<V3<Sc>> {
    let [a, b, c] = a;
    Ok(V3([a?, b?, c?]))
}

/// Materializes a broadcastable scalar at `shape`.
fn full(s: &Sc, shape: &[usize], like: &Tensor) -> Result<Tensor> {
    match s {
        C(a) => Tensor::full(*a, shape, like.device())?.to_dtype(like.dtype()),
        T(t) => t.broadcast_as(shape)?.contiguous(),
    }
}

/// Signed distance from points `c` to a box (broadcasting).
fn point_box(c: &V3<Sc>, b: &BoxT) -> Result<Sc> {
    let l = b.pose.q.conj()?.rotate(&c.sub(&b.pose.p)?)?;
    box_distance(&l, &b.half)
}

/// Metres added to the bounding-ball tests of the batched collision search: its centres come
/// from f32 tensors, so a ball test must not cull a pair that rounding alone puts outside.
const BALL_SLACK: f64 = 1e-5;

/// A sphere group's bounding ball: its centre in every sample of a batch, and its radius.
type GroupBall = (Vec<[f64; 3]>, f64);

/// (robot, joints offset, base offset) of a cached forward kinematics.
type FkKey = (usize, usize, Option<usize>);

struct Ctx<'a> {
    x: &'a Tensor,
    sb: &'a SceneBatch,
    /// Link poses per (robot, joints offset, base offset) already computed.
    fk: Vec<(FkKey, Vec<PoseT>)>,
    /// Whether inequality rows are read through relu, so that a collision row needs to be
    /// exact only where it is positive: arm-against-arm search skips pairs at least the
    /// margin apart.
    clipped: bool,
}

impl Ctx<'_> {
    fn col(&self, global: usize) -> Result<Sc> {
        Ok(T(self.x.narrow(1, global, 1)?))
    }

    fn se3(&self, s: &Slot) -> Result<PoseT> {
        let c: Vec<Sc> = (0..7)
            .map(|i| self.col(s.global + i))
            .collect::<Result<_>>()?;
        let q = Quat([c[3].clone(), c[4].clone(), c[5].clone(), c[6].clone()]);
        let n2 = q.0.iter().try_fold(C(0.0), |acc, v| acc.add(&v.mul(v)?))?;
        let inv = match n2.sqrt()? {
            T(t) => T(t.recip()?),
            C(a) => C(1.0 / a),
        };
        Ok(PoseT {
            p: V3([c[0].clone(), c[1].clone(), c[2].clone()]),
            q: Quat(try4(q.0.map(|v| v.mul(&inv)))?),
        })
    }

    fn se2(&self, s: &Slot) -> Result<PoseT> {
        PoseT::planar(
            self.col(s.global)?,
            self.col(s.global + 1)?,
            &self.col(s.global + 2)?,
            C(0.0),
        )
    }
}

/// Reads of the batched evaluation: columns of the batch and the scenes' tensors.
struct BatchReads<'a, 'b> {
    f: &'a Features,
    ctx: &'a mut Ctx<'b>,
}

impl Reads<Sc> for BatchReads<'_, '_> {
    fn se3(&mut self, s: &Slot) -> Result<PoseT> {
        self.ctx.se3(s)
    }
    fn pose(&mut self, p: &PosePlan) -> Result<PoseT> {
        self.f.pose_batch(p, self.ctx)
    }
    fn coord(&mut self, s: &Slot, i: usize) -> Result<Sc> {
        self.ctx.col(s.global + i)
    }
    fn size(&self, e: EntityId) -> V3<Sc> {
        self.ctx.sb.object(e).1.clone()
    }
    fn start(&self, e: EntityId) -> PoseT {
        self.ctx.sb.object(e).2.clone()
    }
    fn rect(&self, e: EntityId) -> ([Sc; 2], [Sc; 2]) {
        let (_, center, half) = self.ctx.sb.rect(e);
        (center.clone(), half.clone())
    }
}

impl Features {
    /// The violation rows of `constraints` (in order) for a batch: `x` is `[B, n_x]` (f32 or
    /// f64), `scenes` holds the B scenes. Returns `[B, rows]`: equality rows as they are,
    /// inequality rows through relu, so the analytic loss is the sum of their squares.
    pub fn violation_batch(
        &self,
        constraints: &[usize],
        x: &Tensor,
        scenes: &SceneBatch,
    ) -> Result<Tensor> {
        let rows = self.raw_batch(constraints, x, scenes, true)?;
        let mut out = Vec::with_capacity(rows.len());
        let mut senses = constraints
            .iter()
            .flat_map(|&c| self.constraints[c].rows.iter().map(|r| r.sense));
        for r in rows {
            let t = r.tensor(x)?;
            out.push(match senses.next() {
                Some(Sense::Ineq) => t.relu()?,
                _ => t,
            });
        }
        if out.is_empty() {
            return Tensor::zeros((x.dim(0)?, 0), x.dtype(), x.device());
        }
        Tensor::cat(&out, 1)
    }

    /// The raw rows (no relu) of `constraints` for a batch, `[B, rows]`, as
    /// [`Features::eval`] gives them one assignment at a time.
    pub fn eval_batch(
        &self,
        constraints: &[usize],
        x: &Tensor,
        scenes: &SceneBatch,
    ) -> Result<Tensor> {
        let rows = self.raw_batch(constraints, x, scenes, false)?;
        if rows.is_empty() {
            return Tensor::zeros((x.dim(0)?, 0), x.dtype(), x.device());
        }
        let t: Vec<Tensor> = rows.iter().map(|r| r.tensor(x)).collect::<Result<_>>()?;
        Tensor::cat(&t, 1)
    }

    fn raw_batch(
        &self,
        constraints: &[usize],
        x: &Tensor,
        sb: &SceneBatch,
        clipped: bool,
    ) -> Result<Vec<Sc>> {
        let (b, n) = x.dims2()?;
        if n != self.problem.dim() || b != sb.len() {
            return Err(candle_core::Error::Msg(format!(
                "x is [{b}, {n}], expected [{}, {}] (the scene batch has {} scenes)",
                sb.len(),
                self.problem.dim(),
                sb.len()
            )));
        }
        if x.dtype() != sb.dtype || !x.device().same_device(&sb.device) {
            return Err(candle_core::Error::Msg(
                "x and the scene batch differ in dtype or device".into(),
            ));
        }
        let mut ctx = Ctx {
            x,
            sb,
            fk: Vec::new(),
            clipped,
        };
        let mut rows = Vec::new();
        for &c in constraints {
            rows.extend(self.batch_rows(c, &mut ctx)?);
        }
        Ok(rows)
    }

    fn link_poses(
        &self,
        robot: usize,
        q: &Slot,
        base: Option<&Slot>,
        ctx: &mut Ctx,
    ) -> Result<Vec<PoseT>> {
        let key = (robot, q.global, base.map(|s| s.global));
        if let Some((_, p)) = ctx.fk.iter().find(|(k, _)| *k == key) {
            return Ok(p.clone());
        }
        let root = match base {
            Some(s) => ctx.se2(s)?,
            None => ctx.sb.bases[robot].clone().ok_or_else(|| {
                candle_core::Error::Msg(format!(
                    "robot {} has no base in the batch",
                    self.robots[robot].name
                ))
            })?,
        };
        let k = &self.robots[robot].robot;
        let mut poses: Vec<PoseT> = Vec::with_capacity(k.links.len());
        for link in &k.links {
            let parent = link.parent.map_or(&root, |p| &poses[p]);
            let t = link.origin.translation.vector;
            let origin = PoseT {
                p: V3::c([t.x, t.y, t.z]),
                q: Quat::c(link.origin.rotation),
            };
            let mut pose = parent.compose(&origin)?;
            if let Some(i) = link.q_index {
                let v = ctx.col(q.global + i)?;
                match link.motion {
                    crate::geometry::robot::JointMotion::Fixed => {}
                    crate::geometry::robot::JointMotion::Revolute { axis } => {
                        let half = v.scale(0.5)?;
                        let (c, s) = (half.cos()?, half.sin()?);
                        let jq = Quat([c, s.scale(axis.x)?, s.scale(axis.y)?, s.scale(axis.z)?]);
                        pose.q = pose.q.mul(&jq)?;
                    }
                    crate::geometry::robot::JointMotion::Prismatic { axis } => {
                        let d = V3([v.scale(axis.x)?, v.scale(axis.y)?, v.scale(axis.z)?]);
                        pose.p = pose.p.add(&pose.q.rotate(&d)?)?;
                    }
                }
            }
            poses.push(pose);
        }
        ctx.fk.push((key, poses.clone()));
        Ok(poses)
    }

    fn pose_batch(&self, p: &PosePlan, ctx: &mut Ctx) -> Result<PoseT> {
        match p {
            PosePlan::Se3(s) => ctx.se3(s),
            PosePlan::Se2(s) => ctx.se2(s),
            PosePlan::Start(e) => Ok(ctx.sb.object(*e).2.clone()),
            PosePlan::Frame {
                robot,
                link,
                q,
                base,
            } => Ok(self.link_poses(*robot, q, base.as_ref(), ctx)?[*link].clone()),
            PosePlan::Compose(a, b) => self.pose_batch(a, ctx)?.compose(&self.pose_batch(b, ctx)?),
            PosePlan::Inverse(a) => self.pose_batch(a, ctx)?.inverse(),
            PosePlan::Const(iso) => {
                let t = iso.translation.vector;
                Ok(PoseT {
                    p: V3::c([t.x, t.y, t.z]),
                    q: Quat::c(iso.rotation),
                })
            }
        }
    }

    fn batch_rows(&self, c: usize, ctx: &mut Ctx) -> Result<Vec<Sc>> {
        let c = &self.constraints[c];
        let x = ctx.x;
        Ok(match &c.plan {
            Plan::Collision {
                bodies,
                pairs,
                margin,
            } => self.collision_batch(bodies, pairs, *margin, ctx)?,
            Plan::Algebraic { tape, .. } => {
                let values: Vec<Tensor> = tape
                    .scene
                    .iter()
                    .map(|r| {
                        column(
                            ctx.sb.scenes.iter().map(|s| r.value(s)),
                            ctx.sb.dtype,
                            &ctx.sb.device,
                        )
                    })
                    .collect::<Result<_>>()?;
                // each pose term's twelve world coordinates (origin, then axes x, y, z)
                // each pose term's twelve world coordinates (origin, then axes x, y, z), the
                // blocks the tape reads
                let mut coordinates = Vec::with_capacity(12 * tape.poses.len());
                for (leaf, p) in tape.poses.iter().enumerate() {
                    let pose = self.pose_batch(p, ctx)?;
                    for block in 0..4 {
                        let v = match block {
                            _ if !tape.reads(leaf, block) => None,
                            0 => Some(pose.p.clone()),
                            m => Some(pose.q.axis(m - 1)?),
                        };
                        for row in 0..3 {
                            let c = v.as_ref().map(|v| v.0[row].tensor(x)).transpose()?;
                            coordinates.push(c);
                        }
                    }
                }
                let t = tape.eval_batch(x, &values, &coordinates)?;
                (0..tape.rows())
                    .map(|i| t.narrow(1, i, 1).map(T))
                    .collect::<Result<_>>()?
            }
            plan => {
                let mut rows = Vec::new();
                let mut out = Rows {
                    values: &mut rows,
                    labels: None,
                };
                plan.define(&mut BatchReads { f: self, ctx }, &mut out)?;
                rows
            }
        })
    }

    /// Sphere centres `[B, S]` of every sphere of a robot body, and radii `[1, S]`.
    fn robot_spheres_batch(
        &self,
        robot: usize,
        q: &Slot,
        base: Option<&Slot>,
        ctx: &mut Ctx,
    ) -> Result<SphereSet> {
        let poses = self.link_poses(robot, q, base, ctx)?;
        let model = &self.spheres[robot];
        let b = ctx.x.dim(0)?;
        let (mut comps, mut radii): ([Vec<Tensor>; 3], Vec<f64>) = (Default::default(), Vec::new());
        for (link, range) in model.groups() {
            let local: Vec<(usize, [f64; 3], f64)> =
                model.iter().skip(range.start).take(range.len()).collect();
            let s = local.len();
            let l = |i: usize| {
                let v: Vec<f64> = local.iter().map(|t| t.1[i]).collect();
                Tensor::from_vec(v, (1, s), ctx.x.device())?
                    .to_dtype(ctx.x.dtype())
                    .map(T)
            };
            let l = V3([l(0)?, l(1)?, l(2)?]);
            let pose = &poses[*link];
            let w = pose.p.add(&pose.q.rotate(&l)?)?;
            for (comp, wi) in comps.iter_mut().zip(&w.0) {
                comp.push(full(wi, &[b, s], ctx.x)?);
            }
            radii.extend(local.iter().map(|t| t.2));
        }
        let cat = |v: &[Tensor]| Tensor::cat(v, 1).map(T);
        let n = radii.len();
        let r = Tensor::from_vec(radii, (1, n), ctx.x.device())?.to_dtype(ctx.x.dtype())?;
        Ok((V3([cat(&comps[0])?, cat(&comps[1])?, cat(&comps[2])?]), r))
    }

    /// Per group of a robot's spheres, the centre of its bounding ball in every sample
    /// (detached: it only decides what to measure) and its radius.
    fn group_balls(
        &self,
        robot: usize,
        q: &Slot,
        base: Option<&Slot>,
        ctx: &mut Ctx,
    ) -> Result<Vec<GroupBall>> {
        let poses = self.link_poses(robot, q, base, ctx)?;
        let b = ctx.x.dim(0)?;
        let model = &self.spheres[robot];
        let values = |s: &Sc| -> Result<Vec<f64>> {
            match s {
                C(v) => Ok(vec![*v; b]),
                T(t) => {
                    let v = t.flatten_all()?.to_dtype(DType::F64)?.to_vec1::<f64>()?;
                    Ok(if v.len() == b { v } else { vec![v[0]; b] })
                }
            }
        };
        model
            .groups()
            .iter()
            .zip(model.bounds())
            .map(|((link, _), (centre, radius))| {
                let pose = &poses[*link];
                let w = pose.p.add(&pose.q.rotate(&V3::c(*centre))?)?;
                let (x, y, z) = (values(&w.0[0])?, values(&w.0[1])?, values(&w.0[2])?);
                let c = (0..b).map(|i| [x[i], y[i], z[i]]).collect();
                Ok((c, *radius))
            })
            .collect()
    }

    /// The collision rows of one run of pairs between the spheres of robot `ra` (per row, one
    /// group, or all when `None`) and all spheres of robot `rb`: `margin −` the closest pair's
    /// distance, `[B, 1]` each. The closest pair of every sample is found on detached f64
    /// values with the same early outs as the f64 rows (only the chosen pair enters the
    /// graph, so two 419-sphere arms cost B pairs per row, not B·S·P); with `clipped`, pairs
    /// at least `margin` apart are not searched (their rows would be relu'd to 0).
    #[allow(clippy::too_many_arguments)]
    fn robot_pair_rows(
        &self,
        (ra, rb): (usize, usize),
        groups: &[Option<usize>],
        margin: f64,
        clipped: bool,
        (a, b): (&SphereSet, &SphereSet),
        (balls_a, balls_b): (&[GroupBall], &[GroupBall]),
        like: &Tensor,
    ) -> Result<Vec<Sc>> {
        let points = |v: &V3<Sc>| -> Result<Vec<Vec<[f64; 3]>>> {
            let c: Vec<Vec<Vec<f64>>> =
                v.0.iter()
                    .map(|s| match s {
                        T(t) => t.to_dtype(DType::F64)?.to_vec2::<f64>(),
                        C(_) => Err(candle_core::Error::Msg("constant sphere centres".into())),
                    })
                    .collect::<Result<_>>()?;
            Ok((0..c[0].len())
                .map(|s| {
                    (0..c[0][s].len())
                        .map(|i| [c[0][s][i], c[1][s][i], c[2][s][i]])
                        .collect()
                })
                .collect())
        };
        let (pa, pb) = (points(&a.0)?, points(&b.0)?);
        let (ma, mb) = (&self.spheres[ra], &self.spheres[rb]);
        let radii =
            |m: &super::collision::SphereModel| -> Vec<f64> { m.iter().map(|t| t.2).collect() };
        let (ra_, rb_) = (radii(ma), radii(mb));
        let cutoff = if clipped { margin } else { FAR };
        let d2 =
            |p: &[f64; 3], q: &[f64; 3]| -> f64 { (0..3).map(|i| (p[i] - q[i]).powi(2)).sum() };
        let (bsz, rows) = (pa.len(), groups.len());
        // per sample and row: the chosen pair (sphere of a, sphere of b), if any is near
        let (mut ia, mut ib, mut found) = (
            vec![0u32; bsz * rows],
            vec![0u32; bsz * rows],
            vec![0u8; bsz * rows],
        );
        let mut rsum = vec![0.0; bsz * rows];
        for (r, g) in groups.iter().enumerate() {
            let own: Vec<usize> = match g {
                Some(g) => vec![*g],
                None => (0..ma.groups().len()).collect(),
            };
            for s in 0..bsz {
                let mut best = (cutoff, None);
                for &g in &own {
                    let (bc, br) = (&balls_a[g].0[s], balls_a[g].1);
                    for (h, (_, others)) in mb.groups().iter().enumerate() {
                        // no pair of the two groups can come closer than their balls
                        let (hc, hr) = (&balls_b[h].0[s], balls_b[h].1);
                        let near = best.0 + br + hr + BALL_SLACK;
                        if near <= 0.0 || d2(bc, hc) >= near * near {
                            continue;
                        }
                        for i in ma.groups()[g].1.clone() {
                            let c = &pa[s][i];
                            let near = best.0 + ra_[i] + hr + BALL_SLACK;
                            if near <= 0.0 || d2(c, hc) >= near * near {
                                continue;
                            }
                            for j in others.clone() {
                                let near = best.0 + ra_[i] + rb_[j];
                                let e = d2(c, &pb[s][j]);
                                if near <= 0.0 || e >= near * near {
                                    continue;
                                }
                                let d = e.sqrt() - ra_[i] - rb_[j];
                                if d < best.0 {
                                    best = (d, Some((i, j)));
                                }
                            }
                        }
                    }
                }
                if let Some((i, j)) = best.1 {
                    let k = s * rows + r;
                    (ia[k], ib[k], found[k], rsum[k]) = (i as u32, j as u32, 1, ra_[i] + rb_[j]);
                }
            }
        }
        let device = like.device();
        let ia = Tensor::from_vec(ia, (bsz, rows), device)?;
        let ib = Tensor::from_vec(ib, (bsz, rows), device)?;
        let pick = |v: &V3<Sc>, idx: &Tensor| -> Result<V3<Sc>> {
            let g = |s: &Sc| match s {
                T(t) => t.gather(idx, 1).map(T),
                C(v) => Ok(C(*v)),
            };
            Ok(V3([g(&v.0[0])?, g(&v.0[1])?, g(&v.0[2])?]))
        };
        let delta = pick(&a.0, &ia)?.sub(&pick(&b.0, &ib)?)?;
        let rsum = Tensor::from_vec(rsum, (bsz, rows), device)?.to_dtype(like.dtype())?;
        let dist = sphere_distance(&delta, &T(rsum))?;
        let dist = full(&dist, &[bsz, rows], like)?;
        let found = Tensor::from_vec(found, (bsz, rows), device)?;
        let far = Tensor::full(FAR, (bsz, rows), device)?.to_dtype(like.dtype())?;
        let closest = found.where_cond(&dist, &far)?;
        (0..rows)
            .map(|r| C(margin).sub(&T(closest.narrow(1, r, 1)?)))
            .collect()
    }

    fn object_batch(
        &self,
        object: EntityId,
        pose: &PosePlan,
        ctx: &mut Ctx,
    ) -> Result<(BoxT, V3<Sc>, Sc)> {
        let pose = self.pose_batch(pose, ctx)?;
        let size = &ctx.sb.object(object).1;
        let half = V3([
            size.0[0].scale(0.5)?,
            size.0[1].scale(0.5)?,
            size.0[2].scale(0.5)?,
        ]);
        let signs = |bit: usize| {
            let v: Vec<f64> = (0..8)
                .map(|c| if c & bit == 0 { -0.5 } else { 0.5 })
                .collect();
            Tensor::from_vec(v, (1, 8), ctx.x.device())?
                .to_dtype(ctx.x.dtype())
                .map(T)
        };
        let local = V3([
            half.0[0].mul(&signs(1)?)?,
            half.0[1].mul(&signs(2)?)?,
            half.0[2].mul(&signs(4)?)?,
        ]);
        let centres = pose.p.add(&pose.q.rotate(&local)?)?;
        let radius = half.dot(&half)?.sqrt()?.scale(0.5)?;
        Ok((BoxT { pose, half }, centres, radius))
    }

    fn collision_batch(
        &self,
        bodies: &[BodyPlan],
        pairs: &[PairPlan],
        margin: f64,
        ctx: &mut Ctx,
    ) -> Result<Vec<Sc>> {
        let x = ctx.x;
        let b = x.dim(0)?;
        let mut rows = Vec::with_capacity(pairs.len());
        // sphere centres [B, S] and radii per robot body, computed once per constraint
        let mut robot_spheres: Vec<Option<SphereSet>> = vec![None; bodies.len()];
        let mut k = 0;
        while k < pairs.len() {
            // a run of rows that share both bodies: their closest pairs are found together
            let (si, oi) = (pairs[k].spheres, pairs[k].other);
            let run = pairs[k..]
                .iter()
                .take_while(|p| p.spheres == si && p.other == oi)
                .count();
            if let (
                BodyPlan::Robot {
                    robot: ra,
                    q: qa,
                    base: ba,
                },
                BodyPlan::Robot {
                    robot: rb,
                    q: qb,
                    base: bb,
                },
            ) = (&bodies[si], &bodies[oi])
            {
                for side in [si, oi] {
                    if robot_spheres[side].is_none() {
                        let (robot, q, base) = if side == si {
                            (ra, qa, ba)
                        } else {
                            (rb, qb, bb)
                        };
                        robot_spheres[side] =
                            Some(self.robot_spheres_batch(*robot, q, base.as_ref(), ctx)?);
                    }
                }
                let balls_a = self.group_balls(*ra, qa, ba.as_ref(), ctx)?;
                let balls_b = self.group_balls(*rb, qb, bb.as_ref(), ctx)?;
                let groups: Vec<Option<usize>> =
                    pairs[k..k + run].iter().map(|p| p.group).collect();
                rows.extend(self.robot_pair_rows(
                    (*ra, *rb),
                    &groups,
                    margin,
                    ctx.clipped,
                    (
                        robot_spheres[si].as_ref().expect("computed above"),
                        robot_spheres[oi].as_ref().expect("computed above"),
                    ),
                    (&balls_a, &balls_b),
                    x,
                )?);
                k += run;
                continue;
            }
            // sphere side: centres [B, S] and radii [B, S]
            let (centres, radius) = match &bodies[si] {
                BodyPlan::Robot { robot, q, base } => {
                    if robot_spheres[si].is_none() {
                        robot_spheres[si] =
                            Some(self.robot_spheres_batch(*robot, q, base.as_ref(), ctx)?);
                    }
                    let (c, r) = robot_spheres[si].clone().expect("just computed");
                    (c, T(r))
                }
                BodyPlan::Object { entity, pose } => {
                    let (_, c, r) = self.object_batch(*entity, pose, ctx)?;
                    (c, r)
                }
                _ => {
                    return Err(candle_core::Error::Msg(
                        "collision row without a sphere side".into(),
                    ))
                }
            };
            let s = match &centres.0[0] {
                T(t) => t.dim(1)?,
                C(_) => 1,
            };
            let sized = |v: &Sc| full(v, &[b, s], x).map(T);
            let centres = V3([
                sized(&centres.0[0])?,
                sized(&centres.0[1])?,
                sized(&centres.0[2])?,
            ]);
            let radius = sized(&radius)?;
            let others = match &bodies[oi] {
                BodyPlan::Robot { robot, q, base } => {
                    // an object's eight spheres against every sphere of the robot
                    if robot_spheres[oi].is_none() {
                        robot_spheres[oi] =
                            Some(self.robot_spheres_batch(*robot, q, base.as_ref(), ctx)?);
                    }
                    let (c2, r2) = robot_spheres[oi].clone().expect("just computed");
                    Primitives::Spheres(c2, r2)
                }
                BodyPlan::Object { entity, pose } => {
                    let (bx, _, _) = self.object_batch(*entity, pose, ctx)?;
                    Primitives::Boxes(vec![(bx, C(0.0))])
                }
                BodyPlan::Obstacles(entity) => {
                    let slots = ctx
                        .sb
                        .obstacles
                        .iter()
                        .find(|o| o.0 == *entity)
                        .map_or(&[][..], |o| &o.1[..]);
                    Primitives::Boxes(
                        slots
                            .iter()
                            .map(|(bx, pad)| (bx.clone(), T(pad.clone())))
                            .collect(),
                    )
                }
                BodyPlan::Table => Primitives::Boxes(vec![(ctx.sb.table.clone(), C(0.0))]),
            };
            let groups: Vec<Option<std::ops::Range<usize>>> = pairs[k..k + run]
                .iter()
                .map(|p| match (&bodies[si], p.group) {
                    (BodyPlan::Robot { robot, .. }, Some(g)) => {
                        Some(self.spheres[*robot].groups()[g].1.clone())
                    }
                    _ => None,
                })
                .collect();
            for closest in closest_pairs(&centres, &radius, &others, &groups, x)? {
                rows.push(C(margin).sub(&closest)?);
            }
            k += run;
        }
        Ok(rows)
    }
}

/// Per row (a range of the sphere side, all of it when `None`), the distance `[B, 1]` from
/// those spheres (centres and radii `[B, S]`) to the closest primitive, at most [`FAR`].
///
/// The closest pair of every sample is chosen on detached values (`[B, S, P]`, no graph),
/// then only that pair is measured again in the graph: the gradient is that of the first
/// closest pair, as in f64 (a plain min would pass it to every tied pair, and sphere grids
/// make exact ties), and the backward pass costs B pairs per row, not B·S·P.
fn closest_pairs(
    centres: &V3<Sc>,
    radius: &Sc,
    others: &Primitives,
    groups: &[Option<std::ops::Range<usize>>],
    like: &Tensor,
) -> Result<Vec<Sc>> {
    let b = like.dim(0)?;
    let s = match &radius {
        T(t) => t.dim(1)?,
        C(_) => 1,
    };
    let p = match others {
        Primitives::Spheres(_, r) => r.dim(1)?,
        Primitives::Boxes(v) => v.len(),
    };
    if p == 0 {
        return Ok(vec![C(FAR); groups.len()]);
    }
    // detached distances [B, S, P]
    let cd = V3(centres.0.clone().map(|c| c.detach())).unsqueeze(2)?;
    let rd = radius.detach().unsqueeze(2)?;
    let all = match others {
        Primitives::Spheres(c2, r2) => {
            let c2 = V3(c2.0.clone().map(|c| c.detach())).unsqueeze(1)?;
            let delta = cd.sub(&c2)?;
            let d = sphere_distance(&delta, &T(r2.detach().unsqueeze(1)?))?.sub(&rd)?;
            full(&d, &[b, s, p], like)?
        }
        Primitives::Boxes(boxes) => {
            let parts: Vec<Tensor> = boxes
                .iter()
                .map(|(bx, pad)| {
                    let d = point_box(&cd, &bx.detach().unsqueeze(2)?)?
                        .add(&pad.detach().unsqueeze(2)?)?
                        .sub(&rd)?;
                    full(&d, &[b, s, 1], like)
                })
                .collect::<Result<_>>()?;
            Tensor::cat(&parts, 2)?
        }
    };
    // the first closest (sphere, primitive) per sample and row
    let rows = groups.len();
    let (mut ia, mut jb) = (vec![0u32; b * rows], vec![0u32; b * rows]);
    for (r, g) in groups.iter().enumerate() {
        let range = g.clone().unwrap_or(0..s);
        let flat = all.narrow(1, range.start, range.len())?.flatten_from(1)?;
        let first = flat.argmin(1)?.to_vec1::<u32>()?;
        for (sample, f) in first.into_iter().enumerate() {
            let f = f as usize;
            ia[sample * rows + r] = (range.start + f / p) as u32;
            jb[sample * rows + r] = (f % p) as u32;
        }
    }
    let device = like.device();
    let ia = Tensor::from_vec(ia, (b, rows), device)?;
    let jb = Tensor::from_vec(jb, (b, rows), device)?;
    // gathers [B, n] → [B, rows] by an index
    let pick = |v: &Sc, n: usize, idx: &Tensor| -> Result<Sc> {
        match v {
            C(a) => Ok(C(*a)),
            T(_) => full(v, &[b, n], like)?.gather(idx, 1).map(T),
        }
    };
    let c = V3([
        pick(&centres.0[0], s, &ia)?,
        pick(&centres.0[1], s, &ia)?,
        pick(&centres.0[2], s, &ia)?,
    ]);
    let r = pick(radius, s, &ia)?;
    let d = match others {
        Primitives::Spheres(c2, r2) => {
            let c2 = V3([
                pick(&c2.0[0], p, &jb)?,
                pick(&c2.0[1], p, &jb)?,
                pick(&c2.0[2], p, &jb)?,
            ]);
            let delta = c.sub(&c2)?;
            sphere_distance(&delta, &pick(&T(r2.clone()), p, &jb)?)?
        }
        Primitives::Boxes(boxes) => {
            // every part of every box side by side [B, P], then the chosen box's
            let stacked = |k: usize| -> Result<Sc> {
                let cols: Vec<Tensor> = boxes
                    .iter()
                    .map(|(bx, _)| full(bx.parts()[k], &[b, 1], like))
                    .collect::<Result<_>>()?;
                pick(&T(Tensor::cat(&cols, 1)?), p, &jb)
            };
            let parts: Vec<Sc> = (0..10).map(stacked).collect::<Result<_>>()?;
            let bx = BoxT::from_parts(parts.try_into().expect("ten parts"));
            let pads: Vec<Tensor> = boxes
                .iter()
                .map(|(_, pad)| full(pad, &[b, 1], like))
                .collect::<Result<_>>()?;
            let pad = pick(&T(Tensor::cat(&pads, 1)?), p, &jb)?;
            point_box(&c, &bx)?.add(&pad)?
        }
    };
    let d = full(&d.sub(&r)?, &[b, rows], like)?.minimum(FAR)?;
    (0..rows).map(|r| d.narrow(1, r, 1).map(T)).collect()
}

/// Which pose of an isolated robot frame [`Features::frame_in_base`] computes.
#[derive(Clone, Copy)]
enum FrameSide {
    /// The pose the other terms of the equality require.
    Required,
    /// The pose forward kinematics gives.
    Actual,
}

impl PosePlan {
    /// Whether the robot frame moved by the joints at `q` (global offset) appears in it.
    fn moves_frame(&self, q: usize) -> bool {
        match self {
            PosePlan::Frame { q: s, .. } => s.global == q,
            PosePlan::Compose(a, b) => a.moves_frame(q) || b.moves_frame(q),
            PosePlan::Inverse(a) => a.moves_frame(q),
            _ => false,
        }
    }

    /// Solves `self == other` for the frame moved by `q`: its pose as an expression of the
    /// other terms, and the frame itself. `None` when the frame does not appear exactly once.
    fn isolate(&self, other: PosePlan, q: usize) -> Option<(PosePlan, &PosePlan)> {
        let inv = |p: PosePlan| PosePlan::Inverse(Box::new(p));
        let compose = |a: PosePlan, b: PosePlan| PosePlan::Compose(Box::new(a), Box::new(b));
        match self {
            PosePlan::Frame { q: s, .. } if s.global == q => Some((other, self)),
            PosePlan::Compose(a, b) => match (a.moves_frame(q), b.moves_frame(q)) {
                // a · b = o  ⇒  a = o · b⁻¹, b = a⁻¹ · o
                (true, false) => a.isolate(compose(other, inv((**b).clone())), q),
                (false, true) => b.isolate(compose(inv((**a).clone()), other), q),
                _ => None,
            },
            PosePlan::Inverse(a) => a.isolate(inv(other), q),
            _ => None,
        }
    }
}

impl Features {
    /// For the pose equality `constraint`, the pose the robot frame moved by the joints at
    /// `x[q..]` must take for it to hold, computed from the constraint's other terms and
    /// expressed in the robot's root frame (its base): `[B, 12]`, the position and then the
    /// rotation matrix's three columns. A sampler of those joints given the other terms then
    /// has an inverse-kinematics target to read instead of a chain of transforms to infer.
    /// `None` when the constraint is not a pose equality with that frame on one side once.
    pub fn frame_target_batch(
        &self,
        constraint: usize,
        q: usize,
        x: &Tensor,
        sb: &SceneBatch,
    ) -> Result<Option<Tensor>> {
        self.frame_in_base(constraint, q, x, sb, FrameSide::Required)
    }

    /// For the same pose equality as [`frame_target_batch`](Self::frame_target_batch), the
    /// pose the frame *has* with the joints at `x[q..]`, in the robot's root frame: `[B, 12]`
    /// in the same layout, differentiable in `x`. Sampling joints whose pose equals a given
    /// target is then a loss on these 12 numbers (forward kinematics without the scene).
    pub fn frame_pose_batch(
        &self,
        constraint: usize,
        q: usize,
        x: &Tensor,
        sb: &SceneBatch,
    ) -> Result<Option<Tensor>> {
        self.frame_in_base(constraint, q, x, sb, FrameSide::Actual)
    }

    fn frame_in_base(
        &self,
        constraint: usize,
        q: usize,
        x: &Tensor,
        sb: &SceneBatch,
        side: FrameSide,
    ) -> Result<Option<Tensor>> {
        let Plan::Pose { lhs, rhs } = &self.constraints[constraint].plan else {
            return Ok(None);
        };
        let solved = match (lhs.moves_frame(q), rhs.moves_frame(q)) {
            (true, false) => lhs.isolate(rhs.clone(), q),
            (false, true) => rhs.isolate(lhs.clone(), q),
            _ => None,
        };
        let Some((target, frame)) = solved else {
            return Ok(None);
        };
        let PosePlan::Frame { robot, base, .. } = frame else {
            return Ok(None);
        };
        let mut ctx = Ctx {
            x,
            sb,
            fk: Vec::new(),
            clipped: false,
        };
        let world = match side {
            FrameSide::Required => self.pose_batch(&target, &mut ctx)?,
            FrameSide::Actual => self.pose_batch(frame, &mut ctx)?,
        };
        let root = match base {
            Some(s) => ctx.se2(s)?,
            None => ctx.sb.bases[*robot].clone().ok_or_else(|| {
                candle_core::Error::Msg(format!(
                    "robot {} has no base in the batch",
                    self.robots[*robot].name
                ))
            })?,
        };
        let local = root.inverse()?.compose(&world)?;
        let mut cols: Vec<Sc> = local.p.0.to_vec();
        for m in 0..3 {
            cols.extend(local.q.axis(m)?.0);
        }
        let t: Vec<Tensor> = cols.iter().map(|c| c.tensor(x)).collect::<Result<_>>()?;
        Ok(Some(Tensor::cat(&t, 1)?))
    }
}
