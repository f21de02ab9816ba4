//! The scalar algebra every constraint kind is written in once ([`Real`]), with vectors,
//! quaternions and poses over it, and the scalars it runs on: `f64` (values), the recording
//! scalar of `record.rs` (the tape the exact Jacobian replays), [`Dual`] (values with exact
//! first derivatives, forward mode: the collision distances' gradients) and the batched candle
//! scalar of `batch.rs` (values differentiable by autograd). A formula written over `R: Real`
//! is therefore the f64 value, the exact Jacobian and the training loss at once.
//!
//! Operations return a `Result` so the batched scalar can fail; the f64 and dual scalars
//! never do, and their error type is `Infallible` (no cost at all).

use std::convert::Infallible;

/// The result of an operation on scalars `R`.
pub(crate) type Res<T, R> = std::result::Result<T, <R as Real>::Error>;

/// A scalar a constraint formula computes with.
pub(crate) trait Real: Clone + Sized {
    type Error;
    /// A constant (no derivative).
    fn c(v: f64) -> Self;
    fn add(&self, o: &Self) -> Res<Self, Self>;
    fn mul(&self, o: &Self) -> Res<Self, Self>;
    fn neg(&self) -> Res<Self, Self>;
    fn scale(&self, s: f64) -> Res<Self, Self>;
    fn abs(&self) -> Res<Self, Self>;
    fn relu(&self) -> Res<Self, Self>;
    /// √ with a zero (not infinite) derivative at 0.
    fn sqrt(&self) -> Res<Self, Self>;
    fn sin(&self) -> Res<Self, Self>;
    fn cos(&self) -> Res<Self, Self>;
    /// 1 where `self >= o`, else 0, with no derivative: a discrete choice written as a mask,
    /// so every evaluation makes the same choice without branching on values.
    fn ge(&self, o: &Self) -> Res<Self, Self>;

    fn sub(&self, o: &Self) -> Res<Self, Self> {
        self.add(&o.neg()?)
    }
    /// `self + v` for a constant `v`.
    fn plus(&self, v: f64) -> Res<Self, Self> {
        self.add(&Self::c(v))
    }
    /// max(a, b) = b + relu(a − b): b's derivative where they tie.
    fn max(&self, o: &Self) -> Res<Self, Self> {
        o.add(&self.sub(o)?.relu()?)
    }
    /// min(self, 0) = −relu(−self).
    fn min0(&self) -> Res<Self, Self> {
        self.neg()?.relu()?.neg()
    }
    /// Axis `m` of `q`'s rotation where the scalar already holds it (a recorded pose read
    /// keeps its axes as leaves); `None`: compute it from the quaternion.
    fn known_axis(_q: &Quat<Self>, _m: usize) -> Option<V3<Self>> {
        None
    }
}

impl Real for f64 {
    type Error = Infallible;
    #[inline]
    fn c(v: f64) -> f64 {
        v
    }
    #[inline]
    fn add(&self, o: &f64) -> Res<f64, f64> {
        Ok(self + o)
    }
    #[inline]
    fn mul(&self, o: &f64) -> Res<f64, f64> {
        Ok(self * o)
    }
    #[inline]
    fn neg(&self) -> Res<f64, f64> {
        Ok(-self)
    }
    #[inline]
    fn scale(&self, s: f64) -> Res<f64, f64> {
        Ok(self * s)
    }
    #[inline]
    fn abs(&self) -> Res<f64, f64> {
        Ok(f64::abs(*self))
    }
    #[inline]
    fn relu(&self) -> Res<f64, f64> {
        Ok(f64::max(*self, 0.0))
    }
    #[inline]
    fn sqrt(&self) -> Res<f64, f64> {
        Ok(f64::sqrt(*self))
    }
    #[inline]
    fn sin(&self) -> Res<f64, f64> {
        Ok(f64::sin(*self))
    }
    #[inline]
    fn cos(&self) -> Res<f64, f64> {
        Ok(f64::cos(*self))
    }
    #[inline]
    fn ge(&self, o: &f64) -> Res<f64, f64> {
        Ok(if self >= o { 1.0 } else { 0.0 })
    }
    #[inline]
    fn sub(&self, o: &f64) -> Res<f64, f64> {
        Ok(self - o)
    }
    #[inline]
    fn max(&self, o: &f64) -> Res<f64, f64> {
        Ok(if self > o { *self } else { *o })
    }
    #[inline]
    fn min0(&self) -> Res<f64, f64> {
        Ok(f64::min(*self, 0.0))
    }
}

/// A value with its derivatives along `N` input directions (forward-mode dual number).
/// Constants are marked, and folded as the batched scalar folds them (× 0, × 1, + c), so the
/// unit vectors and masks of a formula cost no derivative arithmetic.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Dual<const N: usize> {
    pub v: f64,
    pub g: [f64; N],
    /// Whether every derivative is zero.
    constant: bool,
}

impl<const N: usize> Dual<N> {
    /// The input direction `k` itself: value `v`, derivative 1 along `k`.
    #[inline(always)]
    pub fn seed(v: f64, k: usize) -> Dual<N> {
        let mut g = [0.0; N];
        g[k] = 1.0;
        Dual {
            v,
            g,
            constant: false,
        }
    }

    /// Value `v` with derivatives `g`.
    #[inline(always)]
    pub fn new(v: f64, g: [f64; N]) -> Dual<N> {
        Dual {
            v,
            g,
            constant: false,
        }
    }

    /// `f(v)` with derivative `df · self'`.
    #[inline(always)]
    fn chain(&self, v: f64, df: f64) -> Dual<N> {
        if self.constant {
            return Dual::c(v);
        }
        Dual {
            v,
            g: self.g.map(|g| g * df),
            constant: false,
        }
    }
}

impl<const N: usize> Real for Dual<N> {
    type Error = Infallible;
    #[inline(always)]
    fn c(v: f64) -> Self {
        Dual {
            v,
            g: [0.0; N],
            constant: true,
        }
    }
    #[inline(always)]
    fn add(&self, o: &Self) -> Res<Self, Self> {
        if o.constant {
            return self.plus(o.v);
        }
        if self.constant {
            return o.plus(self.v);
        }
        let mut g = self.g;
        for (a, b) in g.iter_mut().zip(&o.g) {
            *a += b;
        }
        Ok(Dual::new(self.v + o.v, g))
    }
    #[inline(always)]
    fn sub(&self, o: &Self) -> Res<Self, Self> {
        if o.constant {
            return self.plus(-o.v);
        }
        if self.constant {
            return Ok(o.chain(self.v - o.v, -1.0));
        }
        let mut g = self.g;
        for (a, b) in g.iter_mut().zip(&o.g) {
            *a -= b;
        }
        Ok(Dual::new(self.v - o.v, g))
    }
    #[inline(always)]
    fn mul(&self, o: &Self) -> Res<Self, Self> {
        if o.constant {
            return self.scale(o.v);
        }
        if self.constant {
            return o.scale(self.v);
        }
        let mut g = [0.0; N];
        for (k, gk) in g.iter_mut().enumerate() {
            *gk = self.g[k] * o.v + o.g[k] * self.v;
        }
        Ok(Dual::new(self.v * o.v, g))
    }
    #[inline(always)]
    fn neg(&self) -> Res<Self, Self> {
        Ok(self.chain(-self.v, -1.0))
    }
    #[inline(always)]
    fn scale(&self, s: f64) -> Res<Self, Self> {
        Ok(if s == 0.0 {
            Dual::c(0.0)
        } else if s == 1.0 {
            *self
        } else {
            self.chain(self.v * s, s)
        })
    }
    #[inline(always)]
    fn plus(&self, v: f64) -> Res<Self, Self> {
        Ok(Dual {
            v: self.v + v,
            ..*self
        })
    }
    #[inline(always)]
    fn abs(&self) -> Res<Self, Self> {
        Ok(self.chain(self.v.abs(), sign(self.v)))
    }
    #[inline(always)]
    fn relu(&self) -> Res<Self, Self> {
        Ok(if self.v > 0.0 { *self } else { Dual::c(0.0) })
    }
    #[inline(always)]
    fn sqrt(&self) -> Res<Self, Self> {
        let s = self.v.sqrt();
        Ok(if self.v > 0.0 {
            self.chain(s, 0.5 / s)
        } else {
            Dual::c(s)
        })
    }
    #[inline(always)]
    fn sin(&self) -> Res<Self, Self> {
        Ok(self.chain(self.v.sin(), self.v.cos()))
    }
    #[inline(always)]
    fn cos(&self) -> Res<Self, Self> {
        Ok(self.chain(self.v.cos(), -self.v.sin()))
    }
    #[inline(always)]
    fn ge(&self, o: &Self) -> Res<Self, Self> {
        Ok(Dual::c(if self.v >= o.v { 1.0 } else { 0.0 }))
    }
    #[inline(always)]
    fn max(&self, o: &Self) -> Res<Self, Self> {
        Ok(if self.v > o.v { *self } else { *o })
    }
    #[inline(always)]
    fn min0(&self) -> Res<Self, Self> {
        Ok(if self.v < 0.0 { *self } else { Dual::c(0.0) })
    }
}

/// The sign of `v`, 0 at 0 (the derivative `abs` takes, as candle does).
pub(crate) fn sign(v: f64) -> f64 {
    if v > 0.0 {
        1.0
    } else if v < 0.0 {
        -1.0
    } else {
        0.0
    }
}

#[derive(Debug, Clone)]
pub(crate) struct V3<R>(pub [R; 3]);

/// A rotation as a unit quaternion (w, x, y, z).
#[derive(Debug, Clone)]
pub(crate) struct Quat<R>(pub [R; 4]);

#[derive(Debug, Clone)]
pub(crate) struct Pose<R> {
    pub p: V3<R>,
    pub q: Quat<R>,
}

fn try3<R: Real>(a: [Res<R, R>; 3]) -> Res<[R; 3], R> {
    let [a, b, c] = a;
    Ok([a?, b?, c?])
}

impl<R: Real> V3<R> {
    #[inline]
    pub fn c(v: [f64; 3]) -> V3<R> {
        V3(v.map(R::c))
    }
    #[inline]
    pub fn add(&self, o: &V3<R>) -> Res<V3<R>, R> {
        let [a, b, c] = &self.0;
        Ok(V3(try3([a.add(&o.0[0]), b.add(&o.0[1]), c.add(&o.0[2])])?))
    }
    #[inline]
    pub fn sub(&self, o: &V3<R>) -> Res<V3<R>, R> {
        let [a, b, c] = &self.0;
        Ok(V3(try3([a.sub(&o.0[0]), b.sub(&o.0[1]), c.sub(&o.0[2])])?))
    }
    #[inline]
    pub fn scale(&self, s: &R) -> Res<V3<R>, R> {
        let [a, b, c] = &self.0;
        Ok(V3(try3([a.mul(s), b.mul(s), c.mul(s)])?))
    }
    #[inline]
    pub fn dot(&self, o: &V3<R>) -> Res<R, R> {
        self.0[0]
            .mul(&o.0[0])?
            .add(&self.0[1].mul(&o.0[1])?)?
            .add(&self.0[2].mul(&o.0[2])?)
    }
    #[inline]
    pub fn cross(&self, o: &V3<R>) -> Res<V3<R>, R> {
        let [a, b, c] = &self.0;
        let [d, e, f] = &o.0;
        Ok(V3([
            b.mul(f)?.sub(&c.mul(e)?)?,
            c.mul(d)?.sub(&a.mul(f)?)?,
            a.mul(e)?.sub(&b.mul(d)?)?,
        ]))
    }
    /// The vector's coordinates in the frame whose axes are `axes`' columns.
    #[inline]
    pub fn in_frame(&self, axes: &nalgebra::Matrix3<f64>) -> Res<V3<R>, R> {
        let coordinate = |i: usize| -> Res<R, R> {
            let mut acc = R::c(0.0);
            for (j, v) in self.0.iter().enumerate() {
                acc = acc.add(&v.scale(axes[(j, i)])?)?;
            }
            Ok(acc)
        };
        Ok(V3([coordinate(0)?, coordinate(1)?, coordinate(2)?]))
    }
}

impl<R: Real> Quat<R> {
    #[inline]
    pub fn c(q: nalgebra::UnitQuaternion<f64>) -> Quat<R> {
        Quat([R::c(q.w), R::c(q.i), R::c(q.j), R::c(q.k)])
    }
    #[inline]
    pub fn imag(&self) -> V3<R> {
        V3([self.0[1].clone(), self.0[2].clone(), self.0[3].clone()])
    }
    #[inline]
    pub fn conj(&self) -> Res<Quat<R>, R> {
        let [w, x, y, z] = &self.0;
        Ok(Quat([w.clone(), x.neg()?, y.neg()?, z.neg()?]))
    }
    /// Hamilton product self ⊗ o.
    #[inline]
    pub fn mul(&self, o: &Quat<R>) -> Res<Quat<R>, R> {
        let [aw, ax, ay, az] = &self.0;
        let [bw, bx, by, bz] = &o.0;
        let sum = |t: [(&R, &R, f64); 4]| -> Res<R, R> {
            let mut acc = R::c(0.0);
            for (a, b, s) in t {
                let p = a.mul(b)?;
                acc = if s > 0.0 { acc.add(&p)? } else { acc.sub(&p)? };
            }
            Ok(acc)
        };
        Ok(Quat([
            sum([
                (aw, bw, 1.0),
                (ax, bx, -1.0),
                (ay, by, -1.0),
                (az, bz, -1.0),
            ])?,
            sum([(aw, bx, 1.0), (ax, bw, 1.0), (ay, bz, 1.0), (az, by, -1.0)])?,
            sum([(aw, by, 1.0), (ax, bz, -1.0), (ay, bw, 1.0), (az, bx, 1.0)])?,
            sum([(aw, bz, 1.0), (ax, by, 1.0), (ay, bx, -1.0), (az, bw, 1.0)])?,
        ]))
    }
    /// Rotates v: v + w t + u × t with t = 2 u × v.
    #[inline]
    pub fn rotate(&self, v: &V3<R>) -> Res<V3<R>, R> {
        let u = self.imag();
        let t = u.cross(v)?.scale(&R::c(2.0))?;
        v.add(&t.scale(&self.0[0])?)?.add(&u.cross(&t)?)
    }
    /// Column m of the rotation matrix.
    #[inline]
    pub fn axis(&self, m: usize) -> Res<V3<R>, R> {
        if let Some(a) = R::known_axis(self, m) {
            return Ok(a);
        }
        let mut e = [0.0; 3];
        e[m] = 1.0;
        self.rotate(&V3::c(e))
    }
    #[inline]
    pub fn about_z(angle: &R) -> Res<Quat<R>, R> {
        let half = angle.scale(0.5)?;
        Ok(Quat([half.cos()?, R::c(0.0), R::c(0.0), half.sin()?]))
    }
}

impl<R: Real> Pose<R> {
    #[inline]
    pub fn c(iso: &nalgebra::Isometry3<f64>) -> Pose<R> {
        let t = iso.translation.vector;
        Pose {
            p: V3::c([t.x, t.y, t.z]),
            q: Quat::c(iso.rotation),
        }
    }
    #[inline]
    pub fn compose(&self, o: &Pose<R>) -> Res<Pose<R>, R> {
        Ok(Pose {
            p: self.p.add(&self.q.rotate(&o.p)?)?,
            q: self.q.mul(&o.q)?,
        })
    }
    #[inline]
    pub fn inverse(&self) -> Res<Pose<R>, R> {
        let qi = self.q.conj()?;
        let p = qi.rotate(&self.p)?;
        Ok(Pose {
            p: V3([p.0[0].neg()?, p.0[1].neg()?, p.0[2].neg()?]),
            q: qi,
        })
    }
    #[inline]
    pub fn planar(x: R, y: R, theta: &R, z: R) -> Res<Pose<R>, R> {
        Ok(Pose {
            p: V3([x, y, z]),
            q: Quat::about_z(theta)?,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The dual derivative of a formula matches its central difference.
    #[test]
    fn dual_derivatives_match_finite_differences() {
        let f = |x: &[Dual<2>; 2]| -> Res<Dual<2>, Dual<2>> {
            let q = Quat([x[0].cos()?, x[1], x[0].sin()?, Dual::c(0.3)]);
            let v = q.rotate(&V3::c([0.2, -0.5, 1.0]))?;
            v.dot(&v)?.sqrt()?.mul(&x[1].abs()?)?.max(&x[0])
        };
        let at = [0.7, -0.4];
        let d = f(&[Dual::seed(at[0], 0), Dual::seed(at[1], 1)]).expect("dual");
        for k in 0..2 {
            let h = 1e-6;
            let shifted = |s: f64| {
                let mut y = at;
                y[k] += s;
                f(&[Dual::c(y[0]), Dual::c(y[1])]).expect("value").v
            };
            let fd = (shifted(h) - shifted(-h)) / (2.0 * h);
            assert!(
                (d.g[k] - fd).abs() < 1e-7,
                "direction {k}: {} vs {fd}",
                d.g[k]
            );
        }
    }
}
