use std::path::PathBuf;

/// Arguments of `dgcs scene`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The .cg file.
    pub file: PathBuf,
    /// Scene number.
    #[arg(long, default_value_t = 0)]
    pub scene: u64,
    /// Write the four image channels side by side as a PNG.
    #[arg(long)]
    pub png: Option<PathBuf>,
    /// Print the scene as JSON.
    #[arg(long)]
    pub json: bool,
}

pub fn run(_args: Args) -> miette::Result<()> {
    super::not_built("scene", 3)
}
