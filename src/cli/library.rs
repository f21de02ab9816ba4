//! `dgcs library add|list`, and the reuse report that `compile`, `train`, `sample` and
//! `solve` share when given `--library`.

use std::path::{Path, PathBuf};

use miette::miette;
use serde_json::{json, Value};

use crate::data::Dataset;
use crate::eval::module_test::{choose_by_test, ReuseTest};
use crate::features::Features;
use crate::geometry::scene::Scene;
use crate::graph::Plan;
use crate::learn::library::{architecture_difference, Added, FactorMatch, Library, Reuse};
use crate::learn::signature::RobotIdentity;
use crate::learn::TrainConfig;

/// Arguments of `dgcs library`.
#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(subcommand)]
    pub action: Action,
}

#[derive(Debug, clap::Subcommand)]
pub enum Action {
    /// Add every module of a trained model to a library.
    Add {
        /// The trained model's directory.
        model: PathBuf,
        /// The library directory (created when missing).
        #[arg(long)]
        library: PathBuf,
        /// The .cg file the model was trained on (default: the one its manifest records).
        #[arg(long)]
        problem: Option<PathBuf>,
        /// Replace library modules of the same signature (default: add beside them).
        #[arg(long)]
        replace: bool,
    },
    /// List a library's modules with their provenance.
    List {
        library: PathBuf,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
}

pub fn run(args: Args) -> miette::Result<()> {
    match args.action {
        Action::Add {
            model,
            library,
            problem,
            replace,
        } => add(&model, &library, problem, replace),
        Action::List { library, json } => list(&library, json),
    }
}

fn add(
    model: &Path,
    library: &Path,
    problem: Option<PathBuf>,
    replace: bool,
) -> miette::Result<()> {
    let manifest = crate::learn::checkpoint::Manifest::load(model)?
        .ok_or_else(|| miette!("{}: no trained model here", model.display()))?;
    let file = problem.or(manifest.problem.clone()).ok_or_else(|| {
        miette!(
            "{}: the model does not record its problem file (trained before module reuse); \
             pass it with --problem FILE",
            model.join(crate::learn::checkpoint::MANIFEST).display()
        )
    })?;
    let plan = crate::compile_file(&file).map_err(|e| crate::diagnostics::report(&e))?;
    let added = Library::add_model(library, model, &plan, replace)?;
    for (f, (dir, what)) in manifest.spec.factors.iter().zip(&added) {
        let what = match what {
            Added::New => "added as",
            Added::Kept => "already in the library (same signature, same model), kept:",
            Added::Replaced => "replaced the modules of the same signature:",
        };
        println!("{:<14} {what} {}", f.name, module_name(dir));
    }
    let new = added.iter().filter(|(_, a)| *a != Added::Kept).count();
    eprintln!(
        "{new} of {} module(s) of {} written to {}",
        added.len(),
        plan.problem.name,
        library.display()
    );
    Ok(())
}

fn list(library: &Path, as_json: bool) -> miette::Result<()> {
    if !library.is_dir() {
        return Err(miette!("{}: no such library directory", library.display()));
    }
    let lib = Library::open(library)?;
    if as_json {
        let modules: Vec<Value> = lib
            .entries
            .iter()
            .map(|(dir, e)| {
                json!({
                    "module": dir.file_name().map(|n| n.to_string_lossy().to_string()),
                    "signature": e.signature_hash,
                    "provenance": e.provenance,
                })
            })
            .collect();
        println!("{}", json!({ "modules": modules }));
        return Ok(());
    }
    println!(
        "{:<34} {:<12} {:<18} {:>6} {:<10} {:<8} signature",
        "module", "factor", "problem", "steps", "variant", "analytic"
    );
    for (dir, e) in &lib.entries {
        let p = &e.provenance;
        println!(
            "{:<34} {:<12} {:<18} {:>6} {:<10} {:<8} {}",
            dir.file_name()
                .map_or(String::new(), |n| n.to_string_lossy().to_string()),
            p.factor,
            p.problem,
            p.steps,
            format!("{:?}", p.variant).to_lowercase(),
            if p.analytic { "yes" } else { "no" },
            &e.signature_hash[..12]
        );
    }
    Ok(())
}

/// The library's modules for `plan`: per factor, the module it reuses (None when none
/// matches, or when `config` is given and the module's architecture differs from it; the
/// difference is then the reason).
pub(crate) struct ReusePlan {
    pub matches: Vec<FactorMatch>,
    /// `--measure-reuse`: each tested module against Rand in its place, and on how many
    /// scenes × seeds.
    pub tests: Vec<ReuseTest>,
    pub measured_on: Option<(usize, usize)>,
}

impl ReusePlan {
    /// `data`: solved instances of `plan`, by which the library chooses among modules of one
    /// signature (their training range's coverage); without it the first one serves. With
    /// data, a module whose training range covers less than `min_coverage` of them is not
    /// reused: its factor needs training, and the report says why (docs/reuse.md).
    pub fn load(
        plan: &Plan,
        library: &Path,
        config: Option<&TrainConfig>,
        data: Option<&[Vec<f64>]>,
        min_coverage: f64,
    ) -> miette::Result<Self> {
        if !library.is_dir() {
            return Err(miette!("{}: no such library directory", library.display()));
        }
        let lib = Library::open(library)?;
        let robots = RobotIdentity::of_problem(&plan.problem)?;
        let mut matches = lib.match_plan(plan, &robots, data)?;
        for m in &mut matches {
            // the candidates, the most covering first (with data); the first that fits the
            // training's architecture and covers enough serves, else the first one's
            // reason is the factor's difference
            let mut all: Vec<Reuse> = m.reuse.take().into_iter().collect();
            all.append(&mut m.alternatives);
            let refusal = |u: &Reuse| -> Option<String> {
                if let Some(d) = config.and_then(|c| architecture_difference(&u.entry.config, c)) {
                    return Some(d);
                }
                match u.coverage {
                    Some(c) if c < min_coverage => Some(format!(
                        "matches its signature, but its training range covers {:.0} % of this \
                         problem's data, below --min-coverage {:.0} % (--min-coverage 0 \
                         reuses it)",
                        100.0 * c,
                        100.0 * min_coverage
                    )),
                    _ => None,
                }
            };
            match all.iter().position(|u| refusal(u).is_none()) {
                Some(k) => {
                    m.reuse = Some(all.remove(k));
                    m.alternatives = all;
                }
                None => {
                    if let Some(first) = all.first() {
                        let why = refusal(first).unwrap_or_default();
                        m.closest = Some((first.entry_dir.clone(), why));
                    }
                }
            }
        }
        Ok(ReusePlan {
            matches,
            tests: Vec::new(),
            measured_on: None,
        })
    }

    /// The library's modules for `plan`, chosen by coverage (`measure` 0) or by a short
    /// zero-shot evaluation on `measure` scenes of `data` (`--measure-reuse`): every module
    /// that matches (the most covering of its signature, whatever its coverage) is tested
    /// against Rand in its place and serves only where it beats Rand beyond the test's
    /// noise (docs/reuse.md).
    /// The test projects seeds, so `features` (the problem's) must be given when `measure`
    /// is not 0; the scenes come from `data`.
    pub fn choose(
        problem: (&Plan, Option<&Features>),
        library: &Path,
        config: Option<&TrainConfig>,
        data: Option<&Dataset>,
        min_coverage: f64,
        measure: usize,
    ) -> miette::Result<Self> {
        let (problem_plan, features) = problem;
        let rows: Option<Vec<Vec<f64>>> =
            data.map(|d| d.solutions.iter().map(|s| s.x.clone()).collect());
        if measure == 0 {
            return Self::load(problem_plan, library, config, rows.as_deref(), min_coverage);
        }
        let data = data.ok_or_else(|| miette!("--measure-reuse needs the problem's --data"))?;
        let features =
            features.ok_or_else(|| miette!("--measure-reuse needs the problem's features"))?;
        let mut plan = Self::load(problem_plan, library, config, rows.as_deref(), 0.0)?;
        let scenes = measurement_scenes(data, measure);
        if scenes.is_empty() {
            return Err(miette!(
                "--measure-reuse: the dataset holds no solved scene"
            ));
        }
        let (chosen, tests) =
            choose_by_test(problem_plan, features, plan.reuse(), &scenes, MEASURE_SEEDS)
                .map_err(|e| miette!("--measure-reuse: {e}"))?;
        for t in &tests {
            let m = &mut plan.matches[t.factor];
            if chosen[t.factor].is_none() {
                let r = m.reuse.take().expect("a tested factor had a module");
                m.closest = Some((
                    r.entry_dir.clone(),
                    format!(
                        "matches its signature, but {} of the zero-shot seeds project with \
                         it, {} with Rand in its place: not above Rand by two standard \
                         errors (--measure-reuse)",
                        percent(t.with_module),
                        percent(t.with_rand)
                    ),
                ));
                m.alternatives.insert(0, r);
            }
        }
        plan.tests = tests;
        plan.measured_on = Some((scenes.len(), MEASURE_SEEDS));
        Ok(plan)
    }

    /// For a training that fine-tunes (`--fine-tune` > 0): the factors whose module matches
    /// only without the objects their image draws at sampled poses (`placed`) are trained
    /// here instead. On two_boxes such modules, fine-tuned, made the chain worse than modules
    /// trained on the problem, while fine-tuned exact matches did not (docs/reuse.md,
    /// "Fine-tuning across placed objects").
    pub fn train_placed_anew(&mut self) {
        for m in &mut self.matches {
            if let Some(r) = m.reuse.take_if(|r| !r.placed.is_empty()) {
                m.closest = Some((
                    r.entry_dir.clone(),
                    format!(
                        "matches without {} (placed), which the module was trained without; \
                         fine-tuned across that difference such modules served worse than \
                         ones trained here, so it is trained here (--fine-tune 0 reuses it)",
                        r.placed.join(", ")
                    ),
                ));
                m.alternatives.insert(0, r);
            }
        }
    }

    /// The test of factor `i`, where one ran.
    fn test_of(&self, i: usize) -> Option<&ReuseTest> {
        self.tests.iter().find(|t| t.factor == i)
    }

    pub fn reuse(&self) -> Vec<Option<Reuse>> {
        self.matches.iter().map(|m| m.reuse.clone()).collect()
    }

    /// The names of the factors no module covers.
    pub fn uncovered(&self) -> Vec<&str> {
        self.matches
            .iter()
            .filter(|m| m.reuse.is_none())
            .map(|m| m.name.as_str())
            .collect()
    }

    pub fn covered(&self) -> usize {
        self.matches.iter().filter(|m| m.reuse.is_some()).count()
    }

    /// The `reuse` key of `--json`: one entry per factor.
    pub fn to_json(&self) -> Value {
        Value::Array(
            self.matches
                .iter()
                .enumerate()
                .map(|(i, m)| match &m.reuse {
                    Some(r) => json!({
                        "factor": m.name,
                        "module": module_name(&r.entry_dir),
                        "source": source(r),
                        "difference": Value::Null,
                        "extra_bodies": r.extra_bodies,
                        "placed": r.placed,
                        "coverage": r.coverage,
                        "measured": self.measured_json(i),
                        "alternatives": m.alternatives.iter().map(|a| json!({
                            "module": module_name(&a.entry_dir),
                            "source": source(a),
                            "coverage": a.coverage,
                        })).collect::<Vec<_>>(),
                    }),
                    None => json!({
                        "factor": m.name,
                        "module": Value::Null,
                        "source": Value::Null,
                        "measured": self.measured_json(i),
                        "difference": m.closest.as_ref().map(|(dir, d)| {
                            format!("closest {}: {d}", module_name(dir))
                        }).unwrap_or_else(|| "the library has no modules".into()),
                    }),
                })
                .collect(),
        )
    }

    /// `{"with_module", "with_rand", "se", "scenes", "seeds"}` of factor `i`'s test, or null.
    fn measured_json(&self, i: usize) -> Value {
        match (self.test_of(i), self.measured_on) {
            (Some(t), Some((scenes, seeds))) => json!({
                "with_module": t.with_module,
                "with_rand": t.with_rand,
                "se": t.se,
                "scenes": scenes,
                "seeds": seeds,
            }),
            _ => Value::Null,
        }
    }

    /// One line per factor.
    pub fn print(&self, out: &mut dyn std::io::Write) -> std::io::Result<()> {
        writeln!(
            out,
            "module reuse ({} of {} factors covered{}):",
            self.covered(),
            self.matches.len(),
            self.measured_on.map_or(String::new(), |(n, k)| format!(
                "; each module tested on {n} scenes × {k} seeds of the data against Rand in \
                 its place"
            ))
        )?;
        for (i, m) in self.matches.iter().enumerate() {
            let tested = match (self.test_of(i), &m.reuse) {
                (Some(t), Some(_)) => format!(
                    "; measured: {} of the zero-shot seeds project with it, {} with Rand",
                    percent(t.with_module),
                    percent(t.with_rand)
                ),
                _ => String::new(),
            };
            match &m.reuse {
                Some(r) => writeln!(
                    out,
                    "  {:<14} reuses {} ({}){}{}{}",
                    m.name,
                    module_name(&r.entry_dir),
                    source(r),
                    if r.extra_bodies.is_empty() {
                        String::new()
                    } else {
                        format!(
                            "; also avoids {} at its start, which the module was not trained \
                             with: shown in depth, enforced by the projection",
                            r.extra_bodies.join(", ")
                        )
                    },
                    placed_note(r),
                    if self.measured_on.is_some() {
                        tested
                    } else {
                        choice(r, &m.alternatives)
                    }
                )?,
                None => writeln!(
                    out,
                    "  {:<14} needs training; {}",
                    m.name,
                    m.closest
                        .as_ref()
                        .map_or("the library has no modules".into(), |(dir, d)| {
                            format!("closest {}: {d}", module_name(dir))
                        })
                )?,
            }
        }
        Ok(())
    }
}

/// What the factor's image draws beyond what the module was trained with: objects placed
/// at sampled poses, e.g. `; image: + box_a at pa (placed), ...`.
fn placed_note(r: &Reuse) -> String {
    if r.placed.is_empty() {
        return String::new();
    }
    let each: Vec<String> = r.placed.iter().map(|p| format!("+ {p} (placed)")).collect();
    format!(
        "; image: {}, which the module was trained without: drawn in obstacles, avoided by \
         the projection",
        each.join(", ")
    )
}

/// Seeds per scene of `--measure-reuse` (the benchmark's ten trials).
pub(crate) const MEASURE_SEEDS: usize = 10;

/// The first `n` scenes of `data` that have a solution (training scenes: the evaluation
/// scenes stay unseen).
fn measurement_scenes(data: &Dataset, n: usize) -> Vec<Scene> {
    let mut solved: Vec<usize> = data.solutions.iter().map(|s| s.scene).collect();
    solved.sort_unstable();
    solved.dedup();
    solved
        .into_iter()
        .take(n)
        .map(|i| data.scenes[i].clone())
        .collect()
}

fn percent(f: f64) -> String {
    format!("{:.1} %", 100.0 * f)
}

/// The default `--min-coverage`: below this coverage of the new problem's data most of the
/// data lie outside what a module was trained on, so it is trained anew (and flagged where
/// a lower `--min-coverage` lets it serve).
pub(crate) const MIN_COVERAGE: f64 = 0.5;

/// Parses `--min-coverage`: a fraction in [0, 1].
pub(crate) fn parse_min_coverage(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(c) if (0.0..=1.0).contains(&c) => Ok(c),
        _ => Err(format!("`{s}` is not a fraction in [0, 1]")),
    }
}

/// How the module `r` was chosen among those of its signature, for the report, and with
/// data how much of it the module's training range covers.
fn choice(r: &Reuse, alternatives: &[Reuse]) -> String {
    let low = match r.coverage {
        Some(c) if c < MIN_COVERAGE => {
            "; most of the data lie outside its training range (inputs from another layout \
             or distribution, e.g. a robot standing elsewhere): fine-tune it (`dgcs train \
             --library LIB --fine-tune N`)"
        }
        _ => "",
    };
    if alternatives.is_empty() {
        return match r.coverage {
            Some(c) => format!(
                "; its training range covers {:.0} % of the data{low}",
                100.0 * c
            ),
            None => String::new(),
        };
    }
    let name = |a: &Reuse| module_name(&a.entry_dir);
    match r.coverage {
        Some(c) => {
            let others: Vec<String> = alternatives
                .iter()
                .map(|a| format!("{} {:.0} %", name(a), 100.0 * a.coverage.unwrap_or(0.0)))
                .collect();
            format!(
                "; its training range covers {:.0} % of the data, over {}{low}",
                100.0 * c,
                others.join(", ")
            )
        }
        None => {
            let others: Vec<String> = alternatives.iter().map(name).collect();
            format!(
                "; first of its signature, beside {} (with data, the one that covers it most \
                 serves)",
                others.join(", ")
            )
        }
    }
}

fn module_name(dir: &Path) -> String {
    dir.file_name().map_or(dir.display().to_string(), |n| {
        n.to_string_lossy().to_string()
    })
}

fn source(r: &Reuse) -> String {
    let p = &r.entry.provenance;
    format!(
        "factor `{}` of {}, {} steps{}",
        p.factor,
        p.problem,
        p.steps,
        if p.analytic { "" } else { ", no analytic term" }
    )
}
