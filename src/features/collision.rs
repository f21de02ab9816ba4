//! Collision features: signed distances between sphere sets (robots, objects) and boxes
//! (objects, obstacles, the table top), minus a margin.
//!
//! Row layout (fixed whatever the number of obstacles): one row per pair of bodies and per
//! sphere group of the body modelled by spheres — a robot has one group per link that has
//! spheres, an object one group of eight spheres. Each row is `margin − min d` over the
//! group's spheres and all primitives of the other body (a hard min: its Jacobian is that of
//! the closest sphere–primitive pair). A body with no primitives (no obstacles) is at
//! [`FAR`] metres.
//!
//! The two distances ([`box_distance`], [`sphere_distance`]) are defined once over [`Real`]:
//! the f64 search measures with them on `f64`, takes the closest pair's gradient from them
//! on dual numbers, and the batched rows (batch.rs) measure with them on tensors.

use std::ops::Range;

use nalgebra::{Isometry3, Matrix3, Translation3, Vector3};

use crate::check::problem::{EntityId, RobotId};
use crate::geometry::robot::Robot;
use crate::geometry::scene::{Obstacle, Scene};

use super::kin::{planar_isometry, v3, w3};
use super::kinds::{nan_iso, INFALLIBLE};
use super::real::{Dual, Real, Res, V3};
use super::spheres::{RobotSpheres, SpheresError};
use super::{BoundScene, Features, PosePlan, Slot, Workspace};

/// How much closer (metres) the shipped sphere model of the Panda (`panda.spheres.yaml`,
/// written by `dgcs spheres --max-spheres 128`: 1.5 cm excess on every link) can report a
/// body than the exact URDF collision shapes do: the spheres contain the shapes, so sphere
/// distances are never larger than exact ones, and at most this much smaller (the tests
/// measure it).
pub const SPHERE_EXCESS_BOUND: f64 = 0.016;

/// Distance reported when the other body has no primitives, metres.
pub const FAR: f64 = 1.0e3;

/// A robot's spheres flattened in link order, grouped per link.
#[derive(Debug, Clone)]
pub(crate) struct SphereModel {
    /// (link index, centre in the link frame, radius)
    spheres: Vec<(usize, [f64; 3], f64)>,
    groups: Vec<(usize, Range<usize>)>,
    /// Per group, a ball in its link's frame that holds all its spheres (centre, radius):
    /// a row skips the spheres of groups whose balls are far apart.
    bounds: Vec<([f64; 3], f64)>,
}

impl SphereModel {
    pub fn new(robot: &Robot, model: &RobotSpheres) -> Result<SphereModel, SpheresError> {
        let mut spheres = Vec::new();
        let mut groups = Vec::new();
        for l in &model.links {
            let link = robot
                .link_index(&l.link)
                .ok_or_else(|| SpheresError::UnknownLink {
                    path: model.source.clone(),
                    link: l.link.clone(),
                    urdf: robot.source.clone(),
                })?;
            let start = spheres.len();
            spheres.extend(l.spheres.iter().map(|s| (link, [s[0], s[1], s[2]], s[3])));
            groups.push((link, start..spheres.len()));
        }
        if spheres.is_empty() {
            return Err(SpheresError::Empty {
                path: model.source.clone(),
            });
        }
        let bounds = groups
            .iter()
            .map(|(_, range)| {
                let members = &spheres[range.clone()];
                let centre = members
                    .iter()
                    .fold(Vector3::zeros(), |a, s| a + Vector3::from(s.1))
                    / members.len().max(1) as f64;
                let radius = members
                    .iter()
                    .map(|s| (Vector3::from(s.1) - centre).norm() + s.2)
                    .fold(0.0, f64::max);
                ([centre.x, centre.y, centre.z], radius)
            })
            .collect();
        Ok(SphereModel {
            spheres,
            groups,
            bounds,
        })
    }

    pub fn len(&self) -> usize {
        self.spheres.len()
    }

    pub fn iter(&self) -> impl Iterator<Item = (usize, [f64; 3], f64)> + '_ {
        self.spheres.iter().copied()
    }

    pub fn groups(&self) -> &[(usize, Range<usize>)] {
        &self.groups
    }

    /// Per group, its bounding ball in the link frame (centre, radius).
    pub fn bounds(&self) -> &[([f64; 3], f64)] {
        &self.bounds
    }
}

/// A collision body with its variables resolved.
#[derive(Debug, Clone)]
pub(crate) enum BodyPlan {
    Robot {
        robot: RobotId,
        q: Slot,
        base: Option<Slot>,
    },
    Object {
        entity: EntityId,
        pose: PosePlan,
    },
    Obstacles(EntityId),
    Table,
}

impl BodyPlan {
    pub fn depth(&self) -> usize {
        match self {
            BodyPlan::Object { pose, .. } => pose.depth(),
            _ => 1,
        }
    }

    fn is_scene(&self) -> bool {
        match self {
            BodyPlan::Robot { .. } => false,
            BodyPlan::Object { pose, .. } => pose.is_static(),
            BodyPlan::Obstacles(_) | BodyPlan::Table => true,
        }
    }
}

/// One collision row: sphere group `group` of body `spheres` against all of body `other`.
#[derive(Debug, Clone, Copy)]
pub(crate) struct PairPlan {
    pub spheres: usize,
    /// Index into the robot's sphere groups; `None` for an object's eight spheres.
    pub group: Option<usize>,
    pub other: usize,
}

/// The rows of a body list: every pair except scene–scene and a robot with itself.
pub(crate) fn pairs(bodies: &[BodyPlan], models: &[SphereModel]) -> Vec<PairPlan> {
    let mut out = Vec::new();
    for i in 0..bodies.len() {
        for j in i + 1..bodies.len() {
            let (a, b) = (&bodies[i], &bodies[j]);
            if a.is_scene() && b.is_scene() {
                continue;
            }
            if let (BodyPlan::Robot { robot: r1, .. }, BodyPlan::Robot { robot: r2, .. }) = (a, b) {
                if r1 == r2 {
                    continue;
                }
            }
            // the sphere side: a robot first, else a moving object
            let rank = |b: &BodyPlan| match b {
                BodyPlan::Robot { .. } => 0,
                BodyPlan::Object { .. } if !b.is_scene() => 1,
                BodyPlan::Object { .. } => 2,
                _ => 3,
            };
            let (s, o) = if rank(b) < rank(a) { (j, i) } else { (i, j) };
            match &bodies[s] {
                BodyPlan::Robot { robot, .. } => {
                    for g in 0..models[*robot].groups.len() {
                        out.push(PairPlan {
                            spheres: s,
                            group: Some(g),
                            other: o,
                        });
                    }
                }
                _ => out.push(PairPlan {
                    spheres: s,
                    group: None,
                    other: o,
                }),
            }
        }
    }
    out
}

pub(crate) fn body_name(b: &BodyPlan, f: &Features) -> String {
    match b {
        BodyPlan::Robot { robot, q, .. } => {
            let var = f
                .problem
                .variables
                .iter()
                .find(|v| v.offset == q.global)
                .map_or("?", |v| v.name.as_str());
            format!("{}({var})", f.robots[*robot].name)
        }
        BodyPlan::Object { entity, .. } | BodyPlan::Obstacles(entity) => {
            f.problem.entities[*entity].name.clone()
        }
        BodyPlan::Table => "table".into(),
    }
}

pub(crate) fn pair_label(p: &PairPlan, bodies: &[BodyPlan], f: &Features) -> String {
    let s = &bodies[p.spheres];
    let mut name = body_name(s, f);
    if let (BodyPlan::Robot { robot, .. }, Some(g)) = (s, p.group) {
        let link = f.spheres[*robot].groups[g].0;
        name = format!("{name}.{}", f.robots[*robot].robot.links[link].name);
    }
    format!("{name} vs {}", body_name(&bodies[p.other], f))
}

/// Box centre pose of an obstacle.
pub(crate) fn obstacle_iso(o: &Obstacle) -> Isometry3<f64> {
    planar_isometry(o.center[0], o.center[1], o.yaw, o.center[2])
}

/// Pose and half extents of the table-top box (its top face is z = 0).
pub(crate) fn table_box(scene: &Scene) -> (Isometry3<f64>, Vector3<f64>) {
    let t = &scene.table;
    (
        Isometry3::from(Translation3::new(0.0, 0.0, -t.thickness / 2.0)),
        Vector3::new(t.size[0] / 2.0, t.size[1] / 2.0, t.thickness / 2.0),
    )
}

/// The eight spheres that cover a box of half extents `h`: centres at (±h/2) in the box
/// frame, radius |h|/2 (each covers one octant of the box).
pub(crate) fn object_spheres(h: &Vector3<f64>) -> impl Iterator<Item = (Vector3<f64>, f64)> + '_ {
    let r = h.norm() / 2.0;
    (0..8).map(move |c| {
        let s = |bit: usize| if c & bit == 0 { -0.5 } else { 0.5 };
        (Vector3::new(s(1) * h.x, s(2) * h.y, s(4) * h.z), r)
    })
}

/// Signed distance from a point to a box, given the point's coordinates `l` in the box frame
/// and the box's half extents `h`: the one definition both evaluations measure with.
pub(crate) fn box_distance<R: Real>(l: &V3<R>, h: &V3<R>) -> Res<R, R> {
    let [a0, a1, a2] = [0, 1, 2].map(|i| l.0[i].abs().and_then(|v| v.sub(&h.0[i])));
    let a = [a0?, a1?, a2?];
    let o = V3([a[0].relu()?, a[1].relu()?, a[2].relu()?]);
    let outside = o.dot(&o)?.sqrt()?;
    let inside = a[0].max(&a[1].max(&a[2])?)?.min0()?;
    outside.add(&inside)
}

/// Distance between the surfaces of two spheres whose centres are `delta` apart and whose
/// radii sum to `radii` (both evaluations).
pub(crate) fn sphere_distance<R: Real>(delta: &V3<R>, radii: &R) -> Res<R, R> {
    delta.dot(delta)?.sqrt()?.sub(radii)
}

/// The gradient of [`sphere_distance`] w.r.t. the first centre.
fn sphere_gradient(delta: &Vector3<f64>) -> Vector3<f64> {
    let d = V3([0, 1, 2].map(|i| Dual::<3>::seed(delta[i], i)));
    Vector3::from(sphere_distance(&d, &Dual::c(0.0)).expect(INFALLIBLE).g)
}

/// A box ready for many point queries: centre, transposed rotation, half extents.
#[derive(Debug, Clone)]
pub(crate) struct PlacedBox {
    c: Vector3<f64>,
    rt: Matrix3<f64>,
    h: Vector3<f64>,
    /// Radius of the bounding ball, |h|.
    reach: f64,
}

impl PlacedBox {
    fn new(iso: &Isometry3<f64>, h: Vector3<f64>) -> PlacedBox {
        let r = *iso.rotation.to_rotation_matrix().matrix();
        PlacedBox {
            c: iso.translation.vector,
            rt: r.transpose(),
            reach: h.norm(),
            h,
        }
    }

    /// [`box_distance`] of `p` (world frame); `None` when the box's bounding ball is already
    /// `limit` away.
    fn distance(&self, p: &Vector3<f64>, limit: f64) -> Option<f64> {
        let rel = p - self.c;
        // |rel| − |h| ≥ limit, without the square root
        let far = limit + self.reach;
        if far <= 0.0 || rel.norm_squared() >= far * far {
            return None;
        }
        let l = self.rt * rel;
        Some(box_distance(&V3(l.into()), &V3(self.h.into())).expect(INFALLIBLE))
    }

    /// The gradient of [`PlacedBox::distance`] w.r.t. `p` (world frame), by dual numbers
    /// seeded along the world axes.
    fn gradient(&self, p: &Vector3<f64>) -> Vector3<f64> {
        let l = self.rt * (p - self.c);
        let row =
            |i: usize| Dual::<3>::new(l[i], [self.rt[(i, 0)], self.rt[(i, 1)], self.rt[(i, 2)]]);
        let h = V3(<[f64; 3]>::from(self.h).map(Dual::c));
        Vector3::from(
            box_distance(&V3([row(0), row(1), row(2)]), &h)
                .expect(INFALLIBLE)
                .g,
        )
    }
}

/// Where a body's state lives for one row: robot link poses and sphere centres, or an
/// object's pose jet and sphere centres, in workspace slot 0 (sphere side) or 1 (other).
struct Prepared {
    half: Vector3<f64>,
}

impl Features {
    fn prepare(
        &self,
        body: &BodyPlan,
        slot: usize,
        x: &[f64],
        scene: &BoundScene,
        ws: &mut Workspace,
        want: bool,
    ) -> Prepared {
        let mut half = Vector3::zeros();
        match body {
            BodyPlan::Robot { robot, q, base } => {
                let k = &self.robots[*robot];
                let base_iso = match base {
                    Some(s) => planar_isometry(x[s.global], x[s.global + 1], x[s.global + 2], 0.0),
                    None => scene.fixed_base(*robot).unwrap_or_else(nan_iso),
                };
                let fk = &mut ws.fk[slot][..k.robot.links.len()];
                fk.copy_from_slice(ws.fk_cache.poses(
                    k,
                    &x[q.global..q.global + k.robot.dof()],
                    &base_iso,
                ));
                let model = &self.spheres[*robot];
                // sphere centres are placed per group when a row first needs them
                ws.placed[slot].fill(false);
                for (c, ((link, _), (l, _))) in ws.group_centers[slot]
                    .iter_mut()
                    .zip(model.groups.iter().zip(&model.bounds))
                {
                    let w = fk[*link] * nalgebra::Point3::from(Vector3::from(*l));
                    *c = [w.x, w.y, w.z];
                }
            }
            BodyPlan::Object { entity, pose } => {
                let size = scene.object(*entity).map_or([f64::NAN; 3], |o| o.size);
                half = Vector3::from(size) / 2.0;
                self.eval_pose(pose, x, scene, &mut ws.jets, &mut ws.fk_cache, want);
                std::mem::swap(&mut ws.jets[0], &mut ws.body_jets[slot]);
                let iso = ws.body_jets[slot].iso;
                for (c, (l, _)) in ws.centers[slot].iter_mut().zip(object_spheres(&half)) {
                    let w = iso * nalgebra::Point3::from(l);
                    *c = [w.x, w.y, w.z];
                }
            }
            BodyPlan::Obstacles(entity) => {
                ws.boxes.clear();
                for o in scene.obstacles(*entity) {
                    ws.boxes.push(PlacedBox::new(
                        &obstacle_iso(o),
                        Vector3::from(o.size) / 2.0,
                    ));
                }
            }
            BodyPlan::Table => {
                let (iso, h) = table_box(scene.scene());
                ws.boxes.clear();
                ws.boxes.push(PlacedBox::new(&iso, h));
            }
        }
        Prepared { half }
    }

    /// Places the sphere centres of group `g` of the robot in workspace slot `slot`, unless
    /// they already are.
    fn place_group(&self, robot: RobotId, slot: usize, g: usize, ws: &mut Workspace) {
        if ws.placed[slot][g] {
            return;
        }
        let model = &self.spheres[robot];
        let (link, range) = &model.groups[g];
        let pose = ws.fk[slot][*link];
        for i in range.clone() {
            let w = pose * nalgebra::Point3::from(Vector3::from(model.spheres[i].1));
            ws.centers[slot][i] = [w.x, w.y, w.z];
        }
        ws.placed[slot][g] = true;
    }

    #[allow(clippy::too_many_arguments)]
    pub(crate) fn eval_collision(
        &self,
        bodies: &[BodyPlan],
        pairs: &[PairPlan],
        margin: f64,
        x: &[f64],
        scene: &BoundScene,
        ws: &mut Workspace,
        out: &mut [f64],
        mut jac: Option<&mut [f64]>,
    ) {
        let want = jac.is_some();
        let n = jac.as_ref().map_or(0, |j| j.len() / pairs.len().max(1));
        // Below the row floor any value will do: a row comes out below it once no pair is
        // closer than margin − floor, so farther pairs need no measuring (the slack keeps
        // the reported margin − cutoff strictly below the floor).
        let cutoff = if ws.row_floor > f64::NEG_INFINITY {
            let d = margin - ws.row_floor;
            (d + 1e-9 * (1.0 + d.abs())).min(FAR)
        } else {
            FAR
        };
        let mut current: (Option<usize>, Option<usize>) = (None, None);
        let (mut ps, mut po) = (
            Prepared {
                half: Vector3::zeros(),
            },
            Prepared {
                half: Vector3::zeros(),
            },
        );
        for (row, p) in pairs.iter().enumerate() {
            // each side is prepared once per run of rows that share it (slots are independent)
            if current.0 != Some(p.spheres) {
                ps = self.prepare(&bodies[p.spheres], 0, x, scene, ws, want);
                current.0 = Some(p.spheres);
            }
            if current.1 != Some(p.other) {
                po = self.prepare(&bodies[p.other], 1, x, scene, ws, want);
                current.1 = Some(p.other);
            }
            let side = &bodies[p.spheres];
            let range = match (side, p.group) {
                (BodyPlan::Robot { robot, .. }, Some(g)) => {
                    self.spheres[*robot].groups[g].1.clone()
                }
                _ => 0..8,
            };
            let radius = |i: usize| match side {
                BodyPlan::Robot { robot, .. } => self.spheres[*robot].spheres[i].2,
                _ => ps.half.norm() / 2.0,
            };
            // a ball around all spheres of the row: an object's eight spheres lie within
            // |h| of its centre
            let (bc, br) = match (side, p.group) {
                (BodyPlan::Robot { robot, .. }, Some(g)) => (
                    Vector3::from(ws.group_centers[0][g]),
                    self.spheres[*robot].bounds[g].1,
                ),
                _ => (ws.body_jets[0].iso.translation.vector, ps.half.norm()),
            };
            // closest pair: (distance, sphere index, other primitive index); pairs at least
            // `cutoff` apart are not measured
            let mut best = (cutoff, usize::MAX, usize::MAX);
            let own = match (side, p.group) {
                (BodyPlan::Robot { robot, .. }, Some(g)) => Some((*robot, g)),
                _ => None,
            };
            let place_own = |ws: &mut Workspace| {
                if let Some((robot, g)) = own {
                    self.place_group(robot, 0, g, ws);
                }
            };
            match &bodies[p.other] {
                BodyPlan::Robot { robot, .. } => {
                    let model = &self.spheres[*robot];
                    for (h, (_, others)) in model.groups.iter().enumerate() {
                        // no pair of the two groups can come closer than their balls
                        let near = best.0 + br + model.bounds[h].1;
                        let gap = bc - Vector3::from(ws.group_centers[1][h]);
                        if near <= 0.0 || gap.norm_squared() >= near * near {
                            continue;
                        }
                        place_own(ws);
                        self.place_group(*robot, 1, h, ws);
                        let other_centre = Vector3::from(ws.group_centers[1][h]);
                        for i in range.clone() {
                            let c = Vector3::from(ws.centers[0][i]);
                            let r = radius(i);
                            // nor can this sphere come closer than the other group's ball
                            let near = best.0 + r + model.bounds[h].1;
                            if near <= 0.0 || (c - other_centre).norm_squared() >= near * near {
                                continue;
                            }
                            for j in others.clone() {
                                let r2 = model.spheres[j].2;
                                let delta = c - Vector3::from(ws.centers[1][j]);
                                // dist − r − r2 < best needs dist < best + r + r2
                                let near = best.0 + r + r2;
                                if near <= 0.0 || delta.norm_squared() >= near * near {
                                    continue;
                                }
                                let d = sphere_distance(&V3(delta.into()), &(r + r2))
                                    .expect(INFALLIBLE);
                                if d < best.0 {
                                    best = (d, i, j);
                                }
                            }
                        }
                    }
                }
                BodyPlan::Object { .. } => {
                    // a point is at least its distance to the box centre less |h| from the
                    // box: groups and spheres that far need no measuring
                    let b = PlacedBox::new(&ws.body_jets[1].iso, po.half);
                    let near = best.0 + br + b.reach;
                    if near > 0.0 && (bc - b.c).norm_squared() < near * near {
                        place_own(ws);
                        for i in range {
                            let c = Vector3::from(ws.centers[0][i]);
                            if let Some(d) = b.distance(&c, best.0 + radius(i)) {
                                if d - radius(i) < best.0 {
                                    best = (d - radius(i), i, 0);
                                }
                            }
                        }
                    }
                }
                BodyPlan::Obstacles(_) | BodyPlan::Table => {
                    for j in 0..ws.boxes.len() {
                        // a signed distance changes by at most the distance moved, so the
                        // distance of the ball's centre bounds every sphere of the group
                        match ws.boxes[j].distance(&bc, best.0 + br) {
                            Some(d) if d - br < best.0 => {}
                            _ => continue,
                        }
                        place_own(ws);
                        let b = &ws.boxes[j];
                        for i in range.clone() {
                            let c = Vector3::from(ws.centers[0][i]);
                            let r = radius(i);
                            if let Some(d) = b.distance(&c, best.0 + r) {
                                if d - r < best.0 {
                                    best = (d - r, i, j);
                                }
                            }
                        }
                    }
                }
            }
            out[row] = margin - best.0;
            let Some(j) = jac.as_deref_mut() else {
                continue;
            };
            let (_, i, k) = best;
            if i == usize::MAX || out[row] < ws.row_floor {
                continue;
            }
            let jrow = &mut j[row * n..(row + 1) * n];
            let c = Vector3::from(ws.centers[0][i]);
            // the distance's gradient w.r.t. the sphere centre
            let g = match &bodies[p.other] {
                BodyPlan::Robot { .. } => sphere_gradient(&(c - Vector3::from(ws.centers[1][k]))),
                BodyPlan::Object { .. } => {
                    PlacedBox::new(&ws.body_jets[1].iso, po.half).gradient(&c)
                }
                _ => ws.boxes[k].gradient(&c),
            };
            // d(margin − d) = −g · (motion of the sphere centre − motion of the other point)
            self.add_point_motion(side, 0, i, &c, -g, ws, jrow);
            match &bodies[p.other] {
                BodyPlan::Robot { .. } => {
                    let c2 = Vector3::from(ws.centers[1][k]);
                    self.add_point_motion(&bodies[p.other], 1, k, &c2, g, ws, jrow);
                }
                BodyPlan::Object { .. } => {
                    // the box moves: its point under the sphere centre moves rigidly with it
                    self.add_point_motion(&bodies[p.other], 1, usize::MAX, &c, g, ws, jrow);
                }
                _ => {}
            }
        }
    }

    /// Adds `g · (velocity of point c)` per coordinate, for a point moving with sphere `i` of
    /// a robot body (its link) or rigidly with an object body, from workspace slot `slot`.
    #[allow(clippy::too_many_arguments)]
    fn add_point_motion(
        &self,
        body: &BodyPlan,
        slot: usize,
        i: usize,
        c: &Vector3<f64>,
        g: Vector3<f64>,
        ws: &mut Workspace,
        row: &mut [f64],
    ) {
        let (d, origin) = match body {
            BodyPlan::Robot { robot, q, base } => {
                let link = self.spheres[*robot].spheres[i].0;
                let jet = if slot == 0 {
                    &mut ws.link_jet
                } else {
                    &mut ws.link_jet2
                };
                jet.fill([0.0; 6]);
                let fk = &ws.fk[slot];
                self.robots[*robot].link_jacobian(link, fk, q.local, base.map(|s| s.local), jet);
                (&*jet, fk[link].translation.vector)
            }
            BodyPlan::Object { .. } => {
                let jet = &ws.body_jets[slot];
                (&jet.d, jet.iso.translation.vector)
            }
            _ => return,
        };
        let arm = c - origin;
        for (r, t) in row.iter_mut().zip(d.iter()) {
            *r += g.dot(&(v3(t) + w3(t).cross(&arm)));
        }
    }
}
