//! Seeders side by side (paper 6.3-6.4): each seeder runs Algorithm 1 on the same evaluation
//! scenes; we count feasible projections and trials to the first feasible seed.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::data::{solve, SeedError, Seeder, SolveReport};
use crate::features::{Features, Tolerances};
use crate::geometry::scene::Scene;
use crate::project::Options;

use super::metrics::{success_rate, trials_to_solve};

/// One seeder's results over all evaluation scenes.
#[derive(Debug, Clone, Serialize)]
pub struct SeederResult {
    pub name: String,
    /// Fraction of all seeds whose projection is feasible (exact verdict).
    pub success_rate: f64,
    /// Mean over scenes of the trials to the first feasible seed, capped at `trials`.
    pub mean_trials: f64,
    /// Scenes with at least one feasible seed.
    pub solved_scenes: usize,
    /// Trials to solve, per scene (for the histogram).
    pub trials_per_scene: Vec<usize>,
    /// Mean ‖φ(x̃)‖² of the seeds.
    pub seed_error: f64,
    /// Median projection time per seed, milliseconds.
    pub projection_ms_median: f64,
    /// Median time per seed, seeding included (network, and a staged seeder's stage
    /// projections), milliseconds.
    pub trial_ms_median: f64,
    /// Mean time per seed, seeding included. Seeders that draw all of a scene's seeds in
    /// one batch spend it in the first trial, so the mean, not the median, is their cost.
    pub trial_ms_mean: f64,
}

/// Runs every seeder on every scene with `trials` seeds each. The rng of (seeder, scene) is
/// seeded from the scene number, so each result reproduces on its own. A seeder error
/// stops the comparison.
pub fn compare_seeders(
    features: &Features,
    scenes: &[Scene],
    seeders: &mut [(String, Box<dyn Seeder + '_>)],
    trials: usize,
    options: Options,
    mut on_scene: impl FnMut(&str, usize),
) -> Result<Vec<SeederResult>, SeedError> {
    seeders
        .iter_mut()
        .map(|(name, seeder)| {
            let reports: Vec<SolveReport> = scenes
                .iter()
                .enumerate()
                .map(|(i, scene)| {
                    let mut rng = ChaCha8Rng::seed_from_u64(scene.number ^ 0x5eed_0000);
                    let report = solve(
                        features,
                        scene,
                        seeder.as_mut(),
                        trials,
                        &mut rng,
                        options,
                        Tolerances::default(),
                    )?;
                    on_scene(name, i);
                    Ok(report)
                })
                .collect::<Result<_, SeedError>>()?;
            Ok(summarize(name, &reports, trials))
        })
        .collect()
}

fn summarize(name: &str, reports: &[SolveReport], cap: usize) -> SeederResult {
    let feasible: Vec<bool> = reports
        .iter()
        .flat_map(|r| r.trials.iter().map(|t| t.solution.is_some()))
        .collect();
    let trials_per_scene: Vec<usize> = reports
        .iter()
        .map(|r| {
            let f: Vec<bool> = r.trials.iter().map(|t| t.solution.is_some()).collect();
            trials_to_solve(&f, cap)
        })
        .collect();
    let n = reports.len().max(1) as f64;
    let mut times: Vec<f64> = reports
        .iter()
        .flat_map(|r| r.trials.iter().map(|t| t.projection_ms))
        .collect();
    let mut trial_times: Vec<f64> = reports
        .iter()
        .flat_map(|r| r.trials.iter().map(|t| t.trial_ms))
        .collect();
    let seeds = feasible.len().max(1) as f64;
    SeederResult {
        name: name.to_string(),
        success_rate: success_rate(&feasible),
        mean_trials: trials_per_scene.iter().sum::<usize>() as f64 / n,
        solved_scenes: reports.iter().filter(|r| r.feasible() > 0).count(),
        trials_per_scene,
        seed_error: reports
            .iter()
            .flat_map(|r| r.trials.iter().map(|t| t.seed_error))
            .sum::<f64>()
            / seeds,
        projection_ms_median: crate::data::solve::percentile(&mut times, 0.5),
        trial_ms_mean: trial_times.iter().sum::<f64>() / trial_times.len().max(1) as f64,
        trial_ms_median: crate::data::solve::percentile(&mut trial_times, 0.5),
    }
}

/// A fixed-width table of the results, one row per seeder.
pub fn format_table(results: &[SeederResult], scenes: usize, trials: usize) -> String {
    let mut s = format!(
        "{scenes} evaluation scenes, {trials} seeds each (trials to solve capped at {trials})\n\n"
    );
    s.push_str(&format!(
        "{:<15} {:>12} {:>12} {:>8} {:>12} {:>14} {:>15}\n",
        "seeder",
        "success rate",
        "mean trials",
        "solved",
        "seed error",
        "projection ms",
        "mean trial ms"
    ));
    for r in results {
        s.push_str(&format!(
            "{:<15} {:>12.3} {:>12.2} {:>8} {:>12.3} {:>14.3} {:>15.3}\n",
            r.name,
            r.success_rate,
            r.mean_trials,
            format!("{}/{}", r.solved_scenes, scenes),
            r.seed_error,
            r.projection_ms_median,
            r.trial_ms_mean
        ));
    }
    s
}
