//! Run configuration: the algorithm, the reward mode, and every hyper-parameter,
//! with OMAR's defaults and its per-task table.

use std::path::Path;

use macca_causal::{CausalConfig, Preset};
use macca_data::{Card, EnvId, Tier};
use serde::{Deserialize, Serialize};

use crate::LearnError;

/// The offline learner.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Algo {
    Icql,
    Omar,
    Maicq,
}

impl Algo {
    pub fn parse(s: &str) -> Result<Algo, LearnError> {
        match s {
            "icql" | "i-cql" | "cql" => Ok(Algo::Icql),
            "omar" => Ok(Algo::Omar),
            "maicq" | "ma-icq" | "icq" => Ok(Algo::Maicq),
            _ => Err(LearnError::BadInput(format!(
                "unknown algorithm '{s}' (expected icql, omar or maicq)"
            ))),
        }
    }
    pub const ALL: [Algo; 3] = [Algo::Icql, Algo::Omar, Algo::Maicq];

    pub fn name(self) -> &'static str {
        match self {
            Algo::Icql => "icql",
            Algo::Omar => "omar",
            Algo::Maicq => "maicq",
        }
    }
    /// The paper's column name with team rewards (`I-CQL`) and with MACCA (`MACCA-CQL`).
    pub fn column(self, reward: RewardMode) -> String {
        let base = match self {
            Algo::Icql => "CQL",
            Algo::Omar => "OMAR",
            Algo::Maicq => "ICQ",
        };
        match (reward, self) {
            (RewardMode::Macca, _) => format!("MACCA-{base}"),
            (RewardMode::Individual, _) => format!("GT-{base}"),
            (RewardMode::Team, Algo::Icql) => "I-CQL".into(),
            (RewardMode::Team, Algo::Omar) => "OMAR".into(),
            (RewardMode::Team, Algo::Maicq) => "MA-ICQ".into(),
        }
    }
}

/// Which reward each agent learns from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RewardMode {
    /// Every agent receives the team reward `R_t` (the baseline).
    Team,
    /// The dataset's true individual rewards (oracle).
    Individual,
    /// `r_hat^i_t` from the MACCA causal model.
    Macca,
}

impl RewardMode {
    pub fn parse(s: &str) -> Result<RewardMode, LearnError> {
        match s {
            "team" => Ok(RewardMode::Team),
            "individual" | "oracle" | "gt" => Ok(RewardMode::Individual),
            "macca" => Ok(RewardMode::Macca),
            _ => Err(LearnError::BadInput(format!(
                "unknown reward mode '{s}' (expected team, individual or macca)"
            ))),
        }
    }
    pub const ALL: [RewardMode; 3] = [RewardMode::Team, RewardMode::Individual, RewardMode::Macca];

    pub fn name(self) -> &'static str {
        match self {
            RewardMode::Team => "team",
            RewardMode::Individual => "individual",
            RewardMode::Macca => "macca",
        }
    }
}

/// How the causal model and the policy train (reward mode `macca`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Schedule {
    /// Alternately: one causal-model step on each sampled batch, then the policy
    /// update on the rewards it assigns (the paper's algorithm box).
    Tcpa,
    /// The causal model trained first (`causal.steps` steps), then frozen.
    Tcb,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    pub algo: Algo,
    pub reward: RewardMode,
    pub seed: u64,
    /// Update rounds (every agent once per round); OMAR: 2,001, 6,001 for CN-Random.
    pub rounds: usize,
    pub batch: usize,
    pub hidden: usize,
    pub lr: f64,
    pub gamma: f64,
    /// Soft target-update rate.
    pub target_tau: f64,
    pub grad_clip: f64,
    /// Input BatchNorm on actors and critics, train-mode statistics in updates.
    pub input_norm: bool,
    /// CQL weight (I-CQL, OMAR).
    pub cql_alpha: f64,
    pub cql_samples: usize,
    /// OMAR's tau: weight of the imitation of the zeroth-order action.
    pub omar_coe: f64,
    pub omar_iters: usize,
    pub omar_samples: usize,
    pub omar_mu: f64,
    pub omar_sigma: f64,
    /// MA-ICQ: the expectile of the in-sample TD regression.
    pub icq_expectile: f64,
    /// MA-ICQ: temperature of the advantage weights of policy extraction.
    pub icq_beta: f64,
    /// MA-ICQ: cap on one sample's advantage weight.
    pub icq_max_weight: f64,
    /// Evaluate every this many rounds (and at the end).
    pub eval_every: usize,
    pub eval_episodes: usize,
    /// Write a resumable checkpoint every this many rounds.
    pub checkpoint_every: usize,
    pub schedule: Schedule,
    /// The causal model (reward mode `macca`); `causal.steps` is used by `tcb` only.
    pub causal: CausalConfig,
}

/// OMAR's per-task table (`main.py`, `env_config_map`): (OMAR coefficient, CQL
/// alpha), for a built-in environment (`None`: foreign data) and a tier.
pub fn omar_table(env: Option<EnvId>, tier: Tier) -> (f64, f64) {
    use EnvId::*;
    use Tier::*;
    match (env.map(EnvId::base), tier) {
        (Some(Cn), Random) => (1.0, 0.5),
        (Some(Cn), MediumReplay) => (1.0, 1.0),
        (Some(Cn), Medium | Expert) => (1.0, 5.0),
        (Some(Pp), Random | MediumReplay) => (0.9, 0.5),
        (Some(Pp), Medium) => (0.7, 5.0),
        (Some(Pp), Expert) => (0.9, 5.0),
        (Some(World), Random) => (1.0, 0.5),
        (Some(World), MediumReplay) => (0.7, 1.0),
        (Some(World), Medium) => (0.1, 0.5),
        (Some(World), Expert) => (0.9, 5.0),
        // The paper's table for anything else (expert 0.9 / 5, medium 0.7 / 0.5, ...).
        (_, Expert) => (0.9, 5.0),
        (_, Medium) => (0.7, 0.5),
        (_, MediumReplay) => (0.7, 1.0),
        (_, Random) => (0.99, 1.0),
        _ => (0.9, 1.0),
    }
}

impl TrainConfig {
    /// Defaults for `algo` with `reward` on a dataset of environment `env` and tier `tier`.
    pub fn for_task(algo: Algo, reward: RewardMode, env: Option<EnvId>, tier: Tier) -> TrainConfig {
        TrainConfig::for_task_preset(algo, reward, env, tier, Preset::Robust)
    }

    /// [`TrainConfig::for_task`] with the causal model's defaults of `preset`.
    /// Robust: the causal model takes as many steps as the run has rounds (one
    /// per round under TCPA, all before the first under TCB), on batches of the
    /// learner's size, with the warm-up and ramp at the standalone fit's
    /// fractions of them. Paper: the paper's tier settings, 2,000 steps for TCB.
    pub fn for_task_preset(
        algo: Algo,
        reward: RewardMode,
        env: Option<EnvId>,
        tier: Tier,
        preset: Preset,
    ) -> TrainConfig {
        let (omar_coe, cql_alpha) = omar_table(env, tier);
        let rounds = if env.map(EnvId::base) == Some(EnvId::Cn) && tier == Tier::Random {
            6_001
        } else {
            2_001
        };
        let batch = 1024;
        let causal = match preset {
            Preset::Robust => CausalConfig {
                batch_size: batch,
                ..CausalConfig::for_tier(tier).with_steps(rounds)
            },
            Preset::Paper => CausalConfig {
                steps: 2_000,
                ..CausalConfig::paper(tier)
            },
        };
        TrainConfig {
            algo,
            reward,
            seed: 0,
            rounds,
            batch,
            hidden: 64,
            lr: 0.01,
            gamma: 0.95,
            target_tau: 0.01,
            grad_clip: 0.5,
            input_norm: true,
            cql_alpha,
            cql_samples: 10,
            omar_coe,
            omar_iters: 3,
            omar_samples: 10,
            omar_mu: 0.0,
            omar_sigma: 2.0,
            icq_expectile: 0.7,
            icq_beta: 0.1,
            icq_max_weight: 20.0,
            eval_every: 10,
            eval_episodes: 10,
            checkpoint_every: 200,
            schedule: Schedule::Tcpa,
            causal,
        }
    }

    /// The configuration of a run of `algo` with `reward` and `seed` on a dataset
    /// with `card`: the task's defaults, then the TOML `file`, then the `sets`
    /// (`key=value`), checked.
    pub fn resolve(
        algo: Algo,
        reward: RewardMode,
        seed: u64,
        card: &Card,
        file: Option<&Path>,
        sets: &[String],
    ) -> Result<TrainConfig, LearnError> {
        // A file or `--set` naming `causal.preset = "paper"` gets the paper's
        // causal defaults under the same overrides.
        let mut cfg: TrainConfig = Preset::resolve(
            |preset| {
                let defaults = TrainConfig::for_task_preset(algo, reward, card.env_id(), card.tier, preset);
                macca_data::settings::resolve(defaults, file, sets)
            },
            |c: &TrainConfig| c.causal.preset,
        )?;
        cfg.algo = algo;
        cfg.reward = reward;
        cfg.seed = seed;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Checks every option; the error names it and the expected value.
    pub fn validate(&self) -> Result<(), LearnError> {
        let bad = |k: &str, want: &str, got: String| {
            Err(LearnError::BadInput(format!("config: {k} must be {want}, got {got}")))
        };
        if self.rounds == 0 {
            return bad("rounds", ">= 1", self.rounds.to_string());
        }
        if self.batch < 2 {
            return bad("batch", ">= 2 (BatchNorm needs two rows)", self.batch.to_string());
        }
        if self.hidden == 0 {
            return bad("hidden", ">= 1", "0".into());
        }
        for (k, v) in [
            ("lr", self.lr),
            ("grad_clip", self.grad_clip),
            ("omar_sigma", self.omar_sigma),
            ("icq_beta", self.icq_beta),
            ("icq_max_weight", self.icq_max_weight),
        ] {
            if !(v > 0.0 && v.is_finite()) {
                return bad(k, "a positive number", v.to_string());
            }
        }
        for (k, v) in [
            ("gamma", self.gamma),
            ("target_tau", self.target_tau),
            ("omar_coe", self.omar_coe),
        ] {
            if !(0.0..=1.0).contains(&v) {
                return bad(k, "in [0, 1]", v.to_string());
            }
        }
        if !(self.icq_expectile > 0.0 && self.icq_expectile < 1.0) {
            return bad("icq_expectile", "in (0, 1)", self.icq_expectile.to_string());
        }
        if !(self.cql_alpha >= 0.0 && self.cql_alpha.is_finite()) {
            return bad("cql_alpha", ">= 0", self.cql_alpha.to_string());
        }
        for (k, v) in [
            ("cql_samples", self.cql_samples),
            ("omar_iters", self.omar_iters),
            ("omar_samples", self.omar_samples),
            ("eval_every", self.eval_every),
            ("eval_episodes", self.eval_episodes),
            ("checkpoint_every", self.checkpoint_every),
        ] {
            if v == 0 {
                return bad(k, ">= 1", "0".into());
            }
        }
        if self.reward == RewardMode::Macca {
            self.causal
                .validate()
                .map_err(|e| LearnError::BadInput(format!("config: causal: {e}")))?;
        }
        Ok(())
    }
}
