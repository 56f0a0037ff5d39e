//! A grid file and the runs it expands to: every algorithm × reward mode ×
//! dataset × seed (× ablation variant), each with its run directory
//! `OUT/ENV-TIER/ALGO-REWARD[-TAG]/seedS` and the `macca train` arguments that
//! run it.

use std::path::{Path, PathBuf};

use macca_data::{Card, Dataset};
use macca_learn::records::{RunConfig, RUN_LAYOUT};
use macca_learn::run::{run_status, RunStatus};
use macca_learn::{Algo, RewardMode, TrainConfig};
use serde::Deserialize;

use crate::SweepError;

/// A grid file (TOML).
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Grid {
    pub algos: Vec<String>,
    #[serde(default = "default_rewards")]
    pub rewards: Vec<String>,
    pub datasets: Vec<PathBuf>,
    pub seeds: Vec<u64>,
    pub out: PathBuf,
    /// libtorch threads per run (default 1).
    #[serde(default)]
    pub threads: Option<usize>,
    /// Extra `--set` overrides for every run, as key = value.
    #[serde(default)]
    pub set: toml::Table,
    /// Run-name suffix (e.g. to keep a TCB grid beside TCPA runs).
    #[serde(default)]
    pub tag: Option<String>,
    /// Ablation variants: each is run for every algorithm, reward, dataset and
    /// seed, with its own tag (run-name suffix) and overrides on top of `set`.
    #[serde(default)]
    pub variants: Vec<Variant>,
}

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Variant {
    pub tag: String,
    #[serde(default)]
    pub set: toml::Table,
}

fn default_rewards() -> Vec<String> {
    vec!["team".into(), "macca".into()]
}

/// One run of a grid.
#[derive(Clone, Debug)]
pub struct Job {
    pub algo: Algo,
    pub reward: RewardMode,
    pub dataset: PathBuf,
    pub card: Card,
    pub seed: u64,
    pub threads: usize,
    /// `--set` overrides, in order.
    pub sets: Vec<String>,
    /// The run directory.
    pub out: PathBuf,
}

impl Job {
    /// The arguments of `macca train` that run this job.
    pub(crate) fn argv(&self) -> Vec<String> {
        let mut argv = vec![
            "train".to_string(),
            "--algo".into(),
            self.algo.name().into(),
            "--reward".into(),
            self.reward.name().into(),
            "--dataset".into(),
            self.dataset.display().to_string(),
            "--seed".into(),
            self.seed.to_string(),
            "--out".into(),
            self.out.display().to_string(),
            "--threads".into(),
            self.threads.to_string(),
            "--quiet".into(),
        ];
        for kv in &self.sets {
            argv.push("--set".into());
            argv.push(kv.clone());
        }
        argv
    }

    /// The run's resolved configuration.
    pub(crate) fn config(&self) -> Result<TrainConfig, SweepError> {
        Ok(TrainConfig::resolve(
            macca_learn::Flags::all(self.algo, self.reward, self.seed),
            &self.card,
            None,
            &self.sets,
        )?)
    }

    /// Checks the run before anything starts: its dataset is one the learners
    /// take, and its settings resolve.
    pub fn check(&self) -> Result<(), SweepError> {
        macca_learn::run::trainable(&self.card, &self.dataset)?;
        self.config()?;
        Ok(())
    }

    /// The identity the run records in its `config.json`.
    pub(crate) fn run_config(&self) -> Result<RunConfig, SweepError> {
        Ok(RunConfig {
            version: macca_learn::records::CONFIG_VERSION,
            dataset: self.dataset.display().to_string(),
            env: self.card.env.clone(),
            tier: self.card.tier,
            transitions: self.card.transitions,
            threads: Some(self.threads),
            causal_init: None,
            config: self.config()?,
        })
    }

    /// Where the run stands: finished (as configured: one finished with another
    /// configuration is an error), at a checkpoint, or not started.
    pub fn status(&self) -> Result<RunStatus, SweepError> {
        if !RUN_LAYOUT.is_finished(&self.out) && !self.out.exists() {
            return Ok(RunStatus::NotStarted);
        }
        Ok(run_status(&self.out, &self.run_config()?)?)
    }
}

/// The options of `sets` that a run of `algo` with `reward` on the dataset of
/// `card` uses; `used` records, per key, `None` once some run used it, else why
/// none did.
fn used_sets(
    algo: Algo,
    reward: RewardMode,
    card: &Card,
    sets: &[String],
    used: &mut std::collections::BTreeMap<String, Option<String>>,
) -> Vec<String> {
    // The run's own options decide what it uses (its schedule, mask training,
    // graph); where they do not resolve, all are kept for the check to name.
    let Ok((probe, _)) = TrainConfig::resolve_all(macca_learn::Flags::all(algo, reward, 0), card, None, sets) else {
        return sets.to_vec();
    };
    let mut kept = Vec::new();
    for kv in sets {
        let key = kv.split_once('=').map_or(kv.as_str(), |(k, _)| k).trim().to_string();
        match probe.unused(&key, false) {
            None => {
                used.insert(key, None);
                kept.push(kv.clone());
            }
            Some(why) => {
                used.entry(key).or_insert(Some(why));
            }
        }
    }
    kept
}

impl Grid {
    /// Reads grid file `path`; errors name the file and the field.
    pub fn load(path: &Path) -> Result<Grid, SweepError> {
        let text =
            std::fs::read_to_string(path).map_err(|e| SweepError::BadInput(format!("{}: {e}", path.display())))?;
        let grid: Grid = toml::from_str(&text)
            .map_err(|e| SweepError::BadInput(format!("{}: {}", path.display(), e.to_string().replace('\n', " "))))?;
        for a in &grid.algos {
            Algo::parse(a).map_err(|e| SweepError::BadInput(format!("{}: algos: {e}", path.display())))?;
        }
        for r in &grid.rewards {
            RewardMode::parse(r).map_err(|e| SweepError::BadInput(format!("{}: rewards: {e}", path.display())))?;
        }
        if let Some(t) = grid.threads {
            macca_envs::limits::check_threads("threads", t)
                .map_err(|e| SweepError::BadInput(format!("{}: {e}", path.display())))?;
        }
        Ok(grid)
    }

    /// (tag, overrides) per variant; without variants, the grid's own tag.
    pub(crate) fn variants(&self) -> Vec<(Option<String>, Vec<String>)> {
        let mut base = Vec::new();
        macca_data::settings::flatten(&self.set, "", &mut base);
        if self.variants.is_empty() {
            return vec![(self.tag.clone(), base)];
        }
        self.variants
            .iter()
            .map(|v| {
                let mut sets = base.clone();
                macca_data::settings::flatten(&v.set, "", &mut sets);
                let tag = match &self.tag {
                    Some(t) => format!("{t}-{}", v.tag),
                    None => v.tag.clone(),
                };
                (Some(tag), sets)
            })
            .collect()
    }

    /// Every run of the grid (`origin` names the grid file in errors): each
    /// dataset's card is read, and two runs that would share a folder are refused.
    ///
    /// The `set` options go to the runs they apply to (a grid of team and
    /// macca runs may set `causal.*` for the macca ones); one that applies to
    /// none of the runs is refused.
    pub fn jobs(&self, origin: &Path) -> Result<Vec<Job>, SweepError> {
        let mut jobs = Vec::new();
        let mut used: std::collections::BTreeMap<String, Option<String>> = std::collections::BTreeMap::new();
        for (_, sets) in self.variants() {
            for kv in &sets {
                let key = kv.split_once('=').map_or(kv.as_str(), |(k, _)| k).trim();
                if let Some(list) = [("algo", "algos"), ("reward", "rewards"), ("seed", "seeds")]
                    .iter()
                    .find_map(|(k, l)| (*k == key).then_some(l))
                {
                    return Err(SweepError::BadInput(format!(
                        "{}: set {key}: the grid's {list} give every run its {key}",
                        origin.display()
                    )));
                }
            }
        }
        for d in &self.datasets {
            let card = Dataset::load_card(d)?;
            let task = format!("{}-{}", card.env, card.tier);
            for (tag, sets) in self.variants() {
                for a in &self.algos {
                    for r in &self.rewards {
                        for &seed in &self.seeds {
                            let suffix = tag.as_ref().map(|t| format!("-{t}")).unwrap_or_default();
                            let algo = Algo::parse(a)?;
                            let reward = RewardMode::parse(r)?;
                            let sets = used_sets(algo, reward, &card, &sets, &mut used);
                            jobs.push(Job {
                                algo,
                                reward,
                                dataset: d.clone(),
                                card: card.clone(),
                                seed,
                                threads: self.threads.unwrap_or(1),
                                sets,
                                out: self
                                    .out
                                    .join(&task)
                                    .join(format!("{}-{}{suffix}", algo.name(), reward.name()))
                                    .join(format!("seed{seed}")),
                            });
                        }
                    }
                }
            }
        }
        if let Some((key, why)) = used.iter().find_map(|(k, w)| w.as_ref().map(|w| (k, w))) {
            return Err(SweepError::BadInput(format!(
                "{}: set {key}: applies to none of the grid's runs ({why})",
                origin.display()
            )));
        }
        let mut seen: std::collections::HashMap<&PathBuf, &Job> = std::collections::HashMap::new();
        for j in &jobs {
            if let Some(first) = seen.insert(&j.out, j) {
                return Err(SweepError::BadInput(format!(
                    "{}: two runs would share the folder {} (datasets {} and {} have the same env and tier, or a \
                     seed or variant is listed twice)",
                    origin.display(),
                    j.out.display(),
                    first.dataset.display(),
                    j.dataset.display()
                )));
            }
        }
        Ok(jobs)
    }
}
