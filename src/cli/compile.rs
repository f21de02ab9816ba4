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
}

pub fn run(args: Args) -> miette::Result<()> {
    let plan = crate::compile_file(&args.file).map_err(|e| crate::diagnostics::report(&e))?;
    if args.json {
        let text = serde_json::to_string_pretty(&plan.to_json())
            .map_err(|e| miette::miette!("cannot serialize the plan: {e}"))?;
        println!("{text}");
    } else if args.dot {
        print!("{}", plan.to_dot());
    } else {
        print!("{}", plan.summary());
    }
    Ok(())
}
