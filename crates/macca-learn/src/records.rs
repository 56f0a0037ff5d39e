//! What a learner run leaves in its directory and the reports read back: the
//! resolved configuration (`config.json`), the evaluation curve
//! (`metrics.jsonl`) and the summary of a finished run (`summary.json`).

use std::path::Path;

use macca_data::{RunLayout, Tier};
use serde::{Deserialize, Serialize};

use crate::config::TrainConfig;
use crate::plumbing::Terms;
use crate::LearnError;

pub const CONFIG_FILE: &str = "config.json";
pub const METRICS_FILE: &str = "metrics.jsonl";
pub const CHECKPOINT_FILE: &str = "checkpoint.safetensors";
pub const CHECKPOINT_META: &str = "checkpoint.json";
pub const SUMMARY_FILE: &str = "summary.json";
pub const ACTORS_FILE: &str = "actors.safetensors";
/// The learning-curve figure the CLI draws beside a finished run.
pub const CURVE_FILE: &str = "curve.png";
/// Reward mode `macca`: the causal model's directory inside the run.
pub(crate) const CAUSAL_DIR: &str = "causal";

/// A learner run's directory: finished once `summary.json` is there; a checkpoint
/// is the learner's, or (a TCB run stopped in its causal fit) the fit's.
pub const RUN_LAYOUT: RunLayout<'static> = RunLayout {
    finished: SUMMARY_FILE,
    checkpoints: &[
        CHECKPOINT_FILE,
        CHECKPOINT_META,
        "causal/fit-checkpoint.safetensors",
        "causal/masks.json",
    ],
    files: &[
        CONFIG_FILE,
        METRICS_FILE,
        CHECKPOINT_FILE,
        CHECKPOINT_META,
        SUMMARY_FILE,
        ACTORS_FILE,
        CURVE_FILE,
    ],
    dirs: &[(CAUSAL_DIR, &macca_causal::fit_run::RUN_FILES)],
};

/// One evaluation.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct EvalRow {
    /// Update rounds done before this evaluation.
    pub round: usize,
    /// Mean evaluation-metric return over the evaluation episodes.
    #[serde(rename = "return")]
    pub ret: f64,
    /// Normalised score, when the dataset card has reference scores.
    pub score: Option<f64>,
    /// Loss terms of the last round before the evaluation.
    pub terms: Option<Terms>,
    /// Mean causal-model reward loss over the rounds since the previous evaluation (TCPA).
    pub causal_mse: Option<f64>,
    /// Reward mode `macca`: the density rates ρ_sr and ρ_ar of the causal model's
    /// mean soft masks (entries `>= h`) over a fixed sample of dataset rows.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rho_sr: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rho_ar: Option<f64>,
    /// The fraction of evaluation battles won (the SMAC maps).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub win_rate: Option<f64>,
    /// Transitions consumed before this evaluation (the SMAC maps' budget).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub transitions: Option<usize>,
    pub seconds: f64,
}

impl EvalRow {
    /// A row of a curve read back from a report (no loss terms or timing).
    pub fn point(round: usize, ret: f64, score: Option<f64>) -> EvalRow {
        EvalRow {
            round,
            ret,
            score,
            terms: None,
            causal_mse: None,
            rho_sr: None,
            rho_ar: None,
            win_rate: None,
            transitions: None,
            seconds: 0.0,
        }
    }
}

/// The fitted causal model a run started from (`macca train --causal RUN`).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct CausalInit {
    /// The fit's run directory, as given.
    pub run: String,
    /// The digest of its `model.safetensors` (length and FNV-1a-64).
    pub digest: String,
    /// The training steps the model had done.
    pub steps: usize,
}

/// The version of `config.json` this build writes. Version 2 (2026-12-24):
/// each algorithm's options in its section (`cql.alpha`, `omar.coe`,
/// `icq.beta`; version 1 had them flat, `cql_alpha`, and reads as the
/// sections), and `config.causal.seed` the seed the causal model used (version
/// 1 wrote 0 or the value set, while the model used the run's seed).
pub const CONFIG_VERSION: u32 = 2;

/// What `config.json` holds: the run's identity.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct RunConfig {
    /// [`CONFIG_VERSION`] (absent, read as 1, in runs written before it).
    #[serde(default = "version_1")]
    pub version: u32,
    pub dataset: String,
    pub env: String,
    pub tier: Tier,
    pub transitions: usize,
    /// libtorch's thread count (the numbers are reproducible for a fixed count, so a
    /// resume must use the same; absent in runs written before it was kept).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub threads: Option<usize>,
    /// Reward mode `macca` started from a fitted causal model.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub causal_init: Option<CausalInit>,
    pub config: TrainConfig,
}

fn version_1() -> u32 {
    1
}

impl RunConfig {
    /// Whether `self` (the run on disk) is the run `want` asks for: the same
    /// configuration where it is used ([`TrainConfig::identity`]: a team run's
    /// causal settings, say, do not count), dataset and causal model (the
    /// dataset's path may differ).
    pub(crate) fn same_run_as(&self, want: &RunConfig) -> bool {
        let init = self.causal_init.is_some();
        self.config.identity(init) == want.config.identity(want.causal_init.is_some())
            && self.env == want.env
            && self.tier == want.tier
            && self.transitions == want.transitions
            && self.causal_init == want.causal_init
    }
}

/// Reads a run's `config.json`.
pub fn read_config(dir: &Path) -> Result<RunConfig, LearnError> {
    let p = dir.join(CONFIG_FILE);
    let text = std::fs::read_to_string(&p).map_err(|e| LearnError::BadInput(format!("{}: {e}", p.display())))?;
    let bad =
        |e: serde_json::Error| LearnError::Mismatch(format!("{}: not a macca run configuration: {e}", p.display()));
    let mut v: serde_json::Value = serde_json::from_str(&text).map_err(bad)?;
    if let Some(cfg) = v.get_mut("config") {
        crate::config::migrate_flat_keys(cfg);
    }
    let mut c: RunConfig = serde_json::from_value(v).map_err(bad)?;
    if c.version < 2 && c.causal_init.is_none() {
        // What version 1 recorded as causal.seed was not used: the run's seed was.
        c.config.causal.seed = c.config.seed;
        c.version = CONFIG_VERSION;
    }
    Ok(c)
}

/// What a finished run reports (`summary.json`).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct RunSummary {
    pub algo: String,
    pub reward: String,
    /// The paper's column name (`OMAR`, `MACCA-OMAR`, ...).
    pub column: String,
    pub schedule: String,
    pub env: String,
    pub tier: Tier,
    pub dataset: String,
    pub seed: u64,
    pub rounds: usize,
    pub final_return: f64,
    pub best_return: f64,
    pub final_score: Option<f64>,
    pub best_score: Option<f64>,
    /// The SMAC maps: the last evaluation's win rate and the best one's.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub final_win_rate: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub best_win_rate: Option<f64>,
    /// The SMAC maps: the greedy battles after the last round, on battles no
    /// evaluation saw (the paper's code: 640).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub final_test: Option<FinalTest>,
    pub seconds: f64,
    /// Reward mode `macca`: team-reward MSE of the causal model over the dataset,
    /// its density rates, and per-agent MSE against the true individual rewards.
    pub causal: Option<CausalSummary>,
}

/// A run's final test in greedy battles.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct FinalTest {
    pub battles: usize,
    pub win_rate: f64,
    pub mean_return: f64,
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct CausalSummary {
    pub team_mse: f64,
    pub rho_sr: f64,
    pub rho_ar: f64,
    pub individual_mse: Option<Vec<f64>>,
}

/// Reads a finished run's `summary.json`.
pub fn read_summary(dir: &Path) -> Result<RunSummary, LearnError> {
    let p = dir.join(SUMMARY_FILE);
    let text = std::fs::read_to_string(&p).map_err(|e| LearnError::io(&p, e))?;
    serde_json::from_str(&text).map_err(|e| LearnError::BadInput(format!("{}: not a run summary: {e}", p.display())))
}

/// A curve's final evaluation (the last) and its best (the highest return), as
/// a run's summary reports them.
pub fn final_and_best(curve: &[EvalRow]) -> Option<(&EvalRow, &EvalRow)> {
    Some((curve.last()?, curve.iter().max_by(|a, b| a.ret.total_cmp(&b.ret))?))
}

/// Reads a run's evaluation curve from `metrics.jsonl`.
pub fn read_curve(dir: &Path) -> Result<Vec<EvalRow>, LearnError> {
    let p = dir.join(METRICS_FILE);
    let text = std::fs::read_to_string(&p).map_err(|e| LearnError::io(&p, e))?;
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(k, l)| {
            serde_json::from_str(l).map_err(|e| LearnError::BadInput(format!("{}: line {}: {e}", p.display(), k + 1)))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Algo, RewardMode, TrainConfig};

    /// A `config.json` of version 1 (flat options, no version, and the
    /// causal seed as it was written then: 0 while the model used the run's)
    /// reads as the run that ran, so its run directory still resumes.
    #[test]
    fn a_version_1_config_reads_as_the_run_that_ran() {
        let dir = std::env::temp_dir().join(format!("macca-records-v1-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        for (algo, reward) in [(Algo::Omar, RewardMode::Macca), (Algo::Maicq, RewardMode::Team)] {
            let mut cfg = TrainConfig::for_task(algo, reward, Some(macca_data::EnvId::Cn), Tier::Expert);
            (cfg.seed, cfg.causal.seed) = (3, 3);
            let now = RunConfig {
                version: CONFIG_VERSION,
                dataset: "d".into(),
                env: "cn".into(),
                tier: Tier::Expert,
                transitions: 10,
                threads: Some(1),
                causal_init: None,
                config: cfg.clone(),
            };
            let mut v = serde_json::to_value(&now).unwrap();
            let m = v.as_object_mut().unwrap();
            m.remove("version");
            let c = m.get_mut("config").unwrap().as_object_mut().unwrap();
            for (section, keys) in [
                ("cql", &["alpha", "samples"][..]),
                ("omar", &["coe", "iters", "samples", "mu", "sigma"][..]),
                ("icq", &["expectile", "beta", "max_weight"][..]),
            ] {
                let s = c.remove(section).unwrap();
                for k in keys {
                    c.insert(format!("{section}_{k}"), s[k].clone());
                }
            }
            c.get_mut("causal").unwrap()["seed"] = 0.into();
            std::fs::write(dir.join(CONFIG_FILE), serde_json::to_string(&v).unwrap()).unwrap();
            let old = read_config(&dir).unwrap();
            assert_eq!(old.config, cfg, "{algo:?} {reward:?}");
            assert!(old.same_run_as(&now));
            // A version-2 file is read as it is (its causal seed is the one used).
            std::fs::write(dir.join(CONFIG_FILE), serde_json::to_string(&now).unwrap()).unwrap();
            assert_eq!(read_config(&dir).unwrap(), now);
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
