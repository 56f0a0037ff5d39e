//! Run configuration: the algorithm, the reward mode, and every hyper-parameter,
//! with OMAR's defaults and its per-task table.

use std::path::Path;

use macca_causal::{CausalConfig, Preset};
use macca_data::{Card, EnvId, Tier};
use serde::{Deserialize, Serialize};

use crate::LearnError;

/// The offline learner: the paper's three (continuous and discrete), and the
/// credit-assignment baselines of its Table 3 (discrete only, team reward).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Algo {
    #[serde(alias = "i-cql", alias = "cql")]
    Icql,
    Omar,
    #[serde(alias = "ma-icq", alias = "icq")]
    Maicq,
    #[serde(rename = "qmix-cql", alias = "qmix_cql")]
    QmixCql,
    Shaq,
    #[serde(rename = "shaq-cql", alias = "shaq_cql")]
    ShaqCql,
    Sqddpg,
}

impl Algo {
    pub fn parse(s: &str) -> Result<Algo, LearnError> {
        match s {
            "icql" | "i-cql" | "cql" => Ok(Algo::Icql),
            "omar" => Ok(Algo::Omar),
            "maicq" | "ma-icq" | "icq" => Ok(Algo::Maicq),
            "qmix-cql" | "qmix_cql" => Ok(Algo::QmixCql),
            "shaq" => Ok(Algo::Shaq),
            "shaq-cql" | "shaq_cql" => Ok(Algo::ShaqCql),
            "sqddpg" => Ok(Algo::Sqddpg),
            _ => Err(LearnError::BadInput(format!(
                "unknown algorithm '{s}' (expected icql, omar, maicq, qmix-cql, shaq, shaq-cql or sqddpg)"
            ))),
        }
    }
    /// The paper's three learners (Table 1 and Table 2).
    pub const ALL: [Algo; 3] = [Algo::Icql, Algo::Omar, Algo::Maicq];
    /// The credit-assignment baselines (Table 3): discrete datasets, team reward.
    pub const CREDIT: [Algo; 4] = [Algo::QmixCql, Algo::Shaq, Algo::ShaqCql, Algo::Sqddpg];

    /// Whether it is one of the credit-assignment baselines ([`Algo::CREDIT`]).
    pub fn is_credit(self) -> bool {
        Algo::CREDIT.contains(&self)
    }

    pub fn name(self) -> &'static str {
        match self {
            Algo::Icql => "icql",
            Algo::Omar => "omar",
            Algo::Maicq => "maicq",
            Algo::QmixCql => "qmix-cql",
            Algo::Shaq => "shaq",
            Algo::ShaqCql => "shaq-cql",
            Algo::Sqddpg => "sqddpg",
        }
    }
    /// The paper's column name with team rewards (`I-CQL`) and with MACCA
    /// (`MACCA-CQL`); a credit baseline's is its own (`SHAQ`).
    pub fn column(self, reward: RewardMode) -> String {
        let base = match self {
            Algo::Icql => "CQL",
            Algo::Omar => "OMAR",
            Algo::Maicq => "ICQ",
            Algo::QmixCql => return "QMIX-CQL".into(),
            Algo::Shaq => return "SHAQ".into(),
            Algo::ShaqCql => return "SHAQ-CQL".into(),
            Algo::Sqddpg => return "SQDDPG".into(),
        };
        match (reward, self) {
            (RewardMode::Macca, _) => format!("MACCA-{base}"),
            (RewardMode::Individual, _) => format!("GT-{base}"),
            (RewardMode::Team, Algo::Icql) => "I-CQL".into(),
            (RewardMode::Team, Algo::Omar) => "OMAR".into(),
            _ => "MA-ICQ".into(),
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
    #[serde(alias = "oracle", alias = "gt")]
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
    /// Evaluate every this many rounds (and at the end).
    pub eval_every: usize,
    pub eval_episodes: usize,
    /// Write a resumable checkpoint every this many rounds.
    pub checkpoint_every: usize,
    pub schedule: Schedule,
    /// The conservative critic of I-CQL and OMAR.
    pub cql: CqlConfig,
    /// OMAR's actor: the zeroth-order search it imitates.
    pub omar: OmarConfig,
    /// MA-ICQ's in-sample learning.
    pub icq: IcqConfig,
    /// The causal model (reward mode `macca`); `causal.steps` is used by `tcb` only.
    pub causal: CausalConfig,
    /// The dataset's actions are discrete (a SMAC map's): set from its card,
    /// not an option (absent, false, in runs made before the discrete learners).
    #[serde(default)]
    pub discrete: bool,
    /// The recurrent learners on episodes (`[episodes]`; discrete datasets).
    #[serde(default)]
    pub episodes: EpisodesConfig,
    /// The Shapley-value credit baselines (`[shapley]`: SHAQ, SHAQ-CQL, SQDDPG).
    #[serde(default)]
    pub shapley: ShapleyConfig,
}

/// SHAQ's and SQDDPG's sampled coalitions and their second network
/// (`[shapley]`), as their code (`shapley-q-learning`'s configs).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ShapleyConfig {
    /// Random orders of the agents per transition (their `sample_size` M).
    pub samples: usize,
    /// The learning rate of SHAQ's α network (`alpha_lr`) or of SQDDPG's
    /// critic (`critic_lr`); `lr` is the agents'.
    pub mixer_lr: f64,
    /// SQDDPG: the weight of the policies' entropy in the actor's loss.
    pub entropy: f64,
    /// SQDDPG: the soft-update rate of its target networks, applied every
    /// `episodes.target_every` rounds (their `target_lr` every 200 episodes).
    pub target_tau: f64,
    /// SHAQ-CQL: how its conservative term draws its `cql.samples` actions.
    #[serde(default)]
    pub cql_draws: CqlDraws,
}

/// SHAQ-CQL's draws for its conservative term.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum CqlDraws {
    /// Uniformly among each agent's available actions (the form).
    #[default]
    Available,
    /// As MACCA's `shaq_cql_learner`: uniformly among all actions, and every
    /// drawn value multiplied by the minimum of the draws' availability, so
    /// that one unavailable draw (nearly always, with 100 draws) turns the
    /// log-sum-exp into the constant log K and the term into −Q_i(a_i).
    MaccaCode,
}

impl Default for ShapleyConfig {
    fn default() -> Self {
        ShapleyConfig {
            samples: 10,
            mixer_lr: 1e-3,
            entropy: 0.005,
            target_tau: 0.01,
            cql_draws: CqlDraws::Available,
        }
    }
}

/// The recurrent learners of the discrete datasets (`[episodes]`): their
/// TD(λ) targets and target network.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EpisodesConfig {
    /// λ of the TD(λ) returns (PyMARL's `td_lambda`: 0.6 for the CQL learners).
    pub td_lambda: f64,
    /// Rounds between copies of the online network into the target (PyMARL's
    /// 200 episodes at 8 per iteration; MA-ICQ's 600 critic steps).
    pub target_every: usize,
    /// MA-ICQ's critic learning rate (`lr` is its actor's).
    pub critic_lr: f64,
    /// The budget: transitions consumed (the steps the batches' episodes
    /// have; the SMAC code's `t_max`).
    pub transitions: usize,
    /// A test of `eval_episodes` greedy battles whenever another this many
    /// transitions were consumed (their `test_interval`).
    pub eval_transitions: usize,
    /// The episodes a run learns from: a random subset of this many of the
    /// dataset's (their `training_episodes`), drawn from the run's seed.
    pub subset: usize,
    /// Greedy battles of the test after the last round, on battles no
    /// evaluation saw (their 32 x 20); 0: none.
    pub final_battles: usize,
}

impl Default for EpisodesConfig {
    fn default() -> Self {
        EpisodesConfig {
            td_lambda: 0.6,
            target_every: 25,
            critic_lr: 1e-4,
            transitions: 2_000_000,
            eval_transitions: 10_000,
            subset: 5_000,
            final_battles: 640,
        }
    }
}

/// The conservative critic of I-CQL and OMAR (`[cql]`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CqlConfig {
    /// The CQL weight (OMAR's per-task table).
    pub alpha: f64,
    /// Uniform actions per observation in the log-sum-exp.
    pub samples: usize,
}

/// OMAR's actor (`[omar]`): the imitation of the action its zeroth-order
/// search finds in the critic.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OmarConfig {
    /// OMAR's τ: the weight of the imitation (the per-task table).
    pub coe: f64,
    /// The search's iterations, samples per iteration, and initial mean and spread.
    pub iters: usize,
    pub samples: usize,
    pub mu: f64,
    pub sigma: f64,
}

/// MA-ICQ (`[icq]`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IcqConfig {
    /// The expectile of the in-sample TD regression.
    pub expectile: f64,
    /// The temperature of the advantage weights of policy extraction.
    pub beta: f64,
    /// The cap on one sample's advantage weight.
    pub max_weight: f64,
}

/// The options of `config.json` version 1 (before the sections) and their
/// section keys.
const FLAT_KEYS: [(&str, &str, &str); 10] = [
    ("cql_alpha", "cql", "alpha"),
    ("cql_samples", "cql", "samples"),
    ("omar_coe", "omar", "coe"),
    ("omar_iters", "omar", "iters"),
    ("omar_samples", "omar", "samples"),
    ("omar_mu", "omar", "mu"),
    ("omar_sigma", "omar", "sigma"),
    ("icq_expectile", "icq", "expectile"),
    ("icq_beta", "icq", "beta"),
    ("icq_max_weight", "icq", "max_weight"),
];

/// Rewrites a configuration saved before the sections (`cql_alpha`, ...) into
/// them (`cql.alpha`, ...); leaves a sectioned one as it is.
pub(crate) fn migrate_flat_keys(v: &mut serde_json::Value) {
    let Some(m) = v.as_object_mut() else { return };
    for (flat, section, key) in FLAT_KEYS {
        if let Some(x) = m.remove(flat) {
            let s = m.entry(section).or_insert_with(|| serde_json::json!({}));
            if let Some(s) = s.as_object_mut() {
                s.insert(key.to_string(), x);
            }
        }
    }
}

/// The options a command fixes by flags (`--algo`, `--reward`, `--seed`);
/// `None` where the flag was not given.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Flags {
    pub algo: Option<Algo>,
    pub reward: Option<RewardMode>,
    pub seed: Option<u64>,
    /// `--causal`: the run starts from a fitted causal model, whose own
    /// settings then replace `causal.*`.
    pub causal_init: bool,
}

impl Flags {
    /// All three given (a sweep's run, a test).
    pub fn all(algo: Algo, reward: RewardMode, seed: u64) -> Flags {
        Flags {
            algo: Some(algo),
            reward: Some(reward),
            seed: Some(seed),
            causal_init: false,
        }
    }
}

/// OMAR's per-task table (`main.py`, `env_config_map`): (OMAR coefficient, CQL
/// alpha), for a built-in environment (`None`: foreign data) and a tier.
pub(crate) fn omar_table(env: Option<EnvId>, tier: Tier) -> (f64, f64) {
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
    pub(crate) fn for_task_preset(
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
            eval_every: 10,
            eval_episodes: 10,
            checkpoint_every: 200,
            schedule: Schedule::Tcpa,
            cql: CqlConfig {
                alpha: cql_alpha,
                samples: 10,
            },
            omar: OmarConfig {
                coe: omar_coe,
                iters: 3,
                samples: 10,
                mu: 0.0,
                sigma: 2.0,
            },
            icq: IcqConfig {
                expectile: 0.7,
                beta: 0.1,
                max_weight: 20.0,
            },
            causal,
            discrete: false,
            episodes: EpisodesConfig::default(),
            shapley: ShapleyConfig::default(),
        }
    }

    /// The defaults on a discrete dataset (a SMAC map's), after MACCA's and
    /// CFCQL's SMAC code: GRU agents of 64, Adam 1e-3, γ 0.99, gradient clip
    /// 10, batches of 128 episodes from a random subset of 5,000, TD(λ 0.6),
    /// the target copied every 25 rounds, CQL(H) weight 5 (their OMAR
    /// critic's: their code has no I-CQL), OMAR's imitation weight 0.5; a
    /// budget of 2,000,000 transitions (their example scripts' `t_max`; the
    /// paper's 10M with `--set episodes.transitions=10000000`), 32 greedy
    /// battles every 10,000 and 640 after the last round; MA-ICQ: actor 5e-4,
    /// critic 1e-4, TD(λ 0.8), target every 600 rounds, β 0.1. MACCA-OMAR's
    /// imitation weight is 0.2 (their `macca_omar` config). The causal model
    /// (reward mode macca) takes as many steps as the default budget has
    /// rounds on episodes `mean_len` long (one per round under TCPA; under
    /// TCB all before the first, on batches of as many steps as a round's),
    /// its warm-up and ramp at the same fractions of them as on the particle
    /// scenarios. `preset = "paper"`: the paper's SMAC settings (λ1 = λ2 =
    /// 7e-3 on Expert, 5e-3 otherwise, both learning rates 5e-2).
    fn on_episodes(mut self, mean_len: f64, tier: Tier) -> TrainConfig {
        self.discrete = true;
        self.hidden = 64;
        self.lr = 1e-3;
        self.gamma = 0.99;
        self.grad_clip = 10.0;
        self.batch = 128;
        self.eval_episodes = 32;
        self.checkpoint_every = 200;
        self.cql.alpha = 5.0;
        // OMAR's imitation weight: their OMAR's 0.5 (MACCA-OMAR's is 0.2).
        self.omar.coe = 0.5;
        self.episodes = EpisodesConfig::default();
        if self.algo == Algo::Omar && self.reward == RewardMode::Macca {
            self.omar.coe = 0.2;
        }
        if self.causal.preset == Preset::Paper {
            // The paper's SMAC table: λ1 = λ2 = 7e-3 on Expert, 5e-3 on Medium
            // and Medium-Replay; r_lr = s_lr = 5e-2 (h 0.1 as everywhere).
            let l = if tier == Tier::Expert { 7e-3 } else { 5e-3 };
            (self.causal.lambda1, self.causal.lambda2) = (l, l);
            (self.causal.lr_mask, self.causal.lr_reward) = (5e-2, 5e-2);
        }
        let steps_per_round = (self.batch as f64 * mean_len.max(1.0)).round();
        let rounds = (self.episodes.transitions as f64 / steps_per_round).ceil() as usize;
        self.causal = self.causal.clone().with_steps(rounds.max(1));
        self.causal.batch_size = steps_per_round as usize;
        if self.algo == Algo::Maicq {
            // Their ICQ: actor 5e-4, critic 1e-4, TD(λ 0.8), target every 600 critic steps, β 0.1.
            self.lr = 5e-4;
            self.episodes.critic_lr = 1e-4;
            self.episodes.td_lambda = 0.8;
            self.episodes.target_every = 600;
            self.icq.beta = 0.1;
        }
        // The credit baselines, as their code: QMIX-CQL (CFCQL's `cql_qmix`:
        // Adam 1e-3, TD(λ 0.6), weight 50); SHAQ (RMSprop, agents 5e-4, α
        // network 1e-3, 1-step targets); SHAQ-CQL (1e-3, weight 0.05 over 100
        // sampled actions); SQDDPG (RMSprop 5e-4 both, 1-step, entropy 0.005,
        // soft targets 0.01).
        match self.algo {
            Algo::QmixCql => self.cql.alpha = 50.0,
            Algo::Shaq => {
                self.lr = 5e-4;
                self.episodes.td_lambda = 0.0;
            }
            Algo::ShaqCql => {
                self.episodes.td_lambda = 0.0;
                self.cql.alpha = 0.05;
                self.cql.samples = 100;
            }
            Algo::Sqddpg => {
                self.lr = 5e-4;
                self.shapley.mixer_lr = 5e-4;
                self.episodes.td_lambda = 0.0;
            }
            _ => {}
        }
        self
    }

    /// The configuration of a run on a dataset with `card`: the task's defaults
    /// (for the algorithm, reward mode and seed of `flags`), then the TOML
    /// `file`, then the `sets` (`key=value`), checked.
    ///
    /// `algo`, `reward` and `seed` may come from their flag or from the file or
    /// a `--set`; given twice with two values they are refused, so the saved
    /// configuration is always the one that runs. The causal model's seed
    /// (`causal.seed`) defaults to the run's.
    pub fn resolve(flags: Flags, card: &Card, file: Option<&Path>, sets: &[String]) -> Result<TrainConfig, LearnError> {
        let (cfg, defaults) = TrainConfig::resolve_all(flags, card, file, sets)?;
        macca_data::settings::refuse_unused(&defaults, file, sets, |k| cfg.unused(k, flags.causal_init))?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// [`TrainConfig::resolve`] without its checks: every option applied,
    /// none refused (what a sweep judges its options against), with the
    /// defaults they were applied to.
    pub fn resolve_all(
        flags: Flags,
        card: &Card,
        file: Option<&Path>,
        sets: &[String],
    ) -> Result<(TrainConfig, TrainConfig), LearnError> {
        use macca_data::settings::flag_or_setting as fixed;
        let algo = fixed(flags.algo, "--algo", "algo", file, sets)?.ok_or_else(|| {
            LearnError::BadInput(
                "--algo: required (icql, omar, maicq, qmix-cql, shaq, shaq-cql or sqddpg), or 'algo' in --config or --set"
                    .to_string(),
            )
        })?;
        let reward = fixed(flags.reward, "--reward", "reward", file, sets)?.unwrap_or(RewardMode::Team);
        let seed = fixed(flags.seed, "--seed", "seed", file, sets)?.unwrap_or(0);
        // A file or `--set` naming `causal.preset = "paper"` gets the paper's
        // causal defaults under the same overrides.
        let defaults = |preset| {
            let mut d = TrainConfig::for_task_preset(algo, reward, card.env_id(), card.tier, preset);
            if card.action_space.n_discrete().is_some() {
                d = d.on_episodes(card.transitions as f64 / card.episodes.max(1) as f64, card.tier);
            }
            d.seed = seed;
            d.causal.seed = seed;
            d
        };
        let cfg: TrainConfig = Preset::resolve(
            |preset| macca_data::settings::resolve(defaults(preset), file, sets),
            |c: &TrainConfig| c.causal.preset,
        )?;
        // Whether the actions are discrete is the dataset's, whatever was set.
        let mut cfg = cfg;
        cfg.discrete = card.action_space.n_discrete().is_some();
        // The other options' defaults are the preset's; the preset's own is the default preset.
        let mut base = defaults(cfg.causal.preset);
        base.causal.preset = Preset::default();
        Ok((cfg, base))
    }

    /// The configuration where it is used: every option that
    /// [`TrainConfig::unused`] says changes nothing is left out (what decides
    /// whether a run directory holds the run asked for).
    pub(crate) fn identity(&self, causal_init: bool) -> serde_json::Value {
        fn prune(v: &mut serde_json::Value, prefix: &str, drop: &dyn Fn(&str) -> bool) {
            if let serde_json::Value::Object(m) = v {
                m.retain(|k, _| !drop(&join(prefix, k)));
                for (k, x) in m.iter_mut() {
                    prune(x, &join(prefix, k), drop);
                }
            }
        }
        fn join(prefix: &str, k: &str) -> String {
            if prefix.is_empty() {
                k.to_string()
            } else {
                format!("{prefix}.{k}")
            }
        }
        let mut v = serde_json::to_value(self).expect("a configuration serialises");
        prune(&mut v, "", &|k| self.unused(k, causal_init).is_some());
        v
    }

    /// Why option `key` (dotted, as `--set` names it) would change nothing in
    /// this run, if it would not: the option of another algorithm, of the
    /// causal model in a run without one (or whose model comes fitted, with
    /// `causal_init`), or of a standalone fit in a run whose causal model
    /// trains one step per round (TCPA). `None`: the option is used.
    pub fn unused(&self, key: &str, causal_init: bool) -> Option<String> {
        let algo = self.algo.name();
        let only = |algos: &[Algo]| {
            (!algos.contains(&self.algo)).then(|| {
                let names: Vec<&str> = algos.iter().map(|a| a.name()).collect();
                format!("only for --algo {} (this run's is {algo})", names.join(" or "))
            })
        };
        let section = key.split('.').next().unwrap_or(key);
        if key == "discrete" {
            return Some("set by the dataset's action space, not an option".into());
        }
        let continuous_only = [
            "target_tau",
            "input_norm",
            "omar.iters",
            "omar.samples",
            "omar.mu",
            "omar.sigma",
            "icq.expectile",
            "icq.max_weight",
        ];
        if self.discrete && key == "cql.samples" && self.algo != Algo::ShaqCql {
            return Some(format!(
                "only for --algo shaq-cql on a discrete dataset (this run's is {algo}, whose CQL(H) takes every \
                 available action)"
            ));
        }
        if self.discrete && continuous_only.contains(&key) {
            return Some(
                "only for the continuous learners (this dataset's actions are discrete: the recurrent learners \
                 copy their target network every episodes.target_every rounds, take CQL(H) over every \
                 available action, and OMAR imitates the critic's best available action without a search)"
                    .into(),
            );
        }
        if !self.discrete && section == "episodes" {
            return Some(
                "only for the recurrent learners of discrete datasets (this dataset's actions are continuous)".into(),
            );
        }
        if self.discrete && (key == "rounds" || key == "eval_every") {
            return Some(
                "the recurrent learners' budget and evaluations are counted in transitions on a discrete dataset \
                 (set episodes.transitions and episodes.eval_transitions)"
                    .into(),
            );
        }
        if key == "episodes.critic_lr" {
            return only(&[Algo::Maicq]);
        }
        if key == "shapley.cql_draws" && self.algo != Algo::ShaqCql {
            return only(&[Algo::ShaqCql]);
        }
        if key == "shapley.entropy" || key == "shapley.target_tau" {
            return only(&[Algo::Sqddpg]);
        }
        match section {
            "cql" => return only(&[Algo::Icql, Algo::Omar, Algo::QmixCql, Algo::ShaqCql]),
            "shapley" => return only(&[Algo::Shaq, Algo::ShaqCql, Algo::Sqddpg]),
            "omar" => return only(&[Algo::Omar]),
            "icq" => return only(&[Algo::Maicq]),
            _ => {}
        }
        let causal = key == "schedule" || key.starts_with("causal.") || key == "causal";
        if causal && self.reward != RewardMode::Macca {
            return Some(format!(
                "only for --reward macca (this run's is {}), which has a causal model",
                self.reward.name()
            ));
        }
        if key.starts_with("causal.") && causal_init {
            return Some(
                "the causal model comes fitted (--causal): its own settings are used (the run's config.json records \
                 them)"
                    .into(),
            );
        }
        let fit_only = [
            "steps",
            "batch_size",
            "log_every",
            "checkpoint_every",
            "snapshots",
            "snapshot_rows",
        ];
        if let Some(k) = key.strip_prefix("causal.") {
            if let Some(why) = self.causal.unused(k) {
                return Some(why);
            }
            if self.schedule == Schedule::Tcpa && fit_only.contains(&k) {
                return Some(format!(
                    "only for schedule = \"tcb\" (a fit before training); under tcpa the causal model takes one \
                     step per round on the learner's batch{}",
                    if k == "steps" { " (set rounds)" } else { "" }
                ));
            }
        }
        None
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
            ("omar.sigma", self.omar.sigma),
            ("icq.beta", self.icq.beta),
            ("icq.max_weight", self.icq.max_weight),
        ] {
            if !(v > 0.0 && v.is_finite()) {
                return bad(k, "a positive number", v.to_string());
            }
        }
        for (k, v) in [
            ("gamma", self.gamma),
            ("target_tau", self.target_tau),
            ("omar.coe", self.omar.coe),
        ] {
            if !(0.0..=1.0).contains(&v) {
                return bad(k, "in [0, 1]", v.to_string());
            }
        }
        if !(self.icq.expectile > 0.0 && self.icq.expectile < 1.0) {
            return bad("icq.expectile", "in (0, 1)", self.icq.expectile.to_string());
        }
        if !(self.cql.alpha >= 0.0 && self.cql.alpha.is_finite()) {
            return bad("cql.alpha", ">= 0", self.cql.alpha.to_string());
        }
        for (k, v) in [
            ("cql.samples", self.cql.samples),
            ("omar.iters", self.omar.iters),
            ("omar.samples", self.omar.samples),
            ("eval_every", self.eval_every),
            ("eval_episodes", self.eval_episodes),
            ("checkpoint_every", self.checkpoint_every),
        ] {
            if v == 0 {
                return bad(k, ">= 1", "0".into());
            }
        }
        if self.algo.is_credit() && !self.discrete {
            return bad(
                "algo",
                "icql, omar or maicq on a dataset of continuous actions (the credit baselines learn on the SMAC maps)",
                self.algo.name().into(),
            );
        }
        if self.algo.is_credit() && self.reward != RewardMode::Team {
            return bad(
                "reward",
                &format!(
                    "team for --algo {} (a credit-assignment method: it splits the team reward itself)",
                    self.algo.name()
                ),
                self.reward.name().into(),
            );
        }
        if self.algo.is_credit() {
            let sh = &self.shapley;
            if sh.samples == 0 {
                return bad("shapley.samples", ">= 1", "0".into());
            }
            if !(sh.mixer_lr > 0.0 && sh.mixer_lr.is_finite()) {
                return bad("shapley.mixer_lr", "a positive number", sh.mixer_lr.to_string());
            }
            if !(sh.entropy >= 0.0 && sh.entropy.is_finite()) {
                return bad("shapley.entropy", ">= 0", sh.entropy.to_string());
            }
            if !(sh.target_tau > 0.0 && sh.target_tau <= 1.0) {
                return bad("shapley.target_tau", "in (0, 1]", sh.target_tau.to_string());
            }
        }
        if self.discrete {
            if !(0.0..=1.0).contains(&self.episodes.td_lambda) {
                return bad("episodes.td_lambda", "in [0, 1]", self.episodes.td_lambda.to_string());
            }
            if !(self.episodes.critic_lr > 0.0 && self.episodes.critic_lr.is_finite()) {
                return bad(
                    "episodes.critic_lr",
                    "a positive number",
                    self.episodes.critic_lr.to_string(),
                );
            }
            for (k, v) in [
                ("episodes.transitions", self.episodes.transitions),
                ("episodes.eval_transitions", self.episodes.eval_transitions),
                ("episodes.subset", self.episodes.subset),
            ] {
                if v == 0 {
                    return bad(k, ">= 1", "0".into());
                }
            }
            if self.episodes.target_every == 0 {
                return bad("episodes.target_every", ">= 1", "0".into());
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
