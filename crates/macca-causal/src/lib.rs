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
//!   `mask_hidden` (256) units.
//! - **psi_r** (individual-reward predictor): input
//!   `(c^{i,s->r} ⊙ s_t, c^{i,a->r} ⊙ a_t, one-hot i)`, three ReLU layers of
//!   `hidden` (256) units, one output.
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
//! ## Modules
//! ## Modules
//! - [`config`]: [`CausalConfig`] and the paper's per-tier defaults;
//! - [`model`]: [`CausalModel`] (train step, assign, masks, checkpoints);
//! - [`fit`]: training on a dataset, `metrics.jsonl`, `masks.json`;
//! - [`synth`]: synthetic datasets with known parents;
//! - [`eval`]: scores against a card's `true_parents`;
//! - [`plot`]: PNG heatmaps; [`bench`]: the speed benchmark.

pub mod bench;
pub mod config;
pub mod eval;
pub mod fit;
pub mod model;
pub mod plot;
pub mod synth;

mod data;
mod names;

pub use bench::*;
pub use config::{CausalConfig, Graph, MaskTrain, Supervision};
pub use data::Prepared;
pub use eval::*;
pub use fit::{fit, resumable, resume_fit, FitProgress, FitResult, MaskReport, NoProgress};
pub use model::{CausalModel, ModelDims, StepMetrics};
pub use names::{action_feature_names, state_feature_names};
pub use synth::*;

use macca_data::DataError;

/// Errors of the causal model; each `Display` is one line.
#[derive(Debug, thiserror::Error)]
pub enum CausalError {
    /// Input the user supplied is wrong (exit code 2 at the CLI).
    #[error("{0}")]
    BadInput(String),
    /// The dataset cannot be read or is not valid.
    #[error(transparent)]
    Data(#[from] DataError),
    /// A checkpoint and a dataset (or two files of a run) disagree.
    #[error("{0}")]
    Mismatch(String),
    /// A non-finite loss stopped training (the last good checkpoint is kept).
    #[error("{0}")]
    Diverged(String),
    /// An operating-system error.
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
    /// Whether the error is the user's input (exit 2) rather than a failure of the machine.
    pub fn is_bad_input(&self) -> bool {
        match self {
            CausalError::Io(_) | CausalError::Internal(_) | CausalError::Interrupted(_) => false,
            CausalError::Data(d) => !d.is_write_failure(),
            _ => true,
        }
    }

    pub(crate) fn io(path: &std::path::Path, e: impl std::fmt::Display) -> Self {
        CausalError::Io(format!("{}: {e}", path.display()))
    }
}

/// Sets libtorch's intra-op thread count (as `macca_nn::set_threads`).
pub fn set_threads(threads: usize) {
    tch::set_num_threads(threads.max(1) as i32);
}

/// Writes `bytes` to `path` through a temporary sibling and a rename.
pub(crate) fn write_atomic(path: &std::path::Path, bytes: &[u8]) -> Result<(), CausalError> {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let tmp = path.with_file_name(format!(".{name}.tmp-{}", std::process::id()));
    std::fs::write(&tmp, bytes).map_err(|e| CausalError::io(path, e))?;
    std::fs::rename(&tmp, path).map_err(|e| CausalError::io(path, e))
}
