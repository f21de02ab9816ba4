//! The factor graph: a DAG of sampler factors with their attached constraints.
//!
//! One factor per `sample` line. Each constraint is attached to the factor of the
//! last-sampled of its variables: when that factor runs, all the constraint's variables are
//! known, so the constraint is one of the factor's analytic features.

mod render;

use petgraph::graph::DiGraph;
use serde::Serialize;
use sha2::{Digest, Sha256};

use crate::check::problem::{ConstraintKind, EntityId, EntityKind, Sampler, Support};
use crate::check::{Channel, Problem, VarId};

/// A compiled problem with its sampling structure.
#[derive(Debug, Clone)]
pub struct Plan {
    pub problem: Problem,
    /// In sampling order (the order of the `sample` lines).
    pub factors: Vec<Factor>,
    /// Node `i` has weight `i`, the index into `factors`; an edge `a → b` means factor `b` is
    /// conditioned on a variable that factor `a` samples.
    pub dag: DiGraph<usize, ()>,
}

/// One conditional sampler module and the constraints it is trained against.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct Factor {
    pub outputs: Vec<VarId>,
    pub conditioning: Vec<VarId>,
    /// Image channels it receives, sorted.
    pub channels: Vec<Channel>,
    /// Indices into `problem.constraints` of every attached constraint.
    pub constraints: Vec<usize>,
    /// The attached constraints that have equality rows.
    pub equalities: Vec<usize>,
    /// The attached constraints that have inequality rows.
    pub inequalities: Vec<usize>,
    /// The entities the `start` and `goal` channels show, where that is not every entity of
    /// their kind (sorted; see [`Plan::new`] for the defaults).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub shows: Vec<(Channel, Vec<EntityId>)>,
    /// Objects its `obstacles` channel draws at poses earlier factors sample (object, pose
    /// variable), sorted: its image is rendered per sample from those values. Not an edge
    /// of the DAG (the module does not read the variable), but always sampled before.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub placed: Vec<(EntityId, VarId)>,
}

/// Why a checked problem has no plan (the checker rules these out for compiled files).
#[derive(Debug, Clone, PartialEq, thiserror::Error, miette::Diagnostic)]
pub enum GraphError {
    #[error("variable `{0}` is sampled by no factor")]
    Unsampled(String),
    #[error("variable `{0}` is sampled by two factors")]
    SampledTwice(String),
    #[error("factor {factor} is conditioned on `{var}`, which is not sampled before it")]
    NotBefore { factor: usize, var: String },
}

impl Factor {
    /// Sum of the output variables' dimensions: the generator's output size.
    pub fn output_dim(&self, problem: &Problem) -> usize {
        self.outputs.iter().map(|&v| problem.variables[v].dim).sum()
    }

    /// Sum of the conditioning variables' dimensions (the image embedding comes on top).
    pub fn conditioning_dim(&self, problem: &Problem) -> usize {
        self.conditioning
            .iter()
            .map(|&v| problem.variables[v].dim)
            .sum()
    }
}

/// What a factor's `start` and `goal` channels show: the entities its line names, else by
/// default the one object whose start pose an attached pose equality reads or that an
/// attached grasp holds (for `start`), the one region of an attached `place` (for `goal`),
/// else every entity of the kind. Only the bindings narrower than every entity of the kind
/// are listed.
fn shown_entities(problem: &Problem, f: &Factor, s: &Sampler) -> Vec<(Channel, Vec<EntityId>)> {
    let mut starts = Vec::new();
    let mut regions = Vec::new();
    for &c in &f.constraints {
        match &problem.constraints[c].kind {
            ConstraintKind::Pose { lhs, rhs } => {
                lhs.visit_starts(&mut |o| starts.push(o));
                rhs.visit_starts(&mut |o| starts.push(o));
            }
            ConstraintKind::Grasp { object, .. } => starts.push(*object),
            ConstraintKind::Place { support, .. } => match *support {
                Support::Region { region } => regions.push(region),
                // an object resting on another at its start pose: the start mask shows it
                Support::Object { object, at: None } => starts.push(object),
                // one at a pose of the problem is not where the start mask draws it
                Support::Object { at: Some(_), .. } => {}
            },
            ConstraintKind::Above { region, .. } => regions.push(*region),
            _ => {}
        }
    }
    let mut out = Vec::new();
    for (channel, kind, found) in [
        (Channel::Start, EntityKind::Object, starts),
        (Channel::Goal, EntityKind::Region, regions),
    ] {
        if !f.channels.contains(&channel) {
            continue;
        }
        let all: Vec<EntityId> = (0..problem.entities.len())
            .filter(|&e| problem.entities[e].kind == kind)
            .collect();
        let mut found = found;
        found.sort_unstable();
        found.dedup();
        let named = s
            .shows
            .iter()
            .find(|(c, _)| *c == channel)
            .map(|(_, e)| e.clone());
        let chosen = match named {
            Some(e) if !e.is_empty() => e,
            _ if found.len() == 1 => found,
            _ => all.clone(),
        };
        if chosen != all {
            out.push((channel, chosen));
        }
    }
    out
}

impl Plan {
    /// Builds the factor DAG of a checked problem.
    pub fn new(problem: Problem) -> Result<Plan, GraphError> {
        let name = |v: VarId| problem.variables[v].name.clone();
        let mut producer: Vec<Option<usize>> = vec![None; problem.variables.len()];
        let mut dag = DiGraph::new();
        let mut factors = Vec::with_capacity(problem.samplers.len());
        for (i, s) in problem.samplers.iter().enumerate() {
            for &v in &s.outputs {
                if producer[v].replace(i).is_some() {
                    return Err(GraphError::SampledTwice(name(v)));
                }
            }
            let node = dag.add_node(i);
            for &v in &s.given {
                match producer[v] {
                    Some(p) if p < i => {
                        let from = petgraph::graph::NodeIndex::new(p);
                        if dag.find_edge(from, node).is_none() {
                            dag.add_edge(from, node, ());
                        }
                    }
                    _ => {
                        return Err(GraphError::NotBefore {
                            factor: i,
                            var: name(v),
                        })
                    }
                }
            }
            factors.push(Factor {
                outputs: s.outputs.clone(),
                conditioning: s.given.clone(),
                channels: s.channels.clone(),
                constraints: Vec::new(),
                equalities: Vec::new(),
                inequalities: Vec::new(),
                shows: Vec::new(),
                placed: s.placed.clone(),
            });
        }
        for (v, p) in producer.iter().enumerate() {
            if p.is_none() {
                return Err(GraphError::Unsampled(name(v)));
            }
        }
        for (c, constraint) in problem.constraints.iter().enumerate() {
            let Some(f) = constraint
                .variables
                .iter()
                .filter_map(|&v| producer[v])
                .max()
            else {
                continue;
            };
            let factor = &mut factors[f];
            factor.constraints.push(c);
            if constraint.kind.has_equalities() {
                factor.equalities.push(c);
            }
            if constraint.kind.has_inequalities() {
                factor.inequalities.push(c);
            }
        }
        for (f, s) in factors.iter_mut().zip(&problem.samplers) {
            f.shows = shown_entities(&problem, f, s);
        }
        Ok(Plan {
            problem,
            factors,
            dag,
        })
    }

    /// The factor a constraint is attached to.
    pub fn factor_of_constraint(&self, constraint: usize) -> Option<usize> {
        self.factors
            .iter()
            .position(|f| f.constraints.contains(&constraint))
    }

    /// The factor that samples a variable.
    pub fn factor_of_variable(&self, var: VarId) -> Option<usize> {
        self.factors.iter().position(|f| f.outputs.contains(&var))
    }

    /// Hex SHA-256 of what defines the plan: variables and types, robots' dof and frames,
    /// entities, constraints with their arguments, factors. File paths, spans and the problem
    /// name are left out, so moving or renaming the file keeps the hash.
    pub fn hash(&self) -> String {
        let canonical = render::canonical(self);
        let mut h = Sha256::new();
        h.update(b"dgcs-plan-v1\n");
        h.update(canonical.as_bytes());
        h.finalize().iter().map(|b| format!("{b:02x}")).collect()
    }

    /// The plan as JSON, with names instead of indices (see docs/plan.md).
    pub fn to_json(&self) -> serde_json::Value {
        render::json(self)
    }

    /// The factor DAG as Graphviz.
    pub fn to_dot(&self) -> String {
        render::dot(self)
    }

    /// A readable multi-line summary.
    pub fn summary(&self) -> String {
        render::summary(self)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn problem() -> Problem {
        let src = "scene \"s.yaml\"\nobject box\nvar a, b: SE3\nvar c: R<2>\n\
                   constraint ab: a.x + b.x <= c[0]\nconstraint g: grasp(box, b)\n\
                   sample a\nsample (b, c) given (a)\n";
        crate::compile_str(src, std::path::Path::new("t.cg"))
            .unwrap()
            .problem
    }

    #[test]
    fn constraints_attach_to_the_last_sampled_variable() {
        let plan = Plan::new(problem()).unwrap();
        assert_eq!(plan.factors[0].constraints, Vec::<usize>::new());
        assert_eq!(plan.factors[1].constraints, [0, 1]);
        assert_eq!(plan.factors[1].equalities, [1]);
        assert_eq!(plan.factors[1].inequalities, [0, 1]);
        assert_eq!(plan.factors[1].output_dim(&plan.problem), 9);
        assert_eq!(plan.dag.edge_count(), 1);
    }

    #[test]
    fn rejects_problems_the_checker_would_refuse() {
        let mut p = problem();
        p.samplers[1].outputs.pop();
        assert_eq!(Plan::new(p).unwrap_err(), GraphError::Unsampled("c".into()));
        let mut p = problem();
        p.samplers[0].given.push(1);
        assert!(matches!(
            Plan::new(p),
            Err(GraphError::NotBefore { factor: 0, .. })
        ));
        let mut p = problem();
        p.samplers[1].outputs.push(0);
        assert_eq!(
            Plan::new(p).unwrap_err(),
            GraphError::SampledTwice("a".into())
        );
    }
}
