//! The paper's ablation layouts of finished runs: λ1 and λ2 sweeps with the
//! density rates over training, the threshold h, the causal graph type, the
//! training paradigm (TCB vs TCPA) and the cn-sparse return. Rows are the
//! values of the ablated setting (read from each run's `config.json`), per task
//! and method; cells are mean ± std over seeds.

use std::collections::BTreeMap;

use macca_learn::{EvalRow, RunConfig, RunSummary};
use serde_json::{json, Value};

use crate::cells::{mean_std, row_name, Pick, Table};
use crate::runs::Run;
use crate::ReportError;

/// The ablation layouts `macca table --layout` accepts.
pub(crate) const LAYOUTS: [&str; 6] = ["lambda1", "lambda2", "h", "graph", "schedule", "sparse"];

/// One column of an ablation layout.
#[derive(Clone, Copy)]
enum Col {
    /// Normalised score at this update round, with a density rate in brackets.
    ScoreAt(usize, Density),
    /// The run's normalised score (final, best or last-k mean).
    Score,
    /// The final mask report's density rate.
    Rho(Density),
    /// The causal model's team-reward MSE over the dataset (the final report).
    CausalLoss,
    /// The run's evaluation return, picked likewise (tasks without reference scores).
    Return,
}

#[derive(Clone, Copy)]
enum Density {
    State,
    Action,
}

impl Col {
    fn name(self) -> String {
        match self {
            Col::ScoreAt(r, _) => format!("t={r}"),
            Col::Score => "score".into(),
            Col::Rho(Density::State) => "rho_sr".into(),
            Col::Rho(Density::Action) => "rho_ar".into(),
            Col::CausalLoss => "causal loss".into(),
            Col::Return => "return".into(),
        }
    }
}

/// The paper's columns: λ1 at 1e4..2e5 steps and λ2 at 1e4..2e5 steps (one
/// update round per 100 steps, as OMAR's cadence), the rest at the end.
fn columns(layout: &str) -> Vec<Col> {
    match layout {
        "lambda1" => [100, 300, 500, 1000, 2000]
            .map(|r| Col::ScoreAt(r, Density::State))
            .to_vec(),
        "lambda2" => [100, 500, 1000, 2000]
            .map(|r| Col::ScoreAt(r, Density::Action))
            .to_vec(),
        "h" => vec![
            Col::Score,
            Col::Rho(Density::State),
            Col::Rho(Density::Action),
            Col::CausalLoss,
        ],
        "graph" => vec![Col::Score],
        "schedule" => vec![Col::Score, Col::CausalLoss],
        _ => vec![Col::Return],
    }
}

/// The row a run belongs to: (sort key, label), or `None` when the layout
/// does not use the run.
fn row_of(layout: &str, s: &RunSummary, c: &RunConfig) -> Option<(String, String)> {
    let causal = &c.config.causal;
    let num = |v: f64| (format!("{:020.10}", v), format!("{v}"));
    if layout == "sparse" {
        // MACCA runs are told apart by their sparsity weights.
        let label = if s.reward == "macca" {
            format!("{} (lambda1 {}, lambda2 {})", s.column, causal.lambda1, causal.lambda2)
        } else {
            s.column.clone()
        };
        return (s.env == macca_data::EnvId::CnSparse.as_str()).then(|| (label.clone(), label));
    }
    if s.reward != "macca" {
        return None;
    }
    match layout {
        "lambda1" => Some(num(causal.lambda1)),
        "lambda2" => Some(num(causal.lambda2)),
        "h" => Some(num(if causal.h_clip { causal.threshold } else { 0.0 })),
        "graph" => {
            let g = causal.graph.name();
            Some(match (g, causal.h_clip) {
                ("dynamic", true) => ("0".into(), "dynamic, h clipping".into()),
                ("dynamic", false) => ("1".into(), "dynamic, no h clipping".into()),
                // `full` keeps the own-action prior unless it is switched off.
                ("full", _) if !causal.own_actions => ("2full-all".into(), "full, every action".into()),
                (g, _) => (format!("2{g}"), g.to_string()),
            })
        }
        "schedule" => Some((s.schedule.clone(), s.schedule.to_uppercase())),
        _ => None,
    }
}

/// One cell: the values over seeds and, for [`Col::ScoreAt`], the mean density.
fn cell(col: Col, runs: &[(RunSummary, Vec<EvalRow>)], pick: Pick) -> (Vec<f64>, Option<f64>) {
    let mut vals = Vec::new();
    let mut rho = Vec::new();
    for (s, curve) in runs {
        let score = pick.score(s, curve);
        match col {
            Col::ScoreAt(r, d) => {
                if let Some(row) = curve.iter().find(|e| e.round == r) {
                    if let Some(v) = row.score {
                        vals.push(v);
                    }
                    let p = match d {
                        Density::State => row.rho_sr,
                        Density::Action => row.rho_ar,
                    };
                    rho.extend(p);
                }
            }
            Col::Score => vals.extend(score),
            Col::Rho(d) => vals.extend(s.causal.as_ref().map(|c| match d {
                Density::State => c.rho_sr,
                Density::Action => c.rho_ar,
            })),
            Col::CausalLoss => vals.extend(s.causal.as_ref().map(|c| c.team_mse)),
            Col::Return => vals.push(pick.ret(s, curve)),
        }
    }
    let rho = (!rho.is_empty()).then(|| rho.iter().sum::<f64>() / rho.len() as f64);
    (vals, rho)
}

fn fmt(col: Col, vals: &[f64], rho: Option<f64>) -> String {
    if vals.is_empty() {
        return String::new();
    }
    let (m, sd) = mean_std(vals);
    let digits = match col {
        Col::Rho(_) | Col::CausalLoss | Col::Return => 2,
        _ => 1,
    };
    let mut out = format!("{m:.digits$} ± {sd:.digits$}");
    if let Some(r) = rho {
        out.push_str(&format!(" ({r:.2})"));
    }
    out
}

/// Builds ablation `layout` (one of [`LAYOUTS`]) of `runs`, which must come
/// from run directories (their configurations tell the rows apart).
pub(crate) fn build(runs: &[Run], layout: &str, pick: Pick) -> Result<Table, ReportError> {
    if !LAYOUTS.contains(&layout) {
        return Err(ReportError::BadInput(format!(
            "unknown ablation layout '{layout}' (expected one of {})",
            LAYOUTS.join(", ")
        )));
    }
    let cols = columns(layout);
    // (task, method, row sort key) → (row label, runs)
    type Key = (String, String, String);
    let mut rows: BTreeMap<Key, (String, Vec<(RunSummary, Vec<EvalRow>)>)> = BTreeMap::new();
    for run in runs {
        let Some(cfg) = &run.config else {
            return Err(ReportError::BadInput(format!(
                "{}: layout '{layout}' needs run directories (their configurations), not a file of curves",
                run.label
            )));
        };
        let s = &run.summary;
        let Some((key, label)) = row_of(layout, s, cfg) else {
            continue;
        };
        rows.entry((row_name(&s.env, s.tier), s.column.clone(), key))
            .or_insert_with(|| (label, Vec::new()))
            .1
            .push((s.clone(), run.curve.clone()));
    }
    if rows.is_empty() {
        return Err(ReportError::BadInput(format!(
            "no run fits the '{layout}' layout ({})",
            if layout == "sparse" {
                "it needs runs on cn-sparse"
            } else {
                "it needs runs with --reward macca"
            }
        )));
    }
    let names: Vec<String> = cols.iter().map(|c| c.name()).collect();
    let mut md = format!(
        "| task | method | {layout} | {} |\n|---|---|---|{}\n",
        names.join(" | "),
        "---|".repeat(names.len())
    );
    let mut csv = format!("task,method,{layout},{}\n", names.join(","));
    let mut table_rows = Vec::new();
    let mut cells_json = serde_json::Map::new();
    for ((task, method, _), (label, members)) in &rows {
        let mut shown = Vec::new();
        let mut values = Vec::new();
        let mut obj = serde_json::Map::new();
        for c in &cols {
            let (vals, rho) = cell(*c, members, pick);
            shown.push(fmt(*c, &vals, rho));
            obj.insert(c.name(), json!({ "values": vals, "density": rho }));
            values.push(vals);
        }
        md.push_str(&format!("| {task} | {method} | {label} | {} |\n", shown.join(" | ")));
        csv.push_str(&format!("{task},{method},{label},{}\n", shown.join(",")));
        cells_json
            .entry(task.clone())
            .or_insert_with(|| json!({}))
            .as_object_mut()
            .expect("object")
            .insert(format!("{method} {layout}={label}"), Value::Object(obj));
        table_rows.push((format!("{task} {method} {label}"), values));
    }
    Ok(Table {
        columns: names,
        rows: table_rows,
        markdown: md,
        csv,
        marl_eval: json!({ "ablation": layout, "cells": Value::Object(cells_json) }),
        curves: Vec::new(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use macca_causal::config::Graph;
    use macca_data::{EnvId, Tier};
    use macca_learn::{Algo, RewardMode, TrainConfig};

    fn summary() -> RunSummary {
        RunSummary {
            algo: "omar".into(),
            reward: "macca".into(),
            column: "MACCA-OMAR".into(),
            schedule: "tcpa".into(),
            env: "cn".into(),
            tier: Tier::Expert,
            dataset: "d".into(),
            seed: 0,
            rounds: 1,
            final_return: 0.0,
            best_return: 0.0,
            final_score: Some(0.0),
            best_score: Some(0.0),
            final_win_rate: None,
            best_win_rate: None,
            final_test: None,
            seconds: 0.0,
            causal: None,
        }
    }

    fn graph_row(graph: Graph, h_clip: bool, own_actions: bool) -> Option<String> {
        let mut config = TrainConfig::for_task(Algo::Omar, RewardMode::Macca, Some(EnvId::Cn), Tier::Expert);
        config.causal.graph = graph;
        config.causal.h_clip = h_clip;
        config.causal.own_actions = own_actions;
        let c = RunConfig {
            version: macca_learn::records::CONFIG_VERSION,
            dataset: "d".into(),
            env: "cn".into(),
            tier: Tier::Expert,
            transitions: 1,
            threads: None,
            causal_init: None,
            config,
        };
        row_of("graph", &summary(), &c).map(|(_, label)| label)
    }

    /// The graph layout tells the paper's four settings apart, and `full` with
    /// the own-action prior from the all-ones graph.
    #[test]
    fn graph_rows_name_each_setting() {
        let row = |g, h, own| graph_row(g, h, own).unwrap();
        assert_eq!(row(Graph::Dynamic, true, true), "dynamic, h clipping");
        assert_eq!(row(Graph::Dynamic, false, true), "dynamic, no h clipping");
        assert_eq!(row(Graph::Fixed, true, true), "fixed");
        assert_eq!(row(Graph::Full, true, true), "full");
        assert_eq!(row(Graph::Full, true, false), "full, every action");
        let mut team = summary();
        team.reward = "team".into();
        let cfg = TrainConfig::for_task(Algo::Omar, RewardMode::Team, Some(EnvId::Cn), Tier::Expert);
        let c = RunConfig {
            version: macca_learn::records::CONFIG_VERSION,
            dataset: "d".into(),
            env: "cn".into(),
            tier: Tier::Expert,
            transitions: 1,
            threads: None,
            causal_init: None,
            config: cfg,
        };
        assert!(row_of("graph", &team, &c).is_none(), "team-reward runs have no graph");
    }
}
