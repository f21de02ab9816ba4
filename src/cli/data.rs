use std::path::PathBuf;

/// Arguments of `dgcs data`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The .cg file.
    pub file: PathBuf,
    /// Number of scenes.
    #[arg(long)]
    pub scenes: u64,
    /// Output directory.
    #[arg(long)]
    pub out: PathBuf,
    /// First scene number.
    #[arg(long, default_value_t = 0)]
    pub first: u64,
    /// Up to K diverse solutions per scene.
    #[arg(long, default_value_t = 1)]
    pub per_scene: usize,
    /// Reference set: many solutions per scene from exhaustive random restarts.
    #[arg(long)]
    pub reference: bool,
}

pub fn run(_args: Args) -> miette::Result<()> {
    super::not_built("data", 4)
}
