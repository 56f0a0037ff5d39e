//! What every table shares: which evaluation of a run it shows ([`Pick`]), a
//! cell's mean ± standard deviation over seeds, row names and orders, and the
//! table itself.

use macca_data::Tier;
use macca_learn::{EvalRow, RunSummary};
use serde_json::{Map, Value};

use crate::ReportError;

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
    pub fn new(best: bool, last: Option<usize>) -> Result<Pick, ReportError> {
        match (best, last) {
            (true, Some(_)) => Err(ReportError::BadInput("--best and --last exclude each other".into())),
            (true, None) => Ok(Pick::Best),
            (false, None | Some(1)) => Ok(Pick::Final),
            (false, Some(0)) => Err(ReportError::BadInput(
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

    /// The score of a run with evaluation curve `curve`: the normalised
    /// return, or on a SMAC map the win rate (`Final`: of the final test's
    /// battles where the run had one, else of the last evaluation).
    pub(crate) fn score(self, s: &RunSummary, curve: &[EvalRow]) -> Option<f64> {
        if s.final_win_rate.is_some() {
            return match self {
                Pick::Final => s.final_test.as_ref().map(|t| t.win_rate).or(s.final_win_rate),
                Pick::Best => s.best_win_rate,
                Pick::Last(k) => Self::mean_last(k, curve, |r| r.win_rate),
            };
        }
        match self {
            Pick::Final => s.final_score,
            Pick::Best => s.best_score,
            Pick::Last(k) => Self::mean_last(k, curve, |r| r.score),
        }
    }

    /// The evaluation return of a run.
    pub(crate) fn ret(self, s: &RunSummary, curve: &[EvalRow]) -> f64 {
        match self {
            Pick::Final => s.final_return,
            Pick::Best => s.best_return,
            Pick::Last(k) => Self::mean_last(k, curve, |r| Some(r.ret)).unwrap_or(s.final_return),
        }
    }
}

/// Mean and population standard deviation.
pub(crate) fn mean_std(v: &[f64]) -> (f64, f64) {
    let n = v.len() as f64;
    let m = v.iter().sum::<f64>() / n;
    (m, (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / n).sqrt())
}

/// `m ± sd` with `digits` decimals (empty without values).
pub fn mean_pm_std(vals: &[f64], digits: usize) -> String {
    if vals.is_empty() {
        return String::new();
    }
    let (m, sd) = mean_std(vals);
    format!("{m:.digits$} ± {sd:.digits$}")
}

/// `Exp(CN)`.
pub fn row_name(env: &str, tier: Tier) -> String {
    format!("{}({})", tier.abbrev(), env.to_uppercase())
}

/// `Exp(CN)` → (`cn`, expert).
pub(crate) fn parse_row(row: &str) -> Option<(String, Tier)> {
    let (abbrev, rest) = row.split_once('(')?;
    let env = rest.strip_suffix(')')?.to_lowercase();
    let tier = Tier::BEHAVIOUR.into_iter().find(|t| t.abbrev() == abbrev)?;
    (!env.is_empty()).then_some((env, tier))
}

/// The order of environments in a table: the built-in ones as the paper lists
/// them, then any other.
pub(crate) fn env_order(e: &str) -> usize {
    macca_data::EnvId::ALL.iter().position(|x| x.as_str() == e).unwrap_or(9)
}

/// A table: its columns, rows of per-column values over seeds, and its text.
#[derive(Debug)]
pub struct Table {
    pub columns: Vec<String>,
    /// (row name, cells: per column the values over seeds).
    pub rows: Vec<(String, Vec<Vec<f64>>)>,
    pub markdown: String,
    pub csv: String,
    /// The table as marl-eval JSON (layouts mpe and rewards: every seed's curve).
    pub marl_eval: Value,
    /// Per cell with values: (file stem, title, the seeds' curves), for figures.
    pub curves: Vec<(String, String, Vec<Vec<EvalRow>>)>,
}

/// One cell's run: its seed, value, source label and curve.
pub(crate) type Entry<'a> = (u64, f64, &'a str, &'a [EvalRow]);

/// A table's figures: per cell, the file stem, the title and the seeds' curves.
pub(crate) type Curves = Vec<(String, String, Vec<Vec<EvalRow>>)>;

/// Puts the runs of cell (`row`, `column`) into the marl-eval `task` (a seed
/// each) and into `curves` (one figure), where it has any.
pub(crate) fn export_cell(
    row: &str,
    column: &str,
    entries: &[Entry],
    task: &mut Map<String, Value>,
    curves: &mut Curves,
) {
    if entries.is_empty() {
        return;
    }
    let algo: Map<String, Value> = entries
        .iter()
        .map(|&(seed, v, _, curve)| (format!("seed_{seed}"), crate::marl_eval::seed_entry(curve, v)))
        .collect();
    task.insert(column.to_string(), Value::Object(algo));
    curves.push((
        format!("{}_{column}", row.replace(['(', ')', '@'], "_")),
        format!("{column} on {row}"),
        entries.iter().map(|e| e.3.to_vec()).collect(),
    ));
}
