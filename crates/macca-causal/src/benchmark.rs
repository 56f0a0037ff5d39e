//! The ground-truth benchmark: every family of [`crate::families`] fitted with
//! one configuration and scored against its true parents ([`crate::eval`]),
//! one row per family.

use std::time::Instant;

use serde::{Deserialize, Serialize};

use crate::config::CausalConfig;
use crate::eval::{evaluate, Prf};
use crate::families::{family_dataset, Family, NOISE};
use crate::fit::FitProgress;
use crate::fit_run::fit_on;
use crate::tensors::DatasetTensors;
use crate::CausalError;

/// One family's scores.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BenchmarkRow {
    pub family: String,
    pub identifiability: String,
    pub agents: usize,
    pub state_dim: usize,
    pub transitions: usize,
    pub union: Prf,
    /// Mean over agents of the per-agent precision and recall (best matching).
    pub agent_precision: f64,
    pub agent_recall: f64,
    pub per_agent_mse: f64,
    pub per_agent_mae: f64,
    pub reference_mse: f64,
    #[serde(default)]
    pub reference_mae: f64,
    pub ratio: f64,
    pub rho_sr: f64,
    pub rho_ar: f64,
    pub targets_met: bool,
    /// Seconds of the fit (the reference's not included).
    pub fit_seconds: f64,
}

/// Fits `family` (its default size, seed `seed`) with `cfg` and scores it.
pub fn run_family(
    family: Family,
    cfg: &CausalConfig,
    seed: u64,
    progress: &mut dyn FitProgress,
) -> Result<BenchmarkRow, CausalError> {
    let ds = family_dataset(family, family.transitions(), seed, NOISE)?;
    let data = DatasetTensors::new(ds);
    let mut cfg = cfg.clone();
    cfg.seed = seed;
    let start = Instant::now();
    let r = fit_on(&data, &cfg, None, progress)?;
    let fit_seconds = start.elapsed().as_secs_f64();
    let e = evaluate(&r.model, &r.masks, &data, ("fit", &family.name()), &cfg, progress)?;
    let n = e.per_agent_parents.len().max(1) as f64;
    Ok(BenchmarkRow {
        family: family.name(),
        identifiability: e.identifiability.clone(),
        agents: data.card.n_agents,
        state_dim: data.card.joint_state_dim(),
        transitions: data.len(),
        union: e.union,
        agent_precision: e.per_agent_parents.iter().map(|p| p.precision).sum::<f64>() / n,
        agent_recall: e.per_agent_parents.iter().map(|p| p.recall).sum::<f64>() / n,
        per_agent_mse: e.per_agent_mse,
        per_agent_mae: e.per_agent_mae,
        reference_mse: e.reference_mse,
        reference_mae: e.reference_mae,
        ratio: e.ratio,
        rho_sr: r.masks.rho_sr,
        rho_ar: r.masks.rho_ar,
        targets_met: e.targets_met,
        fit_seconds,
    })
}

/// The benchmark's table as Markdown and CSV.
pub fn table(rows: &[BenchmarkRow]) -> (String, String) {
    let head = [
        "family",
        "class",
        "N",
        "D_s",
        "T",
        "union P",
        "union R",
        "union F1",
        "agent P",
        "agent R",
        "MSE",
        "MAE",
        "ref MSE",
        "ref MAE",
        "MSE / ref",
        "rho_sr",
        "rho_ar",
        "targets",
        "fit s",
    ];
    let mut md = format!("| {} |\n|{}\n", head.join(" | "), "---|".repeat(head.len()));
    let mut csv = format!("{}\n", head.join(","));
    for r in rows {
        let scored = r.identifiability == "per-agent";
        let cells = [
            r.family.clone(),
            r.identifiability.clone(),
            r.agents.to_string(),
            r.state_dim.to_string(),
            r.transitions.to_string(),
            format!("{:.2}", r.union.precision),
            format!("{:.2}", r.union.recall),
            format!("{:.2}", r.union.f1),
            format!("{:.2}", r.agent_precision),
            format!("{:.2}", r.agent_recall),
            format!("{:.4}", r.per_agent_mse),
            format!("{:.4}", r.per_agent_mae),
            format!("{:.4}", r.reference_mse),
            format!("{:.4}", r.reference_mae),
            if scored {
                format!("{:.2}", r.ratio)
            } else {
                format!("({:.2})", r.ratio)
            },
            format!("{:.2}", r.rho_sr),
            format!("{:.2}", r.rho_ar),
            if r.targets_met { "met" } else { "not met" }.to_string(),
            format!("{:.0}", r.fit_seconds),
        ];
        md.push_str(&format!("| {} |\n", cells.join(" | ")));
        csv.push_str(&format!("{}\n", cells.join(",")));
    }
    (md, csv)
}
