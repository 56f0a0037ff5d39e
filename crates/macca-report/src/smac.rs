//! The paper's SMAC tables from run directories. `credit-baselines` is its
//! Table 3: the credit-assignment methods of online MARL run offline (SHAQ,
//! SQDDPG, SHAQ-CQL, QMIX-CQL) beside I-CQL and MACCA-CQL, as the final test's
//! greedy win rate, mean ± standard deviation over seeds, with the paper's
//! number beside each cell; `credit-baselines-returns` is the same table of the
//! final test's mean team return (a map where nobody wins still ranks methods
//! by it). Rows are the maps and tiers the runs have, in the paper's order; a
//! map's rules revision is part of its row (`Exp(2s3z@2)`), so two revisions
//! never share a cell.

use std::collections::BTreeMap;

use macca_data::Tier;
use serde_json::{json, Value};

use crate::cells::{export_cell, mean_pm_std, Entry, Pick, Table};
use crate::runs::Run;
use crate::ReportError;

/// The layouts [`build`] makes.
pub(crate) const LAYOUTS: [&str; 2] = ["credit-baselines", "credit-baselines-returns"];

/// Table 3's columns, in the paper's order.
pub(crate) const CREDIT_COLUMNS: [&str; 6] = ["SHAQ", "SQDDPG", "SHAQ-CQL", "QMIX-CQL", "I-CQL", "MACCA-CQL"];

/// The paper's Table 3 (win rate, mean ± std over 3 seeds, StarCraft II), by
/// map and tier, in the order of [`CREDIT_COLUMNS`].
const PAPER_TABLE3: [(&str, Tier, [(f64, f64); 6]); 6] = [
    (
        "2s3z",
        Tier::Expert,
        [
            (0.10, 0.03),
            (0.05, 0.01),
            (0.79, 0.03),
            (0.73, 0.02),
            (0.70, 0.09),
            (0.88, 0.07),
        ],
    ),
    (
        "2s3z",
        Tier::Medium,
        [
            (0.05, 0.03),
            (0.07, 0.01),
            (0.24, 0.01),
            (0.22, 0.03),
            (0.20, 0.03),
            (0.27, 0.02),
        ],
    ),
    (
        "5m_vs_6m",
        Tier::Expert,
        [
            (0.02, 0.01),
            (0.00, 0.00),
            (0.10, 0.03),
            (0.03, 0.01),
            (0.02, 0.02),
            (0.63, 0.02),
        ],
    ),
    (
        "5m_vs_6m",
        Tier::Medium,
        [
            (0.00, 0.00),
            (0.00, 0.00),
            (0.06, 0.01),
            (0.01, 0.01),
            (0.01, 0.00),
            (0.19, 0.01),
        ],
    ),
    (
        "6h_vs_8z",
        Tier::Expert,
        [
            (0.00, 0.00),
            (0.00, 0.00),
            (0.02, 0.01),
            (0.00, 0.00),
            (0.00, 0.00),
            (0.59, 0.01),
        ],
    ),
    (
        "6h_vs_8z",
        Tier::Medium,
        [
            (0.00, 0.00),
            (0.00, 0.00),
            (0.04, 0.02),
            (0.00, 0.00),
            (0.01, 0.01),
            (0.17, 0.00),
        ],
    ),
];

/// The maps in the paper's order.
const MAP_ORDER: [&str; 5] = ["3m", "2s3z", "5m_vs_6m", "6h_vs_8z", "MMM2"];

/// `smac:2s3z@2` → (`2s3z`, `2s3z@2`); `None` for a run of another environment.
fn smac_map(env: &str) -> Option<(&str, &str)> {
    let id = env.strip_prefix("smac:")?;
    Some((id.split('@').next().unwrap_or(id), id))
}

/// The paper's Table 3 number of `column` on `map`'s `tier`, if it has one.
pub fn paper_table3(map: &str, tier: Tier, column: &str) -> Option<(f64, f64)> {
    let c = CREDIT_COLUMNS.iter().position(|x| *x == column)?;
    PAPER_TABLE3
        .iter()
        .find(|(m, t, _)| *m == map && *t == tier)
        .map(|(_, _, v)| v[c])
}

/// Builds `layout` (one of [`LAYOUTS`]) of the SMAC runs among `runs`.
pub(crate) fn build(runs: &[Run], layout: &str, pick: Pick) -> Result<Table, ReportError> {
    let returns = layout.ends_with("-returns");
    let columns: Vec<String> = CREDIT_COLUMNS.iter().map(|s| s.to_string()).collect();
    // (map order, tier, map id) → column → entries
    let mut cells: BTreeMap<(usize, Tier, String), BTreeMap<&str, Vec<Entry>>> = BTreeMap::new();
    let mut base_of: BTreeMap<String, String> = BTreeMap::new();
    for r in runs {
        let s = &r.summary;
        let Some((base, id)) = smac_map(&s.env) else {
            continue;
        };
        let Some(col) = CREDIT_COLUMNS.iter().find(|c| **c == s.column) else {
            continue;
        };
        let v = if returns {
            match (pick, &s.final_test) {
                (Pick::Final, Some(t)) => t.mean_return,
                _ => pick.ret(s, &r.curve),
            }
        } else {
            pick.score(s, &r.curve)
                .ok_or_else(|| ReportError::BadInput(format!("{}: the SMAC run has no win rate", r.label)))?
        };
        let order = MAP_ORDER.iter().position(|m| *m == base).unwrap_or(MAP_ORDER.len());
        base_of.insert(id.to_string(), base.to_string());
        let cell = cells
            .entry((order, s.tier, id.to_string()))
            .or_default()
            .entry(col)
            .or_default();
        if let Some(other) = cell.iter().find(|e| e.0 == s.seed) {
            return Err(ReportError::BadInput(format!(
                "{}({id}) {col} seed {}: given twice, in {} and in {}",
                s.tier.abbrev(),
                s.seed,
                other.2,
                r.label
            )));
        }
        cell.push((s.seed, v, &r.label, &r.curve));
    }
    if cells.is_empty() {
        return Err(ReportError::BadInput(format!(
            "layout {layout}: no run of a SMAC map in a column of {}",
            CREDIT_COLUMNS.join(", ")
        )));
    }
    let digits = 2;
    let header = |paper: bool| {
        columns
            .iter()
            .flat_map(|c| {
                let mut v = vec![c.clone()];
                if paper {
                    v.push(format!("{c} (paper)"));
                }
                v
            })
            .collect::<Vec<_>>()
    };
    let md_cols = columns.clone();
    let mut md = format!(
        "| | {} | seeds |\n|---|{}---|\n",
        md_cols.join(" | "),
        "---|".repeat(md_cols.len())
    );
    let mut csv = format!("row,{},seeds\n", header(!returns).join(","));
    let mut rows = Vec::new();
    let mut curves = Vec::new();
    let mut marl = serde_json::Map::new();
    for ((_, tier, id), by_col) in &mut cells {
        let base = &base_of[id.as_str()];
        let name = format!("{}({id})", tier.abbrev());
        let (mut shown, mut csv_cells, mut vals_row) = (Vec::new(), Vec::new(), Vec::new());
        let mut seeds: Vec<u64> = Vec::new();
        let mut task = serde_json::Map::new();
        for c in &columns {
            let mut entries = by_col.get_mut(c.as_str()).map(std::mem::take).unwrap_or_default();
            entries.sort_by_key(|e| e.0);
            let vals: Vec<f64> = entries.iter().map(|e| e.1).collect();
            seeds.extend(entries.iter().map(|e| e.0));
            let ours = mean_pm_std(&vals, digits);
            let paper = (!returns).then(|| paper_table3(base, *tier, c)).flatten();
            let paper_text = paper.map(|(m, s)| format!("{m:.2} ± {s:.2}")).unwrap_or_default();
            shown.push(match (&paper, ours.is_empty()) {
                (Some((m, _)), false) => format!("{ours} ({m:.2})"),
                (Some((m, _)), true) => format!("– ({m:.2})"),
                (None, _) => ours.clone(),
            });
            csv_cells.push(ours);
            if !returns {
                csv_cells.push(paper_text);
            }
            export_cell(&name, c, &entries, &mut task, &mut curves);
            vals_row.push(vals);
        }
        seeds.sort_unstable();
        seeds.dedup();
        let seeds = seeds.iter().map(|s| s.to_string()).collect::<Vec<_>>().join(" ");
        md.push_str(&format!("| {name} | {} | {seeds} |\n", shown.join(" | ")));
        csv.push_str(&format!("{name},{},{seeds}\n", csv_cells.join(",")));
        marl.insert(name.clone(), Value::Object(task));
        rows.push((name, vals_row));
    }
    Ok(Table {
        columns,
        rows,
        markdown: md,
        csv,
        marl_eval: json!({ "smac": Value::Object(marl) }),
        curves,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use macca_learn::records::FinalTest;
    use macca_learn::RunSummary;

    fn run(env: &str, tier: Tier, column: &str, seed: u64, win: f64, ret: f64) -> Run {
        Run {
            label: format!("{env}-{column}-{seed}"),
            summary: RunSummary {
                algo: String::new(),
                reward: "team".into(),
                column: column.into(),
                schedule: "tcpa".into(),
                env: env.into(),
                tier,
                dataset: String::new(),
                seed,
                rounds: 1,
                final_return: ret - 1.0,
                best_return: ret,
                final_score: None,
                best_score: None,
                final_win_rate: Some(0.0),
                best_win_rate: Some(win),
                final_test: Some(FinalTest {
                    battles: 640,
                    win_rate: win,
                    mean_return: ret,
                }),
                seconds: 0.0,
                causal: None,
            },
            curve: Vec::new(),
            config: None,
        }
    }

    #[test]
    fn table_3_shows_the_final_tests_over_seeds_beside_the_papers_numbers() {
        let runs = vec![
            run("smac:5m_vs_6m", Tier::Expert, "SHAQ", 0, 0.1, 5.0),
            run("smac:2s3z", Tier::Expert, "SHAQ", 1, 0.3, 12.0),
            run("smac:2s3z", Tier::Expert, "SHAQ", 0, 0.1, 10.0),
            run("smac:2s3z", Tier::Expert, "QMIX-CQL", 0, 0.5, 15.0),
            // Not a column of Table 3, and not a SMAC map: left out.
            run("smac:2s3z", Tier::Expert, "OMAR", 0, 0.9, 19.0),
            run("cn", Tier::Expert, "I-CQL", 0, 0.9, 19.0),
        ];
        let t = build(&runs, "credit-baselines", Pick::Final).unwrap();
        let lines: Vec<&str> = t.markdown.lines().collect();
        assert_eq!(lines.len(), 4, "{}", t.markdown);
        assert!(lines[0].starts_with("| | SHAQ | SQDDPG | SHAQ-CQL | QMIX-CQL | I-CQL | MACCA-CQL | seeds |"));
        assert_eq!(
            lines[2],
            "| Exp(2s3z) | 0.20 ± 0.10 (0.10) | – (0.05) | – (0.79) | 0.50 ± 0.00 (0.73) | – (0.70) | – (0.88) | 0 1 |"
        );
        assert!(
            lines[3].starts_with("| Exp(5m_vs_6m) | 0.10 ± 0.00 (0.02) |"),
            "{}",
            lines[3]
        );
        assert!(t
            .csv
            .lines()
            .nth(1)
            .unwrap()
            .starts_with("Exp(2s3z),0.20 ± 0.10,0.10 ± 0.03,,0.05 ± 0.01,"));
        let r = build(&runs, "credit-baselines-returns", Pick::Final).unwrap();
        assert!(
            r.markdown.contains("| Exp(2s3z) | 11.00 ± 1.00 |  |  | 15.00 ± 0.00 |"),
            "{}",
            r.markdown
        );
        // Best evaluation instead of the final test.
        let b = build(&runs, "credit-baselines", Pick::Best).unwrap();
        assert!(b.markdown.contains("| Exp(2s3z) | 0.20 ± 0.10 (0.10)"));
        // Revisions keep their own rows; a seed given twice is an error.
        let mut two = runs.clone();
        two.push(run("smac:2s3z@2", Tier::Expert, "SHAQ", 0, 0.0, 1.0));
        let t = build(&two, "credit-baselines", Pick::Final).unwrap();
        assert!(
            t.markdown.contains("| Exp(2s3z@2) | 0.00 ± 0.00 (0.10) |"),
            "{}",
            t.markdown
        );
        two.push(run("smac:2s3z", Tier::Expert, "SHAQ", 0, 0.0, 1.0));
        let e = build(&two, "credit-baselines", Pick::Final).unwrap_err().to_string();
        assert!(e.contains("Exp(2s3z) SHAQ seed 0: given twice"), "{e}");
        let e = build(&runs[4..], "credit-baselines", Pick::Final)
            .unwrap_err()
            .to_string();
        assert!(e.contains("no run of a SMAC map"), "{e}");
    }
}
