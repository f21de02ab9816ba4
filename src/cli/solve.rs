use std::path::PathBuf;

/// Arguments of `dgcs solve`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The .cg file.
    pub file: PathBuf,
    /// Scene number.
    #[arg(long, default_value_t = 1_000_000)]
    pub scene: u64,
    /// Seeder: rand, data or model.
    #[arg(long, default_value = "rand")]
    pub seeder: String,
    /// Dataset directory (for --seeder data).
    #[arg(long)]
    pub data: Option<PathBuf>,
    /// Model directory (for --seeder model).
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Number of seeds to project.
    #[arg(long, default_value_t = 10)]
    pub trials: usize,
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
}

pub fn run(_args: Args) -> miette::Result<()> {
    super::not_built("solve", 4)
}
