use std::path::PathBuf;

/// Arguments of `dgcs demo`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
    /// Working directory for the dataset and model.
    #[arg(long, default_value = "out/demo")]
    pub out: PathBuf,
}

pub fn run(_args: Args) -> miette::Result<()> {
    super::not_built("demo", 5)
}
