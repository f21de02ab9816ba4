//! Training tensors: the dataset's solutions (the marginals each factor trains on), the
//! pooled scene images (cached: the pooling has no parameters), and the per-coordinate scaling the networks work in.

use candle_core::{DType, Device, Tensor, D};
use serde::{Deserialize, Serialize};

use super::nets::{n_patches, pool, IMAGE_C, IMAGE_H, IMAGE_W};
use super::spec::{FactorSpec, ModelSpec, Slot, SlotKind};
use super::{LearnError, Result};
use crate::geometry::image::ImageView;

/// Makes a stored assignment canonical: unit quaternions with qw ≥ 0 (q and −q are the same
/// rotation; one sign keeps the data distribution from having two copies of every mode).
pub fn canonicalize(x: &mut [f64], quaternion_offsets: &[usize]) {
    for &o in quaternion_offsets {
        let q = &mut x[o..o + 4];
        let n = q.iter().map(|v| v * v).sum::<f64>().sqrt();
        let s = if q[0] < 0.0 { -1.0 } else { 1.0 } / n.max(1e-12);
        q.iter_mut().for_each(|v| *v *= s);
    }
}

/// Δ = a · b⁻¹ of the SE3 values at offsets `a` and `b` of x (x y z qw qx qy qz), in that
/// layout; `None` when either is not a pose.
pub(super) fn relative_pose(x: &[f64], a: usize, b: usize) -> Option<Vec<f64>> {
    use crate::geometry::image::pose_in;
    let d = pose_in(x, a)? * pose_in(x, b)?.inverse();
    let (t, q) = (d.translation.vector, d.rotation);
    Some(vec![t.x, t.y, t.z, q.w, q.i, q.j, q.k])
}

/// Per-coordinate statistics of x over the training data: mean and standard deviation (the
/// networks' scaling) and the range, which bounds the generators' outputs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Normalizer {
    pub mean: Vec<f32>,
    pub std: Vec<f32>,
    pub min: Vec<f32>,
    pub max: Vec<f32>,
    /// The frame targets' scaling per factor (by name), fitted on the data's targets.
    #[serde(default)]
    pub targets: std::collections::BTreeMap<String, TargetScale>,
    /// The scaling of the relative outputs Δ per factor (by name; 7 coordinates per
    /// [`Relative`](super::spec::Relative), in the spec's order), fitted on the data's Δ.
    #[serde(default, skip_serializing_if = "std::collections::BTreeMap::is_empty")]
    pub relative: std::collections::BTreeMap<String, Normalizer>,
}

/// How a factor's frame targets enter the networks: positions standardized with the data's
/// mean and standard deviation (a pick target spreads over ±10 cm, which unscaled is a weak
/// input next to standardized ones), rotation-matrix entries as they are (already in [−1, 1]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TargetScale {
    pub mean: Vec<f32>,
    pub std: Vec<f32>,
}

/// Smallest standard deviation a target position is divided by, metres.
const TARGET_STD_FLOOR: f64 = 0.01;

impl TargetScale {
    /// Fits on raw targets [N, 12·k] (position, then the rotation matrix's columns, per
    /// target).
    pub fn fit(targets: &Tensor) -> candle_core::Result<Self> {
        let rows = targets.to_dtype(DType::F64)?.to_vec2::<f64>()?;
        let width = targets.dim(1)?;
        let n = rows.len().max(1) as f64;
        let mut mean = vec![0.0f32; width];
        let mut std = vec![1.0f32; width];
        for c in 0..width {
            if c % super::spec::FRAME_TARGET_DIM >= 3 {
                continue;
            }
            let m = rows.iter().map(|r| r[c]).sum::<f64>() / n;
            let v = rows.iter().map(|r| (r[c] - m) * (r[c] - m)).sum::<f64>() / n;
            mean[c] = m as f32;
            std[c] = v.sqrt().max(TARGET_STD_FLOOR) as f32;
        }
        Ok(Self { mean, std })
    }
}

impl Normalizer {
    /// Fits on rows of x; coordinates that barely vary get a floor on their scale.
    pub fn fit(rows: &[Vec<f64>], dim: usize) -> Self {
        let n = rows.len().max(1) as f64;
        let mut mean = vec![0.0f64; dim];
        let mut min = vec![f64::INFINITY; dim];
        let mut max = vec![f64::NEG_INFINITY; dim];
        for r in rows {
            mean.iter_mut().zip(r).for_each(|(m, v)| *m += v / n);
            for (i, &v) in r.iter().enumerate() {
                min[i] = min[i].min(v);
                max[i] = max[i].max(v);
            }
        }
        let mut var = vec![0.0f64; dim];
        for r in rows {
            var.iter_mut()
                .zip(r.iter().zip(&mean))
                .for_each(|(s, (v, m))| *s += (v - m) * (v - m) / n);
        }
        let f = |v: &[f64]| v.iter().map(|&a| a as f32).collect::<Vec<f32>>();
        if rows.is_empty() {
            min.fill(0.0);
            max.fill(0.0);
        }
        Self {
            mean: f(&mean),
            std: var.iter().map(|&v| v.sqrt().max(1e-2) as f32).collect(),
            min: f(&min),
            max: f(&max),
            targets: Default::default(),
            relative: Default::default(),
        }
    }

    /// Fits the scaling of factor `f`'s relative outputs Δ = output · given⁻¹ on rows of x;
    /// `None` when it has none. Δ's quaternion takes the sign that makes its largest
    /// component positive, which is stable for the half turns between two grasps (qw ≈ 0).
    pub fn fit_relative(f: &FactorSpec, rows: &[Vec<f64>]) -> Option<Self> {
        if f.relative.is_empty() {
            return None;
        }
        let deltas: Vec<Vec<f64>> = rows
            .iter()
            .filter_map(|x| {
                let mut row = Vec::with_capacity(7 * f.relative.len());
                for r in &f.relative {
                    let (o, g) = (f.outputs[r.output].offset, f.given[r.given].offset);
                    let mut d = relative_pose(x, o, g)?;
                    let big = (3..7)
                        .max_by(|&a, &b| d[a].abs().total_cmp(&d[b].abs()))
                        .unwrap_or(3);
                    if d[big] < 0.0 {
                        d[3..].iter_mut().for_each(|v| *v = -*v);
                    }
                    row.extend(d);
                }
                Some(row)
            })
            .collect();
        Some(Self::fit(&deltas, 7 * f.relative.len()))
    }

    /// The bounds of coordinate `i` in standardized units: the data's range widened by a
    /// tenth of itself and a tenth of a standard deviation on each side, so the generator
    /// can reach every value the data holds but cannot extrapolate far beyond them.
    fn scaled_bounds(&self, i: usize) -> (f32, f32) {
        let lo = (self.min[i] - self.mean[i]) / self.std[i];
        let hi = (self.max[i] - self.mean[i]) / self.std[i];
        let widen = 0.1 * (hi - lo) + 0.1;
        (lo - widen, hi + widen)
    }
}

/// Slope of the bounded decoding outside the data's range: small enough that a generator
/// cannot extrapolate far (a raw output 100 standard deviations out lands 1 out), non-zero so
/// that the losses still pull it back.
const LEAK: f64 = 0.01;

/// How one output variable leaves the generator: which columns of its output it takes and
/// how they become data units.
enum Decode {
    /// Standardized coordinates through a leaky clamp to their bounds: the identity inside,
    /// slope [`LEAK`] outside (a squash such as tanh that bends inside the range too made
    /// the toy model of tests/learn.rs collapse its spread).
    Bounded {
        mean: Tensor,
        std: Tensor,
        lo: Tensor,
        hi: Tensor,
    },
    /// A quaternion: de-standardized, then normalized.
    Quaternion { mean: Tensor, std: Tensor },
    /// A heading from (cos, sin): atan2.
    Heading,
}

/// One piece of the generator's output: columns `at..at + len` decode to `dim` coordinates.
struct Piece {
    at: usize,
    len: usize,
    decode: Decode,
}

/// Moves one factor's variables between x (data units) and the networks' scaled coordinates.
pub struct FactorCodec {
    outputs: Vec<Slot>,
    given: Vec<Slot>,
    pieces: Vec<Piece>,
    out_mean: Tensor,
    out_std: Tensor,
    given_mean: Tensor,
    given_std: Tensor,
    /// The frame targets' scaling (mean, std) [1, 12·k]; None when the factor reads none.
    target_scale: Option<(Tensor, Tensor)>,
    /// Relative outputs: (first column of the output in the decoded row, offset in x of the
    /// conditioning pose it is relative to).
    relative: Vec<(usize, usize)>,
    /// Per relative output: its first column in the critic's view and the scaling (mean,
    /// std) [1, 3] of Δ's position, for a critic that reads Δ itself.
    relative_view: Vec<(usize, Tensor, Tensor)>,
    /// Whether the critic reads relative outputs as Δ ([`Self::with_delta_critic`]).
    delta_critic: bool,
    x_dim: usize,
}

impl FactorCodec {
    pub fn new(f: &FactorSpec, norm: &Normalizer, device: &Device) -> Result<Self> {
        let row = |vals: Vec<f32>| -> candle_core::Result<Tensor> {
            let n = vals.len();
            Tensor::from_vec(vals, (1, n), device)
        };
        let pick = |slots: &[Slot], v: &[f32]| -> candle_core::Result<Tensor> {
            row(slots
                .iter()
                .flat_map(|s| v[s.offset..s.offset + s.dim].iter().copied())
                .collect())
        };
        let range = |a: usize, n: usize, v: &[f32]| row(v[a..a + n].to_vec());
        let bounded = |norm: &Normalizer, a: usize, n: usize| -> candle_core::Result<Decode> {
            let (lo, hi): (Vec<f32>, Vec<f32>) = (a..a + n).map(|i| norm.scaled_bounds(i)).unzip();
            Ok(Decode::Bounded {
                mean: range(a, n, &norm.mean)?,
                std: range(a, n, &norm.std)?,
                lo: row(lo)?,
                hi: row(hi)?,
            })
        };
        let delta_scale = match f.relative.is_empty() {
            true => None,
            false => {
                let d = norm.relative.get(&f.name).ok_or_else(|| {
                    LearnError::Data(format!(
                        "factor `{}` gives outputs relative to its conditioning but the model \
                         has no scaling for them",
                        f.name
                    ))
                })?;
                if d.mean.len() != 7 * f.relative.len() {
                    return Err(LearnError::Data(format!(
                        "the relative-output scaling of factor `{}` has {} coordinates, its {} \
                         relative outputs need {}",
                        f.name,
                        d.mean.len(),
                        f.relative.len(),
                        7 * f.relative.len()
                    )));
                }
                Some(d)
            }
        };
        let mut pieces = Vec::new();
        let mut relative = Vec::new();
        let mut relative_view = Vec::new();
        let mut at = 0;
        let mut col = 0;
        let mut view_col = 0;
        for (i, s) in f.outputs.iter().enumerate() {
            let o = s.offset;
            let mut push = |len: usize, decode: Decode| {
                pieces.push(Piece { at, len, decode });
                at += len;
            };
            let rel = f.relative.iter().position(|r| r.output == i);
            match (s.kind, rel, delta_scale) {
                (SlotKind::Se3, Some(k), Some(d)) => {
                    let g = f.given.get(f.relative[k].given).ok_or_else(|| {
                        LearnError::Data(format!(
                            "factor `{}`: a relative output names conditioning variable {} of {}",
                            f.name,
                            f.relative[k].given,
                            f.given.len()
                        ))
                    })?;
                    relative.push((col, g.offset));
                    relative_view.push((
                        view_col,
                        range(7 * k, 3, &d.mean)?,
                        range(7 * k, 3, &d.std)?,
                    ));
                    push(3, bounded(d, 7 * k, 3)?);
                    push(
                        4,
                        Decode::Quaternion {
                            mean: range(7 * k + 3, 4, &d.mean)?,
                            std: range(7 * k + 3, 4, &d.std)?,
                        },
                    );
                }
                (SlotKind::Vector, ..) => push(s.dim, bounded(norm, o, s.dim)?),
                (SlotKind::Se3, ..) => {
                    push(3, bounded(norm, o, 3)?);
                    push(
                        4,
                        Decode::Quaternion {
                            mean: range(o + 3, 4, &norm.mean)?,
                            std: range(o + 3, 4, &norm.std)?,
                        },
                    );
                }
                (SlotKind::Se2, ..) => {
                    push(2, bounded(norm, o, 2)?);
                    push(2, Decode::Heading);
                }
            }
            col += s.dim;
            view_col += s.net_dim();
        }
        let target_scale = if f.targets.is_empty() {
            None
        } else {
            let ts = norm.targets.get(&f.name).ok_or_else(|| {
                LearnError::Data(format!(
                    "factor `{}` reads frame targets but the model has no scaling for them",
                    f.name
                ))
            })?;
            if ts.mean.len() != super::spec::FRAME_TARGET_DIM * f.targets.len()
                || ts.std.len() != ts.mean.len()
            {
                return Err(LearnError::Data(format!(
                    "the frame-target scaling of factor `{}` has {} coordinates, its {} \
                     targets need {}",
                    f.name,
                    ts.mean.len(),
                    f.targets.len(),
                    super::spec::FRAME_TARGET_DIM * f.targets.len()
                )));
            }
            Some((row(ts.mean.clone())?, row(ts.std.clone())?))
        };
        Ok(Self {
            target_scale,
            relative,
            relative_view,
            delta_critic: false,
            outputs: f.outputs.clone(),
            given: f.given.clone(),
            pieces,
            out_mean: pick(&f.outputs, &norm.mean)?,
            out_std: pick(&f.outputs, &norm.std)?,
            given_mean: pick(&f.given, &norm.mean)?,
            given_std: pick(&f.given, &norm.std)?,
            x_dim: norm.mean.len(),
        })
    }

    fn gather(slots: &[Slot], x: &Tensor) -> candle_core::Result<Tensor> {
        if slots.is_empty() {
            return Tensor::zeros((x.dim(0)?, 0), x.dtype(), x.device());
        }
        let parts = slots
            .iter()
            .map(|s| x.narrow(1, s.offset, s.dim))
            .collect::<candle_core::Result<Vec<_>>>()?;
        Tensor::cat(&parts, 1)
    }

    /// The factor's outputs taken from x [B, x_dim] (data units, f32).
    pub fn raw_outputs_of(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        Self::gather(&self.outputs, x)
    }

    /// A critic that reads each relative output as Δ = output · given⁻¹
    /// ([`crate::learn::RelativeCritic::Delta`]) instead of the output itself.
    pub fn with_delta_critic(mut self, on: bool) -> Self {
        self.delta_critic = on;
        self
    }

    /// The factor's outputs taken from x, as the critic reads them.
    pub fn critic_input_of(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        self.critic_view(&Self::gather(&self.outputs, x)?, x)
    }

    /// Output values `raw` in data units, for the rows `x` [B, x_dim] their conditioning
    /// comes from, as the critic reads them: scaled coordinates, each SE3 pose as scaled
    /// position and rotation matrix, each SE2 pose as scaled position and (cos θ, sin θ)
    /// ([`Slot::net_dim`]). With [`Self::with_delta_critic`] a relative output is read as
    /// Δ = output · given⁻¹, which the data hold near-fixed: as the absolute pose beside its
    /// conditioning, the critic would have to compose the two rotations to tell a Δ between
    /// two valid ones (a generator that averages them) from either.
    pub fn critic_view(&self, raw: &Tensor, x: &Tensor) -> candle_core::Result<Tensor> {
        let view = net_view(&self.outputs, raw, &self.out_mean, &self.out_std)?;
        if self.relative.is_empty() || !self.delta_critic {
            return Ok(view);
        }
        let width = view.dim(1)?;
        let mut cols = Vec::new();
        let mut at = 0;
        for (&(c, g), (v, mean, std)) in self.relative.iter().zip(&self.relative_view) {
            if *v > at {
                cols.push(view.narrow(1, at, v - at)?);
            }
            let (op, oq) = (raw.narrow(1, c, 3)?, raw.narrow(1, c + 3, 4)?);
            let (gp, gq) = (x.narrow(1, g, 3)?, x.narrow(1, g + 3, 4)?);
            let dq = quaternion_product(&oq, &conjugate(&gq)?)?;
            let dp = (op - rotate(&dq, &gp)?)?;
            cols.push(dp.broadcast_sub(mean)?.broadcast_div(std)?);
            cols.push(rotation_matrix(&dq)?);
            at = v + 12;
        }
        if at < width {
            cols.push(view.narrow(1, at, width - at)?);
        }
        Tensor::cat(&cols, 1)
    }

    /// The factor's conditioning variables taken from x, as the networks read them
    /// ([B, 0] when none).
    pub fn given_of(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        let g = Self::gather(&self.given, x)?;
        if g.dim(1)? == 0 {
            return Ok(g);
        }
        net_view(&self.given, &g, &self.given_mean, &self.given_std)
    }

    /// The conditioning as the networks read it: `given` ([`given_of`](Self::given_of)), then
    /// the raw frame targets [B, 12·k] (data units, from [`crate::learn::train::FrameTargets`])
    /// scaled by the data's statistics.
    pub fn with_targets(&self, given: Tensor, targets: &Tensor) -> candle_core::Result<Tensor> {
        let Some((mean, std)) = &self.target_scale else {
            return Err(candle_core::Error::Msg(
                "frame targets given to a factor that reads none".into(),
            ));
        };
        let t = targets
            .to_dtype(given.dtype())?
            .broadcast_sub(mean)?
            .broadcast_div(std)?;
        Tensor::cat(&[given, t], 1)
    }

    /// Generator output [B, out_gen_dim] → data units [B, out_dim]: bounded coordinates,
    /// unit quaternions, headings in (−π, π]; a relative output Δ composed with its
    /// conditioning pose, read from the rows `x` [B, x_dim] the outputs are for.
    pub fn decode(&self, y: &Tensor, x: &Tensor) -> candle_core::Result<Tensor> {
        let own = self.decode_own(y)?;
        if self.relative.is_empty() {
            return Ok(own);
        }
        let mut cols = Vec::new();
        let mut at = 0;
        for &(c, g) in &self.relative {
            if c > at {
                cols.push(own.narrow(1, at, c - at)?);
            }
            let (dp, dq) = (own.narrow(1, c, 3)?, own.narrow(1, c + 3, 4)?);
            let (gp, gq) = (x.narrow(1, g, 3)?, x.narrow(1, g + 3, 4)?);
            cols.push((dp + rotate(&dq, &gp)?)?);
            cols.push(quaternion_product(&dq, &gq)?);
            at = c + 7;
        }
        if at < own.dim(1)? {
            cols.push(own.narrow(1, at, own.dim(1)? - at)?);
        }
        Tensor::cat(&cols, 1)
    }

    fn decode_own(&self, y: &Tensor) -> candle_core::Result<Tensor> {
        let parts = self
            .pieces
            .iter()
            .map(|p| {
                let y = y.narrow(1, p.at, p.len)?;
                match &p.decode {
                    Decode::Bounded { mean, std, lo, hi } => {
                        let clamped = y.broadcast_maximum(lo)?.broadcast_minimum(hi)?;
                        let scaled = (&clamped + ((&y - &clamped)? * LEAK)?)?;
                        scaled.broadcast_mul(std)?.broadcast_add(mean)
                    }
                    Decode::Quaternion { mean, std } => {
                        let q = y.broadcast_mul(std)?.broadcast_add(mean)?;
                        let n = (q.sqr()?.sum_keepdim(1)? + 1e-12)?.sqrt()?;
                        q.broadcast_div(&n)
                    }
                    Decode::Heading => atan2(&y.narrow(1, 1, 1)?, &y.narrow(1, 0, 1)?),
                }
            })
            .collect::<candle_core::Result<Vec<_>>>()?;
        Tensor::cat(&parts, 1)
    }

    /// The generator output that decodes to `raw` (data units [B, out_dim]) for the rows
    /// `x`, the inverse of [`decode`](Self::decode) for values inside the bounds (outside,
    /// the nearest inside).
    pub fn encode(&self, raw: &Tensor, x: &Tensor) -> candle_core::Result<Tensor> {
        let mut raw = raw.clone();
        for &(c, g) in &self.relative {
            let (p, q) = (raw.narrow(1, c, 3)?, raw.narrow(1, c + 3, 4)?);
            let (gp, gq) = (x.narrow(1, g, 3)?, x.narrow(1, g + 3, 4)?);
            let dq = quaternion_product(&q, &conjugate(&gq)?)?;
            let dp = (p - rotate(&dq, &gp)?)?;
            let w = raw.dim(1)?;
            let mut cols = vec![raw.narrow(1, 0, c)?, dp, dq];
            if c + 7 < w {
                cols.push(raw.narrow(1, c + 7, w - c - 7)?);
            }
            raw = Tensor::cat(&cols, 1)?;
        }
        self.encode_own(&raw)
    }

    fn encode_own(&self, raw: &Tensor) -> candle_core::Result<Tensor> {
        let mut parts = Vec::new();
        let mut col = 0;
        for p in &self.pieces {
            let dim = if matches!(p.decode, Decode::Heading) {
                1
            } else {
                p.len
            };
            let v = raw.narrow(1, col, dim)?;
            col += dim;
            parts.push(match &p.decode {
                Decode::Bounded { mean, std, lo, hi } => {
                    let scaled = v.broadcast_sub(mean)?.broadcast_div(std)?;
                    let clamped = scaled.broadcast_maximum(lo)?.broadcast_minimum(hi)?;
                    // outside the bounds the decoder's slope is LEAK: undo it
                    (&clamped + ((scaled - &clamped)? / LEAK)?)?
                }
                Decode::Quaternion { mean, std } => v.broadcast_sub(mean)?.broadcast_div(std)?,
                Decode::Heading => Tensor::cat(&[v.cos()?, v.sin()?], 1)?,
            });
        }
        Tensor::cat(&parts, 1)
    }

    /// x with this factor's output coordinates replaced by `out` (data units), the rest kept.
    pub fn insert(&self, x: &Tensor, out: &Tensor) -> candle_core::Result<Tensor> {
        let mut slots: Vec<(usize, usize, usize)> = Vec::new(); // (offset, dim, column in out)
        let mut col = 0;
        for s in &self.outputs {
            slots.push((s.offset, s.dim, col));
            col += s.dim;
        }
        slots.sort();
        let mut parts = Vec::new();
        let mut at = 0;
        for (offset, dim, col) in slots {
            if offset > at {
                parts.push(x.narrow(1, at, offset - at)?);
            }
            parts.push(out.narrow(1, col, dim)?);
            at = offset + dim;
        }
        if at < self.x_dim {
            parts.push(x.narrow(1, at, self.x_dim - at)?);
        }
        Tensor::cat(&parts, D::Minus1)
    }
}

/// atan2(s, c) elementwise with its exact first derivative: the value is computed on the
/// host (candle has no atan2), and a term that is zero at the point carries the gradient
/// ∂θ/∂s = c/r², ∂θ/∂c = −s/r². The generator's loss needs only first derivatives.
fn atan2(s: &Tensor, c: &Tensor) -> candle_core::Result<Tensor> {
    let (s0, c0) = (s.detach(), c.detach());
    let sv = s0.to_dtype(DType::F64)?.flatten_all()?.to_vec1::<f64>()?;
    let cv = c0.to_dtype(DType::F64)?.flatten_all()?.to_vec1::<f64>()?;
    let theta: Vec<f64> = sv.iter().zip(&cv).map(|(s, c)| s.atan2(*c)).collect();
    let theta = Tensor::from_vec(theta, s.shape(), s.device())?.to_dtype(s.dtype())?;
    let r2 = ((c0.sqr()? + s0.sqr()?)? + 1e-12)?;
    // c0·s − s0·c is exactly 0 at (c0, s0): IEEE products commute.
    let zero = ((&c0 * s)? - (&s0 * c)?)?.broadcast_div(&r2)?;
    theta + zero
}

/// Variables `slots` (packed in `raw`, data units) as the networks read them: standardized
/// coordinates, except that an SE3 pose becomes its standardized position and its rotation
/// matrix, and an SE2 pose its standardized position and (cos θ, sin θ). The matrix is the
/// same for q and −q, so the data's quaternion signs (which flip at random for rotations
/// near 180°, e.g. every top grasp) do not split a mode in two; (cos θ, sin θ) keeps headings
/// on either side of ±π together.
fn net_view(
    slots: &[Slot],
    raw: &Tensor,
    mean: &Tensor,
    std: &Tensor,
) -> candle_core::Result<Tensor> {
    let scaled = raw.broadcast_sub(mean)?.broadcast_div(std)?;
    if slots.iter().all(|s| s.kind == SlotKind::Vector) {
        return Ok(scaled);
    }
    let mut parts = Vec::new();
    let mut at = 0;
    for s in slots {
        match s.kind {
            SlotKind::Se3 => {
                parts.push(scaled.narrow(1, at, 3)?);
                parts.push(rotation_matrix(&raw.narrow(1, at + 3, 4)?)?);
            }
            SlotKind::Se2 => {
                parts.push(scaled.narrow(1, at, 2)?);
                let theta = raw.narrow(1, at + 2, 1)?;
                parts.push(theta.cos()?);
                parts.push(theta.sin()?);
            }
            SlotKind::Vector => parts.push(scaled.narrow(1, at, s.dim)?),
        }
        at += s.dim;
    }
    Tensor::cat(&parts, 1)
}

/// Hamilton products a ⊗ b of quaternions [B, 4] (w x y z).
fn quaternion_product(a: &Tensor, b: &Tensor) -> candle_core::Result<Tensor> {
    let c = |t: &Tensor, i: usize| t.narrow(1, i, 1);
    let (aw, ax, ay, az) = (c(a, 0)?, c(a, 1)?, c(a, 2)?, c(a, 3)?);
    let (bw, bx, by, bz) = (c(b, 0)?, c(b, 1)?, c(b, 2)?, c(b, 3)?);
    let w = (((&aw * &bw)? - (&ax * &bx)?)? - ((&ay * &by)? + (&az * &bz)?)?)?;
    let x = (((&aw * &bx)? + (&ax * &bw)?)? + ((&ay * &bz)? - (&az * &by)?)?)?;
    let y = (((&aw * &by)? - (&ax * &bz)?)? + ((&ay * &bw)? + (&az * &bx)?)?)?;
    let z = (((&aw * &bz)? + (&ax * &by)?)? - ((&ay * &bx)? - (&az * &bw)?)?)?;
    Tensor::cat(&[w, x, y, z], 1)
}

fn conjugate(q: &Tensor) -> candle_core::Result<Tensor> {
    Tensor::cat(&[q.narrow(1, 0, 1)?, q.narrow(1, 1, 3)?.neg()?], 1)
}

/// Vectors v [B, 3] rotated by quaternions q [B, 4].
fn rotate(q: &Tensor, v: &Tensor) -> candle_core::Result<Tensor> {
    let b = q.dim(0)?;
    let m = rotation_matrix(q)?.reshape((b, 3, 3))?;
    m.matmul(&v.unsqueeze(2)?)?.squeeze(2)
}

/// Row-major rotation matrices [B, 9] of quaternions [B, 4] (w x y z, normalized here).
fn rotation_matrix(q: &Tensor) -> candle_core::Result<Tensor> {
    let n = (q.sqr()?.sum_keepdim(1)? + 1e-12)?.sqrt()?;
    let q = q.broadcast_div(&n)?;
    let c = |i: usize| q.narrow(1, i, 1);
    let (w, x, y, z) = (c(0)?, c(1)?, c(2)?, c(3)?);
    let two = |a: &Tensor, b: &Tensor| -> candle_core::Result<Tensor> { (a * b)? * 2.0 };
    let one_minus = |a: &Tensor, b: &Tensor| -> candle_core::Result<Tensor> {
        ((a.sqr()? + b.sqr()?)? * -2.0)? + 1.0
    };
    let entries = [
        one_minus(&y, &z)?,
        (two(&x, &y)? - two(&w, &z)?)?,
        (two(&x, &z)? + two(&w, &y)?)?,
        (two(&x, &y)? + two(&w, &z)?)?,
        one_minus(&x, &z)?,
        (two(&y, &z)? - two(&w, &x)?)?,
        (two(&x, &z)? - two(&w, &y)?)?,
        (two(&y, &z)? + two(&w, &x)?)?,
        one_minus(&x, &y)?,
    ];
    Tensor::cat(&entries, 1)
}

/// One training batch.
pub struct Batch {
    /// Full assignments in data units [B, x_dim].
    pub x: Tensor,
    /// Dataset scene index of each row.
    pub scenes: Vec<usize>,
    /// Per factor, the pooled images of its view [B, 4, n_patches] (None for a factor
    /// without image channels).
    pub patches: Vec<Option<Tensor>>,
}

impl Batch {
    /// The pooled images factor `i` reads.
    pub fn patches_of(&self, i: usize) -> Option<&Tensor> {
        self.patches.get(i).and_then(Option::as_ref)
    }
}

/// All training data as tensors.
pub struct TrainSet {
    x: Tensor,
    row_scene: Vec<usize>,
    row_scene_t: Tensor,
    /// Pooled images, one per distinct view of the factors: [scenes, 4, n_patches], or
    /// [rows, 4, n_patches] for a view that draws objects at sampled poses.
    views: Vec<Tensor>,
    /// Per view, whether it holds one image per row rather than per scene.
    per_row: Vec<bool>,
    /// Per factor, the index into `views` (None without image channels).
    view_of: Vec<Option<usize>>,
    pub normalizer: Normalizer,
    patch: usize,
}

impl TrainSet {
    /// The solutions x, one row each (data units).
    pub fn rows(&self) -> Result<Vec<Vec<f64>>> {
        Ok(self.x.to_dtype(DType::F64)?.to_vec2::<f64>()?)
    }

    /// `image_of(s, view, x)` renders scene `s` (CHW, 4×64×128) as `view` shows it and is
    /// called once per scene and distinct view of the factors with image channels, with
    /// `x = None`; for a view that draws objects at sampled poses
    /// ([`ImageView::per_sample`]) it is called once per solution instead, with its x.
    /// `solutions` are (scene index, x) pairs.
    pub fn new(
        spec: &ModelSpec,
        n_scenes: usize,
        mut image_of: impl FnMut(usize, &ImageView, Option<&[f64]>) -> Vec<f32>,
        solutions: &[(usize, Vec<f64>)],
        patch: usize,
        device: &Device,
    ) -> Result<Self> {
        if solutions.is_empty() {
            return Err(LearnError::Data("the dataset has no solutions".into()));
        }
        let quats = spec.quaternion_offsets();
        let mut rows = Vec::with_capacity(solutions.len());
        for (i, (scene, x)) in solutions.iter().enumerate() {
            if x.len() != spec.x_dim {
                return Err(LearnError::Data(format!(
                    "solution {i} has {} coordinates, the problem has {}",
                    x.len(),
                    spec.x_dim
                )));
            }
            if *scene >= n_scenes {
                return Err(LearnError::Data(format!(
                    "solution {i} refers to scene {scene}, the dataset has {n_scenes}"
                )));
            }
            if let Some(j) = x.iter().position(|v| !v.is_finite()) {
                return Err(LearnError::Data(format!(
                    "solution {i} has a non-finite coordinate {j}"
                )));
            }
            let mut x = x.clone();
            canonicalize(&mut x, &quats);
            rows.push(x);
        }
        let normalizer = Normalizer::fit(&rows, spec.x_dim);
        let flat: Vec<f32> = rows.iter().flatten().map(|&v| v as f32).collect();
        let x = Tensor::from_vec(flat, (rows.len(), spec.x_dim), device)?;
        let row_scene: Vec<usize> = solutions.iter().map(|(s, _)| *s).collect();
        let row_scene_t = Tensor::from_vec(
            row_scene.iter().map(|&s| s as u32).collect::<Vec<_>>(),
            row_scene.len(),
            device,
        )?;
        let mut distinct: Vec<ImageView> = Vec::new();
        let view_of: Vec<Option<usize>> = spec
            .factors
            .iter()
            .map(|f| {
                (!f.channels.is_empty()).then(|| {
                    distinct
                        .iter()
                        .position(|v| *v == f.view)
                        .unwrap_or_else(|| {
                            distinct.push(f.view.clone());
                            distinct.len() - 1
                        })
                })
            })
            .collect();
        let per = IMAGE_C * IMAGE_H * IMAGE_W;
        let np = n_patches(patch);
        let mut views = Vec::with_capacity(distinct.len());
        let per_row: Vec<bool> = distinct.iter().map(ImageView::per_sample).collect();
        for (view, &by_row) in distinct.iter().zip(&per_row) {
            let n = if by_row { solutions.len() } else { n_scenes };
            let mut all = Vec::with_capacity(n * IMAGE_C * np);
            let images: Box<dyn Iterator<Item = (usize, Option<&[f64]>)>> = if by_row {
                Box::new(solutions.iter().map(|(s, x)| (*s, Some(x.as_slice()))))
            } else {
                Box::new((0..n_scenes).map(|s| (s, None)))
            };
            for (s, x) in images {
                let img = image_of(s, view, x);
                if img.len() != per {
                    return Err(LearnError::Data(format!(
                        "image of scene {s} has {} values, expected 4x64x128",
                        img.len()
                    )));
                }
                all.extend(pool(&img, patch));
            }
            views.push(Tensor::from_vec(all, (n, IMAGE_C, np), device)?);
        }
        Ok(Self {
            x,
            row_scene,
            row_scene_t,
            views,
            per_row,
            view_of,
            normalizer,
            patch,
        })
    }

    pub fn len(&self) -> usize {
        self.row_scene.len()
    }

    pub fn is_empty(&self) -> bool {
        self.row_scene.is_empty()
    }

    pub fn patch(&self) -> usize {
        self.patch
    }

    /// The rows `rows` of the data.
    pub fn batch(&self, rows: &[u32]) -> Result<Batch> {
        let idx = Tensor::new(rows, self.x.device())?;
        let x = self.x.index_select(&idx, 0)?;
        let scenes: Vec<usize> = rows.iter().map(|&r| self.row_scene[r as usize]).collect();
        let views = if self.views.is_empty() {
            Vec::new()
        } else {
            let s = self.row_scene_t.index_select(&idx, 0)?;
            self.views
                .iter()
                .zip(&self.per_row)
                .map(|(v, &by_row)| v.index_select(if by_row { &idx } else { &s }, 0))
                .collect::<candle_core::Result<Vec<_>>>()?
        };
        let patches = self
            .view_of
            .iter()
            .map(|v| v.map(|v| views[v].clone()))
            .collect();
        Ok(Batch { x, scenes, patches })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::learn::spec::tests::pick_place;
    use candle_core::DType;

    #[test]
    fn canonical_quaternions_are_unit_with_nonnegative_w() {
        let mut x = vec![1.0, 2.0, 3.0, -2.0, 0.0, 0.0, 0.0];
        canonicalize(&mut x, &[3]);
        assert_eq!(&x[3..], &[1.0, 0.0, 0.0, 0.0]);
        assert_eq!(&x[..3], &[1.0, 2.0, 3.0]);
    }

    #[test]
    fn codec_round_trips_and_inserts_in_place() {
        let spec = pick_place();
        let dev = Device::Cpu;
        let rows: Vec<Vec<f64>> = (0..5)
            .map(|r| {
                let mut x: Vec<f64> = (0..28)
                    .map(|i| (i * 7 + r * 3) as f64 % 11.0 - 5.0)
                    .collect();
                canonicalize(&mut x, &spec.quaternion_offsets());
                x
            })
            .collect();
        let norm = Normalizer::fit(&rows, 28);
        let flat: Vec<f32> = rows.iter().flatten().map(|&v| v as f32).collect();
        let x = Tensor::from_vec(flat, (5, 28), &dev).unwrap();
        let f = &spec.factors[1]; // t | p
        let codec = FactorCodec::new(f, &norm, &dev).unwrap();
        let y = codec
            .encode(&codec.raw_outputs_of(&x).unwrap(), &x)
            .unwrap();
        let back = codec.decode(&y, &x).unwrap();
        let want = x.narrow(1, 7, 7).unwrap();
        let err = (back - &want).unwrap().abs().unwrap().max_all().unwrap();
        assert!(err.to_scalar::<f32>().unwrap() < 1e-4);
        let zeros = Tensor::zeros((5, 7), DType::F32, &dev).unwrap();
        let replaced = codec.insert(&x, &zeros).unwrap();
        let r = replaced.to_vec2::<f32>().unwrap();
        let orig = x.to_vec2::<f32>().unwrap();
        assert!(r[2][7..14].iter().all(|&v| v == 0.0));
        assert_eq!(r[2][..7], orig[2][..7]);
        assert_eq!(r[2][14..], orig[2][14..]);
        // p enters as position and rotation matrix
        assert_eq!(codec.given_of(&x).unwrap().dims(), &[5, 12]);
        assert_eq!(codec.critic_input_of(&x).unwrap().dims(), &[5, 12]);
    }

    #[test]
    fn networks_see_the_same_pose_for_q_and_minus_q() {
        let spec = pick_place();
        let dev = Device::Cpu;
        let f = &spec.factors[2]; // q1 | t: t is given
        let mut x: Vec<f64> = (0..28).map(|i| (i as f64 * 0.37).sin()).collect();
        canonicalize(&mut x, &spec.quaternion_offsets());
        let mut flipped = x.clone();
        flipped[10..14].iter_mut().for_each(|v| *v = -*v);
        let norm = Normalizer::fit(&[x.clone(), flipped.clone()], 28);
        let codec = FactorCodec::new(f, &norm, &dev).unwrap();
        let view = |v: &[f64]| {
            let t = Tensor::from_vec(v.iter().map(|&a| a as f32).collect(), (1, 28), &dev);
            codec
                .given_of(&t.unwrap())
                .unwrap()
                .to_vec2::<f32>()
                .unwrap()[0]
                .clone()
        };
        let (a, b) = (view(&x), view(&flipped));
        assert_eq!(a.len(), 12);
        for (u, v) in a.iter().zip(&b) {
            assert!((u - v).abs() < 1e-5, "{a:?} vs {b:?}");
        }
        // the matrix is a rotation: its first row has unit length
        let row: f32 = a[3..6].iter().map(|v| v * v).sum();
        assert!((row - 1.0).abs() < 1e-4, "{row}");
    }

    /// A base r (SE2, x y θ) given a joint vector: the layout of the handover's `rl|h`.
    fn base_factor() -> FactorSpec {
        let slot = |name: &str, offset, dim, kind| Slot {
            name: name.into(),
            offset,
            dim,
            kind,
        };
        FactorSpec {
            name: "r|q".into(),
            outputs: vec![slot("r", 2, 3, SlotKind::Se2)],
            given: vec![slot("q", 0, 2, SlotKind::Vector)],
            channels: vec![],
            constraints: vec![],
            targets: vec![],
            view: Default::default(),
            relative: vec![],
        }
    }

    fn rows_with_headings(headings: &[f64]) -> Vec<Vec<f64>> {
        headings
            .iter()
            .enumerate()
            .map(|(i, &t)| vec![i as f64 * 0.1, -0.3, 0.5 + 0.05 * i as f64, 1.0, t])
            .collect()
    }

    #[test]
    fn headings_enter_as_cos_sin_and_leave_through_atan2() {
        let dev = Device::Cpu;
        let f = base_factor();
        // headings on both sides of ±π: one mode, though the raw values are 6 rad apart
        let rows = rows_with_headings(&[3.1, -3.1, 3.0, -3.05, 2.9]);
        let norm = Normalizer::fit(&rows, 5);
        let codec = FactorCodec::new(&f, &norm, &dev).unwrap();
        let flat: Vec<f32> = rows.iter().flatten().map(|&v| v as f32).collect();
        let x = Tensor::from_vec(flat, (5, 5), &dev).unwrap();
        let view = codec.critic_input_of(&x).unwrap().to_vec2::<f32>().unwrap();
        assert_eq!(view[0].len(), 4);
        // cos θ ≈ −1 for all, sin θ changes sign but stays small
        for (v, r) in view.iter().zip(&rows) {
            assert!((v[2] - r[4].cos() as f32).abs() < 1e-5, "{v:?}");
            assert!((v[3] - r[4].sin() as f32).abs() < 1e-5, "{v:?}");
        }
        let back = codec
            .decode(
                &codec
                    .encode(&codec.raw_outputs_of(&x).unwrap(), &x)
                    .unwrap(),
                &x,
            )
            .unwrap()
            .to_vec2::<f32>()
            .unwrap();
        for (b, r) in back.iter().zip(&rows) {
            for k in 0..3 {
                assert!((b[k] as f64 - r[2 + k]).abs() < 1e-4, "{b:?} vs {r:?}");
            }
        }
    }

    #[test]
    fn the_heading_gradient_is_the_derivative_of_atan2() {
        let dev = Device::Cpu;
        let (c, s) = (-0.6f64, 0.3f64);
        let cv = candle_core::Var::new(&[[c]], &dev).unwrap();
        let sv = candle_core::Var::new(&[[s]], &dev).unwrap();
        let theta = atan2(sv.as_tensor(), cv.as_tensor()).unwrap();
        let value = theta.to_vec2::<f64>().unwrap()[0][0];
        assert!((value - s.atan2(c)).abs() < 1e-12);
        let g = theta.sum_all().unwrap().backward().unwrap();
        let dc = g.get(cv.as_tensor()).unwrap().to_vec2::<f64>().unwrap()[0][0];
        let ds = g.get(sv.as_tensor()).unwrap().to_vec2::<f64>().unwrap()[0][0];
        let h = 1e-6;
        let fd_c = (s.atan2(c + h) - s.atan2(c - h)) / (2.0 * h);
        let fd_s = ((s + h).atan2(c) - (s - h).atan2(c)) / (2.0 * h);
        assert!((dc - fd_c).abs() < 1e-8, "{dc} vs {fd_c}");
        assert!((ds - fd_s).abs() < 1e-8, "{ds} vs {fd_s}");
    }

    #[test]
    fn decoded_outputs_stay_near_the_data_range_whatever_the_network_says() {
        let dev = Device::Cpu;
        let f = base_factor();
        let rows = rows_with_headings(&[0.1, 0.2, -0.4, 0.3]);
        let norm = Normalizer::fit(&rows, 5);
        let codec = FactorCodec::new(&f, &norm, &dev).unwrap();
        // a generator gone wild: ±100 standard deviations (lands at most 1 out: slope 0.01)
        let y = Tensor::from_vec(
            vec![100.0f32, -100.0, 5.0, -2.0, -100.0, 100.0, -5.0, 7.0],
            (2, 4),
            &dev,
        )
        .unwrap();
        // the factor has no relative outputs: the rows decoded for are not read
        let rows_for = |n: usize| Tensor::zeros((n, norm.mean.len()), DType::F32, &dev).unwrap();
        let out = codec
            .decode(&y, &rows_for(2))
            .unwrap()
            .to_vec2::<f32>()
            .unwrap();
        for o in &out {
            for k in 0..2 {
                let (lo, hi) = (norm.min[2 + k], norm.max[2 + k]);
                let slack = 0.1 * (hi - lo) + 1.1 * norm.std[2 + k] + 1e-4;
                assert!(o[k] >= lo - slack && o[k] <= hi + slack, "{o:?}");
            }
            assert!(o[2].abs() <= std::f32::consts::PI + 1e-6, "{o:?}");
        }
        // inside the range the decoding is the identity on standardized values
        let (lo, hi) = norm.scaled_bounds(2);
        let y0 = lo + 0.3 * (hi - lo);
        let y = Tensor::from_vec(vec![y0, 0.0, 1.0, 0.0], (1, 4), &dev).unwrap();
        let out = codec
            .decode(&y, &rows_for(1))
            .unwrap()
            .to_vec2::<f32>()
            .unwrap();
        let want = norm.mean[2] + norm.std[2] * y0;
        assert!(
            (out[0][0] - want).abs() < 1e-4 * norm.std[2],
            "{} vs {want}",
            out[0][0]
        );
    }

    /// A second grasp given relative to the first: one generator output Δ decodes to a
    /// different second grasp for every first grasp, each at the same offset from it, and
    /// encoding the data's second grasps gives that one Δ back on every row.
    #[test]
    fn a_relative_output_follows_its_conditioning_pose() {
        use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
        let dev = Device::Cpu;
        let slot = |name: &str, offset| Slot {
            name: name.into(),
            offset,
            dim: 7,
            kind: SlotKind::Se3,
        };
        let f = FactorSpec {
            name: "tr|tl".into(),
            outputs: vec![slot("tr", 7)],
            given: vec![slot("tl", 0)],
            channels: vec![],
            constraints: vec![],
            targets: vec![],
            view: Default::default(),
            relative: vec![super::super::spec::Relative {
                output: 0,
                given: 0,
            }],
        };
        let se3 = |p: &Isometry3<f64>| {
            let (t, q) = (p.translation.vector, p.rotation);
            vec![t.x, t.y, t.z, q.w, q.i, q.j, q.k]
        };
        // the right hand on the opposite face, fingers crossed: a half turn and a quarter turn
        let delta = Isometry3::from_parts(
            Translation3::new(0.0, 0.0, 0.05),
            UnitQuaternion::from_euler_angles(
                std::f64::consts::PI,
                0.0,
                std::f64::consts::FRAC_PI_2,
            ),
        );
        let rows: Vec<Vec<f64>> = (0..6)
            .map(|k| {
                let yaw = k as f64 * std::f64::consts::FRAC_PI_2 + 0.05 * k as f64;
                let tl = Isometry3::from_parts(
                    Translation3::new(0.01 * k as f64, -0.02, 0.03),
                    UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw)
                        * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI),
                );
                let mut x = se3(&tl);
                x.extend(se3(&(delta * tl)));
                canonicalize(&mut x, &[3, 10]);
                x
            })
            .collect();
        let mut norm = Normalizer::fit(&rows, 14);
        let d = Normalizer::fit_relative(&f, &rows).expect("a relative output");
        // Δ is the same on every row: its spread is the floor
        assert!(
            d.std.iter().all(|&s| (s - 1e-2).abs() < 1e-6),
            "{:?}",
            d.std
        );
        norm.relative.insert(f.name.clone(), d);
        let codec = FactorCodec::new(&f, &norm, &dev).unwrap();
        let flat: Vec<f32> = rows.iter().flatten().map(|&v| v as f32).collect();
        let x = Tensor::from_vec(flat, (6, 14), &dev).unwrap();
        let y = codec
            .encode(&codec.raw_outputs_of(&x).unwrap(), &x)
            .unwrap();
        let y0 = y.narrow(0, 0, 1).unwrap().repeat((6, 1)).unwrap();
        let out = codec.decode(&y0, &x).unwrap().to_vec2::<f32>().unwrap();
        for (o, r) in out.iter().zip(&rows) {
            for k in 0..3 {
                assert!((o[k] as f64 - r[7 + k]).abs() < 1e-4, "{o:?} vs {r:?}");
            }
            // the same rotation (q or −q)
            let dot: f64 = (0..4).map(|k| o[3 + k] as f64 * r[10 + k]).sum();
            assert!(dot.abs() > 1.0 - 1e-5, "{o:?} vs {r:?}");
        }
        // by default the critic reads the grasp itself, which differs from row to row
        let absolute = codec.critic_input_of(&x).unwrap().to_vec2::<f32>().unwrap();
        let apart = absolute[0]
            .iter()
            .zip(&absolute[1])
            .any(|(a, b)| (a - b).abs() > 0.1);
        assert!(apart, "{absolute:?}");
        // a critic that reads Δ: rows whose first grasps differ but whose relation is the
        // same look the same to it, the position at the middle of its scaling and the
        // rotation Δ's
        let codec = codec.with_delta_critic(true);
        let view = codec.critic_input_of(&x).unwrap().to_vec2::<f32>().unwrap();
        assert_eq!(view[0].len(), 12);
        let m = delta.rotation.to_rotation_matrix();
        for v in &view {
            for (a, b) in v.iter().zip(&view[0]) {
                assert!((a - b).abs() < 1e-4, "{v:?} vs {:?}", view[0]);
            }
            assert!(v[..3].iter().all(|p| p.abs() < 1e-2), "{v:?}");
            for (k, e) in v[3..].iter().enumerate() {
                assert!((*e as f64 - m[(k / 3, k % 3)]).abs() < 1e-4, "{v:?}");
            }
        }
        // without its scaling the codec refuses the factor
        norm.relative.clear();
        assert!(FactorCodec::new(&f, &norm, &dev).is_err());
    }
}
