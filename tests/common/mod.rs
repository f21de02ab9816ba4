//! Helpers the test binaries that run the `dgcs` binary share.

/// Runs the dgcs binary with `args`.
pub fn dgcs(args: &[&str]) -> std::process::Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_dgcs"))
        .args(args)
        .output()
        .expect("dgcs runs")
}

/// The output of a dgcs run that must succeed (else its stderr is the failure).
pub fn ok(out: std::process::Output) -> std::process::Output {
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}
