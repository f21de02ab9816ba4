//! What the benchmark and the ablation share: one random stream per work unit, a model
//! seeder whose seeds depend only on that stream, fingerprints of the inputs a journal's
//! units were made from, and the machine the timings were measured on.

use std::path::Path;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use sha2::{Digest, Sha256};

use crate::data::{SeedError, Seeder};
use crate::geometry::scene::Scene;
use crate::runtime::ModelSampler;

/// The random stream of one unit, a function of (what, scene number, repetition) only, so
/// results do not depend on which thread ran the unit or in what order.
pub fn unit_rng(what: &str, scene: u64, repeat: usize) -> ChaCha8Rng {
    let mut h = Sha256::new();
    h.update(what.as_bytes());
    h.update([0]);
    h.update(scene.to_le_bytes());
    h.update((repeat as u64).to_le_bytes());
    let digest: [u8; 32] = h.finalize().into();
    ChaCha8Rng::from_seed(digest)
}

/// Seeds from a trained model for one unit: the first call embeds the scene and samples
/// `batch` seeds in one network pass with the unit's stream; later calls hand them out in
/// order, sampling another batch when they run out. Every seed handed out is kept in
/// `handed` (the ablation measures them).
pub struct ModelSeeds<'a> {
    sampler: &'a ModelSampler,
    batch: usize,
    queue: Vec<Vec<f64>>,
    embedding: Option<crate::runtime::SceneEmbedding>,
    keep: bool,
    image_of: Option<&'a Scene>,
    /// Seeds the factors no module samples (library modules that do not cover the problem).
    base: Option<Box<dyn Seeder + 'a>>,
    pub handed: Vec<Vec<f64>>,
}

impl<'a> ModelSeeds<'a> {
    /// `keep`: remember the seeds handed out.
    pub fn new(sampler: &'a ModelSampler, batch: usize, keep: bool) -> Self {
        Self {
            sampler,
            batch: batch.max(1),
            queue: Vec::new(),
            embedding: None,
            keep,
            image_of: None,
            base: sampler.rand_base(),
            handed: Vec::new(),
        }
    }

    /// Seeds conditioned on the images of `other` instead of the scene's own (the frame
    /// targets still come from the scene): the `deep_other_image` ablation.
    pub fn with_images_of(mut self, other: &'a Scene) -> Self {
        self.image_of = Some(other);
        self
    }

    /// Seeds whose factors without a module come from `base` (`--library`, `--fallback rand`).
    pub fn with_base(mut self, base: Box<dyn Seeder + 'a>) -> Self {
        self.base = Some(base);
        self
    }
}

impl Seeder for ModelSeeds<'_> {
    fn seed(
        &mut self,
        scene: &Scene,
        rng: &mut ChaCha8Rng,
        out: &mut [f64],
    ) -> Result<(), SeedError> {
        let fail = |message: String| SeedError {
            seeder: "deep".into(),
            message,
        };
        if self.queue.is_empty() {
            if self.embedding.is_none() {
                let embedding = match self.image_of {
                    None => self.sampler.embed(scene),
                    Some(other) => self.sampler.embed_seen_as(scene, other),
                };
                self.embedding = Some(embedding.map_err(|e| fail(e.to_string()))?);
            }
            let emb = self.embedding.as_ref().expect("embedded above");
            self.queue = match &mut self.base {
                None => self.sampler.sample(emb, self.batch, rng),
                Some(base) => self
                    .sampler
                    .sample_over(emb, self.batch, base.as_mut(), scene, rng),
            }
            .map_err(|e| fail(e.to_string()))?;
            self.queue.reverse();
        }
        let x = self.queue.pop().expect("refilled above");
        crate::runtime::check_finite("deep", &x, scene)?;
        out.copy_from_slice(&x);
        if self.keep {
            self.handed.push(x);
        }
        Ok(())
    }
}

/// Hex SHA-256 of the files of a trained model (manifest and weights): units made with
/// another model must not be mixed with this one's.
pub fn model_fingerprint(dir: &Path) -> std::io::Result<String> {
    let mut h = Sha256::new();
    for name in [
        crate::learn::checkpoint::MANIFEST,
        crate::learn::checkpoint::WEIGHTS,
    ] {
        hash_file(&mut h, &dir.join(name))?;
    }
    Ok(hex(&h.finalize()))
}

/// Adds the file's length and bytes to `h`; a read error names the file.
fn hash_file(h: &mut Sha256, path: &Path) -> std::io::Result<()> {
    let bytes = std::fs::read(path)
        .map_err(|e| std::io::Error::new(e.kind(), format!("{}: {e}", path.display())))?;
    h.update((bytes.len() as u64).to_le_bytes());
    h.update(&bytes);
    Ok(())
}

/// Hex SHA-256 of the library modules a zero-shot model is made of (`dgcs eval
/// --library`), factor by factor: each module's manifest and weights, or a mark for a
/// factor Rand seeds. Units made with other modules are not mixed in.
pub fn library_fingerprint(
    reuse: &[Option<crate::learn::library::Reuse>],
) -> std::io::Result<String> {
    let mut h = Sha256::new();
    for r in reuse {
        match r {
            None => h.update(b"rand"),
            Some(r) => {
                h.update(r.entry.signature_hash.as_bytes());
                for name in [
                    crate::learn::library::ENTRY_MANIFEST,
                    crate::learn::library::ENTRY_WEIGHTS,
                ] {
                    hash_file(&mut h, &r.entry_dir.join(name))?;
                }
            }
        }
    }
    Ok(hex(&h.finalize()))
}

/// Hex SHA-256 of a list of assignments (the training solutions Rand Data draws from), in
/// the order given; the dataset loader sorts them by scene number, so the same data gives
/// the same fingerprint however the file was written.
pub fn solutions_fingerprint(solutions: &[Vec<f64>]) -> String {
    let mut h = Sha256::new();
    for x in solutions {
        h.update((x.len() as u64).to_le_bytes());
        for v in x {
            h.update(v.to_le_bytes());
        }
    }
    hex(&h.finalize())
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// The machine timings were measured on.
#[derive(Debug, Clone, Serialize, serde::Deserialize, PartialEq)]
pub struct Machine {
    /// Logical cores the process may use.
    pub cores: usize,
    /// Threads that ran units side by side (each unit on one thread).
    pub threads: usize,
    /// The CPU's model name, where the system says (Linux `/proc/cpuinfo`).
    pub cpu: Option<String>,
}

impl Machine {
    pub fn this() -> Machine {
        let cpu = std::fs::read_to_string("/proc/cpuinfo").ok().and_then(|t| {
            t.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split_once(':'))
                .map(|(_, v)| v.trim().to_string())
        });
        Machine {
            cores: std::thread::available_parallelism().map_or(1, |n| n.get()),
            threads: rayon::current_num_threads(),
            cpu,
        }
    }
}

/// Mean and sample standard deviation (n − 1; 0 for fewer than two values); None when empty.
pub fn mean_std(values: &[f64]) -> Option<(f64, f64)> {
    if values.is_empty() {
        return None;
    }
    let n = values.len() as f64;
    let mean = values.iter().sum::<f64>() / n;
    let std = if values.len() < 2 {
        0.0
    } else {
        (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt()
    };
    Some((mean, std))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::Rng;

    #[test]
    fn unit_streams_differ_by_every_part_and_repeat_exactly() {
        let draw = |w: &str, s: u64, r: usize| unit_rng(w, s, r).random::<u64>();
        assert_eq!(draw("rand", 5, 1), draw("rand", 5, 1));
        let base = draw("rand", 5, 1);
        assert_ne!(base, draw("deep", 5, 1));
        assert_ne!(base, draw("rand", 6, 1));
        assert_ne!(base, draw("rand", 5, 2));
    }

    #[test]
    fn mean_std_uses_n_minus_one() {
        let (m, s) = mean_std(&[1.0, 2.0, 3.0, 4.0]).unwrap();
        assert_eq!(m, 2.5);
        assert!((s - (5.0f64 / 3.0).sqrt()).abs() < 1e-12);
        assert_eq!(mean_std(&[7.0]), Some((7.0, 0.0)));
        assert_eq!(mean_std(&[]), None);
    }
}
