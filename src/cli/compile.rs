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

pub fn run(_args: Args) -> miette::Result<()> {
    super::not_built("compile", 2)
}
