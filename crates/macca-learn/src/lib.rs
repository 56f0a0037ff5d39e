//! # macca-learn
//!
//! Offline multi-agent learners for continuous actions — I-CQL ([`icql`]), OMAR
//! ([`omar`]) and MA-ICQ ([`maicq`]), one file each — trained on the team
//! reward, on the dataset's true individual rewards (oracle), or on the
//! individual rewards the MACCA causal model assigns ([`rewards`]), with one
//! training driver for all of them ([`run`]) that evaluates in the batched
//! simulator, checkpoints ([`checkpoint`]) and resumes exactly, and the records
//! a run leaves ([`records`]). The plumbing the learners share (actors and twin
//! critics with targets and optimisers, loss terms) is in [`plumbing`].
//!
//! All agents of a learner are batched: agent `i`'s networks are group `i` of
//! one [`macca_nn::nets::GroupMlp`], so an update round is a few large tensor
//! operations, and each agent's loss, gradient clip and Adam state are its own.

pub mod checkpoint;
pub mod config;
pub mod data;
pub mod discrete;
pub mod icql;
pub mod learner;
pub mod maicq;
pub mod omar;
pub mod phases;
pub mod plumbing;
pub mod records;
pub mod rewards;
pub mod run;

pub use config::{Algo, Flags, RewardMode, Schedule, TrainConfig};
pub use data::OfflineData;
pub use records::{EvalRow, RunConfig, RunSummary};
pub use run::{train, RunOptions, TrainProgress};

use macca_envs::ErrorKind;

/// Errors of the learners; each is a one-line message.
#[derive(Debug, thiserror::Error)]
pub enum LearnError {
    /// Input the user supplied is wrong (exit code 2 at the CLI).
    #[error("{0}")]
    BadInput(String),
    /// A checkpoint or run directory does not match what was asked.
    #[error("{0}")]
    Mismatch(String),
    /// A file of the run could not be written.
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
    Behaviour(#[from] macca_behaviour::BehaviourError),
    #[error(transparent)]
    Env(#[from] macca_envs::EnvError),
}

impl LearnError {
    pub(crate) fn io(path: &std::path::Path, e: impl std::fmt::Display) -> LearnError {
        LearnError::Io(format!("{}: {e}", path.display()))
    }

    pub fn kind(&self) -> ErrorKind {
        match self {
            LearnError::BadInput(_) => ErrorKind::BadInput,
            LearnError::Mismatch(_) => ErrorKind::Mismatch,
            LearnError::Io(_) => ErrorKind::Write,
            LearnError::Diverged(_) => ErrorKind::Diverged,
            LearnError::Interrupted(_) => ErrorKind::Stopped,
            LearnError::Data(e) => e.kind(),
            LearnError::Causal(e) => e.kind(),
            LearnError::Behaviour(e) => e.kind(),
            LearnError::Env(e) => e.kind(),
        }
    }
}
