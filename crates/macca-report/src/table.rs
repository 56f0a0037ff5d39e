//! The paper's Table 1 layout (`mpe`: I-CQL, OMAR, MA-ICQ and their MACCA
//! versions) and a layout with every reward mode found (`rewards`: team,
//! oracle, MACCA, TCB), as Markdown, CSV and marl-eval JSON, with every cell's
//! curves for figures.

use std::collections::BTreeMap;

use serde_json::{json, Value};

use crate::cells::{env_order, export_cell, mean_pm_std, row_name, Entry, Pick, Table};
use crate::runs::{column_of, Run};
use crate::ReportError;

/// The paper's Table 1 columns.
pub(crate) const MPE_COLUMNS: [&str; 6] = ["I-CQL", "OMAR", "MA-ICQ", "MACCA-CQL", "MACCA-OMAR", "MACCA-ICQ"];

/// The order of the `rewards` layout's columns.
const REWARD_COLUMNS: [&str; 12] = [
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

/// Builds layout `mpe` or `rewards` of `runs` on the normalised score `pick`
/// chooses. With `tasks` (`env-tier` names, e.g. `cn-expert`), only those rows.
/// A seed given twice for one cell is an error, and so is a task that no run
/// has (a misspelt one would leave its row out without a word).
pub(crate) fn build(runs: &[Run], layout: &str, pick: Pick, tasks: Option<&[String]>) -> Result<Table, ReportError> {
    if let Some(tasks) = tasks {
        let mut have: Vec<String> = runs
            .iter()
            .map(|r| format!("{}-{}", r.summary.env, r.summary.tier))
            .collect();
        have.sort();
        have.dedup();
        if let Some(t) = tasks.iter().find(|t| !have.contains(t)) {
            return Err(ReportError::BadInput(format!(
                "--tasks: no run of task '{t}' (the runs have: {})",
                if have.is_empty() {
                    "none".to_string()
                } else {
                    have.join(", ")
                }
            )));
        }
    }
    let runs: Vec<&Run> = runs
        .iter()
        .filter(|r| tasks.is_none_or(|t| t.contains(&format!("{}-{}", r.summary.env, r.summary.tier))))
        .collect();
    let mut columns: Vec<String> = match layout {
        "mpe" => MPE_COLUMNS.iter().map(|s| s.to_string()).collect(),
        _ => Vec::new(),
    };
    if layout == "rewards" {
        let order = |c: &str| REWARD_COLUMNS.iter().position(|x| *x == c).unwrap_or(99);
        for r in &runs {
            let c = column_of(&r.summary, layout);
            if !columns.contains(&c) {
                columns.push(c);
            }
        }
        columns.sort_by_key(|c| order(c));
    }
    // (tier, env order, env) → column → [(seed, value, source label, curve)]
    let mut cells: BTreeMap<(macca_data::Tier, usize, String), BTreeMap<String, Vec<Entry>>> = BTreeMap::new();
    for r in &runs {
        let s = &r.summary;
        let col = column_of(s, layout);
        if !columns.contains(&col) {
            continue;
        }
        let Some(v) = pick.score(s, &r.curve) else {
            return Err(ReportError::BadInput(format!(
                "{}: the run has no normalised score (its dataset card lacks reference scores)",
                r.label
            )));
        };
        let cell = cells
            .entry((s.tier, env_order(&s.env), s.env.clone()))
            .or_default()
            .entry(col.clone())
            .or_default();
        if let Some(other) = cell.iter().find(|e| e.0 == s.seed) {
            return Err(ReportError::BadInput(format!(
                "{} {col} seed {}: given twice, in {} and in {}",
                row_name(&s.env, s.tier),
                s.seed,
                other.2,
                r.label
            )));
        }
        cell.push((s.seed, v, &r.label, &r.curve));
    }
    for by_col in cells.values_mut() {
        for entries in by_col.values_mut() {
            entries.sort_by_key(|e| e.0);
        }
    }
    // Win rates (the SMAC maps') with two decimals, normalised scores with one.
    let digits = if runs.iter().any(|r| r.summary.final_win_rate.is_some()) {
        2
    } else {
        1
    };
    let mut md = format!("| | {} |\n|---|{}\n", columns.join(" | "), "---|".repeat(columns.len()));
    let mut csv = format!("row,{}\n", columns.join(","));
    let mut rows = Vec::new();
    let mut curves = Vec::new();
    let mut marl = serde_json::Map::new();
    for ((tier, _, env), by_col) in &cells {
        let name = row_name(env, *tier);
        let mut shown = Vec::new();
        let mut vals_row = Vec::new();
        let mut task = serde_json::Map::new();
        for c in &columns {
            let entries: &[Entry] = by_col.get(c).map(|v| v.as_slice()).unwrap_or(&[]);
            let vals: Vec<f64> = entries.iter().map(|e| e.1).collect();
            shown.push(mean_pm_std(&vals, digits));
            export_cell(&name, c, entries, &mut task, &mut curves);
            vals_row.push(vals);
        }
        md.push_str(&format!("| {name} | {} |\n", shown.join(" | ")));
        csv.push_str(&format!("{name},{}\n", shown.join(",")));
        marl.insert(name.clone(), Value::Object(task));
        rows.push((name, vals_row));
    }
    Ok(Table {
        columns,
        rows,
        markdown: md,
        csv,
        marl_eval: json!({ "mpe": Value::Object(marl) }),
        curves,
    })
}
