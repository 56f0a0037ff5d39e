//! # macca-learn
//!
//! Offline multi-agent learners for continuous actions — I-CQL ([`icql`]), OMAR
//! ([`omar`]) and MA-ICQ ([`maicq`]), one file each — trained on the team
//! reward, on the dataset's true individual rewards (oracle), or on the
//! individual rewards the MACCA causal model assigns ([`rewards`]), with runs
//! that evaluate in the batched simulator, checkpoint and resume exactly
//! ([`run`]), and the paper's tables ([`table`]) and ablations ([`ablation`]).
//!
//! All agents of a learner are batched: agent `i`'s networks are group `i` of
//! one [`macca_nn::nets::GroupMlp`], so an update round is a few large tensor
//! operations, and each agent's loss, gradient clip and Adam state are its own.

pub mod ablation;
pub mod common;
pub mod config;
pub mod data;
pub mod icql;
pub mod maicq;
pub mod omar;
pub mod plot;
pub mod rewards;
pub mod run;
pub mod table;

pub use config::{Algo, RewardMode, Schedule, TrainConfig};
pub use run::{train, RunSummary, TrainProgress};

/// Errors of the learners; each is a one-line message.
#[derive(Debug, thiserror::Error)]
pub enum LearnError {
    /// Input the user supplied is wrong (exit code 2 at the CLI).
    #[error("{0}")]
    BadInput(String),
    /// A checkpoint or run directory does not match what was asked.
    #[error("{0}")]
    Mismatch(String),
    #[error("{0}")]
    Io(String),
    #[error("{0}")]
    Diverged(String),
    /// A run stopped early on purpose, leaving a checkpoint to resume from.
    #[error("{0}")]
    Interrupted(String),
    #[error(transparent)]
    Data(#[from] macca_data::DataError),
    #[error(transparent)]
    Causal(#[from] macca_causal::CausalError),
    #[error(transparent)]
    Nn(#[from] macca_nn::NnError),
    #[error(transparent)]
    Env(#[from] macca_envs::EnvError),
}

impl LearnError {
    pub fn io(path: &std::path::Path, e: impl std::fmt::Display) -> LearnError {
        LearnError::Io(format!("{}: {e}", path.display()))
    }

    /// Whether the user's input caused it (exit code 2).
    pub fn is_bad_input(&self) -> bool {
        match self {
            LearnError::BadInput(_) | LearnError::Mismatch(_) => true,
            LearnError::Data(e) => !e.is_write_failure(),
            LearnError::Env(e) => !e.is_write_failure(),
            LearnError::Causal(e) => {
                matches!(
                    e,
                    macca_causal::CausalError::BadInput(_) | macca_causal::CausalError::Mismatch(_)
                ) || matches!(e, macca_causal::CausalError::Data(d) if !d.is_write_failure())
            }
            LearnError::Nn(e) => match e {
                macca_nn::NnError::BadInput(_) => true,
                macca_nn::NnError::Env(e) => !e.is_write_failure(),
                _ => false,
            },
            _ => false,
        }
    }
}
