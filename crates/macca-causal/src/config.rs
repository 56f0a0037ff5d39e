//! Training options of the causal model and the paper's per-tier defaults.

use macca_data::Tier;
use serde::{Deserialize, Serialize};

use crate::CausalError;

/// Which causal graph the model uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Graph {
    /// psi_g predicts state- and action-dependent masks (the paper's default).
    Dynamic,
    /// One learned time-invariant mask per agent.
    Fixed,
    /// All ones; no sparsity term.
    Full,
    /// The dataset card's `true_parents` as fixed binary masks (an oracle).
    TrueParents,
}

/// What each agent's masks and psi_r see.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Inputs {
    /// The joint state and the joint action, the same for every agent (the
    /// paper's definition).
    #[default]
    Joint,
    /// The joint state in the agent's own frame (its own block first, then
    /// the other agents' in order; the agents' last-action blocks likewise)
    /// and its own action: MACCA's SMAC code (`reorder_state_v2`; its own
    /// action tiled `N` times there, which a first linear layer cannot tell
    /// from the action once).
    OwnFirst,
    /// The `own-first` frame through one psi_g and one psi_r for every agent,
    /// with no agent index among their inputs: agent i's reward is
    /// `g(own_i, others_i)` for one function `g`, so the team reward
    /// `sum_i g(own_i, others_i)` pins the split down far more tightly than
    /// `N` free functions do. Its masks (graph `fixed`: one set) are read per
    /// agent in the joint frame, as `own-first`'s are.
    Shared,
}

impl Inputs {
    pub fn name(self) -> &'static str {
        match self {
            Inputs::Joint => "joint",
            Inputs::OwnFirst => "own-first",
            Inputs::Shared => "shared",
        }
    }

    /// Whether each agent sees the state in its own frame.
    pub(crate) fn own_frame(self) -> bool {
        self != Inputs::Joint
    }

    /// Whether psi_g and psi_r are told which agent they score.
    pub(crate) fn agent_index(self) -> bool {
        self != Inputs::Shared
    }
}

impl Graph {
    pub fn name(self) -> &'static str {
        match self {
            Graph::Dynamic => "dynamic",
            Graph::Fixed => "fixed",
            Graph::Full => "full",
            Graph::TrueParents => "true-parents",
        }
    }

    /// Whether the masks are learned (and the sparsity term applies).
    pub(crate) fn learned(self) -> bool {
        matches!(self, Graph::Dynamic | Graph::Fixed)
    }
}

/// What psi_r is fitted to.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Supervision {
    /// The team reward: `(R_t - sum_i r_hat^i_t)^2` (the paper).
    Team,
    /// The dataset's true individual rewards: `sum_i (r^i_t - r_hat^i_t)^2`
    /// (the paper's ground-truth ablation).
    Individual,
}

/// How the masks enter psi_r during training (inference always uses the soft
/// masks, binarised at `h` with h clipping).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum MaskTrain {
    /// The soft masks themselves, `c ⊙ x`.
    Soft,
    /// Binary samples `1[logit(c) + logistic noise > 0]` (a Bernoulli(c)
    /// draw), with the gradient of the relaxed sample
    /// `sigmoid((logit(c) + noise) / gumbel_tau)` (straight-through
    /// binary-concrete estimator); `c` is then each edge's probability.
    Gumbel,
    /// The binarised masks `1[c >= h]`, with the gradient of `c`.
    StraightThrough,
}

/// The reward term of the causal model's loss.
///
/// With `variance`, a mask entry is kept when it explains more than a
/// `lambda` fraction of the target's variance. With `log`, when it lowers the
/// remaining error by more than a `lambda` fraction of itself: `log MSE` is,
/// up to a constant factor, the Gaussian negative log-likelihood with the
/// noise variance profiled out, so the L1 term then prices an edge against
/// the evidence for it, as a penalised likelihood does, and a weak but real
/// term (weak next to the whole reward, strong next to the noise) keeps its
/// edges. Both are unchanged when the reward is multiplied by any constant.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RewardLoss {
    #[default]
    Mse,
    Variance,
    Log,
}

/// Which defaults the other options are resolved over.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Preset {
    /// [`CausalConfig::robust`]: the settings measured on the ground-truth
    /// benchmark and on CN-Expert (the default of every tier).
    #[default]
    Robust,
    /// The paper's settings per tier ([`CausalConfig::paper`]), with which
    /// Table 1's MACCA cells were trained.
    Paper,
}

impl Preset {
    fn saved_before_presets() -> Preset {
        Preset::Paper
    }

    /// Options resolved by `layers` (a file, then `--set`s) over the defaults
    /// of a preset: first the robust ones; when the result names
    /// `preset = "paper"` (read by `preset_of`), again over the paper's.
    pub fn resolve<T, E>(layers: impl Fn(Preset) -> Result<T, E>, preset_of: impl Fn(&T) -> Preset) -> Result<T, E> {
        let cfg = layers(Preset::Robust)?;
        match preset_of(&cfg) {
            Preset::Robust => Ok(cfg),
            Preset::Paper => layers(Preset::Paper),
        }
    }
}

/// Options of `macca causal fit` (TOML file and `--set key=value`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CausalConfig {
    /// Seed of the initialisation and of the batch sampling.
    pub seed: u64,
    /// Training steps (one Adam step on one batch each).
    pub steps: usize,
    /// Transitions per batch.
    pub batch_size: usize,
    /// `dynamic`, `fixed`, `full` or `true-parents`.
    pub graph: Graph,
    /// `joint` (every agent's masks over the joint state and action),
    /// `own-first` (over the state in the agent's frame and its own action)
    /// or `shared` (`own-first` through one function for every agent).
    #[serde(default)]
    pub inputs: Inputs,
    /// `team` or `individual`.
    pub supervision: Supervision,
    /// Binarise the masks at `threshold` for inference (the paper's h clipping).
    pub h_clip: bool,
    /// The mask threshold `h`, in (0, 1).
    pub threshold: f64,
    /// Weight of the state masks' L1 term.
    pub lambda1: f64,
    /// Weight of the action masks' L1 term.
    pub lambda2: f64,
    /// Adam learning rate of psi_g (or of the fixed masks' logits).
    pub lr_mask: f64,
    /// Adam learning rate of psi_r.
    pub lr_reward: f64,
    /// Width of psi_r's three hidden layers.
    pub hidden: usize,
    /// Width of psi_g's two hidden layers.
    pub mask_hidden: usize,
    /// Initial value of every soft mask, in (0, 1).
    pub mask_init: f64,
    /// Restrict agent `i`'s action mask to its own action dimensions (a
    /// structural prior beyond the paper, whose action masks span the whole
    /// joint action; see the crate documentation on identifiability).
    pub own_actions: bool,
    /// Multiplier of `lambda1` for agent `i`'s masks over the other agents'
    /// observation dimensions (1: the paper's uniform L1; only when the joint
    /// state is the concatenated observations; in an agent's own frame, every
    /// dimension after its own observation).
    pub other_obs_scale: f64,
    /// How the masks enter psi_r in training: `soft`, `gumbel` or `straight-through`.
    pub mask_train: MaskTrain,
    /// Bound on the mask logits, `z -> m tanh(z / m)` (0: unbounded): keeps every
    /// edge probability in `[sigmoid(-m), sigmoid(m)]` so that the sparsity
    /// gradient never vanishes and every edge is occasionally dropped in training.
    pub max_logit: f64,
    /// Temperature of the relaxed samples of `mask_train = "gumbel"`.
    pub gumbel_tau: f64,
    /// Standardise the state and action inputs with the dataset's statistics.
    pub normalise: bool,
    /// Steps between lines of `metrics.jsonl` (and progress updates).
    pub log_every: usize,
    /// Steps between checkpoints (one is also written at step 0 and at the end).
    pub checkpoint_every: usize,
    /// Mask snapshots recorded over training for the evolution plot (at least 2).
    pub snapshots: usize,
    /// Transitions the snapshots average over.
    pub snapshot_rows: usize,
    /// The reward term of the loss: `mse` (the paper's, in the reward's units),
    /// `variance` (the MSE over its target's variance) or `log` (the log of the
    /// MSE). The last two make `lambda1` and `lambda2` independent of the
    /// reward's scale; see [`RewardLoss`].
    #[serde(default)]
    pub reward_loss: RewardLoss,
    /// Steps at the start of training without the sparsity term: psi_r first
    /// learns to use every dimension the initial masks let through.
    #[serde(default)]
    pub l1_warmup: usize,
    /// Steps over which the sparsity term then ramps up linearly to full weight.
    #[serde(default)]
    pub l1_ramp: usize,
    /// In the warm-up, feed psi_r every allowed edge (masks of 1) and leave
    /// psi_g untrained, so that psi_r learns the whole reward, weak parts
    /// included, before any mask is drawn or can close. `false`: the warm-up
    /// draws the masks psi_g gives, as after it.
    #[serde(default)]
    pub warmup_open: bool,
    /// The dataset size `lambda1` and `lambda2` are set for (0: they are used
    /// as given). On a dataset of `T` transitions both are multiplied by
    /// `sqrt(lambda_rows / T)`, the rate at which a lasso's penalty must
    /// shrink with the sample size: the evidence an edge brings grows with
    /// `T`, while the noise a reward network can fit on spurious edges
    /// shrinks as `1 / sqrt(T)`.
    #[serde(default)]
    pub lambda_rows: usize,
    /// The defaults the other options were resolved over: `robust` or `paper`
    /// (a file or `--set` naming `preset = "paper"` gets the paper's per-tier
    /// settings under its own overrides). Every value is explicit once
    /// resolved; this records which defaults they came from (a configuration
    /// saved before presets existed, without the key, had the paper's).
    #[serde(default = "Preset::saved_before_presets")]
    pub preset: Preset,
}

impl Default for CausalConfig {
    fn default() -> Self {
        CausalConfig::for_tier(macca_data::Tier::Expert)
    }
}

impl CausalConfig {
    /// The defaults for a dataset tier: [`CausalConfig::robust`] over
    /// [`CausalConfig::paper`] (the same for every tier: lambda scales with
    /// the dataset's size instead of following the tier).
    pub fn for_tier(tier: Tier) -> Self {
        CausalConfig::preset_for(Preset::Robust, tier)
    }

    /// The defaults of `preset` for `tier`.
    pub(crate) fn preset_for(preset: Preset, tier: Tier) -> Self {
        match preset {
            Preset::Robust => CausalConfig::paper(tier).robust(),
            Preset::Paper => CausalConfig::paper(tier),
        }
    }

    /// Options resolved by `layers` (a file, then `--set`s) over the robust
    /// defaults of `tier`; when they name `preset = "paper"`, resolved again
    /// over the paper's defaults.
    pub fn resolve_preset<E>(
        tier: Tier,
        layers: impl Fn(CausalConfig) -> Result<CausalConfig, E>,
    ) -> Result<CausalConfig, E> {
        Preset::resolve(|p| layers(CausalConfig::preset_for(p, tier)), |c| c.preset)
    }

    /// The options of a fit (`macca causal fit`, Python's `causal.fit`) on a
    /// dataset of `tier`: the defaults, the TOML `file`, then the `sets`;
    /// refused where an option would change nothing ([`CausalConfig::unused`])
    /// or is out of range.
    pub fn resolve_options(
        tier: Tier,
        file: Option<&std::path::Path>,
        sets: &[String],
    ) -> Result<CausalConfig, CausalError> {
        let cfg = CausalConfig::resolve_preset(tier, |d| macca_data::settings::resolve(d, file, sets))?;
        // The other options' defaults are the preset's; the preset's own is the default preset.
        let defaults = CausalConfig {
            preset: Preset::default(),
            ..CausalConfig::preset_for(cfg.preset, tier)
        };
        macca_data::settings::refuse_unused(&defaults, file, sets, |k| cfg.unused(k))?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Why option `key` would change nothing in a fit of this configuration,
    /// if it would not: an option of the masks' training where the graph
    /// learns no masks (`full`, `true-parents`), of state-dependent masks where
    /// they are fixed, or of a mask training not chosen.
    pub fn unused(&self, key: &str) -> Option<String> {
        let leaf = key.rsplit('.').next().unwrap_or(key);
        let graph = self.graph.name();
        const MASK_TRAINING: [&str; 9] = [
            "mask_train",
            "gumbel_tau",
            "lr_mask",
            "mask_init",
            "mask_hidden",
            "max_logit",
            "l1_warmup",
            "l1_ramp",
            "warmup_open",
        ];
        if !self.graph.learned() && MASK_TRAINING.contains(&leaf) {
            return Some(format!(
                "only for a graph whose masks are learned (dynamic or fixed; this fit's is \"{graph}\")"
            ));
        }
        if self.graph != Graph::Dynamic && ["mask_hidden", "snapshot_rows"].contains(&leaf) {
            return Some(format!(
                "only for graph = \"dynamic\", whose masks depend on the state (this fit's is \"{graph}\")"
            ));
        }
        (leaf == "gumbel_tau" && self.mask_train != MaskTrain::Gumbel).then(|| {
            format!(
                "only for mask_train = \"gumbel\" (this fit's is \"{}\")",
                serde_json::to_value(self.mask_train)
                    .ok()
                    .and_then(|v| v.as_str().map(String::from))
                    .unwrap_or_default()
            )
        })
    }

    /// The paper's settings for a dataset tier (`preset = "paper"`, Table 1's
    /// MACCA cells): lambda1 and lambda2 from the paper's hyper-parameter
    /// table (expert 7e-3/7e-3, medium 5e-3/5e-3, medium-replay 5e-3/7e-3,
    /// random 1e-7/1e-3) on the MSE in reward units from the first step,
    /// h = 0.1, 20,000 steps of 1,024, psi_r and psi_g 256 wide; Adam at
    /// 1e-3, Bernoulli mask draws in training and the own-action prior (the
    /// crate documentation gives the measurements behind these three).
    pub fn paper(tier: Tier) -> Self {
        let (lambda1, lambda2) = match tier {
            Tier::Expert => (7e-3, 7e-3),
            Tier::Medium => (5e-3, 5e-3),
            Tier::MediumReplay => (5e-3, 7e-3),
            Tier::Random => (1e-7, 1e-3),
            Tier::Synthetic => (5e-3, 5e-3),
        };
        CausalConfig {
            seed: 0,
            steps: 20_000,
            batch_size: 1024,
            graph: Graph::Dynamic,
            inputs: Inputs::Joint,
            supervision: Supervision::Team,
            h_clip: true,
            threshold: 0.1,
            lambda1,
            lambda2,
            lr_mask: 1e-3,
            lr_reward: 1e-3,
            hidden: 256,
            mask_hidden: 256,
            mask_init: 0.5,
            own_actions: true,
            other_obs_scale: 1.0,
            mask_train: MaskTrain::Gumbel,
            max_logit: 4.0,
            gumbel_tau: 0.5,
            normalise: true,
            log_every: 100,
            checkpoint_every: 5_000,
            snapshots: 10,
            snapshot_rows: 4096,
            reward_loss: RewardLoss::Mse,
            l1_warmup: 0,
            l1_ramp: 0,
            warmup_open: false,
            lambda_rows: 0,
            preset: Preset::Paper,
        }
    }

    /// The structure-recovery settings that meet the ground-truth benchmark's
    /// targets on all of its families and fit CN-Expert better than the
    /// paper's (the crate documentation has the measurements): the `log`
    /// reward loss with lambda1 = lambda2 = 0.01 (a fraction of the remaining
    /// error, not a weight in reward units) for 50,000 transitions, scaled by
    /// `sqrt(50,000 / T)` on a dataset of `T`; 1,000 warm-up steps with open
    /// masks, then the L1 term ramped in over 2,000 steps; 8,000 steps of 512
    /// with psi_r and psi_g 128 wide.
    pub(crate) fn robust(self) -> Self {
        CausalConfig {
            reward_loss: RewardLoss::Log,
            lambda1: 0.01,
            lambda2: 0.01,
            lambda_rows: 50_000,
            preset: Preset::Robust,
            l1_warmup: 1000,
            l1_ramp: 2000,
            warmup_open: true,
            steps: 8000,
            batch_size: 512,
            hidden: 128,
            mask_hidden: 128,
            ..self
        }
    }

    /// `steps` training steps, with the warm-up and the ramp at the same
    /// fractions of them as before.
    pub fn with_steps(self, steps: usize) -> Self {
        let part = |k: usize| (k as u128 * steps as u128 / self.steps.max(1) as u128) as usize;
        CausalConfig {
            l1_warmup: part(self.l1_warmup),
            l1_ramp: part(self.l1_ramp),
            steps,
            ..self
        }
    }

    /// The factor on `lambda1` and `lambda2` for a dataset of `rows`
    /// transitions: `sqrt(lambda_rows / rows)`, or 1 when `lambda_rows` is 0.
    pub(crate) fn lambda_factor(&self, rows: usize) -> f64 {
        if self.lambda_rows == 0 || rows == 0 {
            1.0
        } else {
            (self.lambda_rows as f64 / rows as f64).sqrt()
        }
    }

    /// The weight of the sparsity term at training step `step` (1-based): 0 in
    /// the warm-up, then a linear ramp to 1.
    pub(crate) fn l1_weight_at(&self, step: usize) -> f64 {
        if step <= self.l1_warmup {
            0.0
        } else if self.l1_ramp == 0 {
            1.0
        } else {
            ((step - self.l1_warmup) as f64 / self.l1_ramp as f64).min(1.0)
        }
    }

    /// Checks every option; the error names the option and the expected value.
    pub fn validate(&self) -> Result<(), CausalError> {
        let bad = |k: &str, msg: String| Err(CausalError::BadInput(format!("configuration '{k}': {msg}")));
        if self.inputs.own_frame() && self.graph == Graph::TrueParents {
            return bad(
                "inputs",
                format!(
                    "expected 'joint' with graph 'true-parents' (true parents are named in the joint frame), got '{}'",
                    self.inputs.name()
                ),
            );
        }
        if !(self.threshold > 0.0 && self.threshold < 1.0) {
            return bad(
                "threshold",
                format!("expected a mask threshold in (0, 1), got {}", self.threshold),
            );
        }
        if !(self.mask_init > 0.0 && self.mask_init < 1.0) {
            return bad(
                "mask_init",
                format!("expected a value in (0, 1), got {}", self.mask_init),
            );
        }
        for (k, v) in [
            ("lambda1", self.lambda1),
            ("lambda2", self.lambda2),
            ("max_logit", self.max_logit),
            ("other_obs_scale", self.other_obs_scale),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return bad(k, format!("expected a finite number >= 0, got {v}"));
            }
        }
        for (k, v) in [
            ("lr_mask", self.lr_mask),
            ("lr_reward", self.lr_reward),
            ("gumbel_tau", self.gumbel_tau),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return bad(k, format!("expected a positive number, got {v}"));
            }
        }
        for (k, v) in [
            ("steps", self.steps),
            ("batch_size", self.batch_size),
            ("hidden", self.hidden),
            ("mask_hidden", self.mask_hidden),
            ("log_every", self.log_every),
            ("checkpoint_every", self.checkpoint_every),
            ("snapshot_rows", self.snapshot_rows),
        ] {
            if v == 0 {
                return bad(k, "expected at least 1, got 0".into());
            }
        }
        if self.snapshots < 2 {
            return bad("snapshots", format!("expected at least 2, got {}", self.snapshots));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_preset_follows_the_paper() {
        let l = |t: &str| {
            let c = CausalConfig::preset_for(Preset::Paper, Tier::parse(t).unwrap());
            (c.lambda1, c.lambda2)
        };
        assert_eq!(l("expert"), (7e-3, 7e-3));
        assert_eq!(l("medium"), (5e-3, 5e-3));
        assert_eq!(l("medium-replay"), (5e-3, 7e-3));
        assert_eq!(l("random"), (1e-7, 1e-3));
        let c = CausalConfig::paper(Tier::Expert);
        assert_eq!((c.threshold, c.batch_size, c.hidden, c.steps), (0.1, 1024, 256, 20_000));
        assert_eq!(
            (c.reward_loss, c.l1_warmup, c.warmup_open, c.lambda_rows),
            (RewardLoss::Mse, 0, false, 0)
        );
        assert_eq!(c.preset, Preset::Paper);
        c.validate().unwrap();
    }

    #[test]
    fn every_tier_defaults_to_the_robust_settings() {
        for t in ["expert", "medium", "medium-replay", "random", "synthetic"] {
            let s = CausalConfig::for_tier(Tier::parse(t).unwrap());
            assert_eq!(s, CausalConfig::for_tier(Tier::Synthetic), "{t}");
            assert_eq!((s.lambda1, s.lambda2, s.reward_loss), (0.01, 0.01, RewardLoss::Log));
            assert_eq!((s.lambda_rows, s.preset, s.threshold), (50_000, Preset::Robust, 0.1));
            assert_eq!((s.steps, s.batch_size, s.hidden, s.mask_hidden), (8000, 512, 128, 128));
            assert_eq!((s.l1_warmup, s.l1_ramp, s.warmup_open), (1000, 2000, true));
            assert_eq!(s.l1_weight_at(1000), 0.0);
            assert_eq!(s.l1_weight_at(2000), 0.5);
            assert_eq!(s.l1_weight_at(3001), 1.0);
            s.validate().unwrap();
        }
        // The lasso rate: 4x the rows, half the weight.
        let s = CausalConfig::default();
        assert_eq!(s.lambda_factor(200_000), 0.5);
        assert_eq!(s.lambda_factor(12_500), 2.0);
        // Fewer steps keep the warm-up and ramp at an eighth and a quarter.
        let short = s.with_steps(2001);
        assert_eq!((short.steps, short.l1_warmup, short.l1_ramp), (2001, 250, 500));
    }

    #[test]
    fn naming_the_paper_preset_resolves_over_the_paper_defaults() {
        let layers = |sets: &[&'static str]| {
            let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
            move |d: CausalConfig| macca_data::settings::resolve(d, None, &sets)
        };
        let c = CausalConfig::resolve_preset(Tier::Medium, layers(&["preset=\"paper\"", "seed=3"])).unwrap();
        assert_eq!(
            c,
            CausalConfig {
                seed: 3,
                ..CausalConfig::paper(Tier::Medium)
            }
        );
        let r = CausalConfig::resolve_preset(Tier::Medium, layers(&["lambda1=0.5"])).unwrap();
        assert_eq!(
            r,
            CausalConfig {
                lambda1: 0.5,
                ..CausalConfig::for_tier(Tier::Medium)
            }
        );
    }

    #[test]
    fn threshold_outside_the_unit_interval_is_refused() {
        for h in [0.0, 1.0, -0.5, 1.5, f64::NAN] {
            let c = CausalConfig {
                threshold: h,
                ..CausalConfig::default()
            };
            let e = c.validate().unwrap_err().to_string();
            assert!(e.contains("threshold") && e.contains("(0, 1)"), "{e}");
        }
    }

    #[test]
    fn variants_parse_from_kebab_case() {
        let g: Graph = serde_json::from_str("\"true-parents\"").unwrap();
        assert_eq!(g, Graph::TrueParents);
        let s: Supervision = serde_json::from_str("\"individual\"").unwrap();
        assert_eq!(s, Supervision::Individual);
    }
}
