use std::path::{Path, PathBuf};

use miette::IntoDiagnostic;

use crate::check::problem::Problem;
use crate::geometry::distribution::SceneDistribution;
use crate::geometry::image::write_channels_png;
use crate::geometry::robot::Robot;
use crate::geometry::scene::Scene;
use crate::picture::draw_topdown;

/// Arguments of `dgcs scene`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The .cg file (a .scene.yaml distribution is accepted too).
    pub file: PathBuf,
    /// Scene number.
    #[arg(long, default_value_t = 0)]
    pub scene: u64,
    /// Write the four image channels side by side as a PNG.
    #[arg(long)]
    pub png: Option<PathBuf>,
    /// Draw the scene seen from above (table, regions, obstacles, objects, robot bases) as a PNG.
    #[arg(long)]
    pub draw: Option<PathBuf>,
    /// Print the scene as JSON.
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: Args) -> miette::Result<()> {
    let (distribution_file, problem) = distribution_of(&args.file)?;
    let distribution = SceneDistribution::from_yaml_file(&distribution_file)?;
    let scene = distribution.generate(args.scene)?;
    if let Some(png) = &args.png {
        write_channels_png(&scene, png)?;
        eprintln!("wrote {} (depth | start | goal | obstacles)", png.display());
    }
    if let Some(out) = &args.draw {
        draw(&scene, problem.as_ref(), out)?;
        eprintln!("wrote {} (top-down view)", out.display());
    }
    let text = if args.json {
        let mut text = serde_json::to_string_pretty(&scene).into_diagnostic()?;
        text.push('\n');
        text
    } else if args.png.is_none() && args.draw.is_none() {
        summary(&scene, &distribution_file)
    } else {
        return Ok(());
    };
    print_stdout(&text)
}

/// Prints to stdout; a closed pipe (`| head`) ends the output quietly.
fn print_stdout(text: &str) -> miette::Result<()> {
    use std::io::Write;
    match std::io::stdout().lock().write_all(text.as_bytes()) {
        Err(e) if e.kind() != std::io::ErrorKind::BrokenPipe => {
            Err(miette::miette!("cannot write to stdout: {e}"))
        }
        _ => Ok(()),
    }
}

/// The scene distribution a problem file names: the file itself when it is YAML, else the
/// compiled `.cg` problem's `scene "…"` (resolved relative to the `.cg`), with the problem.
fn distribution_of(file: &Path) -> miette::Result<(PathBuf, Option<Problem>)> {
    let yaml = file.extension().is_some_and(|e| e == "yaml" || e == "yml");
    if yaml {
        return Ok((file.to_path_buf(), None));
    }
    let plan = crate::compile_file(file).map_err(|e| crate::diagnostics::report(&e))?;
    Ok((plan.problem.scene.clone(), Some(plan.problem)))
}

/// The top-down picture without assignments. A bare distribution has no problem: robot
/// bases are then drawn with a default footprint.
fn draw(scene: &Scene, problem: Option<&Problem>, out: &Path) -> miette::Result<()> {
    let empty;
    let problem = match problem {
        Some(p) => p,
        None => {
            empty = Problem::empty(String::new(), PathBuf::new());
            &empty
        }
    };
    let robots = problem
        .robots
        .iter()
        .map(|r| Robot::from_urdf_file(&r.urdf))
        .collect::<Result<Vec<_>, _>>()?;
    Ok(draw_topdown(scene, problem, &robots, &[], out)?)
}

fn summary(scene: &Scene, source: &Path) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    let _ = writeln!(s, "scene {} of {}", scene.number, source.display());
    let t = &scene.table;
    let _ = writeln!(
        s,
        "  table {} x {} m, {} m thick",
        t.size[0], t.size[1], t.thickness
    );
    for b in &scene.robot_bases {
        let [x, y, yaw] = b.pose;
        let _ = writeln!(
            s,
            "  robot {}: base at ({x:.3}, {y:.3}), yaw {:.1}°",
            b.name,
            yaw.to_degrees()
        );
    }
    for o in &scene.objects {
        let p = o.start.translation.vector;
        let [a, b, c] = o.size;
        let _ = writeln!(
            s,
            "  object {}: {a:.3} x {b:.3} x {c:.3} m at ({:.3}, {:.3}), yaw {:.1}°",
            o.name,
            p.x,
            p.y,
            o.start.rotation.euler_angles().2.to_degrees()
        );
    }
    for (kind, rects) in [("region", &scene.regions), ("base area", &scene.base_areas)] {
        for r in rects {
            let _ = writeln!(
                s,
                "  {kind} {}: centre ({:.3}, {:.3}), size {:.3} x {:.3} m",
                r.name, r.center[0], r.center[1], r.size[0], r.size[1]
            );
        }
    }
    for (name, boxes) in &scene.obstacles {
        let _ = writeln!(s, "  obstacles {name}: {} boxes", boxes.len());
    }
    s
}
