//! The compact record of every run's curve: one gzip'd JSON file that holds,
//! per run, its identity (env, tier, algorithm, reward mode, schedule, seed)
//! and its evaluations (round, return, normalised score), every number as
//! written by the run (shortest round-trip decimals). Tables read it back as
//! they read run directories, and regenerate byte for byte.
//!
//! ```json
//! {"format": "macca-curves", "version": 1, "runs": [
//!   {"env": "cn", "tier": "expert", "algo": "omar", "reward": "macca", "schedule": "tcpa",
//!    "seed": 0, "round": [0, 10, ...], "return": [...], "score": [..., null]}, ...]}
//! ```
//!
//! A run on a SMAC map adds its evaluations' win rates and consumed
//! transitions, and its final test (`"win_rate": [...], "transitions": [...],
//! "final_test": {"battles": 640, "win_rate": .., "mean_return": ..}`).

use std::collections::BTreeMap;
use std::io::{Read, Write};
use std::path::Path;

use flate2::read::GzDecoder;
use flate2::write::GzEncoder;
use macca_data::Tier;
use macca_learn::{Algo, EvalRow, RewardMode};
use serde::{Deserialize, Serialize};

use crate::runs::{summary_of_curve, Run};
use crate::ReportError;

pub(crate) const FORMAT: &str = "macca-curves";
pub(crate) const VERSION: u32 = 1;

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct File {
    format: String,
    version: u32,
    runs: Vec<Entry>,
}

/// One run of the record.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Entry {
    env: String,
    tier: Tier,
    algo: Algo,
    reward: RewardMode,
    schedule: String,
    seed: u64,
    round: Vec<usize>,
    #[serde(rename = "return")]
    ret: Vec<f64>,
    score: Vec<Option<f64>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    win_rate: Option<Vec<Option<f64>>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    transitions: Option<Vec<Option<usize>>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    final_test: Option<macca_learn::records::FinalTest>,
}

impl Entry {
    fn of(run: &Run) -> Result<Entry, ReportError> {
        let s = &run.summary;
        let bad = |what: &str| ReportError::BadInput(format!("{}: {what}", run.label));
        Ok(Entry {
            env: s.env.clone(),
            tier: s.tier,
            algo: Algo::parse(&s.algo).map_err(|e| bad(&e.to_string()))?,
            reward: RewardMode::parse(&s.reward).map_err(|e| bad(&e.to_string()))?,
            schedule: s.schedule.clone(),
            seed: s.seed,
            round: run.curve.iter().map(|r| r.round).collect(),
            ret: run.curve.iter().map(|r| r.ret).collect(),
            score: run.curve.iter().map(|r| r.score).collect(),
            win_rate: s.final_win_rate.map(|_| run.curve.iter().map(|r| r.win_rate).collect()),
            transitions: s
                .final_win_rate
                .map(|_| run.curve.iter().map(|r| r.transitions).collect()),
            final_test: s.final_test.clone(),
        })
    }

    /// `(env, tier, algo, reward, schedule, seed)`.
    fn key(&self) -> (String, Tier, &'static str, &'static str, String, u64) {
        (
            self.env.clone(),
            self.tier,
            self.algo.name(),
            self.reward.name(),
            self.schedule.clone(),
            self.seed,
        )
    }
}

/// Writes `runs` as the record `path` (gzip'd JSON, through a temporary file).
/// Runs that appear twice must be identical (the same run read from two
/// sources); two different curves for one run are refused, naming both.
pub fn write(path: &Path, runs: &[Run]) -> Result<usize, ReportError> {
    let mut by_key: BTreeMap<_, (Entry, &str)> = BTreeMap::new();
    for run in runs {
        let e = Entry::of(run)?;
        match by_key.get(&e.key()) {
            Some((old, _)) if *old == e => {}
            Some((_, first)) => {
                return Err(ReportError::BadInput(format!(
                    "{} seed {} of {} {}: two different curves, in {first} and in {}",
                    e.algo.column(e.reward),
                    e.seed,
                    e.env,
                    e.tier,
                    run.label
                )))
            }
            None => {
                by_key.insert(e.key(), (e, &run.label));
            }
        }
    }
    let file = File {
        format: FORMAT.into(),
        version: VERSION,
        runs: by_key.into_values().map(|(e, _)| e).collect(),
    };
    let n = file.runs.len();
    let json = serde_json::to_vec(&file).expect("a record serialises");
    let mut gz = GzEncoder::new(Vec::new(), flate2::Compression::best());
    let internal = |e: std::io::Error| ReportError::Internal(format!("gzip: {e}"));
    gz.write_all(&json).map_err(internal)?;
    let bytes = gz.finish().map_err(internal)?;
    macca_data::write_atomic(path, &bytes)?;
    Ok(n)
}

/// The most a record may decompress to: a small file must not make the
/// reader allocate gigabytes (deflate expands up to about 1,000 times).
pub const MAX_RECORD_BYTES: u64 = 256 << 20;

/// The runs of record `path`.
pub fn read(path: &Path) -> Result<Vec<Run>, ReportError> {
    let shown = path.display();
    let bytes = std::fs::read(path).map_err(|e| ReportError::BadInput(format!("{shown}: {e}")))?;
    let mut text = Vec::new();
    GzDecoder::new(&bytes[..])
        .take(MAX_RECORD_BYTES + 1)
        .read_to_end(&mut text)
        .map_err(|e| ReportError::BadInput(format!("{shown}: not a gzip'd curve record: {e}")))?;
    if text.len() as u64 > MAX_RECORD_BYTES {
        return Err(ReportError::BadInput(format!(
            "{shown}: decompresses past {} MB, expected a curve record (the largest committed is 3.7 MB)",
            MAX_RECORD_BYTES >> 20
        )));
    }
    let file: File = serde_json::from_slice(&text)
        .map_err(|e| ReportError::BadInput(format!("{shown}: not a curve record: {e}")))?;
    if file.format != FORMAT || file.version != VERSION {
        return Err(ReportError::BadInput(format!(
            "{shown}: field format: expected \"{FORMAT}\" version {VERSION}, got \"{}\" version {}",
            file.format, file.version
        )));
    }
    file.runs
        .into_iter()
        .enumerate()
        .map(|(k, e)| {
            let field = |f: &str| format!("{shown}: runs[{k}].{f}");
            let n = e.round.len();
            if e.ret.len() != n || e.score.len() != n {
                return Err(ReportError::BadInput(format!(
                    "{}: expected {n} values (as many as round), got {} returns and {} scores",
                    field("return"),
                    e.ret.len(),
                    e.score.len()
                )));
            }
            for (f, len) in [
                ("win_rate", e.win_rate.as_ref().map(Vec::len)),
                ("transitions", e.transitions.as_ref().map(Vec::len)),
            ] {
                if len.is_some_and(|l| l != n) {
                    return Err(ReportError::BadInput(format!(
                        "{}: expected {n} values (as many as round), got {}",
                        field(f),
                        len.unwrap_or(0)
                    )));
                }
            }
            if e.schedule != "tcpa" && e.schedule != "tcb" {
                return Err(ReportError::BadInput(format!(
                    "{}: expected \"tcpa\" or \"tcb\", got \"{}\"",
                    field("schedule"),
                    e.schedule
                )));
            }
            let curve: Vec<EvalRow> = (0..n)
                .map(|i| {
                    let mut row = EvalRow::point(e.round[i], e.ret[i], e.score[i]);
                    row.win_rate = e.win_rate.as_ref().and_then(|w| w[i]);
                    row.transitions = e.transitions.as_ref().and_then(|t| t[i]);
                    row
                })
                .collect();
            let schedule: &'static str = if e.schedule == "tcb" { "tcb" } else { "tcpa" };
            let mut summary = summary_of_curve(
                &curve,
                (e.algo, e.reward, schedule),
                (&e.env, e.tier),
                e.seed,
                &shown.to_string(),
            )
            .ok_or_else(|| ReportError::BadInput(format!("{}: expected at least one evaluation", field("round"))))?;
            if e.win_rate.is_some() {
                summary.final_win_rate = curve.last().and_then(|r| r.win_rate);
                summary.best_win_rate = curve.iter().filter_map(|r| r.win_rate).max_by(f64::total_cmp);
                summary.final_test = e.final_test;
            }
            Ok(Run {
                label: format!("{shown}: {} {} {} seed {}", e.env, e.tier, summary.column, e.seed),
                summary,
                curve,
                config: None,
            })
        })
        .collect()
}
