//! # macca-sweep
//!
//! Grids of runs: a TOML grid expands into jobs with their run directories and
//! `macca train` arguments ([`grid`]); a job knows where it stands (finished,
//! at a checkpoint, not started); the local backend runs jobs in a pool of
//! processes and records each finished run in `results.jsonl` ([`pool`]); the
//! Slurm backend runs each job as a task of one job array ([`slurm`]).

pub mod fuzzing;
pub mod grid;
pub mod pool;
pub mod slurm;

pub use grid::{Grid, Job};
pub use pool::{run_local, PoolOutcome, PoolProgress};

use macca_envs::ErrorKind;

/// Errors of a sweep; each is a one-line message.
#[derive(Debug, thiserror::Error)]
pub enum SweepError {
    #[error("{0}")]
    BadInput(String),
    #[error("{0}")]
    Write(String),
    #[error(transparent)]
    Learn(#[from] macca_learn::LearnError),
    #[error(transparent)]
    Data(#[from] macca_data::DataError),
}

impl SweepError {
    pub fn kind(&self) -> ErrorKind {
        match self {
            SweepError::BadInput(_) => ErrorKind::BadInput,
            SweepError::Write(_) => ErrorKind::Write,
            SweepError::Learn(e) => e.kind(),
            SweepError::Data(e) => e.kind(),
        }
    }
}
