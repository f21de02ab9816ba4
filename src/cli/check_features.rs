use std::path::PathBuf;

use miette::IntoDiagnostic;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde_json::json;

use crate::features::check::{backend_error, jacobian_error, random_assignment};

use super::features::finite;

/// Arguments of `dgcs check-features`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The .cg file.
    pub file: PathBuf,
    /// Number of random scenes.
    #[arg(long, default_value_t = 10)]
    pub scenes: u64,
    /// Random assignments per scene.
    #[arg(long, default_value_t = 4)]
    pub samples: usize,
    /// Seed of the random assignments.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: Args) -> miette::Result<()> {
    if args.scenes == 0 || args.samples == 0 {
        return Err(miette::miette!("--scenes and --samples must be at least 1"));
    }
    let loaded = super::Instance::load(&args.file)?;
    let f = &loaded.features;
    let constraints = f.all();
    let mut scenes = Vec::new();
    for s in 0..args.scenes {
        scenes.push(loaded.scene(s)?);
    }
    let mut rng = ChaCha8Rng::seed_from_u64(args.seed);
    let mut xs = Vec::new();
    let mut scene_of = Vec::new();
    for s in &scenes {
        for _ in 0..args.samples {
            xs.push(random_assignment(f, &mut rng));
            scene_of.push(s);
        }
    }
    let bar = indicatif::ProgressBar::new((constraints.len() * xs.len()) as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template("{msg} {bar:40} {pos}/{len}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    bar.set_message("finite differences");
    let mut entries = Vec::new();
    let (mut worst_jac, mut worst_backend): (f64, f64) = (0.0, 0.0);
    for &c in &constraints {
        let mut jac: f64 = 0.0;
        for (x, s) in xs.iter().zip(&scene_of) {
            jac = jac.max(jacobian_error(f, c, x, s));
            bar.inc(1);
        }
        let backend = backend_error(f, &[c], &xs, &scene_of).map_err(|e| {
            miette::miette!(
                "candle evaluation of '{}': {e}",
                f.problem().constraints[c].name
            )
        })?;
        worst_jac = worst_jac.max(jac);
        worst_backend = worst_backend.max(backend);
        let con = &f.problem().constraints[c];
        entries.push((
            con.name.clone(),
            con.kind.name(),
            f.rows(c).len(),
            jac,
            backend,
        ));
    }
    bar.finish_and_clear();
    if args.json {
        let doc = json!({
            "problem": loaded.plan.problem.name,
            "scenes": args.scenes,
            "samples_per_scene": args.samples,
            "max_jacobian_rel_err": finite(worst_jac),
            "max_backend_abs_err": finite(worst_backend),
            "constraints": entries.iter().map(|(n, k, r, j, b)| json!({
                "name": n, "kind": k, "rows": r,
                "max_jacobian_rel_err": finite(*j), "max_backend_abs_err": finite(*b),
            })).collect::<Vec<_>>(),
        });
        println!("{}", serde_json::to_string_pretty(&doc).into_diagnostic()?);
    } else {
        println!(
            "{}: {} scenes x {} assignments; Jacobian vs central differences (|J-F|/(1+|F|)), f64 vs candle f64 (abs)",
            loaded.plan.problem.name, args.scenes, args.samples
        );
        println!(
            "{:<20} {:<15} {:>5} {:>14} {:>14}",
            "constraint", "kind", "rows", "jacobian", "backend"
        );
        for (n, k, r, j, b) in &entries {
            println!("{n:<20} {k:<15} {r:>5} {j:>14.3e} {b:>14.3e}");
        }
        println!(
            "{:<20} {:<15} {:>5} {worst_jac:>14.3e} {worst_backend:>14.3e}",
            "overall", "", ""
        );
    }
    Ok(())
}
