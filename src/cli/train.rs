use std::path::PathBuf;

/// Arguments of `dgcs train`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The .cg file.
    pub file: PathBuf,
    /// Dataset directory.
    #[arg(long)]
    pub data: PathBuf,
    /// Output (model) directory.
    #[arg(long)]
    pub out: PathBuf,
    /// Training configuration (YAML).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// structured (one module per factor) or joint (one module for all variables).
    #[arg(long, default_value = "structured")]
    pub variant: String,
    /// Train without the analytic term.
    #[arg(long)]
    pub no_analytic: bool,
}

pub fn run(_args: Args) -> miette::Result<()> {
    super::not_built("train", 5)
}
