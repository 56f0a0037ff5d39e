//! # macca-causal
//!
//! The MACCA causal model (Wang et al., TMLR 2025, Sec. 4.1-4.3) on tch
//! (libtorch), for any dataset in macca's format, with its variants, figures and
//! a ground-truth benchmark.
//!
//! ## The model
//!
//! With `N` agents, the joint state `s_t` (`D_s` dimensions: the `state` array,
//! or the agents' observations concatenated) and the joint action `a_t`
//! (`D_a = N * A`, agent-major):
//!
//! - **psi_g** (structure predictor, graph `dynamic`): an MLP from
//!   `(s_t, a_t, one-hot i)` to soft masks `c^{i,s->r} = sigmoid(.)` over the
//!   `D_s` state dimensions and `c^{i,a->r}` over the `D_a` action dimensions
//!   (one output layer of `D_s + D_a` logits, split). Two hidden ReLU layers of
//!   `mask_hidden` units (128; the paper preset 256).
//! - **psi_r** (individual-reward predictor): input
//!   `(c^{i,s->r} ⊙ s_t, c^{i,a->r} ⊙ a_t, one-hot i)`, three ReLU layers of
//!   `hidden` units (128; the paper preset 256), one output.
//! - Loss `L_m = E[(R_t - sum_i psi_r(..))^2] + lambda1 E[sum_i |c^{i,s->r}|_1] +
//!   lambda2 E[sum_i |c^{i,a->r}|_1]` (the L1 terms: batch mean of the per-agent
//!   sums), Adam.
//! - Inference ([`CausalModel::assign`]): masks binarised at the threshold `h`
//!   (1 where the soft mask is `>= h`) when `h_clip` is on, else the soft masks;
//!   `r_hat^i_t = psi_r(..)`.
//!
//! All agents go through psi_g and psi_r as one `[B * N, ..]` batch.
//!
//! Other implementation details the paper leaves open (configurable):
//! - inputs are standardised with the dataset's per-dimension mean and standard
//!   deviation (stored with the model), so masking a dimension sets it to its
//!   mean; psi_r's output is `b + s * net(..)` with `b` and `s` fixed from the
//!   target's mean and spread (a re-parametrisation: the loss is the paper's, in
//!   the reward's own units);
//! - graph `fixed` is one learned, time-invariant mask per agent (logits through
//!   a sigmoid, trained with the same loss) — the paper's fixed graph averages
//!   the dynamic masks over training, which this learns directly; graph `full`
//!   is every edge the action prior allows (all state dimensions and, with the
//!   default `own_actions = true`, the agent's own action; all ones with
//!   `own_actions = false`), with no sparsity term; graph `true-parents` uses a card's
//!   `true_parents` as fixed binary masks (the oracle reference of [`eval`]).
//!
//! ## Decisions taken by experiment (defaults; each can be switched back)
//!
//! Measured on the `linear` synthetic task (`examples/explore.rs`: 20,000
//! transitions, 2,000 steps of 256, psi_r and psi_g 256 wide, 1 thread); the
//! reference is the true-parents regression of [`eval`] (per-agent MSE 0.0102):
//!
//! | variant | union F1 | per-agent MSE / reference |
//! |---|---|---|
//! | soft masks, masks over the joint action (the paper's text) | 0.50 | 324 |
//! | soft masks, own-action masks | 0.50 | 156 |
//! | Bernoulli (gumbel) masks, masks over the joint action | 1.00 | 33.7 |
//! | Bernoulli (gumbel) masks, own-action masks (**default**) | 1.00 | 1.16 |
//! | default with the paper's `r_lr = 5e-2` for psi_r | 1.00 | 9.97 |
//!
//! 1. **How masks enter psi_r in training: `mask_train = "gumbel"`.** With the
//!    soft masks themselves (`"soft"`) psi_r undoes any shrinking of a mask by
//!    growing its weights, so the L1 term drives every mask towards 0 while the
//!    training fit stays good: the state masks ended at 0.02-0.05 (relevant and
//!    distractor alike), below h = 0.1, so binarised no state parent survived.
//!    `"gumbel"` trains psi_r on Bernoulli(c) draws of the masks
//!    (straight-through binary-concrete gradient), so a mask is an edge
//!    probability that psi_r cannot rescale (the paper's Figure 3 reads its
//!    masks as edge probabilities). `"straight-through"` (hard `c >= h`
//!    forward) left the dynamic masks hovering at h and fitted badly.
//! 2. **Own-action prior: `own_actions = true`.** A team reward cannot say
//!    which agent earned a reward term: moving agent j's whole reward into
//!    agent i's explains every team reward equally well with as many causal
//!    edges (exactly as many when parent sets are disjoint, fewer when they
//!    overlap), so with masks over the whole joint action the per-agent split
//!    is not identified, and training found merged splits (one agent holding
//!    several agents' parents) at union F1 1.0. Restricting agent i's action
//!    mask to its own action (the diagonal the paper's Figure 3(b) converges
//!    to) identifies the split of every reward part that involves an agent's
//!    action. A part that depends on the state alone stays ambiguous (see
//!    [`synth`]). `own_actions = false` gives the paper's literal masks.
//! 3. **Bounded logits: `max_logit = 4`** (`z -> 4 tanh(z / 4)`): edge
//!    probabilities stay in [0.018, 0.982].
//!
//! Learning rates: Adam at 1e-3 for both psi_g and psi_r. The paper's
//! `r_lr = 5e-2` for psi_r trains, but worse (team MSE 0.082 against 0.031,
//! per-agent 10x the reference); psi_g at 1e-2 already broke the dynamic masks
//! (union F1 0.5 on `nonlinear`), while the fixed graph's logits train well at
//! 1e-2 to 3e-2. Both rates are options (`lr_reward`, `lr_mask`).
//!
//! ## Structure recovery across reward shapes (the default: `preset = "robust"`)
//!
//! The paper's settings (`preset = "paper"`, [`CausalConfig::paper`]: the MSE
//! in the reward's units, the L1 term from the first step, lambda per tier,
//! 20,000 steps of 1,024, 256 wide; Table 1's MACCA cells were trained with
//! them) recover the four shipped tasks but fail on shapes real rewards take
//! ([`families`]): on `product` the masks collapsed in 4,000 steps (union F1
//! 0.00, MSE 12x the reference), and the L1 weights are tied to one reward
//! scale and one dataset size. [`CausalConfig::robust`], every tier's
//! default, changes five things, each measured on the whole benchmark
//! (`macca causal benchmark`, seed 0, 1 thread) and on CN-Expert:
//!
//! 1. **`reward_loss = "log"`**: `log MSE` instead of the MSE. A mask entry is
//!    then kept when it lowers the remaining error by more than a `lambda`
//!    fraction of itself, whatever the reward's scale: `scale-0.01` and
//!    `scale-1000` meet the targets with the same lambda, where under the MSE
//!    in reward units a lambda is tied to one scale. `"variance"` (the MSE over
//!    the target's variance) is scale-free too but prices a weak term against
//!    the whole reward's variance and dropped it (weak-3: union F1 0.75, MSE
//!    4.2x).
//! 2. **An open warm-up, `l1_warmup = 1000`, `warmup_open = true`**: psi_r
//!    first learns the whole reward on every allowed edge, then the masks
//!    train. With the warm-up drawing psi_g's masks (`warmup_open = false`),
//!    an edge whose reward part psi_r had not yet learnt closed before it
//!    could, and a closed edge (p = 0.018) is almost never drawn again: weak-3
//!    lost two agents' weak terms (union F1 0.85, MSE 3.2x), weak-10 one
//!    (0.93, 4.7x).
//! 3. **`lambda1 = lambda2 = 0.01` at `lambda_rows = 50,000` transitions,
//!    scaled by `sqrt(50,000 / T)`** on a dataset of `T` (the rate at which a
//!    lasso's penalty must shrink with the sample size), reached over
//!    `l1_ramp = 2000` steps. One fixed lambda served only one size: at 5e-3
//!    or 0.01 psi_r fitted the noise of `small`'s 10,000 transitions with every
//!    dimension (union F1 0.46), while 0.02, which fixed `small`, collapsed the
//!    masks on CN-Expert's 1,000,000 (rho_sr 0.02, team MSE 115). Scaled, `small`
//!    gets 0.022 and CN-Expert 0.0022.
//! 4. **8,000 steps of 512 with psi_r and psi_g 128 wide** (a step costs
//!    a fifth of the paper-size one at CN size; see `docs/speed.md`).
//! 5. **In a learner run** (`macca train --reward macca`) the causal model
//!    takes one step per round on the learner's batch (TCPA) or as many steps
//!    before the first round (TCB), with the warm-up and the ramp at the same
//!    fractions: 250 and 500 of 2,001 rounds ([`CausalConfig::with_steps`]).
//!
//! The tables are in `results/causal-benchmark.md` (every family meets the
//! targets) and `results/causal-benchmark-candidates.md` (the candidates, and
//! CN-Expert: team MSE 14.1 and per-agent MSE 2.50 against the true
//! individual rewards, where the paper's settings at the same size give 34.5
//! and 7.02). Two limits remain. The per-agent precision is 0.27-0.50 on the
//! benchmark (each agent's mask also keeps other agents' parents; the
//! per-agent MSE is unaffected). On CN-Expert the three agents' rows are
//! identical: each keeps every dimension but the constant communication ones
//! (the `other*` dimensions included), so CN's split comes from psi_r's agent
//! input and the own-action prior, not from distinct state masks.
//!
//! ## Modules
//! - [`config`]: [`CausalConfig`] and the paper's per-tier defaults;
//! - [`tensors`]: a dataset as tensors, shared with the learners; [`data`]: the
//!   model's view of it;
//! - [`model`]: [`CausalModel`] (train step, assign, masks: the math);
//!   [`store`]: its files;
//! - [`fit`]: the training loop and the mask report; [`fit_run`]: a fit's run
//!   directory (checkpoints, `metrics.jsonl`, `masks.json`, resumption);
//! - [`synth`]: synthetic datasets with known parents; [`families`]: the
//!   benchmark's task families and their identifiability classes;
//!   [`benchmark`]: every family fitted and scored;
//! - [`eval`]: scores against a card's `true_parents`;
//! - [`plot`]: PNG heatmaps; [`bench`]: the speed benchmark.

pub mod bench;
pub mod benchmark;
pub mod config;
pub mod data;
pub mod eval;
pub mod families;
pub mod fit;
pub mod fit_run;
pub mod model;
pub mod plot;
pub mod store;
pub mod synth;
pub mod tensors;

mod names;

pub use bench::*;
pub use config::{CausalConfig, Graph, Inputs, MaskTrain, Preset, RewardLoss, Supervision};
pub use data::{ModelDims, Prepared};
pub use eval::*;
pub use fit::{FitProgress, FitResult, MaskReport, NoProgress};
pub use fit_run::{fit, fit_on, fit_rows, resumable, resume_fit};
pub use macca_nn::set_threads;
pub use model::{CausalModel, StepMetrics};
pub use names::{action_feature_names, state_feature_names};
pub use synth::*;
pub use tensors::{discrete_action_input, DatasetTensors};

use macca_data::DataError;
use macca_envs::ErrorKind;

/// Errors of the causal model; each `Display` is one line.
#[derive(Debug, thiserror::Error)]
pub enum CausalError {
    /// Input the user supplied is wrong (exit code 2 at the CLI).
    #[error("{0}")]
    BadInput(String),
    /// The dataset cannot be read or is not valid, or a file cannot be written.
    #[error(transparent)]
    Data(#[from] DataError),
    /// A checkpoint and a dataset (or two files of a run) disagree.
    #[error("{0}")]
    Mismatch(String),
    /// A non-finite loss stopped training (the last good checkpoint is kept).
    #[error("{0}")]
    Diverged(String),
    /// An operating-system error on a file the model writes.
    #[error("{0}")]
    Io(String),
    /// The fit stopped at a checkpoint as asked (not a failure).
    #[error("{0}")]
    Interrupted(String),
    /// An error inside libtorch or the plotting library.
    #[error("{0}")]
    Internal(String),
}

impl CausalError {
    pub fn kind(&self) -> ErrorKind {
        match self {
            CausalError::BadInput(_) => ErrorKind::BadInput,
            CausalError::Data(d) => d.kind(),
            CausalError::Mismatch(_) => ErrorKind::Mismatch,
            CausalError::Diverged(_) => ErrorKind::Diverged,
            CausalError::Io(_) => ErrorKind::Write,
            CausalError::Interrupted(_) => ErrorKind::Stopped,
            CausalError::Internal(_) => ErrorKind::Internal,
        }
    }

    pub(crate) fn io(path: &std::path::Path, e: impl std::fmt::Display) -> Self {
        CausalError::Io(format!("{}: {e}", path.display()))
    }
}
