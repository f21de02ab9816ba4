use std::path::PathBuf;

/// Arguments of `dgcs compile`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The .cg file.
    pub file: PathBuf,
    /// Print the plan as Graphviz.
    #[arg(long, conflicts_with = "json")]
    pub dot: bool,
    /// Print the plan as JSON.
    #[arg(long)]
    pub json: bool,
    /// Training configuration (YAML) whose widths size the modules (default config otherwise).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Report, per factor, the library module it can reuse or why it needs training.
    #[arg(long)]
    pub library: Option<PathBuf>,
    /// A dataset of this problem (`dgcs data`): where several library modules share a
    /// factor's signature, the one whose training range covers the most of it is chosen.
    #[arg(long, requires = "library")]
    pub data: Option<PathBuf>,
    /// With data: a library module whose training range covers less than this fraction of
    /// the problem's data is not reused; its factor is trained (0: reuse every match).
    #[arg(long, default_value_t = super::library::MIN_COVERAGE, value_parser = super::library::parse_min_coverage)]
    pub min_coverage: f64,
    /// Decide each matching library module by a short zero-shot evaluation on this many
    /// solved scenes of the data (10 seeds each): it serves where its seeds project more
    /// often than with Rand in its place, beyond the test's noise. Replaces the
    /// --min-coverage rule; 0: off.
    #[arg(long, default_value_t = 0, requires = "library")]
    pub measure_reuse: usize,
}

pub fn run(args: Args) -> miette::Result<()> {
    let plan = crate::compile_file(&args.file).map_err(|e| crate::diagnostics::report(&e))?;
    let config = match &args.config {
        Some(p) => crate::learn::TrainConfig::load(p)?,
        None => crate::learn::TrainConfig::default(),
    };
    let modules = crate::learn::module_sizes(&plan, &config);
    let data = match &args.data {
        Some(d) => Some(crate::data::Dataset::load(d, &plan)?),
        None => None,
    };
    let reuse = match &args.library {
        Some(lib) => {
            // `--measure-reuse` projects seeds
            let features = match args.measure_reuse {
                0 => None,
                _ => Some(
                    crate::features::Features::load(&plan.problem)
                        .map_err(|e| miette::miette!("{}: {e}", args.file.display()))?,
                ),
            };
            Some(super::library::ReusePlan::choose(
                (&plan, features.as_ref()),
                lib,
                None,
                data.as_ref(),
                args.min_coverage,
                args.measure_reuse,
            )?)
        }
        None => None,
    };
    if args.json {
        let mut json = plan.to_json();
        json["modules"] = serde_json::to_value(&modules)
            .map_err(|e| miette::miette!("cannot serialize the module sizes: {e}"))?;
        if let Some(r) = &reuse {
            json["reuse"] = r.to_json();
        }
        let text = serde_json::to_string_pretty(&json)
            .map_err(|e| miette::miette!("cannot serialize the plan: {e}"))?;
        println!("{text}");
    } else if args.dot {
        print!("{}", plan.to_dot());
    } else {
        print!("{}", plan.summary());
        println!("\nsampler modules (generator G(z, c) and critic D(x, c) per factor):");
        for m in &modules {
            println!(
                "  {:<10} G: {} in (noise {} + conditioning {} + image embedding {} of {} channel(s)) -> {} out, {} params; D: {} in -> 1, {} params",
                m.factor,
                m.generator_in,
                m.noise,
                m.conditioning,
                m.embedding,
                m.image_channels,
                m.generator_out,
                m.generator_params,
                m.critic_in,
                m.critic_params
            );
        }
        if let Some(r) = &reuse {
            println!();
            r.print(&mut std::io::stdout())
                .map_err(|e| miette::miette!("cannot print: {e}"))?;
        }
    }
    Ok(())
}
