//! Whether a library module serves a factor better than Rand does: a short zero-shot
//! evaluation on scenes of the new problem's data (`--measure-reuse`, docs/reuse.md). The
//! coverage of a module's training range says whether the new data lie where the module was
//! trained; this measures what the reuse is for, seeds that project.

use crate::data::{solve, RandSeeder, SeedError, Seeder};
use crate::features::{Features, Tolerances};
use crate::geometry::scene::Scene;
use crate::graph::Plan;
use crate::learn::library::Reuse;
use crate::project::Options;
use crate::runtime::ModelSampler;

use super::units::{unit_rng, ModelSeeds};

/// One factor's test: the zero-shot success with its module and with Rand in its place (the
/// other factors as chosen before it).
#[derive(Debug, Clone, PartialEq)]
pub struct ReuseTest {
    pub factor: usize,
    pub with_module: f64,
    pub with_rand: f64,
    /// Seeds behind each rate.
    pub seeds: usize,
}

impl ReuseTest {
    /// The module serves when its seeds project more often than with Rand in its place, by
    /// at least two standard errors of the difference: a module that only ties with Rand
    /// is better trained anew, and a difference within the noise of the test is no reason
    /// to keep it.
    pub fn keeps(&self) -> bool {
        let n = self.seeds.max(1) as f64;
        let var = |p: f64| p * (1.0 - p) / n;
        let lift = self.with_module - self.with_rand;
        lift > 0.0 && lift >= 2.0 * (var(self.with_module) + var(self.with_rand)).sqrt()
    }
}

/// The fraction of zero-shot seeds that project to feasible on `scenes`, `seeds` per scene:
/// the modules of `reuse`, Rand for the factors without one. Each scene has its own random
/// stream, the same for every choice of modules.
pub fn zero_shot_success(
    plan: &Plan,
    features: &Features,
    reuse: &[Option<Reuse>],
    scenes: &[Scene],
    seeds: usize,
) -> Result<f64, SeedError> {
    // with no module left, Rand seeds everything
    let sampler = match reuse.iter().any(Option::is_some) {
        true => Some(
            ModelSampler::from_library(plan, reuse).map_err(|e| SeedError {
                seeder: "library".into(),
                message: e.to_string(),
            })?,
        ),
        false => None,
    };
    let mut feasible = 0;
    for scene in scenes {
        let rand = Box::new(RandSeeder::new(features));
        let mut seeder: Box<dyn Seeder + '_> = match &sampler {
            Some(s) => Box::new(ModelSeeds::new(s, seeds, false).with_base(rand)),
            None => rand,
        };
        let mut rng = unit_rng("reuse_test", scene.number, 0);
        let report = solve(
            features,
            scene,
            seeder.as_mut(),
            seeds,
            &mut rng,
            Options::default(),
            Tolerances::default(),
        )?;
        feasible += report.feasible();
    }
    Ok(feasible as f64 / (scenes.len() * seeds).max(1) as f64)
}

/// Tests every reused module in factor order against Rand in its place and drops those that
/// do not beat it ([`ReuseTest::keeps`]), each test with the choices made before it.
/// Returns the choice and the tests.
pub fn choose_by_test(
    plan: &Plan,
    features: &Features,
    mut reuse: Vec<Option<Reuse>>,
    scenes: &[Scene],
    seeds: usize,
) -> Result<(Vec<Option<Reuse>>, Vec<ReuseTest>), SeedError> {
    let mut tests = Vec::new();
    let mut current = zero_shot_success(plan, features, &reuse, scenes, seeds)?;
    for i in 0..reuse.len() {
        if reuse[i].is_none() {
            continue;
        }
        let mut without = reuse.clone();
        without[i] = None;
        let with_rand = zero_shot_success(plan, features, &without, scenes, seeds)?;
        let test = ReuseTest {
            factor: i,
            with_module: current,
            with_rand,
            seeds: scenes.len() * seeds,
        };
        if !test.keeps() {
            reuse = without;
            current = with_rand;
        }
        tests.push(test);
    }
    Ok((reuse, tests))
}

#[cfg(test)]
mod tests {
    use super::ReuseTest;

    fn test(with_module: f64, with_rand: f64, seeds: usize) -> ReuseTest {
        ReuseTest {
            factor: 0,
            with_module,
            with_rand,
            seeds,
        }
    }

    #[test]
    fn a_module_serves_only_when_it_beats_rand_beyond_the_noise() {
        // drop's place configuration: 2.5 points over 400 seeds is within the noise
        assert!(!test(0.865, 0.840, 400).keeps());
        // fetch's placement: far above Rand
        assert!(test(0.770, 0.340, 400).keeps());
        // the same lift is significant over many more seeds
        assert!(test(0.865, 0.840, 10_000).keeps());
        // a tie or a loss never keeps it, even with no spread (all or nothing projects)
        assert!(!test(0.0, 0.0, 400).keeps());
        assert!(!test(1.0, 1.0, 400).keeps());
        assert!(!test(0.5, 0.6, 400).keeps());
        assert!(test(1.0, 0.0, 400).keeps());
    }
}
