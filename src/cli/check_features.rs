use std::path::PathBuf;

/// Arguments of `dgcs check-features`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The .cg file.
    pub file: PathBuf,
    /// Number of random scenes.
    #[arg(long, default_value_t = 10)]
    pub scenes: u64,
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
}

pub fn run(_args: Args) -> miette::Result<()> {
    super::not_built("check-features", 3)
}
