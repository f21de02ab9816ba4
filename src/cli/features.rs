use std::path::{Path, PathBuf};

use miette::IntoDiagnostic;
use serde_json::{json, Map, Value};

use crate::check::problem::{Problem, Sense};
use crate::features::{verdict, Tolerances};
use crate::project::{FeatureResiduals, Manifold, Options, Outcome, Projector};

/// Arguments of `dgcs features`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The .cg file.
    pub file: PathBuf,
    /// Scene number.
    #[arg(long, default_value_t = 0)]
    pub scene: u64,
    /// Assignment: JSON object, variable name -> values.
    #[arg(long)]
    pub x: PathBuf,
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
    /// Tolerance of equality rows (m, rad) for the feasible column.
    #[arg(long, default_value_t = 1e-3)]
    pub eq_tol: f64,
    /// Tolerance of inequality rows (m, rad) for the feasible column.
    #[arg(long, default_value_t = 1e-3)]
    pub ineq_tol: f64,
    /// Project the assignment onto every constraint first (as `dgcs solve` projects a
    /// seed) and report the projected point: whether a hand-made or edited solution lies
    /// near the manifold.
    #[arg(long)]
    pub project: bool,
}

/// Reads an assignment file: a JSON object mapping every variable name to its values.
pub fn read_assignment(path: &Path, problem: &Problem) -> miette::Result<Vec<f64>> {
    let file = path.display();
    let text =
        std::fs::read_to_string(path).map_err(|e| miette::miette!("cannot read {file}: {e}"))?;
    let value: Value = serde_json::from_str(&text)
        .map_err(|e| miette::miette!("{file}:{}:{}: invalid JSON: {e}", e.line(), e.column()))?;
    let Value::Object(map) = value else {
        return Err(miette::miette!(
            "{file}: expected a JSON object mapping variable names to lists of numbers"
        ));
    };
    let mut x = vec![f64::NAN; problem.dim()];
    for (name, values) in &map {
        let Some(v) = problem.variable(name) else {
            let names: Vec<&str> = problem.variables.iter().map(|v| v.name.as_str()).collect();
            let hint = names
                .iter()
                .max_by(|a, b| {
                    strsim::jaro_winkler(name, a).total_cmp(&strsim::jaro_winkler(name, b))
                })
                .filter(|n| strsim::jaro_winkler(name, n) > 0.7)
                .map_or(String::new(), |n| format!(" (did you mean '{n}'?)"));
            return Err(miette::miette!(
                "{file}: unknown variable '{name}'{hint}; the problem's variables are {}",
                names.join(", ")
            ));
        };
        let var = &problem.variables[v];
        let numbers: Option<Vec<f64>> = values
            .as_array()
            .map(|a| a.iter().map(Value::as_f64).collect::<Option<Vec<f64>>>())
            .unwrap_or(None);
        let Some(numbers) = numbers else {
            return Err(miette::miette!(
                "{file}: variable '{name}': expected a list of {} numbers, got {values}",
                var.dim
            ));
        };
        if numbers.len() != var.dim {
            return Err(miette::miette!(
                "{file}: variable '{name}': expected {} values ({}), got {}",
                var.dim,
                layout(var.ty),
                numbers.len()
            ));
        }
        x[var.offset..var.offset + var.dim].copy_from_slice(&numbers);
    }
    let missing: Vec<&str> = problem
        .variables
        .iter()
        .filter(|v| !map.contains_key(&v.name))
        .map(|v| v.name.as_str())
        .collect();
    if !missing.is_empty() {
        return Err(miette::miette!(
            "{file}: no values for variable(s) {}",
            missing.join(", ")
        ));
    }
    Ok(x)
}

fn layout(ty: crate::check::problem::VarType) -> &'static str {
    use crate::check::problem::VarType;
    match ty {
        VarType::Se3 => "x y z qw qx qy qz",
        VarType::Se2 => "x y theta",
        VarType::R { .. } => "its components",
        VarType::Joints { .. } => "one per movable joint",
    }
}

pub fn run(args: Args) -> miette::Result<()> {
    let loaded = super::Instance::load(&args.file)?;
    let problem = &loaded.plan.problem;
    let seed = read_assignment(&args.x, problem)?;
    let scene = loaded.scene(args.scene)?;
    let f = &loaded.features;
    let projected = args.project.then(|| project(f, &scene, &seed));
    let x = projected.as_ref().map_or(seed, |p| p.x().to_vec());
    let tol = Tolerances {
        eq: args.eq_tol,
        ineq: args.ineq_tol,
    };
    let v = verdict(f, &x, &scene, tol);
    let mut ws = f.workspace();
    let mut out = Vec::new();
    let mut text = String::new();
    if let Some(p) = &projected {
        text.push_str(&format!(
            "projected: {} after {} iterations ({:.3} ms); the table is of the projected point\n",
            if p.is_feasible() {
                "converged"
            } else {
                "not converged"
            },
            p.iterations(),
            p.time().as_secs_f64() * 1e3
        ));
    }
    text.push_str(&format!(
        "{} scene {}: {}\n{:<20} {:>6} {:>12}  {:<8} worst row\n",
        loaded.plan.problem.name,
        args.scene,
        if v.feasible { "feasible" } else { "infeasible" },
        "constraint",
        "rows",
        "violation",
        "feasible"
    ));
    let bound = f.bind(&scene);
    for (c, cv) in v.constraints.iter().enumerate() {
        let rows = f.rows(c);
        let mut phi = vec![0.0; rows.len()];
        f.eval(&[c], &x, &bound, &mut ws, &mut phi, None);
        text.push_str(&format!(
            "{:<20} {:>6} {:>12.6}  {:<8} {}\n",
            cv.name,
            rows.len(),
            cv.violation,
            if cv.feasible { "yes" } else { "NO" },
            cv.worst_row.as_deref().unwrap_or("")
        ));
        let row_values: Vec<Value> = rows
            .iter()
            .zip(&phi)
            .map(|(r, v)| {
                json!({
                    "label": r.label,
                    "sense": match r.sense { Sense::Eq => "eq", Sense::Ineq => "ineq" },
                    "value": finite(*v),
                })
            })
            .collect();
        let mut entry = Map::new();
        entry.insert("name".into(), json!(cv.name));
        entry.insert("violation".into(), finite(cv.violation));
        entry.insert("feasible".into(), json!(cv.feasible));
        entry.insert("worst_row".into(), json!(cv.worst_row));
        entry.insert("rows".into(), Value::Array(row_values));
        out.push(Value::Object(entry));
    }
    if args.json {
        let mut doc = json!({
            "problem": problem.name,
            "scene": args.scene,
            "feasible": v.feasible,
            "tolerances": {"eq": tol.eq, "ineq": tol.ineq},
            "constraints": out,
        });
        if let Some(p) = &projected {
            let values: Map<String, Value> = problem
                .variables
                .iter()
                .map(|v| {
                    let xs = &x[v.offset..v.offset + v.dim];
                    (
                        v.name.clone(),
                        Value::Array(xs.iter().map(|&a| finite(a)).collect()),
                    )
                })
                .collect();
            doc["projected"] = json!({
                "converged": p.is_feasible(),
                "iterations": p.iterations(),
                "x": values,
            });
        }
        println!("{}", serde_json::to_string_pretty(&doc).into_diagnostic()?);
    } else {
        print!("{text}");
        println!("collision constraints are judged with the exact geometry; sphere rows are the features");
    }
    Ok(())
}

/// The assignment projected onto every constraint with the default options.
fn project(
    f: &crate::features::Features,
    scene: &crate::geometry::scene::Scene,
    seed: &[f64],
) -> Outcome {
    let all = f.all();
    let mut residuals = FeatureResiduals::new(f, &all, scene);
    let mut projector = Projector::for_residuals(
        Options::default(),
        Manifold::of_problem(f.problem()),
        &residuals,
    );
    projector.project(&mut residuals, seed)
}

/// JSON has no infinities or NaN: those become null.
pub(super) fn finite(v: f64) -> Value {
    if v.is_finite() {
        json!(v)
    } else {
        Value::Null
    }
}
