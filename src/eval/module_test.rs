//! Whether a module serves a factor better than Rand does, by a short evaluation: seeds
//! drawn with the module and with Rand in its place, on the same scenes, and how many of
//! each project to feasible. Two uses: a library module for a new problem (`--measure-reuse`,
//! docs/reuse.md), where coverage only says whether the new data lie where the module was
//! trained; and each module of a model just trained (`dgcs train --choose-modules`,
//! docs/learning.md), where a module that Rand beats is left to Rand.

use crate::data::{solve, RandSeeder, SeedError, Seeder};
use crate::features::{Features, Tolerances};
use crate::geometry::scene::Scene;
use crate::graph::Plan;
use crate::learn::checkpoint::{ModuleChoice, ModuleChoiceTest};
use crate::learn::library::Reuse;
use crate::project::Options;
use crate::runtime::ModelSampler;
use rayon::prelude::*;

use super::units::{unit_rng, ModelSeeds};

/// One factor's test: the zero-shot success with its module and with Rand in its place (the
/// other factors as chosen before it).
#[derive(Debug, Clone, PartialEq)]
pub struct ReuseTest {
    pub factor: usize,
    pub with_module: f64,
    pub with_rand: f64,
    /// Standard error of the difference, paired by scene: both arms run on the same scenes,
    /// so the scenes' own difficulty (a scene no seed solves) cancels.
    pub se: f64,
    /// Seeds behind each rate.
    pub seeds: usize,
}

impl ReuseTest {
    /// The test of `factor` from each scene's count of seeds that project, with the module
    /// and with Rand, out of `per_scene` seeds.
    pub fn from_counts(
        factor: usize,
        with_module: &[usize],
        with_rand: &[usize],
        per_scene: usize,
    ) -> Self {
        let k = per_scene.max(1) as f64;
        let n = with_module.len().max(1) as f64;
        let rate = |c: &[usize]| c.iter().sum::<usize>() as f64 / (n * k);
        let diff: Vec<f64> = with_module
            .iter()
            .zip(with_rand)
            .map(|(&a, &b)| (a as f64 - b as f64) / k)
            .collect();
        let mean = diff.iter().sum::<f64>() / n;
        let var = diff.iter().map(|d| (d - mean).powi(2)).sum::<f64>() / (n - 1.0).max(1.0);
        ReuseTest {
            factor,
            with_module: rate(with_module),
            with_rand: rate(with_rand),
            se: (var / n).sqrt(),
            seeds: with_module.len() * per_scene,
        }
    }

    /// The module serves when its seeds project more often than with Rand in its place, by
    /// at least two standard errors of the difference: a module that only ties with Rand
    /// is better trained anew, and a difference within the noise of the test is no reason
    /// to keep it.
    pub fn keeps(&self) -> bool {
        let lift = self.with_module - self.with_rand;
        lift > 0.0 && lift >= 2.0 * self.se
    }

    /// Rand in the module's place projects more often than the module: a module trained for
    /// the problem goes whenever the test puts Rand ahead, by any margin. Whichever arm the
    /// test puts ahead is the better bet, and keeping a module on a tie within the noise is
    /// not free: Assembly's `tb`, kept on 0.458 against 0.478 ± 0.015, cost 0.04 in success
    /// rate on 300 × 10 evaluation problems (docs/learning.md, "The choice's rule").
    pub fn loses(&self) -> bool {
        self.with_rand > self.with_module
    }
}

/// Per scene, how many of `seeds` zero-shot seeds project to feasible: the modules of
/// `reuse`, Rand for the factors without one.
pub fn zero_shot_success(
    plan: &Plan,
    features: &Features,
    reuse: &[Option<Reuse>],
    scenes: &[Scene],
    seeds: usize,
) -> Result<Vec<usize>, SeedError> {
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
    feasible_per_scene(sampler.as_ref(), features, scenes, seeds, "reuse_test")
}

/// Per scene, how many of `seeds` seeds project to feasible, drawn by `sampler` over Rand
/// (Rand alone without one). Each scene has its own random stream (named `stream`), the
/// same for every choice of modules; scenes run in parallel.
pub fn feasible_per_scene(
    sampler: Option<&ModelSampler>,
    features: &Features,
    scenes: &[Scene],
    seeds: usize,
    stream: &str,
) -> Result<Vec<usize>, SeedError> {
    scenes
        .par_iter()
        .map(|scene| {
            let rand = Box::new(RandSeeder::new(features));
            let mut seeder: Box<dyn Seeder + '_> = match sampler {
                Some(s) => Box::new(ModelSeeds::new(s, seeds, false).with_base(rand)),
                None => rand,
            };
            let mut rng = unit_rng(stream, scene.number, 0);
            let report = solve(
                features,
                scene,
                seeder.as_mut(),
                seeds,
                &mut rng,
                Options::default(),
                Tolerances::default(),
            )?;
            Ok(report.feasible())
        })
        .collect()
}

/// Tests the modules of `candidates`, in factor order, each against Rand in its place with
/// the choices made before it; `rate(dropped)` is each scene's count of feasible seeds (of
/// `seeds`) with the factors marked in `dropped` left to Rand, and `drop(test)` says
/// whether a tested module goes. Returns the factors dropped and the tests.
fn choose_in_order(
    candidates: &[bool],
    mut rate: impl FnMut(&[bool]) -> Result<Vec<usize>, SeedError>,
    drop: impl Fn(&ReuseTest) -> bool,
    seeds: usize,
) -> Result<(Vec<bool>, Vec<ReuseTest>), SeedError> {
    let mut dropped = vec![false; candidates.len()];
    let mut tests = Vec::new();
    let mut current = rate(&dropped)?;
    for i in (0..candidates.len()).filter(|&i| candidates[i]) {
        dropped[i] = true;
        let with_rand = rate(&dropped)?;
        let test = ReuseTest::from_counts(i, &current, &with_rand, seeds);
        match drop(&test) {
            true => current = with_rand,
            false => dropped[i] = false,
        }
        tests.push(test);
    }
    Ok((dropped, tests))
}

/// The module choice of a model just trained: each learned module, in factor order, is left
/// to Rand when Rand in its place projects more often ([`ReuseTest::loses`]). `sampler` must
/// hold every learned module; `scenes` are held out from training and evaluation. `before_run()` is called before each of the test's runs
/// (one more than the modules) and may stop the test with an error (Ctrl-C). The sampler is
/// left with the choice applied.
pub fn choose_modules(
    sampler: &mut ModelSampler,
    features: &Features,
    scenes: &[Scene],
    seeds: usize,
    first_scene: u64,
    before_run: &dyn Fn() -> Result<(), SeedError>,
) -> Result<ModuleChoice, SeedError> {
    let n = sampler.spec().factors.len();
    let candidates: Vec<bool> = (0..n).map(|i| sampler.has_module(i)).collect();
    let rate = |dropped: &[bool]| {
        before_run()?;
        for (i, &d) in dropped.iter().enumerate() {
            if candidates[i] {
                sampler.set_dropped(i, d);
            }
        }
        feasible_per_scene(Some(&*sampler), features, scenes, seeds, "module_choice")
    };
    let (dropped, tests) = choose_in_order(&candidates, rate, ReuseTest::loses, seeds)?;
    for (i, &d) in dropped.iter().enumerate() {
        sampler.set_dropped(i, d);
    }
    let name = |i: usize| sampler.spec().factors[i].name.clone();
    Ok(ModuleChoice {
        rule: crate::learn::checkpoint::CHOICE_RULE.into(),
        first_scene,
        scenes: scenes.len(),
        seeds,
        tests: tests
            .iter()
            .map(|t| ModuleChoiceTest {
                factor: name(t.factor),
                with_module: t.with_module,
                with_rand: t.with_rand,
                se: t.se,
                kept: !dropped[t.factor],
            })
            .collect(),
        rand_factors: (0..n).filter(|&i| dropped[i]).map(name).collect(),
    })
}

/// Tests every reused module in factor order against Rand in its place and drops those that
/// do not beat it ([`ReuseTest::keeps`]), each test with the choices made before it.
/// Returns the choice and the tests.
pub fn choose_by_test(
    plan: &Plan,
    features: &Features,
    reuse: Vec<Option<Reuse>>,
    scenes: &[Scene],
    seeds: usize,
) -> Result<(Vec<Option<Reuse>>, Vec<ReuseTest>), SeedError> {
    let candidates: Vec<bool> = reuse.iter().map(Option::is_some).collect();
    let without = |dropped: &[bool]| -> Vec<Option<Reuse>> {
        reuse
            .iter()
            .zip(dropped)
            .map(|(r, &d)| if d { None } else { r.clone() })
            .collect()
    };
    let rate =
        |dropped: &[bool]| zero_shot_success(plan, features, &without(dropped), scenes, seeds);
    let keeps = |t: &ReuseTest| !t.keeps();
    let (dropped, tests) = choose_in_order(&candidates, rate, keeps, seeds)?;
    Ok((without(&dropped), tests))
}

#[cfg(test)]
mod tests {
    use super::ReuseTest;

    /// A test over scenes given as (feasible with the module, with Rand, how many such
    /// scenes), 10 seeds each.
    fn test(scenes: &[(usize, usize, usize)]) -> ReuseTest {
        let (mut a, mut b) = (Vec::new(), Vec::new());
        for &(m, r, n) in scenes {
            a.extend(std::iter::repeat_n(m, n));
            b.extend(std::iter::repeat_n(r, n));
        }
        ReuseTest::from_counts(0, &a, &b, 10)
    }

    #[test]
    fn the_rates_and_their_paired_spread_come_from_the_scenes() {
        let t = test(&[(9, 7, 20), (0, 0, 20)]);
        assert_eq!((t.with_module, t.with_rand, t.seeds), (0.45, 0.35, 400));
        // differences 0.2 and 0 on 20 scenes each, about their mean 0.1
        let se = (40.0 * 0.1f64.powi(2) / 39.0 / 40.0).sqrt();
        assert!((t.se - se).abs() < 1e-12, "{t:?}");
        // one more seed on every scene: no spread at all
        assert!(test(&[(6, 5, 40)]).se < 1e-12);
    }

    #[test]
    fn a_module_serves_only_when_it_beats_rand_beyond_the_noise() {
        // one more feasible seed of ten on every scene: beyond any noise
        assert!(test(&[(6, 5, 40)]).keeps());
        // +0.3 on 21 scenes, −0.3 on 19: +0.015 within the noise
        assert!(!test(&[(5, 2, 21), (2, 5, 19)]).keeps());
        // the same pattern over a hundred times the scenes is significant
        assert!(test(&[(5, 2, 2100), (2, 5, 1900)]).keeps());
        // a tie or a loss never keeps it, even with no spread (all or nothing projects)
        assert!(!test(&[(0, 0, 40)]).keeps());
        assert!(!test(&[(10, 10, 40)]).keeps());
        assert!(!test(&[(5, 6, 40)]).keeps());
        assert!(test(&[(10, 0, 40)]).keeps());
    }

    #[test]
    fn a_trained_module_goes_whenever_rand_is_ahead() {
        // the learned pick grasp that Rand's scene-aware grasp beats on most scenes
        assert!(test(&[(6, 8, 60), (0, 0, 10), (9, 9, 30)]).loses());
        // within the noise it goes too: Rand is the better bet
        let close = test(&[(2, 7, 20), (7, 2, 19), (5, 5, 1)]);
        assert!(
            close.with_rand - close.with_module < 2.0 * close.se,
            "{close:?}"
        );
        assert!(close.loses());
        // an exact tie keeps it
        assert!(!test(&[(5, 5, 40)]).loses());
        assert!(!test(&[(2, 7, 20), (7, 2, 20)]).loses());
        // a module ahead of Rand never goes, by however little
        assert!(!test(&[(9, 3, 40)]).loses());
        assert!(!test(&[(7, 2, 20), (2, 7, 19), (5, 5, 1)]).loses());
        // keeping and losing never both hold
        for scenes in [[(2, 9, 40)], [(9, 2, 40)], [(5, 5, 40)]] {
            let t = test(&scenes);
            assert!(!(t.keeps() && t.loses()), "{t:?}");
        }
    }
}
