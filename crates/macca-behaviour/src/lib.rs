//! # macca-behaviour
//!
//! The stage that makes datasets: behaviour policies trained online
//! ([`matd3`]: MATD3, as OMAR produced its data; [`qmix`]: QMIX for the SMAC
//! maps, whose tiers [`smac_tiers`] chooses), the checkpoints of the four
//! dataset tiers and the shipped policies ([`tiers`]), and the policies that
//! run in the simulator: actors with exploration noise, the frozen prey of
//! `pp` and `world`, evaluation rollouts ([`policy`]), with every
//! environment's defaults ([`defaults`]), and one vectorised interface over
//! every simulator ([`vec_env`]).

pub mod defaults;
pub mod discrete;
pub mod episode_log;
pub mod matd3;
pub mod policy;
pub mod qmix;
pub mod smac_tiers;
pub mod tiers;
pub mod vec_env;

pub use defaults::{default_config, matd3_unused, resolve_matd3, resolve_qmix, shipped_policies};
pub use matd3::{Matd3Config, Progress};
pub use policy::{evaluate, ActorPolicy};
pub use tiers::{eval_env, train_behaviour, Behaviour};
pub use vec_env::{rollout, ActionSpec, EnvSpec, Prey, Rollout, VecEnv};

use macca_envs::ErrorKind;

/// Errors of the behaviour stage; each is a one-line message.
#[derive(Debug, thiserror::Error)]
pub enum BehaviourError {
    /// Input the user supplied is wrong.
    #[error("{0}")]
    BadInput(String),
    /// Training produced a non-finite loss, or a re-run did not reproduce its record.
    #[error("{0}")]
    Diverged(String),
    /// An error inside libtorch.
    #[error("{0}")]
    Internal(String),
    /// A job stopped at a checkpoint as asked; the message says how to resume.
    #[error("{0}")]
    Interrupted(String),
    #[error(transparent)]
    Env(#[from] macca_envs::EnvError),
    #[error(transparent)]
    Data(#[from] macca_data::DataError),
}

/// An I/O failure on `p`, as bad input naming the file.
pub(crate) fn io_err(p: &std::path::Path, e: std::io::Error) -> BehaviourError {
    BehaviourError::BadInput(format!("{}: {e}", p.display()))
}

impl BehaviourError {
    pub fn kind(&self) -> ErrorKind {
        match self {
            BehaviourError::BadInput(_) => ErrorKind::BadInput,
            BehaviourError::Diverged(_) => ErrorKind::Diverged,
            BehaviourError::Internal(_) => ErrorKind::Internal,
            BehaviourError::Interrupted(_) => ErrorKind::Stopped,
            BehaviourError::Env(e) => e.kind(),
            BehaviourError::Data(e) => e.kind(),
        }
    }
}
