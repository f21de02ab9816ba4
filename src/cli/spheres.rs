//! `dgcs spheres`: writes a robot's sphere file from its URDF collision primitives.

use std::path::PathBuf;

use miette::miette;

use crate::features::cover::{cover_robot, to_yaml, DEFAULT_MAX_EXCESS, DEFAULT_MAX_SPHERES};
use crate::features::RobotSpheres;
use crate::geometry::robot::Robot;

/// Largest `--max-spheres` accepted (the grid search grows with it).
const MAX_SPHERES_LIMIT: usize = 4096;

/// Arguments of `dgcs spheres`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The URDF whose <collision> primitives (box, cylinder, capsule, sphere) are covered.
    pub urdf: PathBuf,
    /// Output file (default: beside the URDF, `NAME.urdf` -> `NAME.spheres.yaml`).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Largest excess (metres) of the spheres beyond each primitive's surface.
    #[arg(long, default_value_t = DEFAULT_MAX_EXCESS)]
    pub max_excess: f64,
    /// Most spheres per primitive; above it the excess bound is relaxed (and reported).
    #[arg(long, default_value_t = DEFAULT_MAX_SPHERES)]
    pub max_spheres: usize,
    /// Replace an existing output file.
    #[arg(long)]
    pub force: bool,
}

pub fn run(args: Args) -> miette::Result<()> {
    if !(args.max_excess.is_finite() && args.max_excess > 0.0) {
        return Err(miette!(
            "--max-excess must be a positive number of metres, got {}",
            args.max_excess
        ));
    }
    if !(1..=MAX_SPHERES_LIMIT).contains(&args.max_spheres) {
        return Err(miette!(
            "--max-spheres must be 1 to {MAX_SPHERES_LIMIT}, got {}",
            args.max_spheres
        ));
    }
    let robot = Robot::from_urdf_file(&args.urdf)?;
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| RobotSpheres::path_for_urdf(&args.urdf));
    if out.exists() && !args.force {
        return Err(miette!(
            "{} exists; pass --force to replace it",
            out.display()
        ));
    }
    let covers = cover_robot(&robot, args.max_excess, args.max_spheres);
    if covers.is_empty() {
        return Err(miette!(
            "URDF {}: no link has <collision> elements; nothing to cover",
            args.urdf.display()
        ));
    }
    let text = to_yaml(&robot, &covers, args.max_excess);
    crate::files::write_atomic(&out, text.as_bytes())
        .map_err(|e| miette!("cannot write {}: {e}", out.display()))?;
    println!(
        "{:<24} {:>6} {:>8} {:>11}",
        "link", "shapes", "spheres", "excess (m)"
    );
    for c in &covers {
        let flag = if c.excess > args.max_excess {
            "  above the bound: no grid tried reaches it within --max-spheres"
        } else {
            ""
        };
        println!(
            "{:<24} {:>6} {:>8} {:>11.4}{flag}",
            c.link,
            c.shapes,
            c.spheres.len(),
            c.excess
        );
    }
    let total: usize = covers.iter().map(|c| c.spheres.len()).sum();
    let shapes: usize = covers.iter().map(|c| c.shapes).sum();
    let worst = covers.iter().map(|c| c.excess).fold(0.0, f64::max);
    println!("{:<24} {shapes:>6} {total:>8} {worst:>11.4}", "total");
    println!(
        "wrote {} (excess measured numerically on each sphere's surface against the exact primitive)",
        out.display()
    );
    Ok(())
}
