//! Panda inverse kinematics as `Residuals`, for testing and benchmarking the projection
//! without the problem features: TCP pose = target (6 eq rows), joint limits (14 ineq rows).
//! Jacobian by central finite differences of our forward kinematics.

use dgcs::geometry::robot::Robot;
use dgcs::project::Residuals;
use nalgebra::{Isometry3, Vector3};

pub struct PandaIk {
    pub robot: Robot,
    pub tcp: usize,
    pub target: Isometry3<f64>,
    frames: Vec<Isometry3<f64>>,
    q: Vec<f64>,
    plus: Vec<f64>,
    minus: Vec<f64>,
}

pub fn panda() -> Robot {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("problems/panda/panda.urdf");
    Robot::from_urdf_file(&path).expect("panda.urdf loads")
}

impl PandaIk {
    pub fn new(robot: Robot, target: Isometry3<f64>) -> PandaIk {
        let tcp = robot.link_index("panda_hand_tcp").expect("TCP link");
        PandaIk {
            robot,
            tcp,
            target,
            frames: Vec::new(),
            q: vec![0.0; 7],
            plus: vec![0.0; 6],
            minus: vec![0.0; 6],
        }
    }

    /// TCP pose at joints `q`.
    pub fn tcp_pose(&mut self, q: &[f64]) -> Isometry3<f64> {
        self.robot.forward_kinematics(q, &mut self.frames);
        self.frames[self.tcp]
    }

    fn pose_error(&mut self, q: &[f64], out: &mut [f64]) {
        let pose = self.tcp_pose(q);
        let dp: Vector3<f64> = pose.translation.vector - self.target.translation.vector;
        let mut dq = self.target.rotation.inverse() * pose.rotation;
        if dq.w < 0.0 {
            dq = nalgebra::UnitQuaternion::new_unchecked(-dq.into_inner());
        }
        out[..3].copy_from_slice(dp.as_slice());
        out[3] = 2.0 * dq.i;
        out[4] = 2.0 * dq.j;
        out[5] = 2.0 * dq.k;
    }
}

impl Residuals for PandaIk {
    fn n_x(&self) -> usize {
        7
    }
    fn n_eq(&self) -> usize {
        6
    }
    fn n_ineq(&self) -> usize {
        14
    }
    fn eval(&mut self, x: &[f64], phi: &mut [f64], jac: &mut [f64]) {
        self.pose_error(x, &mut phi[..6]);
        for (j, &(lo, hi)) in self.robot.limits.clone().iter().enumerate() {
            phi[6 + 2 * j] = lo - x[j];
            phi[7 + 2 * j] = x[j] - hi;
        }
        jac.fill(0.0);
        let h = 1e-6;
        let (mut plus, mut minus) = (
            std::mem::take(&mut self.plus),
            std::mem::take(&mut self.minus),
        );
        let mut q = std::mem::take(&mut self.q);
        for c in 0..7 {
            q.copy_from_slice(x);
            q[c] += h;
            self.pose_error(&q, &mut plus);
            q[c] -= 2.0 * h;
            self.pose_error(&q, &mut minus);
            for row in 0..6 {
                jac[row * 7 + c] = (plus[row] - minus[row]) / (2.0 * h);
            }
            jac[(6 + 2 * c) * 7 + c] = -1.0;
            jac[(7 + 2 * c) * 7 + c] = 1.0;
        }
        (self.plus, self.minus, self.q) = (plus, minus, q);
    }
    fn row_label(&self, row: usize) -> &str {
        if row < 6 {
            "reach"
        } else {
            "joint_limits"
        }
    }
}
