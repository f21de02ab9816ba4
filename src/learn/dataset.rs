//! Training tensors: the dataset's solutions (the marginals each factor trains on), the
//! pooled scene images (cached: the pooling has no parameters), and the per-coordinate scaling the networks work in.

use candle_core::{Device, Tensor, D};
use serde::{Deserialize, Serialize};

use super::nets::{n_patches, pool, IMAGE_C, IMAGE_H, IMAGE_W};
use super::spec::{FactorSpec, ModelSpec, Slot};
use super::{LearnError, Result};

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

/// Per-coordinate mean and standard deviation of x over the training data.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Normalizer {
    pub mean: Vec<f32>,
    pub std: Vec<f32>,
}

impl Normalizer {
    /// Fits on rows of x; coordinates that barely vary get a floor on their scale.
    pub fn fit(rows: &[Vec<f64>], dim: usize) -> Self {
        let n = rows.len().max(1) as f64;
        let mut mean = vec![0.0f64; dim];
        for r in rows {
            mean.iter_mut().zip(r).for_each(|(m, v)| *m += v / n);
        }
        let mut var = vec![0.0f64; dim];
        for r in rows {
            var.iter_mut()
                .zip(r.iter().zip(&mean))
                .for_each(|(s, (v, m))| *s += (v - m) * (v - m) / n);
        }
        Self {
            mean: mean.iter().map(|&m| m as f32).collect(),
            std: var.iter().map(|&v| v.sqrt().max(1e-2) as f32).collect(),
        }
    }
}

/// Moves one factor's variables between x (data units) and the networks' scaled coordinates.
pub struct FactorCodec {
    outputs: Vec<Slot>,
    given: Vec<Slot>,
    out_mean: Tensor,
    out_std: Tensor,
    given_mean: Tensor,
    given_std: Tensor,
    x_dim: usize,
}

impl FactorCodec {
    pub fn new(f: &FactorSpec, norm: &Normalizer, device: &Device) -> Result<Self> {
        let pick = |slots: &[Slot], v: &[f32]| -> candle_core::Result<Tensor> {
            let vals: Vec<f32> = slots
                .iter()
                .flat_map(|s| v[s.offset..s.offset + s.dim].iter().copied())
                .collect();
            let n = vals.len();
            Tensor::from_vec(vals, (1, n), device)
        };
        Ok(Self {
            outputs: f.outputs.clone(),
            given: f.given.clone(),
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

    /// The factor's outputs taken from x [B, x_dim], scaled (the generator's coordinates).
    pub fn outputs_of(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        self.scale_outputs(&Self::gather(&self.outputs, x)?)
    }

    /// The factor's outputs taken from x, as the critic reads them.
    pub fn critic_input_of(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        self.critic_view(&Self::gather(&self.outputs, x)?)
    }

    /// Output values in data units as the critic reads them: scaled coordinates, each SE3
    /// pose as scaled position and rotation matrix ([`Slot::net_dim`]).
    pub fn critic_view(&self, raw: &Tensor) -> candle_core::Result<Tensor> {
        net_view(&self.outputs, raw, &self.out_mean, &self.out_std)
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

    /// Output values in data units → scaled.
    pub fn scale_outputs(&self, raw: &Tensor) -> candle_core::Result<Tensor> {
        raw.broadcast_sub(&self.out_mean)?
            .broadcast_div(&self.out_std)
    }

    /// Generator output (scaled) → data units, with SE3 quaternions normalized.
    pub fn decode(&self, y: &Tensor) -> candle_core::Result<Tensor> {
        let raw = y
            .broadcast_mul(&self.out_std)?
            .broadcast_add(&self.out_mean)?;
        if !self.outputs.iter().any(|s| s.se3) {
            return Ok(raw);
        }
        let mut parts = Vec::new();
        let mut at = 0;
        for s in &self.outputs {
            if s.se3 {
                parts.push(raw.narrow(1, at, 3)?);
                let q = raw.narrow(1, at + 3, 4)?;
                let n = (q.sqr()?.sum_keepdim(1)? + 1e-12)?.sqrt()?;
                parts.push(q.broadcast_div(&n)?);
            } else {
                parts.push(raw.narrow(1, at, s.dim)?);
            }
            at += s.dim;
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

/// Variables `slots` (packed in `raw`, data units) as the networks read them: standardized
/// coordinates, except that an SE3 pose becomes its standardized position and its rotation
/// matrix. The matrix is the same for q and −q, so the data's quaternion signs (which flip
/// at random for rotations near 180°, e.g. every top grasp) do not split a mode in two.
fn net_view(
    slots: &[Slot],
    raw: &Tensor,
    mean: &Tensor,
    std: &Tensor,
) -> candle_core::Result<Tensor> {
    let scaled = raw.broadcast_sub(mean)?.broadcast_div(std)?;
    if !slots.iter().any(|s| s.se3) {
        return Ok(scaled);
    }
    let mut parts = Vec::new();
    let mut at = 0;
    for s in slots {
        if s.se3 {
            parts.push(scaled.narrow(1, at, 3)?);
            parts.push(rotation_matrix(&raw.narrow(1, at + 3, 4)?)?);
        } else {
            parts.push(scaled.narrow(1, at, s.dim)?);
        }
        at += s.dim;
    }
    Tensor::cat(&parts, 1)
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
    /// Pooled images [B, 4, n_patches], when the model uses images.
    pub patches: Option<Tensor>,
}

/// All training data as tensors.
pub struct TrainSet {
    x: Tensor,
    row_scene: Vec<usize>,
    row_scene_t: Tensor,
    patches: Option<Tensor>,
    pub normalizer: Normalizer,
    patch: usize,
}

impl TrainSet {
    /// `image_of(s)` renders scene `s` (CHW, 4×64×128) and is called once per scene, only if
    /// some factor uses an image; `solutions` are (scene index, x) pairs.
    pub fn new(
        spec: &ModelSpec,
        n_scenes: usize,
        mut image_of: impl FnMut(usize) -> Vec<f32>,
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
        let patches = if spec.factors.iter().any(|f| !f.channels.is_empty()) {
            let per = IMAGE_C * IMAGE_H * IMAGE_W;
            let np = n_patches(patch);
            let mut all = Vec::with_capacity(n_scenes * IMAGE_C * np);
            for s in 0..n_scenes {
                let img = image_of(s);
                if img.len() != per {
                    return Err(LearnError::Data(format!(
                        "image of scene {s} has {} values, expected 4x64x128",
                        img.len()
                    )));
                }
                all.extend(pool(&img, patch));
            }
            Some(Tensor::from_vec(all, (n_scenes, IMAGE_C, np), device)?)
        } else {
            None
        };
        Ok(Self {
            x,
            row_scene,
            row_scene_t,
            patches,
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
        let patches = match &self.patches {
            Some(p) => {
                let s = self.row_scene_t.index_select(&idx, 0)?;
                Some(p.index_select(&s, 0)?)
            }
            None => None,
        };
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
        let y = codec.outputs_of(&x).unwrap();
        let back = codec.decode(&y).unwrap();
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
}
