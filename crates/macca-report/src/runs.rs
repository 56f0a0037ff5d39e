//! The runs a report is built from, wherever they come from: run directories
//! (`summary.json`, `metrics.jsonl`, `config.json`), marl-eval JSON written by
//! a table, or the compact record of every run's curve ([`crate::record`]).

use std::path::{Path, PathBuf};

use macca_learn::records::{read_config, read_curve, read_summary, SUMMARY_FILE};
use macca_learn::{Algo, EvalRow, RewardMode, RunConfig, RunSummary};

use crate::ReportError;

/// One run: its summary, its evaluation curve and, from a run directory, its
/// configuration (which the ablation layouts read).
#[derive(Clone, Debug)]
pub struct Run {
    /// Where it came from, for messages: a directory, or `FILE: ROW COLUMN seed_N`.
    pub label: String,
    pub summary: RunSummary,
    pub curve: Vec<EvalRow>,
    pub config: Option<RunConfig>,
}

/// Every finished run (a directory with `summary.json`) under `roots`, in path order.
pub(crate) fn find_runs(roots: &[PathBuf]) -> Result<Vec<Run>, ReportError> {
    let mut dirs = Vec::new();
    let mut stack: Vec<PathBuf> = roots.to_vec();
    for r in roots {
        if !r.exists() {
            return Err(ReportError::BadInput(format!("{}: no such run directory", r.display())));
        }
    }
    while let Some(d) = stack.pop() {
        if d.join(SUMMARY_FILE).is_file() {
            dirs.push(d);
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
    dirs.sort();
    dirs.iter().map(|d| read_run(d)).collect()
}

/// The finished run in directory `dir`.
pub(crate) fn read_run(dir: &Path) -> Result<Run, ReportError> {
    Ok(Run {
        label: dir.display().to_string(),
        summary: read_summary(dir)?,
        curve: read_curve(dir)?,
        config: Some(read_config(dir)?),
    })
}

/// The summary of a run known only by its curve (final = the last evaluation,
/// best = the highest return, as a run's own summary says).
pub fn summary_of_curve(
    curve: &[EvalRow],
    (algo, reward, schedule): (Algo, RewardMode, &str),
    (env, tier): (&str, macca_data::Tier),
    seed: u64,
    dataset: &str,
) -> Option<RunSummary> {
    let (last, best) = macca_learn::records::final_and_best(curve)?;
    Some(RunSummary {
        algo: algo.name().into(),
        reward: reward.name().into(),
        column: algo.column(reward),
        schedule: schedule.into(),
        env: env.to_string(),
        tier,
        dataset: dataset.to_string(),
        seed,
        rounds: last.round,
        final_return: last.ret,
        best_return: best.ret,
        final_score: last.score,
        best_score: best.score,
        final_win_rate: None,
        best_win_rate: None,
        final_test: None,
        seconds: 0.0,
        causal: None,
    })
}

/// `MACCA-OMAR-TCB` → (algo, reward, schedule) = (`omar`, `macca`, `tcb`): the
/// algorithm and reward mode whose [`Algo::column`] is the name before `-TCB`.
pub fn parse_column(col: &str) -> Option<(Algo, RewardMode, &'static str)> {
    let (base, schedule) = match col.strip_suffix("-TCB") {
        Some(b) => (b, "tcb"),
        None => (col, "tcpa"),
    };
    Algo::ALL
        .into_iter()
        .flat_map(|a| RewardMode::ALL.map(|r| (a, r)))
        .find(|(a, r)| a.column(*r) == base)
        .filter(|(_, r)| schedule == "tcpa" || *r == RewardMode::Macca)
        .map(|(a, r)| (a, r, schedule))
}

/// A run's column under `layout`.
pub fn column_of(s: &RunSummary, layout: &str) -> String {
    match layout {
        "rewards" if s.reward == "macca" && s.schedule == "tcb" => format!("{}-TCB", s.column),
        _ => s.column.clone(),
    }
}
