use clap::Parser;

fn main() {
    restore_default_sigpipe();
    dgcs::learn::prepare_process();
    let cli = match dgcs::cli::Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) => {
            // --help and --version print to stdout and succeed; a bad command line is exit 1,
            // like every other bad input (clap's own default is 2)
            let code = if e.use_stderr() { 1 } else { 0 };
            let _ = e.print();
            std::process::exit(code);
        }
    };
    if let Err(report) = dgcs::cli::run(cli) {
        eprintln!("{report:?}");
        std::process::exit(1);
    }
}

/// Rust ignores SIGPIPE, so printing into a closed pipe (`dgcs compile F | head -3`) panics;
/// with the default action the process ends quietly, as command-line tools do.
fn restore_default_sigpipe() {
    #[cfg(unix)]
    // SAFETY: called first in main, before any thread exists; SIG_DFL is a valid action.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
}
