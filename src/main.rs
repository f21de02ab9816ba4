use clap::Parser;

fn main() {
    let cli = dgcs::cli::Cli::parse();
    if let Err(report) = dgcs::cli::run(cli) {
        eprintln!("{report:?}");
        std::process::exit(1);
    }
}
