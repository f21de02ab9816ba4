use std::path::PathBuf;

/// Arguments of `dgcs features`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The .cg file.
    pub file: PathBuf,
    /// Scene number.
    #[arg(long, default_value_t = 0)]
    pub scene: u64,
    /// Assignment: JSON object, variable name -> values.
    #[arg(long)]
    pub x: PathBuf,
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
}

pub fn run(_args: Args) -> miette::Result<()> {
    super::not_built("features", 3)
}
