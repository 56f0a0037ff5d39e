//! # macca-nn
//!
//! The neural parts of macca on tch (libtorch 2.11): networks batched over agents,
//! behaviour policies and their online trainer.

pub mod actors;
pub mod behaviour;
pub mod matd3;
pub mod nets;

/// Errors of the neural-network crate; each is a one-line message.
#[derive(Debug, thiserror::Error)]
pub enum NnError {
    /// Input the user supplied is wrong (exit code 2 at the CLI).
    #[error("{0}")]
    BadInput(String),
    #[error("{0}")]
    Io(String),
    #[error(transparent)]
    Env(#[from] macca_envs::EnvError),
    #[error("{0}")]
    Diverged(String),
}

/// Sets libtorch's intra-op thread count (call once, early).
pub fn set_threads(threads: usize) {
    tch::set_num_threads(threads.max(1) as i32);
}
