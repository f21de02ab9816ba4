//! f64 evaluation of each constraint kind with its exact Jacobian over local coordinates.

use nalgebra::{Isometry3, Matrix3, Vector3};

use super::BoundScene;

use super::kin::{planar_isometry, v3, w3, PoseJet, Twist};
use super::{Compiled, Features, Plan, PosePlan, SupportPlan, Workspace};
/// The fingertip centre stays this far inside the grasped face's edges, metres.
pub const GRASP_FACE_MARGIN: f64 = 0.01;
/// Box b's centre stays this far inside the contact face of box a, metres.
pub const ASSEMBLY_FACE_MARGIN: f64 = 0.005;

pub(crate) fn nan_iso() -> Isometry3<f64> {
    Isometry3::translation(f64::NAN, f64::NAN, f64::NAN)
}

/// Adds `gv·v + gw·ω` of every column's twist to a Jacobian row.
pub(crate) fn add_row(row: &mut [f64], d: &[Twist], gv: Vector3<f64>, gw: Vector3<f64>) {
    for (r, t) in row.iter_mut().zip(d) {
        *r += gv.dot(&v3(t)) + gw.dot(&w3(t));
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
        fk: &mut [Isometry3<f64>],
        want: bool,
    ) {
        match p {
            PosePlan::Se3(s) => jets[0].set_se3(&x[s.global..s.global + 7], s.local, want),
            PosePlan::Se2(s) => jets[0].set_se2(&x[s.global..s.global + 3], s.local, want),
            PosePlan::Start(e) => {
                let iso = scene.object(*e).map_or_else(nan_iso, |o| o.start);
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
                let fk = &mut fk[..k.robot.links.len()];
                k.fk(&x[q.global..q.global + dof], &base_iso, fk);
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
        mut jac: Option<&mut [f64]>,
    ) {
        let n = c.locals.dim;
        let want = jac.is_some();
        match &c.plan {
            Plan::Pose { lhs, rhs } => {
                self.eval_pose(lhs, x, scene, &mut ws.jets, &mut ws.fk_scratch, want);
                self.eval_pose(rhs, x, scene, &mut ws.jets[1..], &mut ws.fk_scratch, want);
                let (a, b) = (&ws.jets[0], &ws.jets[1]);
                let dp = a.iso.translation.vector - b.iso.translation.vector;
                // rotation rows: 2 vec(q_a⁻¹ q_b) ≈ angle · axis for small errors
                let rel = a.iso.rotation.inverse() * b.iso.rotation;
                let u = rel.imag();
                out[..3].copy_from_slice(dp.as_slice());
                for i in 0..3 {
                    out[3 + i] = 2.0 * u[i];
                }
                if let Some(j) = jac.as_deref_mut() {
                    let mut rows = j.chunks_mut(n);
                    for i in 0..3 {
                        let row = rows.next().expect("row");
                        for (r, (ta, tb)) in row.iter_mut().zip(a.d.iter().zip(&b.d)) {
                            *r = ta[i] - tb[i];
                        }
                    }
                    let m = (Matrix3::identity() * rel.w - u.cross_matrix())
                        * a.iso.rotation.inverse().to_rotation_matrix().matrix();
                    for i in 0..3 {
                        let row = rows.next().expect("row");
                        let g = m.row(i).transpose();
                        for (r, (ta, tb)) in row.iter_mut().zip(a.d.iter().zip(&b.d)) {
                            *r = g.dot(&(w3(tb) - w3(ta)));
                        }
                    }
                }
            }
            Plan::Grasp {
                rel,
                object,
                opening,
                hand,
            } => {
                let size = scene.object(*object).map_or([f64::NAN; 3], |o| o.size);
                let jet = &mut ws.jets[0];
                jet.set_se3(&x[rel.global..rel.global + 7], rel.local, want);
                // the box in the hand's frame (side, fingers, approach as x, y, z)
                let r = hand.transpose() * jet.iso.rotation.to_rotation_matrix().matrix();
                let axes: [Vector3<f64>; 3] = [0, 1, 2].map(|m| r.column(m).into_owned());
                let p = hand.transpose() * jet.iso.translation.vector;
                let (k, i, j) = grasp_axes(&axes);
                let (ex, ey, ez) = (Vector3::x(), Vector3::y(), Vector3::z());
                let zero = Vector3::zeros();
                let width: f64 = (0..3).map(|m| size[m] * axes[m].y.abs()).sum();
                let (hj, hi) = (
                    size[j] / 2.0 - GRASP_FACE_MARGIN,
                    size[i] / 2.0 - GRASP_FACE_MARGIN,
                );
                let vals = [
                    axes[k].x,
                    axes[k].z,
                    axes[j].z,
                    p.y,
                    width - opening,
                    p.x - hj,
                    -p.x - hj,
                    p.z - hi,
                    -p.z - hi,
                ];
                out.copy_from_slice(&vals);
                if let Some(jm) = jac.as_deref_mut() {
                    let mut rows = jm.chunks_mut(n);
                    let dw: Vector3<f64> = (0..3)
                        .map(|m| axes[m].cross(&ey) * size[m] * super::expr::sign(axes[m].y))
                        .sum();
                    let grads = [
                        (zero, axes[k].cross(&ex)),
                        (zero, axes[k].cross(&ez)),
                        (zero, axes[j].cross(&ez)),
                        (ey, zero),
                        (zero, dw),
                        (ex, zero),
                        (-ex, zero),
                        (ez, zero),
                        (-ez, zero),
                    ];
                    // gradients in the hand's frame, turned back into the tool frame
                    for (gv, gw) in grads {
                        add_row(rows.next().expect("row"), &jet.d, hand * gv, hand * gw);
                    }
                }
            }
            Plan::Place {
                pose,
                object,
                support,
                face,
                margin,
            } => {
                let size = scene.object(*object).map_or([f64::NAN; 3], |o| o.size);
                let top = support.top(scene, Some(x));
                // a moved support's pose and its derivatives (jets[1])
                let (jets, rest) = ws.jets.split_at_mut(1);
                let jet = &mut jets[0];
                let base = match support {
                    SupportPlan::Moved(_, at) => {
                        rest[0].set_se3(&x[at.global..at.global + 7], at.local, want);
                        Some(&rest[0])
                    }
                    _ => None,
                };
                jet.set_se3(&x[pose.global..pose.global + 7], pose.local, want);
                let r = jet.iso.rotation.to_rotation_matrix();
                let axis = |m: usize| -> Vector3<f64> { r.matrix().column(m).into_owned() };
                let (a, b, c) = (*face, (*face + 1) % 3, (*face + 2) % 3);
                let (normal, rb, rc) = (axis(a), axis(b), axis(c));
                let (hb, hc) = (size[b] / 2.0, size[c] / 2.0);
                let d = jet.iso.translation.vector - top.origin;
                let [sx, sy, sz] = top.axes;
                let mut vals = [
                    normal.dot(&sx),
                    normal.dot(&sy),
                    d.dot(&sz) - top.height - size[a] / 2.0,
                    0.0,
                    0.0,
                    0.0,
                    0.0,
                ];
                // footprint corners p ± hb r_b ± hc r_c: the farthest along ±e is
                // ±d·e + hb |r_b·e| + hc |r_c·e|
                let sides = [(sx, 1.0, 0), (sx, -1.0, 0), (sy, 1.0, 1), (sy, -1.0, 1)];
                for (row, (e, s, k)) in sides.iter().enumerate() {
                    vals[3 + row] = s * d.dot(e) + hb * rb.dot(e).abs() + hc * rc.dot(e).abs()
                        - (top.half[*k] - margin);
                }
                out.copy_from_slice(&vals);
                if let Some(j) = jac.as_deref_mut() {
                    let mut rows = j.chunks_mut(n);
                    let zero = Vector3::zeros();
                    for (gv, gw) in [
                        (zero, normal.cross(&sx)),
                        (zero, normal.cross(&sy)),
                        (sz, zero),
                    ] {
                        add_row(rows.next().expect("row"), &jet.d, gv, gw);
                    }
                    for (e, s, _) in sides {
                        let gw = rb.cross(&e) * (hb * super::expr::sign(rb.dot(&e)))
                            + rc.cross(&e) * (hc * super::expr::sign(rc.dot(&e)));
                        add_row(rows.next().expect("row"), &jet.d, e * s, gw);
                    }
                    if let Some(base) = base {
                        // the support's axes turn with its pose (d e = ω × e) and the top's
                        // origin moves with it: each row's gradient in the base's twist
                        let mut rows = j.chunks_mut(n);
                        for (gv, gw) in [
                            (zero, sx.cross(&normal)),
                            (zero, sy.cross(&normal)),
                            (-sz, sz.cross(&d)),
                        ] {
                            add_row(rows.next().expect("row"), &base.d, gv, gw);
                        }
                        for (e, s, _) in sides {
                            let gw = e.cross(&d) * s
                                + e.cross(&rb) * (hb * super::expr::sign(rb.dot(&e)))
                                + e.cross(&rc) * (hc * super::expr::sign(rc.dot(&e)));
                            add_row(rows.next().expect("row"), &base.d, -e * s, gw);
                        }
                    }
                }
            }
            Plan::JointLimits { q, limits } => {
                for (i, &(lo, hi)) in limits.iter().enumerate() {
                    let v = x[q.global + i];
                    out[2 * i] = lo - v;
                    out[2 * i + 1] = v - hi;
                    if let Some(j) = jac.as_deref_mut() {
                        j[2 * i * n + q.local + i] = -1.0;
                        j[(2 * i + 1) * n + q.local + i] = 1.0;
                    }
                }
            }
            Plan::Collision {
                bodies,
                pairs,
                margin,
            } => {
                self.eval_collision(bodies, pairs, *margin, x, scene, ws, out, jac);
            }
            Plan::Assembly {
                a,
                object_a,
                b,
                object_b,
            } => {
                let sa = scene.object(*object_a).map_or([f64::NAN; 3], |o| o.size);
                let sb = scene.object(*object_b).map_or([f64::NAN; 3], |o| o.size);
                ws.jets[0].set_se3(&x[a.global..a.global + 7], a.local, want);
                ws.jets[1].set_se3(&x[b.global..b.global + 7], b.local, want);
                let (ja, jb) = (&ws.jets[0], &ws.jets[1]);
                let ra = ja.iso.rotation.to_rotation_matrix();
                let rb = jb.iso.rotation.to_rotation_matrix();
                let col =
                    |r: &nalgebra::Rotation3<f64>, m: usize| r.matrix().column(m).into_owned();
                let (ax, ay, az) = (col(&ra, 0), col(&ra, 1), col(&ra, 2));
                let (bx, bz) = (col(&rb, 0), col(&rb, 2));
                let d = jb.iso.translation.vector - ja.iso.translation.vector;
                let (hx, hy) = (
                    sa[0] / 2.0 - ASSEMBLY_FACE_MARGIN,
                    sa[1] / 2.0 - ASSEMBLY_FACE_MARGIN,
                );
                let vals = [
                    ax.dot(&bz),
                    ay.dot(&bz),
                    ax.dot(&bx),
                    az.dot(&d) - (sa[2] + sb[2]) / 2.0,
                    ax.dot(&d) - hx,
                    -ax.dot(&d) - hx,
                    ay.dot(&d) - hy,
                    -ay.dot(&d) - hy,
                ];
                out.copy_from_slice(&vals);
                if let Some(j) = jac.as_deref_mut() {
                    let mut rows = j.chunks_mut(n);
                    // rows 0-2: (ω_a − ω_b)·(a_i × b_m); rows 3-7: ω_a·(a_i × d) + a_i·(v_b − v_a)
                    let angular = [ax.cross(&bz), ay.cross(&bz), ax.cross(&bx)];
                    for g in angular {
                        let row = rows.next().expect("row");
                        add_row(row, &ja.d, Vector3::zeros(), g);
                        add_row(row, &jb.d, Vector3::zeros(), -g);
                    }
                    for (s, ai) in [(1.0, az), (1.0, ax), (-1.0, ax), (1.0, ay), (-1.0, ay)] {
                        let row = rows.next().expect("row");
                        add_row(row, &ja.d, -ai * s, ai.cross(&d) * s);
                        add_row(row, &jb.d, ai * s, Vector3::zeros());
                    }
                }
            }
            Plan::InArea { base, area } => {
                let (center, half) = scene
                    .rect(*area)
                    .map_or(([f64::NAN; 2], [f64::NAN; 2]), |r| {
                        (r.center, [r.size[0] / 2.0, r.size[1] / 2.0])
                    });
                let (dx, dy) = (x[base.global] - center[0], x[base.global + 1] - center[1]);
                out.copy_from_slice(&[dx - half[0], -dx - half[0], dy - half[1], -dy - half[1]]);
                if let Some(j) = jac.as_deref_mut() {
                    for (r, (axis, s)) in [(0, 1.0), (0, -1.0), (1, 1.0), (1, -1.0)]
                        .into_iter()
                        .enumerate()
                    {
                        j[r * n + base.local + axis] = s;
                    }
                }
            }
            Plan::Algebraic { tape, .. } => {
                let mut poses = std::mem::take(&mut ws.tape_poses);
                poses.clear(n);
                for p in &tape.poses {
                    self.eval_pose(p, x, scene, &mut ws.jets, &mut ws.fk_scratch, want);
                    poses.push(&ws.jets[0], want);
                }
                let bufs = (&mut ws.tape_val, &mut ws.tape_grad);
                tape.eval(x, scene, &poses, n, bufs, out, jac);
                ws.tape_poses = poses;
            }
        }
    }
}

/// The top of a `place`'s support in world coordinates: the frame its footprint rows use.
pub(crate) struct SupportTop {
    /// A point of the support's axis through its top's centre (the region centre at z = 0,
    /// the supporting box's centre).
    pub origin: Vector3<f64>,
    /// The support frame's axes in the world; `axes[2]` is the top's normal.
    pub axes: [Vector3<f64>; 3],
    /// Height of the top above `origin` along `axes[2]`.
    pub height: f64,
    /// Half extents of the top along `axes[0]`, `axes[1]`.
    pub half: [f64; 2],
}

impl SupportPlan {
    /// Where the support's top is in `scene` (NaN when the scene lacks the entity), for a
    /// moved support at its variable's value in `x` (without `x`, only the extents).
    pub(crate) fn top(&self, scene: &BoundScene, x: Option<&[f64]>) -> SupportTop {
        let nan = SupportTop {
            origin: Vector3::repeat(f64::NAN),
            axes: [Vector3::repeat(f64::NAN); 3],
            height: f64::NAN,
            half: [f64::NAN; 2],
        };
        match self {
            SupportPlan::Region(e) => scene.rect(*e).map_or(nan, |r| SupportTop {
                origin: Vector3::new(r.center[0], r.center[1], 0.0),
                axes: [Vector3::x(), Vector3::y(), Vector3::z()],
                height: 0.0,
                half: [r.size[0] / 2.0, r.size[1] / 2.0],
            }),
            SupportPlan::Object(e) => scene.object(*e).map_or(nan, |o| box_top(&o.start, o.size)),
            SupportPlan::Moved(e, at) => scene.object(*e).map_or(nan, |o| {
                let mut jet = PoseJet::new(0);
                match x {
                    Some(x) => jet.set_se3(&x[at.global..at.global + 7], 0, false),
                    None => jet.iso = nan_iso(),
                }
                box_top(&jet.iso, o.size)
            }),
        }
    }
}

/// The top (+z) face of a box of `size` at `pose`.
fn box_top(pose: &Isometry3<f64>, size: [f64; 3]) -> SupportTop {
    let r = pose.rotation.to_rotation_matrix();
    SupportTop {
        origin: pose.translation.vector,
        axes: [0, 1, 2].map(|m| r.matrix().column(m).into_owned()),
        height: size[2] / 2.0,
        half: [size[0] / 2.0, size[1] / 2.0],
    }
}

/// Which box axes a grasp uses, given the box axes in the gripper frame: `k` lies between the
/// fingers (most aligned with y), `i` along the approach (of the rest, most aligned with z),
/// `j` the remaining one (along the gripper's x). Any face pair of the box can be grasped.
pub(crate) fn grasp_axes(axes: &[Vector3<f64>; 3]) -> (usize, usize, usize) {
    let y = axes.map(|a| a.y.abs());
    // the last of the most aligned (the batched evaluation makes the same choice)
    let k = if y[2] >= y[1] && y[2] >= y[0] {
        2
    } else if y[1] >= y[0] {
        1
    } else {
        0
    };
    let (r1, r2) = ((k + 1) % 3, (k + 2) % 3);
    if axes[r1].z.abs() >= axes[r2].z.abs() {
        (k, r1, r2)
    } else {
        (k, r2, r1)
    }
}
