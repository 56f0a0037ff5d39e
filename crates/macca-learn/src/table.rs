//! Tables of finished runs: the paper's Table 1 layout (`mpe`) and a layout
//! with every reward mode found (`rewards`: team, oracle, MACCA, TCB), as
//! Markdown, CSV and marl-eval JSON, with a learning-curve PNG per cell.
//! A marl-eval JSON file written here can be read back as input
//! ([`import_marl_eval`]), so a table can join runs whose directories are gone
//! with new ones.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde_json::{json, Value};

use crate::config::{Algo, RewardMode};
use crate::run::{final_and_best, read_curve, read_summary, EvalRow, RunSummary, SUMMARY_FILE};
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

/// One seed of one cell of a marl-eval JSON file: its summary (taken from the
/// curve: final = last evaluation, best = highest return) and its curve.
#[derive(Clone, Debug)]
pub struct Imported {
    /// `FILE: ROW COLUMN seed_N`, for messages.
    pub label: String,
    pub summary: RunSummary,
    pub curve: Vec<EvalRow>,
}

/// The runs of a marl-eval JSON file that [`build`] wrote (layouts `mpe` and
/// `rewards`): `{env: {ROW: {COLUMN: {seed_N: {step_K: {step_count,
/// normalised_score: [x], return: [x]}, absolute_metrics: ...}}}}}`.
pub fn import_marl_eval(path: &Path) -> Result<Vec<Imported>, LearnError> {
    let text = std::fs::read_to_string(path).map_err(|e| LearnError::io(path, e))?;
    let bad =
        |field: &str, expected: &str| LearnError::BadInput(format!("{}: {field}: expected {expected}", path.display()));
    let v: Value = serde_json::from_str(&text)
        .map_err(|e| LearnError::BadInput(format!("{}: not marl-eval JSON: {e}", path.display())))?;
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
                let (algo, reward, schedule) =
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
                        curve.push((
                            k,
                            EvalRow {
                                round: round as usize,
                                ret,
                                score,
                                terms: None,
                                causal_mse: None,
                                rho_sr: None,
                                rho_ar: None,
                                seconds: 0.0,
                            },
                        ));
                    }
                    curve.sort_by_key(|(k, _)| *k);
                    let curve: Vec<EvalRow> = curve.into_iter().map(|(_, r)| r).collect();
                    let Some((last, best)) = final_and_best(&curve) else {
                        return Err(bad(&field, "at least one step_K"));
                    };
                    let summary = RunSummary {
                        algo: algo.name().into(),
                        reward: reward.name().into(),
                        column: algo.column(reward),
                        schedule: schedule.into(),
                        env: env.clone(),
                        tier: tier.clone(),
                        dataset: path.display().to_string(),
                        seed,
                        rounds: last.round,
                        final_return: last.ret,
                        best_return: best.ret,
                        final_score: last.score,
                        best_score: best.score,
                        seconds: 0.0,
                        causal: None,
                    };
                    out.push(Imported {
                        label: format!("{}: {row} {col} {seed_key}", path.display()),
                        summary,
                        curve,
                    });
                }
            }
        }
    }
    Ok(out)
}

/// `Exp(CN)` → (`cn`, `expert`).
fn parse_row(row: &str) -> Option<(String, String)> {
    let (abbrev, rest) = row.split_once('(')?;
    let env = rest.strip_suffix(')')?.to_lowercase();
    let tier = ["expert", "medium", "medium-replay", "random"]
        .into_iter()
        .find(|t| tier_abbrev(t) == abbrev)?;
    (!env.is_empty()).then(|| (env, tier.to_string()))
}

/// `MACCA-OMAR-TCB` → (algo, reward, schedule) = (`omar`, `macca`, `tcb`): the
/// algorithm and reward mode whose [`Algo::column`] is the name before `-TCB`.
fn parse_column(col: &str) -> Option<(Algo, RewardMode, &'static str)> {
    let (base, schedule) = match col.strip_suffix("-TCB") {
        Some(b) => (b, "tcb"),
        None => (col, "tcpa"),
    };
    [Algo::Icql, Algo::Omar, Algo::Maicq]
        .into_iter()
        .flat_map(|a| [RewardMode::Team, RewardMode::Individual, RewardMode::Macca].map(|r| (a, r)))
        .find(|(a, r)| a.column(*r) == base)
        .filter(|(_, r)| schedule == "tcpa" || *r == RewardMode::Macca)
        .map(|(a, r)| (a, r, schedule))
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

#[derive(Debug)]
pub struct Table {
    pub columns: Vec<String>,
    /// (row name, cells: per column the values over seeds).
    pub rows: Vec<(String, Vec<Vec<f64>>)>,
    pub markdown: String,
    pub csv: String,
    pub marl_eval: Value,
}

/// Builds the table of `runs` (run directories) and `imported` (seeds read
/// back from marl-eval JSON) in `layout` (`mpe`, `rewards` or one of the
/// ablation layouts, which need run directories) on the normalised score
/// `pick` chooses; with `curves_dir`, writes one learning-curve PNG per cell
/// there. A seed given twice for one cell is an error.
pub fn build(
    runs: &[(PathBuf, RunSummary)],
    imported: &[Imported],
    layout: &str,
    pick: Pick,
    curves_dir: Option<&Path>,
) -> Result<Table, LearnError> {
    if crate::ablation::LAYOUTS.contains(&layout) {
        if let Some(i) = imported.first() {
            return Err(LearnError::BadInput(format!(
                "{}: layout '{layout}' needs run directories (their configurations), not marl-eval JSON",
                i.label
            )));
        }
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
        for s in runs.iter().map(|r| &r.1).chain(imported.iter().map(|i| &i.summary)) {
            let c = column_of(s, layout);
            if !columns.contains(&c) {
                columns.push(c);
            }
        }
        columns.sort_by_key(|c| order(c));
    }
    // (env, tier) → column → [(seed, value, source label, curve)]
    type Entry<'a> = (u64, f64, String, &'a [EvalRow]);
    let mut cells: BTreeMap<(usize, usize, String, String), BTreeMap<String, Vec<Entry>>> = BTreeMap::new();
    let dir_curves: Vec<Vec<EvalRow>> = runs.iter().map(|(dir, _)| read_curve(dir)).collect::<Result<_, _>>()?;
    let from_dirs = runs
        .iter()
        .zip(&dir_curves)
        .map(|((dir, s), curve)| (s, dir.display().to_string(), curve.as_slice()));
    let from_json = imported
        .iter()
        .map(|i| (&i.summary, i.label.clone(), i.curve.as_slice()));
    for (s, label, curve) in from_dirs.chain(from_json) {
        let col = column_of(s, layout);
        if !columns.contains(&col) {
            continue;
        }
        let Some(v) = pick.score(s, curve) else {
            return Err(LearnError::BadInput(format!(
                "{label}: the run has no normalised score (its dataset card lacks reference scores)"
            )));
        };
        let cell = cells
            .entry((tier_order(&s.tier), env_order(&s.env), s.tier.clone(), s.env.clone()))
            .or_default()
            .entry(col.clone())
            .or_default();
        if let Some(other) = cell.iter().find(|e| e.0 == s.seed) {
            return Err(LearnError::BadInput(format!(
                "{} {col} seed {}: given twice, in {} and in {label}",
                row_name(&s.env, &s.tier),
                s.seed,
                other.2
            )));
        }
        cell.push((s.seed, v, label, curve));
    }
    for by_col in cells.values_mut() {
        for entries in by_col.values_mut() {
            entries.sort_by_key(|e| e.0);
        }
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
            let entries: &[Entry] = by_col.get(c).map(|v| v.as_slice()).unwrap_or(&[]);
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
                for &(seed, v, _, curve) in entries {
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

#[cfg(test)]
mod tests {
    use super::*;

    fn run_dir(root: &Path, col: (&str, &str, &str), seed: u64, scores: &[(f64, f64)]) -> PathBuf {
        let (algo, reward, column) = col;
        let dir = root.join(format!("{algo}-{reward}-{seed}"));
        std::fs::create_dir_all(&dir).unwrap();
        let curve: Vec<EvalRow> = scores
            .iter()
            .enumerate()
            .map(|(k, &(ret, score))| EvalRow {
                round: 10 * k,
                ret,
                score: Some(score),
                terms: None,
                causal_mse: None,
                rho_sr: None,
                rho_ar: None,
                seconds: 0.5,
            })
            .collect();
        let lines: Vec<String> = curve.iter().map(|r| serde_json::to_string(r).unwrap()).collect();
        std::fs::write(dir.join(crate::run::METRICS_FILE), lines.join("\n") + "\n").unwrap();
        let best = curve.iter().max_by(|a, b| a.ret.total_cmp(&b.ret)).unwrap();
        let last = curve.last().unwrap();
        let s = RunSummary {
            algo: algo.into(),
            reward: reward.into(),
            column: column.into(),
            schedule: "tcpa".into(),
            env: "pp".into(),
            tier: "random".into(),
            dataset: "d".into(),
            seed,
            rounds: last.round,
            final_return: last.ret,
            best_return: best.ret,
            final_score: last.score,
            best_score: best.score,
            seconds: 1.0,
            causal: None,
        };
        std::fs::write(dir.join(SUMMARY_FILE), serde_json::to_string(&s).unwrap()).unwrap();
        dir
    }

    /// A table's marl-eval JSON read back gives the same table under every pick,
    /// joins new runs, and refuses a seed given twice or a malformed field.
    #[test]
    fn marl_eval_json_reads_back() {
        let root = std::env::temp_dir().join(format!("macca-table-test-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        let omar = ("omar", "team", "OMAR");
        let macca = ("omar", "macca", "MACCA-OMAR");
        run_dir(&root, omar, 0, &[(-3.0, 0.0), (-1.0, 40.0), (-2.0, 20.0)]);
        run_dir(&root, omar, 1, &[(-3.5, -5.0), (-1.5, 30.0), (-0.5, 55.5)]);
        run_dir(&root, macca, 0, &[(-3.0, 0.1), (0.25, 70.125), (-0.75, 51.0)]);
        let new_dir = root.join("new");
        run_dir(&new_dir, macca, 1, &[(-2.0, 10.0), (-1.0, 33.0), (0.5, 80.0)]);
        let all = find_runs(std::slice::from_ref(&root)).unwrap();
        let old: Vec<_> = all.iter().filter(|(d, _)| !d.starts_with(&new_dir)).cloned().collect();
        assert_eq!((old.len(), all.len()), (3, 4));
        for pick in [Pick::Final, Pick::Best, Pick::Last(2)] {
            let t_old = build(&old, &[], "mpe", pick, None).unwrap();
            let file = root.join("old.marl-eval.json");
            std::fs::write(&file, serde_json::to_string_pretty(&t_old.marl_eval).unwrap()).unwrap();
            let imported = import_marl_eval(&file).unwrap();
            assert_eq!(imported.len(), 3);
            let again = build(&[], &imported, "mpe", pick, None).unwrap();
            assert_eq!(again.csv, t_old.csv);
            assert_eq!(again.markdown, t_old.markdown);
            assert_eq!(again.marl_eval, t_old.marl_eval);
            // The old runs from JSON plus the new run's directory = all four directories.
            let joined = build(
                &find_runs(std::slice::from_ref(&new_dir)).unwrap(),
                &imported,
                "mpe",
                pick,
                None,
            )
            .unwrap();
            let direct = build(&all, &[], "mpe", pick, None).unwrap();
            assert_eq!(joined.csv, direct.csv);
            assert_eq!(joined.marl_eval, direct.marl_eval);
            assert!(
                joined.csv.contains("Rand(PP),,") && joined.rows[0].1[4].len() == 2,
                "{}",
                joined.csv
            );
        }
        // The rewards layout reads it back too.
        let t = build(&old, &[], "rewards", Pick::Final, None).unwrap();
        let file = root.join("rewards.marl-eval.json");
        std::fs::write(&file, serde_json::to_string(&t.marl_eval).unwrap()).unwrap();
        let again = build(&[], &import_marl_eval(&file).unwrap(), "rewards", Pick::Final, None).unwrap();
        assert_eq!(again.csv, t.csv);
        // A seed in both: refused, naming both sources.
        let imported = import_marl_eval(&file).unwrap();
        let e = build(&all, &imported, "mpe", Pick::Final, None)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("Rand(PP) MACCA-OMAR seed 0: given twice, in ")
                && e.contains("omar-macca-0 and in ")
                && e.contains("rewards.marl-eval.json"),
            "{e}"
        );
        // Ablation layouts need run directories.
        let e = build(&[], &imported, "lambda1", Pick::Final, None)
            .unwrap_err()
            .to_string();
        assert!(e.contains("needs run directories"), "{e}");
        // Malformed fields are named.
        let text = std::fs::read_to_string(&file).unwrap();
        let cases = [
            (
                text.replace("Rand(PP)", "Rand[PP]"),
                "Rand[PP]: expected a row name like Exp(CN)",
            ),
            (
                text.replace("\"OMAR\"", "\"QMIX\""),
                "Rand(PP).QMIX: expected a column like MACCA-OMAR",
            ),
            (text.replacen("seed_0", "seed_x", 1), "seed_x: expected a key seed_N"),
            (
                text.replacen("\"step_count\":0", "\"step_count\":-1", 1),
                "step_0.step_count: expected a round count",
            ),
            (text[..text.len() / 2].to_string(), "not marl-eval JSON"),
        ];
        for (bad, want) in cases {
            assert_ne!(bad, text, "{want}");
            std::fs::write(&file, bad).unwrap();
            let e = import_marl_eval(&file).unwrap_err().to_string();
            assert!(e.contains(want) && e.contains("rewards.marl-eval.json"), "{e}");
        }
        let _ = std::fs::remove_dir_all(&root);
    }
}
