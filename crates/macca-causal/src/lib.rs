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
//! Implementation details the paper leaves open (documented, configurable):
//! - inputs are standardised with the dataset's per-dimension mean and standard
//!   deviation (stored with the model), so masking a dimension sets it to its
//!   mean; psi_r's output is `b + s * net(..)` with `b` and `s` fixed from the
//!   target's mean and spread (a re-parametrisation: the loss is the paper's, in
//!   the reward's own units);
//! - graph `fixed` is one learned, time-invariant mask per agent (logits through
//!   a sigmoid, trained with the same loss) — the paper's fixed graph averages
//!   the dynamic masks over training, which this learns directly; graph `full`
//!   is all ones with no sparsity term; graph `true-parents` uses a card's
//!   `true_parents` as fixed binary masks (the oracle reference of [`eval`]).
//!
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
pub use fit::{fit, FitProgress, FitResult, MaskReport, NoProgress};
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
    /// An error inside libtorch or the plotting library.
    #[error("{0}")]
    Internal(String),
}

impl CausalError {
    /// Whether the error is the user's input (exit 2) rather than a failure of the machine.
    pub fn is_bad_input(&self) -> bool {
        !matches!(self, CausalError::Io(_) | CausalError::Internal(_))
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
