//! marl-eval JSON (the format of InstaDeep's marl-eval tools), as the mpe and
//! rewards tables write it: `{"mpe": {ROW: {COLUMN: {seed_N: {step_K:
//! {step_count, normalised_score: [x], return: [x]}, absolute_metrics:
//! {normalised_score: [x]}}}}}}`. A file written here reads back ([`import`]),
//! each seed's curve whole.

use std::path::Path;

use macca_learn::EvalRow;
use serde_json::{json, Map, Value};

use crate::cells::parse_row;
use crate::runs::{parse_column, summary_of_curve, Run};
use crate::ReportError;

/// One seed's entry: every evaluation of `curve` and the table's value `v`.
pub(crate) fn seed_entry(curve: &[EvalRow], v: f64) -> Value {
    let mut run = Map::new();
    for (k, r) in curve.iter().enumerate() {
        run.insert(
            format!("step_{k}"),
            json!({"step_count": r.round, "normalised_score": [r.score], "return": [r.ret]}),
        );
    }
    run.insert("absolute_metrics".into(), json!({"normalised_score": [v]}));
    Value::Object(run)
}

/// The runs of a marl-eval JSON file that a table wrote (layouts `mpe` and `rewards`).
pub fn import(path: &Path) -> Result<Vec<Run>, ReportError> {
    let text = std::fs::read_to_string(path).map_err(|e| ReportError::BadInput(format!("{}: {e}", path.display())))?;
    let bad = |field: &str, expected: &str| {
        ReportError::BadInput(format!("{}: {field}: expected {expected}", path.display()))
    };
    let v: Value = serde_json::from_str(&text)
        .map_err(|e| ReportError::BadInput(format!("{}: not marl-eval JSON: {e}", path.display())))?;
    let top = v
        .as_object()
        .ok_or_else(|| bad("top level", "an object of environments"))?;
    let mut out = Vec::new();
    for (group, rows) in top {
        let rows = rows.as_object().ok_or_else(|| bad(group, "an object of table rows"))?;
        for (row, cols) in rows {
            let (env, tier) = parse_row(row).ok_or_else(|| bad(row, "a row name like Exp(CN)"))?;
            let cols = cols.as_object().ok_or_else(|| bad(row, "an object of columns"))?;
            for (col, seeds) in cols {
                let column =
                    parse_column(col).ok_or_else(|| bad(&format!("{row}.{col}"), "a column like MACCA-OMAR"))?;
                let seeds = seeds
                    .as_object()
                    .ok_or_else(|| bad(&format!("{row}.{col}"), "an object of seeds"))?;
                for (seed_key, steps) in seeds {
                    let field = format!("{row}.{col}.{seed_key}");
                    let seed = seed_key
                        .strip_prefix("seed_")
                        .and_then(|n| n.parse::<u64>().ok())
                        .ok_or_else(|| bad(&field, "a key seed_N"))?;
                    let steps = steps.as_object().ok_or_else(|| bad(&field, "an object of steps"))?;
                    let mut curve: Vec<(usize, EvalRow)> = Vec::new();
                    for (k, step) in steps {
                        let Some(k) = k.strip_prefix("step_") else { continue };
                        let f = format!("{field}.step_{k}");
                        let k: usize = k.parse().map_err(|_| bad(&f, "a key step_K"))?;
                        let round = step["step_count"]
                            .as_u64()
                            .ok_or_else(|| bad(&format!("{f}.step_count"), "a round count"))?;
                        let ret = step["return"][0]
                            .as_f64()
                            .ok_or_else(|| bad(&format!("{f}.return"), "[number]"))?;
                        let score = match &step["normalised_score"][0] {
                            Value::Null => None,
                            x => Some(
                                x.as_f64()
                                    .ok_or_else(|| bad(&format!("{f}.normalised_score"), "[number]"))?,
                            ),
                        };
                        curve.push((k, EvalRow::point(round as usize, ret, score)));
                    }
                    curve.sort_by_key(|(k, _)| *k);
                    let curve: Vec<EvalRow> = curve.into_iter().map(|(_, r)| r).collect();
                    let summary = summary_of_curve(&curve, column, (&env, tier), seed, &path.display().to_string())
                        .ok_or_else(|| bad(&field, "at least one step_K"))?;
                    out.push(Run {
                        label: format!("{}: {row} {col} {seed_key}", path.display()),
                        summary,
                        curve,
                        config: None,
                    });
                }
            }
        }
    }
    Ok(out)
}
