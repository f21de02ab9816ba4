use std::path::PathBuf;

/// Arguments of `dgcs sample`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The .cg file.
    pub file: PathBuf,
    /// Model directory.
    #[arg(long)]
    pub model: PathBuf,
    /// Scene number.
    #[arg(long, default_value_t = 1_000_000)]
    pub scene: u64,
    /// Number of seeds.
    #[arg(short = 'n', default_value_t = 10)]
    pub n: usize,
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
    /// Draw the scene with the samples.
    #[arg(long)]
    pub png: Option<PathBuf>,
}

pub fn run(_args: Args) -> miette::Result<()> {
    super::not_built("sample", 5)
}
