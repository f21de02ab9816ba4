//! Where the sampling chain breaks: each module's constraint violation when it is fed the
//! data's conditioning (what it was trained on) and when it is fed the upstream modules'
//! samples (what it gets at run time). A module that is good on data but bad in the chain
//! suffers from its parents; one that is bad on both has not learned its constraints.
//! Per SE3 output it also counts the discrete rotation modes (which axis each local axis
//! points along) of the data and of the module's samples: a GAN that drops modes (a grasp
//! from one of a box's four sides only) leaves every scene that needs another one unsolved.
//! And per module with image channels, how much its samples move when it is shown another
//! scene's image: a module that does not read the image cannot avoid the obstacles.

use candle_core::{DType, Tensor};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use super::ModelSampler;
use crate::check::problem::Sense;
use crate::data::{solve, SeedError, Seeder};
use crate::features::{Features, Tolerances};
use crate::geometry::scene::Scene;
use crate::learn::spec::SlotKind;
use crate::learn::Result;
use crate::project::Options;

/// One constraint's mean squared violation ‖φ‖² (inequalities relu'd) over the samples.
#[derive(Debug, Clone, Serialize)]
pub struct ConstraintReport {
    pub constraint: String,
    pub data_conditioned: f64,
    pub chain_conditioned: f64,
}

/// One module: the sum over its attached constraints, then each of them.
#[derive(Debug, Clone, Serialize)]
pub struct FactorReport {
    pub factor: String,
    pub data_conditioned: f64,
    pub chain_conditioned: f64,
    pub constraints: Vec<ConstraintReport>,
    /// For a module with image channels, on the data's conditioning: the mean change of
    /// its samples (outputs scaled by the data's spread) when shown the next solution's
    /// scene image instead of its own, with the same noise, over the mean change between two
    /// noise draws on its own image. Near 0: the module does not read the image.
    pub image_effect: Option<f64>,
}

/// Below this [`FactorReport::image_effect`] a module is reported as not reading the image.
pub const IMAGE_EFFECT_FLOOR: f64 = 0.1;

/// An SE3 output's rotations over discrete modes: the signed axis each local axis is nearest
/// to (one of 48), for the solutions and for the module's samples on each solution's
/// conditioning.
#[derive(Debug, Clone, Serialize)]
pub struct ModeReport {
    pub factor: String,
    pub output: String,
    /// Modes holding at least [`MODE_SHARE`] of the solutions.
    pub data_modes: usize,
    /// The share of the solutions whose mode is among the samples drawn on their own
    /// conditioning: near 1 for a module that keeps the data's modes, near the collapsed
    /// mode's data share for one that always gives the same mode.
    pub mode_recall: f64,
    /// The share of all samples in their most frequent mode.
    pub largest_sample_share: f64,
}

/// A mode counts when it holds at least this share of the solutions.
pub const MODE_SHARE: f64 = 0.05;

/// Below this recall a module is reported as dropping modes.
pub const MODE_RECALL_FLOOR: f64 = 0.5;

/// The rotation mode of an SE3 value `[x, y, z, w, i, j, k]`: per local axis, the index
/// (0-5: +x, −x, +y, −y, +z, −z) of the parent axis it is nearest to.
fn rotation_mode(v: &[f64]) -> [u8; 3] {
    let q = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
        v[3], v[4], v[5], v[6],
    ));
    let r = q.to_rotation_matrix();
    let mut mode = [0u8; 3];
    for (k, m) in mode.iter_mut().enumerate() {
        let c = r.matrix().column(k);
        let i = (0..3)
            .max_by(|&a, &b| c[a].abs().total_cmp(&c[b].abs()))
            .unwrap_or(0);
        *m = (2 * i + usize::from(c[i] < 0.0)) as u8;
    }
    mode
}

/// Counts of each mode among `modes` ([`rotation_mode`] values).
fn mode_counts(modes: impl Iterator<Item = [u8; 3]>) -> (Vec<([u8; 3], usize)>, usize) {
    let mut counts: Vec<([u8; 3], usize)> = Vec::new();
    let mut n = 0;
    for m in modes {
        match counts.iter_mut().find(|(k, _)| *k == m) {
            Some((_, c)) => *c += 1,
            None => counts.push((m, 1)),
        }
        n += 1;
    }
    (counts, n)
}

/// Projected success when the first `exact_modules` modules (in sampling order) give the
/// solution's own values and the rest sample given them. The module whose exact values add
/// the most success is the one the learned seeds lose most by, whatever its constraints'
/// violation says: a grasp between two valid ones violates little but leads the projection
/// into a local minimum, while an arm's joints may violate much and project easily.
#[derive(Debug, Clone, Serialize)]
pub struct ExactUpstream {
    pub exact_modules: usize,
    /// The last module given exact values (`None` when every module samples).
    pub last_exact: Option<String>,
    /// Share of the projected seeds that pass the exact verdict.
    pub success: f64,
}

/// A module is named as the largest loss only when its exact values add at least this much
/// success.
pub const GAIN_FLOOR: f64 = 0.05;

/// The report over a set of (scene, solution) pairs.
#[derive(Debug, Clone, Serialize)]
pub struct ChainReport {
    /// Solutions the conditioning was taken from, and samples drawn per solution.
    pub solutions: usize,
    pub samples_per_solution: usize,
    /// The modules in sampling order.
    pub factors: Vec<FactorReport>,
    /// The first module (in sampling order) whose chain error exceeds its data error by more
    /// than [`BREAK_RATIO`]× plus [`BREAK_FLOOR`]: where the chain starts to break.
    pub first_break: Option<String>,
    /// Mean ‖φ‖² of the whole assignment sampled by the chain.
    pub chain_error: f64,
    /// Rotation modes of each SE3 output, data against the module's samples.
    pub modes: Vec<ModeReport>,
    /// Projected success with 0, 1, … all modules given the solution's values (empty when
    /// no seeds were projected).
    pub exact_upstream: Vec<ExactUpstream>,
    /// The module whose exact values add the most success (at least [`GAIN_FLOOR`]).
    pub largest_loss: Option<String>,
}

/// A module breaks the chain when its chain error exceeds BREAK_RATIO × data error + BREAK_FLOOR.
pub const BREAK_RATIO: f64 = 2.0;
pub const BREAK_FLOOR: f64 = 0.01;

/// Per factor, (coordinate of x, the data's standard deviation of it) for each coordinate
/// of its outputs, over the solutions of `pairs` (1 where they do not vary).
fn output_spread(
    factors: &[crate::learn::spec::FactorSpec],
    pairs: &[(Scene, Vec<f64>)],
) -> Vec<Vec<(usize, f64)>> {
    let n = pairs.len().max(1) as f64;
    factors
        .iter()
        .map(|f| {
            f.outputs
                .iter()
                .flat_map(|o| o.offset..o.offset + o.dim)
                .map(|c| {
                    let mean = pairs.iter().map(|(_, x)| x[c]).sum::<f64>() / n;
                    let var = pairs
                        .iter()
                        .map(|(_, x)| (x[c] - mean).powi(2))
                        .sum::<f64>()
                        / n;
                    (c, if var > 1e-12 { var.sqrt() } else { 1.0 })
                })
                .collect()
        })
        .collect()
}

/// Sum over rows of the distance between `a` and `b` [n, x_dim] in the coordinates
/// `spread` lists, each divided by its spread.
fn paired_change(a: &Tensor, b: &Tensor, spread: &[(usize, f64)]) -> Result<f64> {
    let a = a.to_dtype(DType::F64)?.to_vec2::<f64>()?;
    let b = b.to_dtype(DType::F64)?.to_vec2::<f64>()?;
    Ok(a.iter()
        .zip(&b)
        .map(|(ra, rb)| {
            spread
                .iter()
                .map(|&(c, s)| ((ra[c] - rb[c]) / s).powi(2))
                .sum::<f64>()
                .sqrt()
        })
        .sum())
}

/// Squared violation of each of `constraints` at each row of `x` [n, x_dim].
fn violations(
    features: &Features,
    constraints: &[usize],
    x: &Tensor,
    scene: &Scene,
) -> Result<Vec<Vec<f64>>> {
    let rows = x.to_dtype(DType::F64)?.to_vec2::<f64>()?;
    Ok(squared_violations(features, constraints, &rows, scene))
}

/// ‖φ_c(x)‖² (inequality rows relu'd) of each constraint c of `constraints`, for each x.
pub fn squared_violations(
    features: &Features,
    constraints: &[usize],
    xs: &[Vec<f64>],
    scene: &Scene,
) -> Vec<Vec<f64>> {
    let mut ws = features.workspace();
    let scene = &features.bind(scene);
    xs.iter()
        .map(|x| {
            constraints
                .iter()
                .map(|&c| {
                    let mut phi = vec![0.0; features.row_count(&[c])];
                    features.eval(&[c], x, scene, &mut ws, &mut phi, None);
                    phi.iter()
                        .zip(features.rows(c))
                        .map(|(v, r)| match r.sense {
                            Sense::Eq => v * v,
                            Sense::Ineq => v.max(0.0).powi(2),
                        })
                        .sum()
                })
                .collect()
        })
        .collect()
}

/// Runs the report on `pairs` (scene, a solution of it), `samples` draws per solution, and
/// `projected` seeds per solution and number of exact modules for [`ExactUpstream`] (0: none).
pub fn chain_report(
    sampler: &ModelSampler,
    features: &Features,
    pairs: &[(Scene, Vec<f64>)],
    samples: usize,
    projected: usize,
    rng: &mut ChaCha8Rng,
    mut on_pair: impl FnMut(),
) -> Result<ChainReport> {
    let spec = sampler.spec().clone();
    let dev = sampler.device().clone();
    let nf = spec.factors.len();
    // sums[f][c] = (data, chain)
    let mut sums: Vec<Vec<(f64, f64)>> = spec
        .factors
        .iter()
        .map(|f| vec![(0.0, 0.0); f.constraints.len()])
        .collect();
    let all = features.all();
    let mut chain_total = 0.0;
    // per factor, its data-conditioned samples (rows of x) for the mode counts
    let mut alone_rows: Vec<Vec<Vec<f64>>> = vec![Vec::new(); nf];
    let mut exact = ExactProjection::new(features, nf, projected);
    let spread = output_spread(&spec.factors, pairs);
    // per factor, (change with another image, change between noise draws), summed
    let mut image: Vec<(f64, f64)> = vec![(0.0, 0.0); nf];
    for (p, (scene, x)) in pairs.iter().enumerate() {
        let emb = sampler.embed(scene)?;
        let row: Vec<f32> = x.iter().map(|&v| v as f32).collect();
        let data = Tensor::from_vec(row, (1, x.len()), &dev)?.repeat((samples, 1))?;
        let chain = sampler.sample_tensor(&emb, samples, rng)?;
        for (i, f) in spec.factors.iter().enumerate() {
            let alone = sampler.run_module(&emb, &data, i, rng)?;
            if f.outputs.iter().any(|o| o.kind == SlotKind::Se3) {
                alone_rows[i].extend(alone.to_dtype(DType::F64)?.to_vec2::<f64>()?);
            }
            let d = violations(features, &f.constraints, &alone, scene)?;
            let c = violations(features, &f.constraints, &chain, scene)?;
            for (k, acc) in sums[i].iter_mut().enumerate() {
                acc.0 += d.iter().map(|r| r[k]).sum::<f64>();
                acc.1 += c.iter().map(|r| r[k]).sum::<f64>();
            }
        }
        if pairs.len() > 1 {
            let other = sampler.embed_seen_as(scene, &pairs[(p + 1) % pairs.len()].0)?;
            for (i, f) in spec.factors.iter().enumerate() {
                if f.channels.is_empty() {
                    continue;
                }
                // its own noise streams, so the rest of the report draws as before
                let noise =
                    |k: u64| ChaCha8Rng::seed_from_u64((p as u64) << 20 | (i as u64) << 2 | k);
                let own = sampler.run_module(&emb, &data, i, &mut noise(0))?;
                let swapped = sampler.run_module(&other, &data, i, &mut noise(0))?;
                let redrawn = sampler.run_module(&emb, &data, i, &mut noise(1))?;
                image[i].0 += paired_change(&own, &swapped, &spread[i])?;
                image[i].1 += paired_change(&own, &redrawn, &spread[i])?;
            }
        }
        let whole = violations(features, &all, &chain, scene)?;
        chain_total += whole.iter().flatten().sum::<f64>();
        exact.run(sampler, &emb, scene, &data, rng)?;
        on_pair();
    }
    let n = (pairs.len() * samples).max(1) as f64;
    let problem = features.problem();
    let factors: Vec<FactorReport> = (0..nf)
        .map(|i| {
            let f = &spec.factors[i];
            let constraints: Vec<ConstraintReport> = f
                .constraints
                .iter()
                .zip(&sums[i])
                .map(|(&c, &(d, ch))| ConstraintReport {
                    constraint: problem.constraints[c].name.clone(),
                    data_conditioned: d / n,
                    chain_conditioned: ch / n,
                })
                .collect();
            let (moved, noise) = image[i];
            FactorReport {
                factor: f.name.clone(),
                data_conditioned: constraints.iter().map(|c| c.data_conditioned).sum(),
                chain_conditioned: constraints.iter().map(|c| c.chain_conditioned).sum(),
                constraints,
                image_effect: (!f.channels.is_empty() && noise > 0.0).then(|| moved / noise),
            }
        })
        .collect();
    let first_break = factors
        .iter()
        .find(|f| f.chain_conditioned > BREAK_RATIO * f.data_conditioned + BREAK_FLOOR)
        .map(|f| f.factor.clone());
    let mut modes = Vec::new();
    for (f, rows) in spec.factors.iter().zip(&alone_rows) {
        for o in f.outputs.iter().filter(|o| o.kind == SlotKind::Se3) {
            let span = o.offset..o.offset + 7;
            let wanted: Vec<[u8; 3]> = pairs
                .iter()
                .map(|(_, x)| rotation_mode(&x[span.clone()]))
                .collect();
            let sampled: Vec<[u8; 3]> = rows
                .iter()
                .map(|x| rotation_mode(&x[span.clone()]))
                .collect();
            let (data, nd) = mode_counts(wanted.iter().copied());
            let (got, ns) = mode_counts(sampled.iter().copied());
            let share = |c: usize, n: usize| c as f64 / n.max(1) as f64;
            let held = data
                .iter()
                .filter(|(_, c)| share(*c, nd) >= MODE_SHARE)
                .count();
            // the samples of solution p are rows p·samples .. (p + 1)·samples
            let recalled = wanted
                .iter()
                .zip(sampled.chunks(samples.max(1)))
                .filter(|(want, got)| got.contains(want))
                .count();
            modes.push(ModeReport {
                factor: f.name.clone(),
                output: o.name.clone(),
                data_modes: held,
                mode_recall: share(recalled, pairs.len()),
                largest_sample_share: share(got.iter().map(|(_, c)| *c).max().unwrap_or(0), ns),
            });
        }
    }
    let exact_upstream = exact.finish(&spec.factors);
    let largest_loss = exact_upstream
        .windows(2)
        .map(|w| (w[1].success - w[0].success, &w[1].last_exact))
        .filter(|(gain, _)| *gain >= GAIN_FLOOR)
        .max_by(|a, b| a.0.total_cmp(&b.0))
        .and_then(|(_, name)| name.clone());
    Ok(ChainReport {
        solutions: pairs.len(),
        samples_per_solution: samples,
        factors,
        first_break,
        chain_error: chain_total / n,
        modes,
        exact_upstream,
        largest_loss,
    })
}

/// Projects seeds whose first k modules hold a solution's values ([`ExactUpstream`]), for
/// k = 0 … number of modules, and counts those that pass the verdict.
struct ExactProjection<'a> {
    features: &'a Features,
    projected: usize,
    /// feasible[k]: seeds with k exact modules that passed; `tried` per k alike.
    feasible: Vec<usize>,
    tried: usize,
}

/// Hands out seeds drawn beforehand, in order (to run them through [`solve`]).
struct Drawn(std::vec::IntoIter<Vec<f64>>);

impl Seeder for Drawn {
    fn seed(
        &mut self,
        _: &Scene,
        _: &mut ChaCha8Rng,
        out: &mut [f64],
    ) -> std::result::Result<(), SeedError> {
        let x = self.0.next().ok_or_else(|| SeedError {
            seeder: "diagnose".into(),
            message: "more trials than seeds drawn".into(),
        })?;
        out.copy_from_slice(&x);
        Ok(())
    }
}

impl<'a> ExactProjection<'a> {
    fn new(features: &'a Features, modules: usize, projected: usize) -> Self {
        Self {
            features,
            projected,
            feasible: vec![0; modules + 1],
            tried: 0,
        }
    }

    /// One solution: `data` holds it in its rows (x, f32).
    fn run(
        &mut self,
        sampler: &ModelSampler,
        emb: &super::SceneEmbedding,
        scene: &Scene,
        data: &Tensor,
        rng: &mut ChaCha8Rng,
    ) -> Result<()> {
        if self.projected == 0 {
            return Ok(());
        }
        let x = data.narrow(0, 0, 1)?.repeat((self.projected, 1))?;
        for (k, count) in self.feasible.iter_mut().enumerate() {
            let seeds = sampler.complete(emb, x.clone(), k, rng)?;
            let mut drawn = Drawn(seeds.to_dtype(DType::F64)?.to_vec2::<f64>()?.into_iter());
            let report = solve(
                self.features,
                scene,
                &mut drawn,
                self.projected,
                rng,
                Options::default(),
                Tolerances::default(),
            )
            .map_err(|e| crate::learn::LearnError::Data(e.to_string()))?;
            *count += report.feasible();
        }
        self.tried += self.projected;
        Ok(())
    }

    fn finish(self, factors: &[crate::learn::spec::FactorSpec]) -> Vec<ExactUpstream> {
        if self.tried == 0 {
            return Vec::new();
        }
        self.feasible
            .iter()
            .enumerate()
            .map(|(k, &c)| ExactUpstream {
                exact_modules: k,
                last_exact: k.checked_sub(1).map(|i| factors[i].name.clone()),
                success: c as f64 / self.tried as f64,
            })
            .collect()
    }
}

/// The report as a fixed-width table, constraints indented under their module.
pub fn format_report(r: &ChainReport) -> String {
    let mut s = format!(
        "{} solutions x {} samples; mean squared violation of each module's constraints\n\
         conditioned on the data (as trained) and on the upstream modules (as run)\n\n",
        r.solutions, r.samples_per_solution
    );
    s.push_str(&format!(
        "{:<28} {:>14} {:>14}\n",
        "module / constraint", "on data", "in chain"
    ));
    for f in &r.factors {
        let mark = if r.first_break.as_deref() == Some(f.factor.as_str()) {
            "  <- chain breaks here"
        } else {
            ""
        };
        s.push_str(&format!(
            "{:<28} {:>14.4} {:>14.4}{mark}\n",
            f.factor, f.data_conditioned, f.chain_conditioned
        ));
        for c in &f.constraints {
            s.push_str(&format!(
                "  {:<26} {:>14.4} {:>14.4}\n",
                c.constraint, c.data_conditioned, c.chain_conditioned
            ));
        }
    }
    s.push_str(&format!(
        "\nwhole chain sample: mean squared violation {:.4}\n",
        r.chain_error
    ));
    if !r.exact_upstream.is_empty() {
        s.push_str(
            "\nprojected success with the first modules given the solution's values \
             (the others sample given them); the largest rise names the module the seeds \
             lose most by\n",
        );
        let mut before: Option<f64> = None;
        for e in &r.exact_upstream {
            let name = e
                .last_exact
                .as_deref()
                .unwrap_or("none (every module samples)");
            let mark =
                if r.largest_loss.as_deref() == e.last_exact.as_deref() && e.last_exact.is_some() {
                    "  <- largest loss"
                } else {
                    ""
                };
            let gain = before.map_or(String::new(), |b| format!(" ({:+.3})", e.success - b));
            s.push_str(&format!(
                "  exact up to {:<24} {:>6.3}{gain}{mark}\n",
                name, e.success
            ));
            before = Some(e.success);
        }
    }
    let effects: Vec<(&str, f64)> = r
        .factors
        .iter()
        .filter_map(|f| Some((f.factor.as_str(), f.image_effect?)))
        .collect();
    if !effects.is_empty() {
        s.push_str(
            "\nimage effect: how far each module's samples move when it is shown the next \
             solution's scene image (same noise), over how far two noise draws on its own image \
             lie apart; near 0, the module does not read the image\n",
        );
        for (name, e) in effects {
            let mark = if e < IMAGE_EFFECT_FLOOR {
                "  <- does not read the image"
            } else {
                ""
            };
            s.push_str(&format!("  {name:<26} {e:>6.3}{mark}\n"));
        }
    }
    if !r.modes.is_empty() {
        s.push_str(&format!(
            "\nrotation modes of SE3 outputs: modes holding at least {:.0} % of the solutions; \
             recall = share of solutions whose mode the module's samples on their conditioning \
             reach; largest = share of all samples in one mode\n",
            100.0 * MODE_SHARE
        ));
        for m in &r.modes {
            let mark = if m.mode_recall < MODE_RECALL_FLOOR {
                "  <- drops modes"
            } else {
                ""
            };
            s.push_str(&format!(
                "  {:<26} modes {:>2}, recall {:>5.2}, largest {:>5.1} %{mark}\n",
                format!("{} ({})", m.factor, m.output),
                m.data_modes,
                m.mode_recall,
                100.0 * m.largest_sample_share
            ));
        }
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{UnitQuaternion, Vector3};

    fn se3(q: UnitQuaternion<f64>) -> Vec<f64> {
        vec![0.1, 0.2, 0.3, q.w, q.i, q.j, q.k]
    }

    /// The change is the sum over rows of the scaled distance in the listed coordinates
    /// only: 0 between a tensor and itself.
    #[test]
    fn paired_change_scales_each_coordinate_by_its_spread() {
        let dev = candle_core::Device::Cpu;
        let a = Tensor::new(&[[0.0f32, 1.0, 5.0], [2.0, 2.0, 5.0]], &dev).unwrap();
        let b = Tensor::new(&[[3.0f32, 5.0, 9.0], [2.0, 2.0, -1.0]], &dev).unwrap();
        let spread = [(0, 1.0), (1, 2.0)];
        assert_eq!(paired_change(&a, &a, &spread).unwrap(), 0.0);
        // row 0: (3, 4/2) → √13; row 1: 0 (its third coordinate is not listed)
        let d = paired_change(&a, &b, &spread).unwrap();
        assert!((d - 13f64.sqrt()).abs() < 1e-9, "{d}");
    }

    #[test]
    fn rotation_modes_name_the_axis_each_local_axis_points_along() {
        assert_eq!(rotation_mode(&se3(UnitQuaternion::identity())), [0, 2, 4]);
        // a half turn about z flips x and y; a quarter turn about x sends y to z, z to −y
        let half_z = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::PI);
        assert_eq!(rotation_mode(&se3(half_z)), [1, 3, 4]);
        let quarter_x =
            UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::FRAC_PI_2);
        assert_eq!(rotation_mode(&se3(quarter_x)), [0, 4, 3]);
        // a quaternion and its negative are the same rotation; small tilts keep the mode
        let q = UnitQuaternion::from_euler_angles(0.2, -0.1, 0.3);
        let mut neg = se3(q);
        for v in &mut neg[3..] {
            *v = -*v;
        }
        assert_eq!(rotation_mode(&neg), [0, 2, 4]);
        let (counts, n) = mode_counts([se3(q), se3(half_z), neg].iter().map(|v| rotation_mode(v)));
        assert_eq!(n, 3);
        assert_eq!(counts, vec![([0, 2, 4], 2), ([1, 3, 4], 1)]);
    }
}
