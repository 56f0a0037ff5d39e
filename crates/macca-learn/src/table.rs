//! Tables of finished runs: the paper's Table 1 layout (`mpe`) and a layout
//! with every reward mode found (`rewards`: team, oracle, MACCA, TCB), as
//! Markdown, CSV and marl-eval JSON, with a learning-curve PNG per cell.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde_json::{json, Value};

use crate::run::{read_curve, read_summary, EvalRow, RunSummary, SUMMARY_FILE};
use crate::LearnError;

/// The paper's Table 1 columns.
pub const MPE_COLUMNS: [&str; 6] = ["I-CQL", "OMAR", "MA-ICQ", "MACCA-CQL", "MACCA-OMAR", "MACCA-ICQ"];

/// Every finished run (a directory with `summary.json`) under `roots`.
pub fn find_runs(roots: &[PathBuf]) -> Result<Vec<(PathBuf, RunSummary)>, LearnError> {
    let mut out = Vec::new();
    let mut stack: Vec<PathBuf> = roots.to_vec();
    for r in roots {
        if !r.exists() {
            return Err(LearnError::BadInput(format!("{}: no such run directory", r.display())));
        }
    }
    while let Some(d) = stack.pop() {
        if d.join(SUMMARY_FILE).is_file() {
            out.push((d.clone(), read_summary(&d)?));
            continue;
        }
        if let Ok(rd) = std::fs::read_dir(&d) {
            let mut subs: Vec<PathBuf> = rd
                .filter_map(|e| e.ok())
                .map(|e| e.path())
                .filter(|p| p.is_dir())
                .collect();
            subs.sort();
            stack.extend(subs.into_iter().rev());
        }
    }
    out.sort_by(|a, b| a.0.cmp(&b.0));
    Ok(out)
}

fn tier_abbrev(t: &str) -> &str {
    match t {
        "expert" => "Exp",
        "medium" => "Med",
        "medium-replay" => "Med-R",
        "random" => "Rand",
        other => other,
    }
}

fn tier_order(t: &str) -> usize {
    ["expert", "medium", "medium-replay", "random"]
        .iter()
        .position(|x| *x == t)
        .unwrap_or(9)
}

fn env_order(e: &str) -> usize {
    ["cn", "pp", "world", "cn-sparse"]
        .iter()
        .position(|x| *x == e)
        .unwrap_or(9)
}

/// `Exp(CN)`.
pub fn row_name(env: &str, tier: &str) -> String {
    format!("{}({})", tier_abbrev(tier), env.to_uppercase())
}

/// A run's column under `layout`.
fn column_of(s: &RunSummary, layout: &str) -> String {
    match layout {
        "rewards" if s.reward == "macca" && s.schedule == "tcb" => format!("{}-TCB", s.column),
        _ => s.column.clone(),
    }
}

/// Which evaluation of each run a table shows.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Pick {
    /// The last evaluation.
    Final,
    /// The best evaluation.
    Best,
    /// The mean of the last `k` evaluations (less noisy than one 10-episode evaluation).
    Last(usize),
}

impl Pick {
    /// `final`, `best`, or the mean over the last `k` evaluations (`k >= 2`).
    pub fn new(best: bool, last: Option<usize>) -> Result<Pick, LearnError> {
        match (best, last) {
            (true, Some(_)) => Err(LearnError::BadInput("--best and --last exclude each other".into())),
            (true, None) => Ok(Pick::Best),
            (false, None | Some(1)) => Ok(Pick::Final),
            (false, Some(0)) => Err(LearnError::BadInput(
                "--last: expected at least 1 evaluation, got 0".into(),
            )),
            (false, Some(k)) => Ok(Pick::Last(k)),
        }
    }

    fn mean_last(k: usize, curve: &[EvalRow], f: impl Fn(&EvalRow) -> Option<f64>) -> Option<f64> {
        let tail = &curve[curve.len().saturating_sub(k)..];
        let v: Option<Vec<f64>> = tail.iter().map(f).collect();
        v.filter(|v| !v.is_empty())
            .map(|v| v.iter().sum::<f64>() / v.len() as f64)
    }

    /// The normalised score of a run with evaluation curve `curve`.
    pub fn score(self, s: &RunSummary, curve: &[EvalRow]) -> Option<f64> {
        match self {
            Pick::Final => s.final_score,
            Pick::Best => s.best_score,
            Pick::Last(k) => Self::mean_last(k, curve, |r| r.score),
        }
    }

    /// The evaluation return of a run.
    pub fn ret(self, s: &RunSummary, curve: &[EvalRow]) -> f64 {
        match self {
            Pick::Final => s.final_return,
            Pick::Best => s.best_return,
            Pick::Last(k) => Self::mean_last(k, curve, |r| Some(r.ret)).unwrap_or(s.final_return),
        }
    }
}

/// Mean and population standard deviation.
pub fn mean_std(v: &[f64]) -> (f64, f64) {
    let n = v.len() as f64;
    let m = v.iter().sum::<f64>() / n;
    (m, (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / n).sqrt())
}

pub struct Table {
    pub columns: Vec<String>,
    /// (row name, cells: per column the values over seeds).
    pub rows: Vec<(String, Vec<Vec<f64>>)>,
    pub markdown: String,
    pub csv: String,
    pub marl_eval: Value,
}

/// Builds the table of `runs` in `layout` (`mpe`, `rewards` or one of the
/// ablation layouts) on the normalised score `pick` chooses; with `curves_dir`,
/// writes one learning-curve PNG per cell there.
pub fn build(
    runs: &[(PathBuf, RunSummary)],
    layout: &str,
    pick: Pick,
    curves_dir: Option<&Path>,
) -> Result<Table, LearnError> {
    if crate::ablation::LAYOUTS.contains(&layout) {
        return crate::ablation::build(runs, layout, pick);
    }
    if !matches!(layout, "mpe" | "rewards") {
        return Err(LearnError::BadInput(format!(
            "unknown table layout '{layout}' (expected mpe, rewards, {})",
            crate::ablation::LAYOUTS.join(", ")
        )));
    }
    let mut columns: Vec<String> = if layout == "mpe" {
        MPE_COLUMNS.iter().map(|s| s.to_string()).collect()
    } else {
        Vec::new()
    };
    if layout == "rewards" {
        let order = |c: &str| {
            let base = [
                "I-CQL",
                "GT-CQL",
                "MACCA-CQL",
                "MACCA-CQL-TCB",
                "OMAR",
                "GT-OMAR",
                "MACCA-OMAR",
                "MACCA-OMAR-TCB",
                "MA-ICQ",
                "GT-ICQ",
                "MACCA-ICQ",
                "MACCA-ICQ-TCB",
            ];
            base.iter().position(|x| *x == c).unwrap_or(99)
        };
        for (_, s) in runs {
            let c = column_of(s, layout);
            if !columns.contains(&c) {
                columns.push(c);
            }
        }
        columns.sort_by_key(|c| order(c));
    }
    // (env, tier) → column → [(seed, value, dir)]
    let mut cells: BTreeMap<(usize, usize, String, String), BTreeMap<String, Vec<(u64, f64, PathBuf)>>> =
        BTreeMap::new();
    for (dir, s) in runs {
        let col = column_of(s, layout);
        if !columns.contains(&col) {
            continue;
        }
        let curve = match pick {
            Pick::Last(_) => read_curve(dir)?,
            _ => Vec::new(),
        };
        let Some(v) = pick.score(s, &curve) else {
            return Err(LearnError::BadInput(format!(
                "{}: the run has no normalised score (its dataset card lacks reference scores)",
                dir.display()
            )));
        };
        cells
            .entry((tier_order(&s.tier), env_order(&s.env), s.tier.clone(), s.env.clone()))
            .or_default()
            .entry(col)
            .or_default()
            .push((s.seed, v, dir.clone()));
    }
    let mut md = format!("| | {} |\n|---|{}\n", columns.join(" | "), "---|".repeat(columns.len()));
    let mut csv = format!("row,{}\n", columns.join(","));
    let mut rows = Vec::new();
    let mut marl: serde_json::Map<String, Value> = serde_json::Map::new();
    for ((_, _, tier, env), by_col) in &cells {
        let name = row_name(env, tier);
        let mut md_cells = Vec::new();
        let mut csv_cells = Vec::new();
        let mut vals_row = Vec::new();
        let mut task = serde_json::Map::new();
        for c in &columns {
            let entries = by_col.get(c).cloned().unwrap_or_default();
            let vals: Vec<f64> = entries.iter().map(|e| e.1).collect();
            if vals.is_empty() {
                md_cells.push("".to_string());
                csv_cells.push("".to_string());
            } else {
                let (m, sd) = mean_std(&vals);
                md_cells.push(format!("{m:.1} ± {sd:.1}"));
                csv_cells.push(format!("{m:.1} ± {sd:.1}"));
                let mut algo = serde_json::Map::new();
                let mut curves = Vec::new();
                for (seed, v, dir) in &entries {
                    let curve = read_curve(dir).unwrap_or_default();
                    let mut run = serde_json::Map::new();
                    for (k, r) in curve.iter().enumerate() {
                        run.insert(
                            format!("step_{k}"),
                            json!({"step_count": r.round, "normalised_score": [r.score], "return": [r.ret]}),
                        );
                    }
                    run.insert("absolute_metrics".into(), json!({"normalised_score": [v]}));
                    algo.insert(format!("seed_{seed}"), Value::Object(run));
                    curves.push(curve);
                }
                task.insert(c.clone(), Value::Object(algo));
                if let Some(cd) = curves_dir {
                    std::fs::create_dir_all(cd).map_err(|e| LearnError::io(cd, e))?;
                    let file = cd.join(format!("{}_{}.png", name.replace(['(', ')'], "_"), c));
                    crate::plot::learning_curve(&file, &format!("{c} on {name}"), &curves)?;
                }
            }
            vals_row.push(vals);
        }
        md.push_str(&format!("| {name} | {} |\n", md_cells.join(" | ")));
        csv.push_str(&format!("{name},{}\n", csv_cells.join(",")));
        marl.insert(name.clone(), Value::Object(task));
        rows.push((name, vals_row));
    }
    Ok(Table {
        columns,
        rows,
        markdown: md,
        csv,
        marl_eval: json!({ "mpe": Value::Object(marl) }),
    })
}
