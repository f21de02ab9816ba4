//! Each built-in constraint kind defined once: its rows (sense, label and formula) over any
//! [`Real`] scalar, reading its variables and the scene through [`Reads`]. The f64 values run
//! the definition on `f64`; the exact Jacobian replays the definition recorded once at compile
//! time (record.rs), with derivatives seeded along the twists of the poses it reads and then
//! chained with the poses' kinematic twists; the training loss runs it on candle tensors
//! (batch.rs); the row labels come from the recording. Collision rows (collision.rs) and
//! algebraic rows (expr.rs) have their own single definitions.

use std::fmt;

use nalgebra::{Isometry3, Matrix3};

use crate::check::problem::{EntityId, Face, Sense};

use super::kin::{planar_isometry, FkCache, PoseJet};
use super::real::{Pose, Real, Res, V3};
use super::BoundScene;
use super::{Compiled, Features, Plan, PosePlan, Row, Slot, SupportPlan, Workspace};

/// The fingertip centre stays this far inside the grasped face's edges, metres.
pub const GRASP_FACE_MARGIN: f64 = 0.01;
/// Box b's centre stays this far inside the contact face of box a, metres.
pub const ASSEMBLY_FACE_MARGIN: f64 = 0.005;

/// Why an f64 or dual evaluation cannot fail (only candle operations do).
pub(crate) const INFALLIBLE: &str = "f64 and dual arithmetic never fails";

pub(crate) fn nan_iso() -> Isometry3<f64> {
    Isometry3::translation(f64::NAN, f64::NAN, f64::NAN)
}

/// What a constraint's definition reads: its variables (as poses or coordinates) and the
/// scene's quantities, as scalars of the evaluation at hand.
pub(crate) trait Reads<R: Real> {
    /// The pose of an SE3 variable (its stored quaternion normalized).
    fn se3(&mut self, s: &Slot) -> Res<Pose<R>, R>;
    /// The pose a pose expression evaluates to.
    fn pose(&mut self, p: &PosePlan) -> Res<Pose<R>, R>;
    /// Coordinate `i` of a variable.
    fn coord(&mut self, s: &Slot, i: usize) -> Res<R, R>;
    /// An object's size (NaN where the scene lacks the object).
    fn size(&self, e: EntityId) -> V3<R>;
    /// An object's start pose.
    fn start(&self, e: EntityId) -> Pose<R>;
    /// A region's or base area's centre and half size.
    fn rect(&self, e: EntityId) -> ([R; 2], [R; 2]);
}

/// Where a definition writes its rows: their values, and when asked their senses and labels.
pub(crate) struct Rows<'a, R> {
    pub values: &'a mut Vec<R>,
    pub labels: Option<&'a mut Vec<Row>>,
}

impl<R> Rows<'_, R> {
    fn push(&mut self, sense: Sense, label: fmt::Arguments, v: R) {
        if let Some(l) = self.labels.as_deref_mut() {
            l.push(Row {
                sense,
                label: label.to_string(),
            });
        }
        self.values.push(v);
    }

    fn eq(&mut self, label: fmt::Arguments, v: R) {
        self.push(Sense::Eq, label, v);
    }

    fn ineq(&mut self, label: fmt::Arguments, v: R) {
        self.push(Sense::Ineq, label, v);
    }
}

const AXES: [&str; 3] = ["x", "y", "z"];

/// The face a placed box rests on, as its rows name it ("upright", "+x face down").
struct FaceDown(Face);

impl fmt::Display for FaceDown {
    fn fmt(&self, f: &mut fmt::Formatter) -> fmt::Result {
        if self.0 == Face::BOTTOM {
            return f.write_str("upright");
        }
        let sign = if self.0.positive { "+" } else { "-" };
        write!(f, "{sign}{} face down", AXES[self.0.axis])
    }
}

/// Σ_m mask_m · v_m: the value a 0/1 mask selects.
fn select<R: Real>(mask: &[R; 3], v: [&R; 3]) -> Res<R, R> {
    let mut acc = R::c(0.0);
    for (m, v) in mask.iter().zip(v) {
        acc = acc.add(&m.mul(v)?)?;
    }
    Ok(acc)
}

/// The top of a `place`'s support: a point on its axis, its axes (`axes[2]` the top's
/// normal), the top's height above the point and its half extents.
struct Top<R> {
    origin: V3<R>,
    axes: [V3<R>; 3],
    height: R,
    half: [R; 2],
}

/// Half extents of a support's top (they read no variable).
fn top_half<R: Real>(support: &SupportPlan, r: &impl Reads<R>) -> Res<[R; 2], R> {
    match support {
        SupportPlan::Region(e) => Ok(r.rect(*e).1),
        SupportPlan::Object(e) | SupportPlan::Moved(e, _) => {
            let base = r.size(*e);
            Ok([base.0[0].scale(0.5)?, base.0[1].scale(0.5)?])
        }
    }
}

fn support_top<R: Real>(support: &SupportPlan, r: &mut impl Reads<R>) -> Res<Top<R>, R> {
    let half = top_half(support, r)?;
    let box_top = |pose: Pose<R>, base: V3<R>| -> Res<Top<R>, R> {
        Ok(Top {
            axes: [pose.q.axis(0)?, pose.q.axis(1)?, pose.q.axis(2)?],
            origin: pose.p,
            height: base.0[2].scale(0.5)?,
            half: half.clone(),
        })
    };
    match support {
        SupportPlan::Region(e) => {
            let (center, _) = r.rect(*e);
            let [cx, cy] = center;
            Ok(Top {
                origin: V3([cx, cy, R::c(0.0)]),
                axes: [
                    V3::c([1.0, 0.0, 0.0]),
                    V3::c([0.0, 1.0, 0.0]),
                    V3::c([0.0, 0.0, 1.0]),
                ],
                height: R::c(0.0),
                half,
            })
        }
        SupportPlan::Object(e) => box_top(r.start(*e), r.size(*e)),
        SupportPlan::Moved(e, at) => {
            let pose = r.se3(at)?;
            box_top(pose, r.size(*e))
        }
    }
}

impl Plan {
    /// The rows of a built-in kind, the one definition every evaluation runs. Collision and
    /// algebraic constraints write no rows here (collision.rs and expr.rs define them).
    pub(crate) fn define<R: Real>(&self, r: &mut impl Reads<R>, out: &mut Rows<R>) -> Res<(), R> {
        match self {
            Plan::Pose { lhs, rhs } => {
                let a = r.pose(lhs)?;
                let b = r.pose(rhs)?;
                let dp = a.p.sub(&b.p)?;
                // rotation rows: 2 vec(q_a⁻¹ q_b) ≈ angle · axis for small errors
                let rel = a.q.conj()?.mul(&b.q)?;
                for (i, v) in dp.0.into_iter().enumerate() {
                    out.eq(format_args!("position {}", AXES[i]), v);
                }
                for i in 1..4 {
                    out.eq(
                        format_args!("rotation {}", AXES[i - 1]),
                        rel.0[i].scale(2.0)?,
                    );
                }
            }
            Plan::Grasp {
                rel,
                object,
                opening,
                hand,
            } => {
                let t = r.se3(rel)?;
                let size = r.size(*object);
                let mut axes = [t.q.axis(0)?, t.q.axis(1)?, t.q.axis(2)?];
                let mut position = t.p.clone();
                // the box in the hand's frame (side, fingers, approach as x, y, z)
                if *hand != Matrix3::identity() {
                    for a in &mut axes {
                        *a = a.in_frame(hand)?;
                    }
                    position = position.in_frame(hand)?;
                }
                let ay = [
                    axes[0].0[1].abs()?,
                    axes[1].0[1].abs()?,
                    axes[2].0[1].abs()?,
                ];
                let az = [
                    axes[0].0[2].abs()?,
                    axes[1].0[2].abs()?,
                    axes[2].0[2].abs()?,
                ];
                // k: the axis between the fingers, the last of the most aligned with y; of the
                // other two, i along the approach (the more aligned with z) and j along x
                let m2 = ay[2].ge(&ay[1])?.mul(&ay[2].ge(&ay[0])?)?;
                let m1 = R::c(1.0).sub(&m2)?.mul(&ay[1].ge(&ay[0])?)?;
                let m0 = R::c(1.0).sub(&m2)?.sub(&m1)?;
                let mk = [m0, m1, m2];
                let zero = || [R::c(0.0), R::c(0.0), R::c(0.0)];
                let (mut mi, mut mj) = (zero(), zero());
                for (k, m) in mk.iter().enumerate() {
                    let (r1, r2) = ((k + 1) % 3, (k + 2) % 3);
                    let first = m.mul(&az[r1].ge(&az[r2])?)?;
                    let second = m.sub(&first)?;
                    mi[r1] = mi[r1].add(&first)?;
                    mj[r2] = mj[r2].add(&first)?;
                    mi[r2] = mi[r2].add(&second)?;
                    mj[r1] = mj[r1].add(&second)?;
                }
                let comp = |i: usize| [&axes[0].0[i], &axes[1].0[i], &axes[2].0[i]];
                let s = [&size.0[0], &size.0[1], &size.0[2]];
                let mut width = R::c(-*opening);
                for m in 0..3 {
                    width = width.add(&s[m].mul(&ay[m])?)?;
                }
                let hj = select(&mj, s)?.scale(0.5)?.plus(-GRASP_FACE_MARGIN)?;
                let hi = select(&mi, s)?.scale(0.5)?.plus(-GRASP_FACE_MARGIN)?;
                let [px, py, pz] = position.0;
                out.eq(
                    format_args!("finger axis ⟂ gripper x"),
                    select(&mk, comp(0))?,
                );
                out.eq(
                    format_args!("finger axis ⟂ approach"),
                    select(&mk, comp(2))?,
                );
                out.eq(format_args!("side face ⟂ approach"), select(&mj, comp(2))?);
                out.eq(format_args!("centred between fingers"), py);
                out.ineq(format_args!("width <= opening"), width);
                out.ineq(format_args!("in face +x"), px.sub(&hj)?);
                out.ineq(format_args!("in face -x"), px.neg()?.sub(&hj)?);
                out.ineq(format_args!("in face +z"), pz.sub(&hi)?);
                out.ineq(format_args!("in face -z"), pz.neg()?.sub(&hi)?);
            }
            Plan::Place {
                pose,
                object,
                support,
                face,
                margin,
                support_name,
            } => {
                let p = r.se3(pose)?;
                let size = r.size(*object);
                let top = support_top(support, r)?;
                let [sx, sy, sz] = &top.axes;
                let (a, b, c) = (face.axis, (face.axis + 1) % 3, (face.axis + 2) % 3);
                let (normal, rb, rc) = (p.q.axis(a)?, p.q.axis(b)?, p.q.axis(c)?);
                let (hb, hc) = (size.0[b].scale(0.5)?, size.0[c].scale(0.5)?);
                let d = p.p.sub(&top.origin)?;
                let (on, inside, name) = match support {
                    SupportPlan::Region(_) => ("on table", "in region", ""),
                    _ => ("on", "on", support_name.as_str()),
                };
                let gap = if name.is_empty() { "" } else { " " };
                let down = FaceDown(*face);
                out.eq(format_args!("{down} x"), normal.dot(sx)?);
                out.eq(format_args!("{down} y"), normal.dot(sy)?);
                let rest = d.dot(sz)?.sub(&top.height)?;
                out.eq(
                    format_args!("{on}{gap}{name}"),
                    rest.sub(&size.0[a].scale(0.5)?)?,
                );
                // footprint corners p ± hb r_b ± hc r_c: the farthest along ±e is
                // ±d·e + hb |r_b·e| + hc |r_c·e|
                let sides = [
                    (sx, 1.0, 0, "+x"),
                    (sx, -1.0, 0, "-x"),
                    (sy, 1.0, 1, "+y"),
                    (sy, -1.0, 1, "-y"),
                ];
                for (e, s, k, side) in sides {
                    let reach = hb
                        .mul(&rb.dot(e)?.abs()?)?
                        .add(&hc.mul(&rc.dot(e)?.abs()?)?)?;
                    let room = top.half[k].plus(-*margin)?;
                    out.ineq(
                        format_args!("{inside}{gap}{name} {side}"),
                        d.dot(e)?.scale(s)?.add(&reach)?.sub(&room)?,
                    );
                }
            }
            Plan::JointLimits { q, joints } => {
                for (i, (name, lo, hi)) in joints.iter().enumerate() {
                    let v = r.coord(q, i)?;
                    out.ineq(format_args!("{name} >= lower"), R::c(*lo).sub(&v)?);
                    out.ineq(format_args!("{name} <= upper"), v.plus(-*hi)?);
                }
            }
            Plan::Assembly {
                a,
                object_a,
                b,
                object_b,
            } => {
                let (pa, pb) = (r.se3(a)?, r.se3(b)?);
                let (sa, sb) = (r.size(*object_a), r.size(*object_b));
                let (ax, ay, az) = (pa.q.axis(0)?, pa.q.axis(1)?, pa.q.axis(2)?);
                let (bx, bz) = (pb.q.axis(0)?, pb.q.axis(2)?);
                let d = pb.p.sub(&pa.p)?;
                let hx = sa.0[0].scale(0.5)?.plus(-ASSEMBLY_FACE_MARGIN)?;
                let hy = sa.0[1].scale(0.5)?.plus(-ASSEMBLY_FACE_MARGIN)?;
                let (dx, dy) = (ax.dot(&d)?, ay.dot(&d)?);
                let contact = az.dot(&d)?.sub(&sa.0[2].add(&sb.0[2])?.scale(0.5)?)?;
                out.eq(format_args!("b z ⟂ a x"), ax.dot(&bz)?);
                out.eq(format_args!("b z ⟂ a y"), ay.dot(&bz)?);
                out.eq(format_args!("b x ⟂ a x"), ax.dot(&bx)?);
                out.eq(format_args!("face contact"), contact);
                out.ineq(format_args!("on face +x"), dx.sub(&hx)?);
                out.ineq(format_args!("on face -x"), dx.neg()?.sub(&hx)?);
                out.ineq(format_args!("on face +y"), dy.sub(&hy)?);
                out.ineq(format_args!("on face -y"), dy.neg()?.sub(&hy)?);
            }
            Plan::InArea { base, area } => {
                let (center, half) = r.rect(*area);
                let dx = r.coord(base, 0)?.sub(&center[0])?;
                let dy = r.coord(base, 1)?.sub(&center[1])?;
                out.ineq(format_args!("in area +x"), dx.sub(&half[0])?);
                out.ineq(format_args!("in area -x"), dx.neg()?.sub(&half[0])?);
                out.ineq(format_args!("in area +y"), dy.sub(&half[1])?);
                out.ineq(format_args!("in area -y"), dy.neg()?.sub(&half[1])?);
            }
            Plan::Above {
                pose,
                object,
                region,
                clearance,
                margin,
                region_name,
            } => {
                let p = r.se3(pose)?;
                let size = r.size(*object);
                let (center, half) = r.rect(*region);
                let axes = [p.q.axis(0)?, p.q.axis(1)?, p.q.axis(2)?];
                // the box's corners p ± Σ h_i r_i reach farthest along world axis e by
                // Σ h_i |r_i·e|
                let reach = |e: usize| -> Res<R, R> {
                    let mut acc = R::c(0.0);
                    for (axis, s) in axes.iter().zip(&size.0) {
                        acc = acc.add(&s.scale(0.5)?.mul(&axis.0[e].abs()?)?)?;
                    }
                    Ok(acc)
                };
                let sides = [
                    (0, 1.0, "+x"),
                    (0, -1.0, "-x"),
                    (1, 1.0, "+y"),
                    (1, -1.0, "-y"),
                ];
                for (e, s, side) in sides {
                    let d = p.p.0[e].sub(&center[e])?.scale(s)?;
                    let room = half[e].plus(-*margin)?;
                    out.ineq(
                        format_args!("over {region_name} {side}"),
                        d.add(&reach(e)?)?.sub(&room)?,
                    );
                }
                // the lowest corner at least `clearance` above the table top (z = 0)
                out.ineq(
                    format_args!("clearance above table"),
                    reach(2)?.sub(&p.p.0[2])?.plus(*clearance)?,
                );
            }
            Plan::Collision { .. } | Plan::Algebraic { .. } => {}
        }
        Ok(())
    }

    /// The half extents of a `place`'s support top in `scene`.
    pub(crate) fn support_half(support: &SupportPlan, scene: &BoundScene) -> [f64; 2] {
        let r = F64Reads {
            f: None,
            x: &[],
            scene,
            jets: &mut [],
            fk: None,
        };
        top_half(support, &r).expect(INFALLIBLE)
    }
}

/// An object's size in `scene` (NaN where the scene lacks it).
pub(crate) fn object_size(scene: &BoundScene, e: EntityId) -> [f64; 3] {
    scene.object(e).map_or([f64::NAN; 3], |o| o.size)
}

/// An object's start pose in `scene` (NaN where the scene lacks it).
pub(crate) fn object_start(scene: &BoundScene, e: EntityId) -> Isometry3<f64> {
    scene.object(e).map_or_else(nan_iso, |o| o.start)
}

/// A region's or base area's centre and half size in `scene` (NaN where it lacks it).
pub(crate) fn rect_center_half(scene: &BoundScene, e: EntityId) -> ([f64; 2], [f64; 2]) {
    scene.rect(e).map_or(([f64::NAN; 2], [f64::NAN; 2]), |r| {
        (r.center, [r.size[0] / 2.0, r.size[1] / 2.0])
    })
}

/// Reads of the f64 values.
struct F64Reads<'a, 's> {
    /// None only where no pose expression is read (support extents).
    f: Option<&'a Features>,
    x: &'a [f64],
    scene: &'a BoundScene<'s>,
    jets: &'a mut [PoseJet],
    fk: Option<&'a mut FkCache>,
}

impl F64Reads<'_, '_> {
    /// Evaluates `p` into `jets[0]` (with twists when `want`).
    fn eval_pose(&mut self, p: &PosePlan, want: bool) {
        let f = self.f.expect("pose reads have the features");
        let fk = self
            .fk
            .as_deref_mut()
            .expect("pose reads have the features");
        f.eval_pose(p, self.x, self.scene, self.jets, fk, want);
    }
}

impl Reads<f64> for F64Reads<'_, '_> {
    fn se3(&mut self, s: &Slot) -> Res<Pose<f64>, f64> {
        self.jets[0].set_se3(&self.x[s.global..s.global + 7], s.local, false);
        Ok(Pose::c(&self.jets[0].iso))
    }
    fn pose(&mut self, p: &PosePlan) -> Res<Pose<f64>, f64> {
        self.eval_pose(p, false);
        Ok(Pose::c(&self.jets[0].iso))
    }
    fn coord(&mut self, s: &Slot, i: usize) -> Res<f64, f64> {
        Ok(self.x[s.global + i])
    }
    fn size(&self, e: EntityId) -> V3<f64> {
        V3(object_size(self.scene, e))
    }
    fn start(&self, e: EntityId) -> Pose<f64> {
        Pose::c(&object_start(self.scene, e))
    }
    fn rect(&self, e: EntityId) -> ([f64; 2], [f64; 2]) {
        rect_center_half(self.scene, e)
    }
}

impl Features {
    /// Evaluates a pose expression into `jets[0]`, using `jets[1..]` as scratch.
    pub(crate) fn eval_pose(
        &self,
        p: &PosePlan,
        x: &[f64],
        scene: &BoundScene,
        jets: &mut [PoseJet],
        fk: &mut FkCache,
        want: bool,
    ) {
        match p {
            PosePlan::Se3(s) => jets[0].set_se3(&x[s.global..s.global + 7], s.local, want),
            PosePlan::Se2(s) => jets[0].set_se2(&x[s.global..s.global + 3], s.local, want),
            PosePlan::Start(e) => {
                let iso = object_start(scene, *e);
                jets[0].set_const(iso, want);
            }
            PosePlan::Frame {
                robot,
                link,
                q,
                base,
            } => {
                let k = &self.robots[*robot];
                let base_iso = match base {
                    Some(s) => planar_isometry(x[s.global], x[s.global + 1], x[s.global + 2], 0.0),
                    None => scene.fixed_base(*robot).unwrap_or_else(nan_iso),
                };
                let dof = k.robot.dof();
                let fk = fk.poses(k, &x[q.global..q.global + dof], &base_iso);
                let jet = &mut jets[0];
                jet.iso = fk[*link];
                if want {
                    jet.d.fill([0.0; 6]);
                    k.link_jacobian(*link, fk, q.local, base.map(|s| s.local), &mut jet.d);
                }
            }
            PosePlan::Compose(a, b) => {
                self.eval_pose(a, x, scene, jets, fk, want);
                self.eval_pose(b, x, scene, &mut jets[1..], fk, want);
                let (head, tail) = jets.split_at_mut(1);
                tail[0].compose_left(&head[0], want);
                std::mem::swap(&mut head[0], &mut tail[0]);
            }
            PosePlan::Inverse(a) => {
                self.eval_pose(a, x, scene, jets, fk, want);
                jets[0].invert(want);
            }
            PosePlan::Const(iso) => jets[0].set_const(*iso, want),
        }
    }

    /// Rows (and local Jacobian rows, pre-zeroed, `locals.dim` columns) of one constraint.
    pub(crate) fn eval_constraint(
        &self,
        c: &Compiled,
        x: &[f64],
        scene: &BoundScene,
        ws: &mut Workspace,
        out: &mut [f64],
        jac: Option<&mut [f64]>,
    ) {
        let n = c.locals.dim;
        let want = jac.is_some();
        match &c.plan {
            Plan::Collision {
                bodies,
                pairs,
                margin,
            } => self.eval_collision(bodies, pairs, *margin, x, scene, ws, out, jac),
            Plan::Algebraic { tape, .. } => {
                let mut poses = std::mem::take(&mut ws.tape_poses);
                poses.clear(n);
                for p in &tape.poses {
                    self.eval_pose(p, x, scene, &mut ws.jets, &mut ws.fk_cache, want);
                    poses.push(&ws.jets[0], want);
                }
                let bufs = (&mut ws.tape_val, &mut ws.tape_grad);
                tape.eval(x, scene, &poses, n, bufs, out, jac);
                ws.tape_poses = poses;
            }
            plan => match jac {
                None => {
                    let mut reads = F64Reads {
                        f: Some(self),
                        x,
                        scene,
                        jets: &mut ws.jets,
                        fk: Some(&mut ws.fk_cache),
                    };
                    ws.values.clear();
                    let mut rows = Rows {
                        values: &mut ws.values,
                        labels: None,
                    };
                    plan.define(&mut reads, &mut rows).expect(INFALLIBLE);
                    out.copy_from_slice(&ws.values);
                }
                Some(jac) => {
                    let recorded = c.recorded.as_ref().expect("built-in kinds are recorded");
                    recorded.replay(self, x, scene, n, ws, out, jac);
                }
            },
        }
    }
}
