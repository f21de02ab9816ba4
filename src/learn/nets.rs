//! The networks of one factor: an image encoder, the generator G(z, c) and the critic
//! D(x, c). Everything runs on matmul (candle's fast path on CPU; no convolutions). The image
//! is cut into square patches and each patch averaged into one cell: that map has no
//! parameters, so it is computed once per scene and cached (for the whole training set).
//! The trained part is a linear map from the grid of cells of the factor's channels —
//! keeping *where* obstacles and goals are — to the embedding.
//!
//! Activations are leaky ReLU everywhere: the critic must be piecewise linear because
//! candle's gradient-of-gradient (the gradient penalty) is wrong for smooth activations.

use candle_core::{DType, Device, Tensor, D};
use candle_nn::{Linear, Module, VarBuilder, VarMap};
use rand::seq::SliceRandom;
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

use super::config::TrainConfig;
use super::spec::FactorSpec;
use crate::check::problem::Channel;

/// Image height and width (rows along y, columns along x) and channel count.
pub const IMAGE_H: usize = 64;
pub const IMAGE_W: usize = 128;
pub const IMAGE_C: usize = 4;

/// Input and output sizes of one factor's modules (reported by `dgcs compile`).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct ModuleSizes {
    pub factor: String,
    pub image_channels: usize,
    /// Size of the image embedding (0 when the factor sees no image).
    pub embedding: usize,
    /// Gaussian and one-hot parts of z.
    pub noise: usize,
    /// Width of the conditioning variables as the networks read them (SE3: 12).
    pub conditioning: usize,
    /// noise + conditioning variables + embedding.
    pub generator_in: usize,
    pub generator_out: usize,
    /// sample + conditioning variables + embedding.
    pub critic_in: usize,
    pub generator_params: usize,
    pub critic_params: usize,
}

impl ModuleSizes {
    pub fn of(f: &FactorSpec, c: &TrainConfig) -> Self {
        let channels = f.channels.len();
        let embedding = if channels == 0 { 0 } else { c.embedding };
        let patches = n_patches(c.patch);
        let encoder = if channels == 0 {
            0
        } else {
            linear_params(channels * patches, c.embedding)
        };
        let mlp = |input: usize, output: usize| {
            let mut n = 0;
            let mut prev = input;
            for &h in &c.hidden {
                n += linear_params(prev, h);
                prev = h;
            }
            n + linear_params(prev, output)
        };
        let (g, o, oc) = (f.given_net_dim(), f.out_gen_dim(), f.out_net_dim());
        Self {
            factor: f.name.clone(),
            image_channels: channels,
            embedding,
            noise: c.noise_dim + c.noise_modes,
            conditioning: g,
            generator_in: c.noise_dim + c.noise_modes + g + embedding,
            generator_out: o,
            critic_in: oc + g + embedding,
            generator_params: encoder + mlp(c.noise_dim + c.noise_modes + g + embedding, o),
            critic_params: encoder + mlp(oc + g + embedding, 1),
        }
    }
}

fn linear_params(i: usize, o: usize) -> usize {
    i * o + o
}

/// Number of patches of an image cut into `patch` × `patch` squares.
pub fn n_patches(patch: usize) -> usize {
    (IMAGE_H / patch) * (IMAGE_W / patch)
}

/// Averages each `patch` × `patch` square of a CHW image: [channel][patch row][patch col],
/// the cached input of the encoder.
pub fn pool(chw: &[f32], patch: usize) -> Vec<f32> {
    assert_eq!(
        chw.len(),
        IMAGE_C * IMAGE_H * IMAGE_W,
        "image must be 4x64x128"
    );
    let (ph, pw) = (IMAGE_H / patch, IMAGE_W / patch);
    let mut out = vec![0.0f32; IMAGE_C * ph * pw];
    let scale = 1.0 / (patch * patch) as f32;
    for c in 0..IMAGE_C {
        for r in 0..IMAGE_H {
            let row = &chw[(c * IMAGE_H + r) * IMAGE_W..][..IMAGE_W];
            let cells = &mut out[(c * ph + r / patch) * pw..][..pw];
            for (col, v) in row.iter().enumerate() {
                cells[col / patch] += v * scale;
            }
        }
    }
    out
}

/// Creates parameters from a seeded generator (candle's CPU RNG cannot be seeded) and
/// registers them in the [`VarMap`], so `VarBuilder` hands them out and safetensors saves them.
pub struct ParamInit<'a> {
    pub varmap: &'a VarMap,
    pub rng: &'a mut ChaCha8Rng,
    pub device: &'a Device,
    /// F32 for training; F64 for gradient checks.
    pub dtype: DType,
}

impl ParamInit<'_> {
    /// A linear layer with Kaiming-normal weights and zero bias, named `<vb prefix>.weight/bias`.
    pub fn linear(&mut self, vb: &VarBuilder, i: usize, o: usize) -> candle_core::Result<Linear> {
        let std = (2.0 / i as f64).sqrt();
        let w: Vec<f32> = (0..i * o)
            .map(|_| (self.rng.sample::<f64, _>(StandardNormal) * std) as f32)
            .collect();
        let w = Tensor::from_vec(w, (o, i), self.device)?.to_dtype(self.dtype)?;
        let b = Tensor::zeros(o, self.dtype, self.device)?;
        {
            let mut data = self.varmap.data().lock().expect("varmap lock");
            for (name, t) in [("weight", w), ("bias", b)] {
                let key = format!("{}.{name}", vb.prefix());
                data.entry(key)
                    .or_insert(candle_core::Var::from_tensor(&t)?);
            }
        }
        let w = vb.get((o, i), "weight")?;
        let b = vb.get(o, "bias")?;
        Ok(Linear::new(w, Some(b)))
    }
}

impl ParamInit<'_> {
    /// The registered variable `<vb prefix>.<name>`.
    fn var_of(&self, vb: &VarBuilder, name: &str) -> candle_core::Var {
        let data = self.varmap.data().lock().expect("varmap lock");
        data[&format!("{}.{name}", vb.prefix())].clone()
    }
}

/// Leaky ReLU; piecewise linear, so second derivatives are exactly zero.
fn leaky(x: &Tensor, slope: f64) -> candle_core::Result<Tensor> {
    candle_nn::ops::leaky_relu(x, slope)
}

/// Embedding of the factor's image channels from their pooled cells.
pub struct PatchEncoder {
    /// Indices of the channels used, or `None` when all four are.
    select: Option<Tensor>,
    channels: usize,
    patches: usize,
    head: Linear,
    slope: f64,
}

impl PatchEncoder {
    pub fn new(
        init: &mut ParamInit,
        vb: VarBuilder,
        channels: &[Channel],
        c: &TrainConfig,
    ) -> candle_core::Result<Self> {
        let patches = n_patches(c.patch);
        let select = if channels.len() == IMAGE_C {
            None
        } else {
            let idx: Vec<u32> = channels.iter().map(|&ch| ch as u32).collect();
            Some(Tensor::new(idx, init.device)?)
        };
        let head = init.linear(&vb.pp("head"), channels.len() * patches, c.embedding)?;
        Ok(Self {
            select,
            channels: channels.len(),
            patches,
            head,
            slope: c.leaky_slope,
        })
    }

    /// `cells`: [B, 4, n_patches] (see [`pool`]) → [B, embedding].
    pub fn forward(&self, cells: &Tensor) -> candle_core::Result<Tensor> {
        let b = cells.dim(0)?;
        let x = cells.reshape((b, IMAGE_C, self.patches))?;
        let x = match &self.select {
            Some(idx) => x.index_select(idx, 1)?,
            None => x,
        };
        let x = x.reshape((b, self.channels * self.patches))?;
        leaky(&self.head.forward(&x)?, self.slope)
    }
}

/// A leaky-ReLU MLP.
pub struct Mlp {
    layers: Vec<Linear>,
    slope: f64,
}

impl Mlp {
    pub fn new(
        init: &mut ParamInit,
        vb: VarBuilder,
        input: usize,
        hidden: &[usize],
        output: usize,
        slope: f64,
    ) -> candle_core::Result<Self> {
        let mut layers = Vec::new();
        let mut prev = input;
        for (i, &h) in hidden.iter().chain(std::iter::once(&output)).enumerate() {
            layers.push(init.linear(&vb.pp(format!("l{i}")), prev, h)?);
            prev = h;
        }
        Ok(Self { layers, slope })
    }
}

impl Module for Mlp {
    fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        let mut x = x.clone();
        let last = self.layers.len() - 1;
        for (i, l) in self.layers.iter().enumerate() {
            x = l.forward(&x)?;
            if i < last {
                x = leaky(&x, self.slope)?;
            }
        }
        Ok(x)
    }
}

/// An image encoder (when the factor sees channels) followed by an MLP on
/// [inputs..., embedding].
pub struct Conditioned {
    pub encoder: Option<PatchEncoder>,
    pub mlp: Mlp,
}

impl Conditioned {
    pub fn new(
        init: &mut ParamInit,
        vb: VarBuilder,
        f: &FactorSpec,
        c: &TrainConfig,
        input: usize,
        output: usize,
    ) -> candle_core::Result<Self> {
        let encoder = if f.channels.is_empty() {
            None
        } else {
            Some(PatchEncoder::new(init, vb.pp("enc"), &f.channels, c)?)
        };
        let emb = if encoder.is_some() { c.embedding } else { 0 };
        let mlp = Mlp::new(
            init,
            vb.pp("mlp"),
            input + emb,
            &c.hidden,
            output,
            c.leaky_slope,
        )?;
        Ok(Self { encoder, mlp })
    }

    /// The image embedding of a batch of pooled images (None without channels).
    pub fn embed(&self, cells: &Tensor) -> candle_core::Result<Option<Tensor>> {
        self.encoder.as_ref().map(|e| e.forward(cells)).transpose()
    }

    /// Runs the MLP on the concatenation of `inputs` and the embedding.
    pub fn forward(&self, inputs: &[&Tensor], emb: Option<&Tensor>) -> candle_core::Result<Tensor> {
        let mut parts: Vec<&Tensor> = inputs
            .iter()
            .copied()
            .filter(|t| t.dim(1).unwrap_or(0) > 0)
            .collect();
        if let Some(e) = emb {
            parts.push(e);
        }
        let x = Tensor::cat(&parts, D::Minus1)?;
        self.mlp.forward(&x)
    }
}

/// Generator and critic of one factor.
pub struct FactorNets {
    pub spec: FactorSpec,
    pub generator: Conditioned,
    pub critic: Conditioned,
    pub noise_dim: usize,
    pub noise_modes: usize,
}

impl FactorNets {
    /// Builds both networks under `vb` (`<vb>.gen.*`, `<vb>.critic.*`).
    pub fn new(
        init: &mut ParamInit,
        vb: VarBuilder,
        f: &FactorSpec,
        c: &TrainConfig,
    ) -> candle_core::Result<Self> {
        let (o, oc, g) = (f.out_gen_dim(), f.out_net_dim(), f.given_net_dim());
        let z = c.noise_dim + c.noise_modes;
        let generator = Conditioned::new(init, vb.pp("gen"), f, c, z + g, o)?;
        let critic = Conditioned::new(init, vb.pp("critic"), f, c, oc + g, 1)?;
        // A zero last layer starts the critic flat. A random one starts it with some slope,
        // and where that slope points the wrong way (always, for a 1-D output) reversing it
        // must pass through ‖∇D‖ = 0, which the gradient penalty makes a barrier.
        let last = init.var_of(
            &vb.pp("critic").pp("mlp").pp(format!("l{}", c.hidden.len())),
            "weight",
        );
        last.set(&last.as_tensor().zeros_like()?)?;
        Ok(Self {
            spec: f.clone(),
            generator,
            critic,
            noise_dim: c.noise_dim,
            noise_modes: c.noise_modes,
        })
    }

    /// Generator output in normalized coordinates: [B, out_dim].
    pub fn generate(
        &self,
        z: &Tensor,
        given: &Tensor,
        emb: Option<&Tensor>,
    ) -> candle_core::Result<Tensor> {
        self.generator.forward(&[z, given], emb)
    }

    /// Critic score per sample: [B].
    pub fn score(
        &self,
        x: &Tensor,
        given: &Tensor,
        emb: Option<&Tensor>,
    ) -> candle_core::Result<Tensor> {
        self.critic.forward(&[x, given], emb)?.squeeze(1)
    }
}

/// The generator's latent input [rows, noise_dim + modes]: standard-normal noise, then a
/// one-hot category drawn uniformly from `modes` (nothing when 0).
pub fn latent(
    rng: &mut ChaCha8Rng,
    rows: usize,
    noise_dim: usize,
    modes: usize,
    device: &Device,
) -> candle_core::Result<Tensor> {
    latent_rows(rng, rows, noise_dim, modes, device, |_, rng| {
        rng.random_range(0..modes)
    })
}

/// Latent rows for drawing seeds. Each row is distributed as `latent`'s, but the rows of
/// one call are spread: the categories are dealt without replacement (successive random
/// permutations of the `modes`), and rows 2k and 2k + 1 take opposite Gaussian parts
/// (antithetic pairs). The seeds of one problem are drawn in one call, so its next seed
/// does not retry the noise its previous one failed with; each seed alone is still a
/// draw from the generator (docs/learning.md, "Spread latent draws").
pub fn latent_spread(
    rng: &mut ChaCha8Rng,
    rows: usize,
    noise_dim: usize,
    modes: usize,
    device: &Device,
) -> candle_core::Result<Tensor> {
    let mut deck: Vec<usize> = Vec::new();
    let dealt = |_, rng: &mut ChaCha8Rng| {
        if deck.is_empty() {
            deck.extend(0..modes);
            deck.shuffle(rng);
        }
        deck.pop().expect("dealt above")
    };
    let mut v = latent_values(rng, rows, noise_dim, modes, dealt);
    let cols = noise_dim + modes;
    for pair in v.chunks_exact_mut(2 * cols) {
        let (first, second) = pair.split_at_mut(cols);
        for (b, a) in second[..noise_dim].iter_mut().zip(&first[..noise_dim]) {
            *b = -*a;
        }
    }
    Tensor::from_vec(v, (rows, cols), device)
}

/// `blocks` × `rows` latent rows for the mode-covering term: block j (rows j·rows ..) holds
/// fresh Gaussian parts and the category j mod `modes` (none when `modes` is 0), so every
/// row of a batch is tried with every category.
pub fn latent_blocks(
    rng: &mut ChaCha8Rng,
    rows: usize,
    blocks: usize,
    noise_dim: usize,
    modes: usize,
    device: &Device,
) -> candle_core::Result<Tensor> {
    latent_rows(rng, blocks * rows, noise_dim, modes, device, |i, _| {
        (i / rows.max(1)) % modes
    })
}

/// Latent rows whose row i takes the category `category(i, rng)` (when `modes` > 0).
fn latent_rows(
    rng: &mut ChaCha8Rng,
    rows: usize,
    noise_dim: usize,
    modes: usize,
    device: &Device,
    category: impl FnMut(usize, &mut ChaCha8Rng) -> usize,
) -> candle_core::Result<Tensor> {
    let v = latent_values(rng, rows, noise_dim, modes, category);
    Tensor::from_vec(v, (rows, noise_dim + modes), device)
}

/// The values of [`latent_rows`], row-major on the host.
fn latent_values(
    rng: &mut ChaCha8Rng,
    rows: usize,
    noise_dim: usize,
    modes: usize,
    mut category: impl FnMut(usize, &mut ChaCha8Rng) -> usize,
) -> Vec<f32> {
    let cols = noise_dim + modes;
    let mut v = vec![0f32; rows * cols];
    for (i, row) in v.chunks_exact_mut(cols).enumerate() {
        for z in &mut row[..noise_dim] {
            *z = rng.sample(StandardNormal);
        }
        if modes > 0 {
            row[noise_dim + category(i, rng)] = 1.0;
        }
    }
    v
}

/// One factor's networks on fresh CPU weights drawn from `rng`, in their own `VarMap`
/// (tests build small ones).
#[cfg(test)]
pub(crate) fn build_test_nets(
    f: &FactorSpec,
    c: &TrainConfig,
    rng: &mut ChaCha8Rng,
    dtype: DType,
) -> (VarMap, FactorNets) {
    let varmap = VarMap::new();
    let device = Device::Cpu;
    let mut init = ParamInit {
        varmap: &varmap,
        rng,
        device: &device,
        dtype,
    };
    let vb = VarBuilder::from_varmap(&varmap, dtype, &device);
    let nets = FactorNets::new(&mut init, vb, f, c).expect("test networks build");
    (varmap, nets)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::learn::spec::tests::pick_place;
    use rand::SeedableRng;

    /// The category of each row of a latent tensor (its one-hot part).
    fn categories(z: &Tensor, noise_dim: usize) -> Vec<usize> {
        let rows = z.to_vec2::<f32>().unwrap();
        rows.iter()
            .map(|r| {
                let hot: Vec<usize> = (noise_dim..r.len()).filter(|&j| r[j] == 1.0).collect();
                assert_eq!(hot.len(), 1, "one category per row: {r:?}");
                assert!(r[noise_dim..].iter().all(|&v| v == 0.0 || v == 1.0));
                hot[0] - noise_dim
            })
            .collect()
    }

    #[test]
    fn spread_latent_deals_every_category_before_repeating_one() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let (noise_dim, modes) = (5, 8);
        let mut firsts = std::collections::BTreeSet::new();
        for _ in 0..20 {
            let z = latent_spread(&mut rng, 20, noise_dim, modes, &Device::Cpu).unwrap();
            let c = categories(&z, noise_dim);
            for block in c.chunks(modes) {
                let distinct: std::collections::BTreeSet<_> = block.iter().collect();
                assert_eq!(distinct.len(), block.len(), "a repeat within a deal: {c:?}");
            }
            firsts.insert(c[0]);
            let v = z.to_vec2::<f32>().unwrap();
            assert!(v
                .iter()
                .all(|r| r[..noise_dim].iter().all(|x| x.is_finite())));
        }
        // The deal is shuffled: the first seed's category varies from call to call.
        assert!(firsts.len() >= 4, "first categories {firsts:?}");
        // The iid draw does repeat within 8 rows (a check that the test can tell them apart).
        let iid = latent(&mut rng, 8, noise_dim, modes, &Device::Cpu).unwrap();
        let c = categories(&iid, noise_dim);
        assert!(c.iter().collect::<std::collections::BTreeSet<_>>().len() < 8);
        // Without categories the rows are noise alone.
        let plain = latent_spread(&mut rng, 3, noise_dim, 0, &Device::Cpu).unwrap();
        assert_eq!(plain.dims(), &[3, noise_dim]);
    }

    #[test]
    fn spread_latent_pairs_opposite_noise_and_keeps_each_row_standard_normal() {
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let (noise_dim, modes, rows) = (6, 4, 7);
        let (mut sum, mut sq, mut n) = (0.0f64, 0.0f64, 0usize);
        for _ in 0..400 {
            let z = latent_spread(&mut rng, rows, noise_dim, modes, &Device::Cpu).unwrap();
            let v = z.to_vec2::<f32>().unwrap();
            for (k, pair) in v.chunks_exact(2).enumerate() {
                for (j, (a, b)) in pair[0][..noise_dim].iter().zip(&pair[1]).enumerate() {
                    assert_eq!(*b, -a, "pair {k}, coordinate {j}");
                }
            }
            // the odd last row has a fresh draw of its own, not its neighbour's
            assert_ne!(v[rows - 1][..noise_dim], v[rows - 2][..noise_dim]);
            // the first row of each call alone: standard normal
            for &x in &v[0][..noise_dim] {
                sum += f64::from(x);
                sq += f64::from(x) * f64::from(x);
                n += 1;
            }
        }
        let mean = sum / n as f64;
        let var = sq / n as f64 - mean * mean;
        assert!(mean.abs() < 0.1, "mean {mean}");
        assert!((var - 1.0).abs() < 0.1, "variance {var}");
    }

    #[test]
    fn pool_averages_each_patch() {
        let mut img = vec![0.0f32; IMAGE_C * IMAGE_H * IMAGE_W];
        // Channel 2: one full 4x4 cell at patch row 1, patch col 3, and a quarter of another.
        for r in 4..8 {
            for c in 12..16 {
                img[(2 * IMAGE_H + r) * IMAGE_W + c] = 1.0;
            }
        }
        for r in 0..2 {
            for c in 0..2 {
                img[(3 * IMAGE_H + r) * IMAGE_W + c] = 2.0;
            }
        }
        let p = pool(&img, 4);
        assert_eq!(p.len(), 4 * 16 * 32);
        assert_eq!(p[(2 * 16 + 1) * 32 + 3], 1.0);
        assert_eq!(p[(3 * 16) * 32], 0.5);
        assert_eq!(p.iter().sum::<f32>(), 1.5);
    }

    #[test]
    fn sizes_match_built_networks() {
        let c = TrainConfig {
            hidden: vec![32, 16],
            embedding: 24,
            ..TrainConfig::default()
        };
        let m = pick_place();
        let dev = Device::Cpu;
        for f in &m.factors {
            let mut rng = ChaCha8Rng::seed_from_u64(1);
            let (varmap, nets) = build_test_nets(f, &c, &mut rng, DType::F32);
            let s = ModuleSizes::of(f, &c);
            let count = |prefix: &str| {
                varmap
                    .data()
                    .lock()
                    .unwrap()
                    .iter()
                    .filter(|(k, _)| k.starts_with(prefix))
                    .map(|(_, v)| v.elem_count())
                    .sum::<usize>()
            };
            assert_eq!(count("gen."), s.generator_params, "{}", f.name);
            assert_eq!(count("critic."), s.critic_params, "{}", f.name);
            let b = 3;
            let img = Tensor::zeros((b, 4, n_patches(c.patch)), DType::F32, &dev).unwrap();
            let emb = nets.generator.embed(&img).unwrap();
            let z = latent(&mut rng, b, c.noise_dim, c.noise_modes, &dev).unwrap();
            let given = Tensor::zeros((b, s.conditioning), DType::F32, &dev).unwrap();
            let y = nets.generate(&z, &given, emb.as_ref()).unwrap();
            assert_eq!(y.dims(), &[b, s.generator_out]);
            // the critic reads SE3 outputs as position and rotation matrix
            let view = Tensor::zeros((b, f.out_net_dim()), DType::F32, &dev).unwrap();
            assert_eq!(s.critic_in, f.out_net_dim() + s.conditioning + s.embedding);
            let d = nets.score(&view, &given, emb.as_ref()).unwrap();
            assert_eq!(d.dims(), &[b]);
        }
    }
}
