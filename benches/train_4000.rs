//! The training target of docs/learning.md at full size: 4000 pick-and-place training scenes
//! (`dgcs data`), then the structured model with the analytic term and the default config
//! (`dgcs train`), timed, with the process's peak resident memory. About 4 minutes on the
//! 2-core machine: `cargo bench --bench train_4000`. `DGCS_BENCH_DIR=DIR` keeps the dataset
//! and model there (reused when present: data and training resume) instead of a temporary
//! directory.

use std::time::Instant;

use clap::Parser;
use dgcs::cli::{run, Cli};

/// Peak resident set size of this process (Linux `VmHWM`), in MiB.
fn peak_mib() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}

fn dgcs(args: &[&str]) {
    let cli = Cli::parse_from(std::iter::once("dgcs").chain(args.iter().copied()));
    if let Err(e) = run(cli) {
        eprintln!("{e:?}");
        std::process::exit(1);
    }
}

fn main() {
    // as the dgcs binary does: candle's env and the thread counts, before any thread
    dgcs::learn::prepare_process();
    let temp = tempfile::tempdir().expect("temporary directory");
    let dir = std::env::var_os("DGCS_BENCH_DIR")
        .map(std::path::PathBuf::from)
        .unwrap_or_else(|| temp.path().to_path_buf());
    let problem = concat!(env!("CARGO_MANIFEST_DIR"), "/problems/pick_place.cg");
    let data = dir.join("data");
    let model = dir.join("model");
    let (data, model) = (
        data.to_str().expect("utf-8 path"),
        model.to_str().expect("utf-8 path"),
    );

    let t = Instant::now();
    dgcs(&["data", problem, "--scenes", "4000", "--out", data]);
    let data_s = t.elapsed().as_secs_f64();
    let peak_data = peak_mib();

    let t = Instant::now();
    dgcs(&["train", problem, "--data", data, "--out", model, "--quiet"]);
    let train_s = t.elapsed().as_secs_f64();

    let mib = |m: Option<f64>| m.map_or("unavailable".to_string(), |m| format!("{m:.0} MiB"));
    println!(
        "train_4000/data: 4000 scenes in {data_s:.1} s (peak so far {})",
        mib(peak_data)
    );
    println!(
        "train_4000/train: structured + analytic, default config, in {train_s:.1} s ({:.1} min); peak resident memory {} (target: 15 min, 2 GiB)",
        train_s / 60.0,
        mib(peak_mib())
    );
}
