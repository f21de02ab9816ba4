//! f64 kinematics with exact first derivatives: forward kinematics with the geometric
//! Jacobian of any link, and pose expressions carried with their motion per coordinate.
//!
//! A derivative of a pose is a [`Twist`]: the world-frame velocity of the pose's origin and its
//! world-frame angular velocity, per local coordinate of the constraint being evaluated.

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3};

use crate::geometry::robot::{JointMotion, Robot};

/// (linear velocity of the origin, angular velocity), both in the world frame.
pub(crate) type Twist = [f64; 6];

pub(crate) fn v3(t: &Twist) -> Vector3<f64> {
    Vector3::new(t[0], t[1], t[2])
}

pub(crate) fn w3(t: &Twist) -> Vector3<f64> {
    Vector3::new(t[3], t[4], t[5])
}

pub(crate) fn twist(v: Vector3<f64>, w: Vector3<f64>) -> Twist {
    [v.x, v.y, v.z, w.x, w.y, w.z]
}

/// Planar pose (x, y, θ) lifted to 3-D at height z (a mobile base stands at z = 0).
pub(crate) fn planar_isometry(x: f64, y: f64, theta: f64, z: f64) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(x, y, z),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), theta),
    )
}

/// A pose and its twist per local coordinate.
#[derive(Debug, Clone)]
pub(crate) struct PoseJet {
    pub iso: Isometry3<f64>,
    pub d: Vec<Twist>,
}

impl PoseJet {
    pub fn new(n: usize) -> PoseJet {
        PoseJet {
            iso: Isometry3::identity(),
            d: vec![[0.0; 6]; n],
        }
    }

    /// A pose that no coordinate moves.
    pub fn set_const(&mut self, iso: Isometry3<f64>, want_d: bool) {
        self.iso = iso;
        if want_d {
            self.d.fill([0.0; 6]);
        }
    }

    /// Pose of an SE3 variable stored as x y z qw qx qy qz; the quaternion is normalized here,
    /// so derivatives are w.r.t. the raw stored coordinates. `at` is the local offset.
    pub fn set_se3(&mut self, c: &[f64], at: usize, want_d: bool) {
        let raw = Quaternion::new(c[3], c[4], c[5], c[6]);
        let norm = raw.norm();
        let q = UnitQuaternion::new_unchecked(raw / norm);
        self.iso = Isometry3::from_parts(Translation3::new(c[0], c[1], c[2]), q);
        if !want_d {
            return;
        }
        self.d.fill([0.0; 6]);
        for k in 0..3 {
            self.d[at + k][k] = 1.0;
        }
        // ω = 2 vec(dq̂ ⊗ q̂*) with dq̂ = (I - q̂q̂ᵀ) dc / |c|; the q̂ part has no vector part.
        let (w, u) = (q.w, q.imag());
        let s = 2.0 / norm;
        self.d[at + 3] = twist(Vector3::zeros(), -u * s);
        for i in 0..3 {
            let e = Vector3::ith(i, 1.0);
            self.d[at + 4 + i] = twist(Vector3::zeros(), (e * w - e.cross(&u)) * s);
        }
    }

    /// Pose of an SE2 variable (x, y, θ) on the plane z = 0.
    pub fn set_se2(&mut self, c: &[f64], at: usize, want_d: bool) {
        self.iso = planar_isometry(c[0], c[1], c[2], 0.0);
        if !want_d {
            return;
        }
        self.d.fill([0.0; 6]);
        self.d[at][0] = 1.0;
        self.d[at + 1][1] = 1.0;
        self.d[at + 2][5] = 1.0;
    }

    /// self = a · self (in place: each coordinate's twist needs only its own columns).
    pub fn compose_left(&mut self, a: &PoseJet, want_d: bool) {
        let rb = a.iso.rotation * self.iso.translation.vector;
        self.iso = a.iso * self.iso;
        if !want_d {
            return;
        }
        let r = a.iso.rotation;
        for (o, da) in self.d.iter_mut().zip(&a.d) {
            let wa = w3(da);
            *o = twist(v3(da) + wa.cross(&rb) + r * v3(o), wa + r * w3(o));
        }
    }

    /// self = self⁻¹.
    pub fn invert(&mut self, want_d: bool) {
        let rt = self.iso.rotation.inverse();
        let p = self.iso.translation.vector;
        self.iso = self.iso.inverse();
        if !want_d {
            return;
        }
        for o in self.d.iter_mut() {
            let w = w3(o);
            *o = twist(rt * (w.cross(&p) - v3(o)), -(rt * w));
        }
    }
}

/// A robot prepared for fast kinematics: for each link, the movable links on its root path.
#[derive(Debug, Clone)]
pub(crate) struct Kinematics {
    pub robot: Robot,
    /// The name the problem gives the robot (fixed bases are looked up by it in the scene).
    pub name: String,
    pub mobile: bool,
    chains: Vec<Vec<usize>>,
    /// Unique to this model (its clones share it): the key of its [`FkCache`] entries.
    id: u64,
}

/// Link poses of the last few forward kinematics computed. Within one evaluation the pose
/// equalities and the collision rows of one configuration need the same link poses (on
/// Handover each arm's twice per evaluation). An entry is reused only for the same robot
/// model, bit-identical joints and base, so a hit returns exactly what
/// [`Kinematics::fk`] would compute.
#[derive(Debug, Clone, Default)]
pub(crate) struct FkCache {
    entries: Vec<FkEntry>,
    /// The entry a miss overwrites once all are in use.
    next: usize,
}

#[derive(Debug, Clone)]
struct FkEntry {
    /// The robot model's [`Kinematics::id`].
    robot: u64,
    q: Vec<f64>,
    base: [f64; 7],
    poses: Vec<Isometry3<f64>>,
}

/// More entries than a problem has configurations read in one evaluation.
const FK_CACHE_ENTRIES: usize = 8;

fn base_key(base: &Isometry3<f64>) -> [f64; 7] {
    let (t, r) = (base.translation.vector, base.rotation.coords);
    [t.x, t.y, t.z, r.w, r.x, r.y, r.z]
}

/// Bitwise equality, so that −0.0 and 0.0 differ and a NaN input never matches.
fn same_bits(a: &[f64], b: &[f64]) -> bool {
    a.len() == b.len()
        && a.iter()
            .zip(b)
            .all(|(x, y)| x.to_bits() == y.to_bits() && !x.is_nan())
}

impl FkCache {
    /// The world poses of all links of `kin` at joints `q` with the root at `base`.
    pub fn poses(
        &mut self,
        kin: &Kinematics,
        q: &[f64],
        base: &Isometry3<f64>,
    ) -> &[Isometry3<f64>] {
        let (robot, key) = (kin.id, base_key(base));
        let hit = self
            .entries
            .iter()
            .position(|e| e.robot == robot && same_bits(&e.q, q) && same_bits(&e.base, &key));
        let i = match hit {
            Some(i) => return &self.entries[i].poses,
            None if self.entries.len() < FK_CACHE_ENTRIES => {
                self.entries.push(FkEntry {
                    robot,
                    q: Vec::new(),
                    base: key,
                    poses: Vec::new(),
                });
                self.entries.len() - 1
            }
            None => {
                let i = self.next;
                self.next = (i + 1) % FK_CACHE_ENTRIES;
                i
            }
        };
        let e = &mut self.entries[i];
        e.robot = robot;
        e.base = key;
        e.q.clear();
        e.q.extend_from_slice(q);
        e.poses.resize(kin.robot.links.len(), Isometry3::identity());
        kin.fk(q, base, &mut e.poses);
        &e.poses
    }
}

impl Kinematics {
    pub fn new(robot: Robot, name: String, mobile: bool) -> Kinematics {
        let mut chains: Vec<Vec<usize>> = Vec::with_capacity(robot.links.len());
        for (i, link) in robot.links.iter().enumerate() {
            let mut chain = link.parent.map_or_else(Vec::new, |p| chains[p].clone());
            if link.q_index.is_some() {
                chain.push(i);
            }
            chains.push(chain);
        }
        static MODELS: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
        Kinematics {
            robot,
            name,
            mobile,
            chains,
            id: MODELS.fetch_add(1, std::sync::atomic::Ordering::Relaxed),
        }
    }

    /// World poses of all links at joints `q` with the root at `base`. `out` must have one
    /// entry per link (no allocation here).
    pub fn fk(&self, q: &[f64], base: &Isometry3<f64>, out: &mut [Isometry3<f64>]) {
        for (i, link) in self.robot.links.iter().enumerate() {
            let parent = link.parent.map_or(base, |p| &out[p]);
            let mut pose = parent * link.origin;
            if let Some(k) = link.q_index {
                match link.motion {
                    JointMotion::Fixed => {}
                    JointMotion::Revolute { axis } => {
                        pose.rotation *= UnitQuaternion::from_axis_angle(&axis, q[k]);
                    }
                    JointMotion::Prismatic { axis } => {
                        pose.translation.vector += pose.rotation * (axis.into_inner() * q[k]);
                    }
                }
            }
            out[i] = pose;
        }
    }

    /// Twist of `link` per coordinate, added into `d`: joints at local offset `q_at`, the SE2
    /// base (if mobile) at `base_at`. `fk` are world link poses from [`Kinematics::fk`].
    pub fn link_jacobian(
        &self,
        link: usize,
        fk: &[Isometry3<f64>],
        q_at: usize,
        base_at: Option<usize>,
        d: &mut [Twist],
    ) {
        let p = fk[link].translation.vector;
        for &j in &self.chains[link] {
            let l = &self.robot.links[j];
            let k = l.q_index.expect("chains hold movable links");
            let col = &mut d[q_at + k];
            match l.motion {
                JointMotion::Fixed => {}
                JointMotion::Revolute { axis } => {
                    let a = fk[j].rotation * axis.into_inner();
                    let v = a.cross(&(p - fk[j].translation.vector));
                    add_twist(col, v, a);
                }
                JointMotion::Prismatic { axis } => {
                    add_twist(col, fk[j].rotation * axis.into_inner(), Vector3::zeros());
                }
            }
        }
        if let Some(b) = base_at {
            // base (x, y, θ): the root turns about world z through the base origin
            d[b][0] += 1.0;
            d[b + 1][1] += 1.0;
            let arm = p - fk[0].translation.vector;
            add_twist(&mut d[b + 2], Vector3::z().cross(&arm), Vector3::z());
        }
    }
}

fn add_twist(t: &mut Twist, v: Vector3<f64>, w: Vector3<f64>) {
    for i in 0..3 {
        t[i] += v[i];
        t[3 + i] += w[i];
    }
}
