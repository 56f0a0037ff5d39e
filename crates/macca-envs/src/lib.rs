//! # macca-envs
//!
//! The multi-agent particle environments exactly as the MACCA and OMAR papers used
//! them (the fork in the OMAR repository), ported to Rust: `cn` (Cooperative
//! Navigation), `cn-sparse` (its non-additive variant), `pp` (Predator-Prey) and
//! `world`. Many environments step at once through [`BatchEnv`]; one environment
//! steps through the same code in [`SingleEnv`]. [`reference`] replays and checks
//! trajectories recorded from the Python fork.
//!
//! This crate has no neural-network dependency.

pub mod batch;
pub mod core;
pub mod io;
pub mod reference;
pub mod rng;
pub mod scenarios;

pub use batch::{AgentPolicy, BatchEnv, RandomPolicy, SingleEnv, ZeroPolicy};
pub use rng::Rng;
pub use scenarios::{Scenario, ScenarioInfo, EPISODE_LENGTH};

/// Errors of the environments; every one is a user-facing, one-line message.
#[derive(Debug, thiserror::Error)]
pub enum EnvError {
    #[error("unknown scenario '{0}' (expected one of: cn, cn-sparse, pp, world)")]
    UnknownScenario(String),
    #[error("actions: expected {expected} values ([{envs} envs, {agents} agents, 2]), got {got}")]
    ActionShape {
        expected: usize,
        envs: usize,
        agents: usize,
        got: usize,
    },
    #[error("actions: value at index {0} is not finite ({1})")]
    NonFiniteAction(usize, f32),
    #[error("{0}")]
    Invalid(String),
    #[error("{path}: {msg}")]
    Reference { path: String, msg: String },
    #[error("{path}: {source}")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
    /// Writing an output failed (disk full, no permission): not the input's fault.
    #[error("{path}: cannot write: {source}")]
    Write {
        path: String,
        #[source]
        source: std::io::Error,
    },
}

impl EnvError {
    /// Whether this is a failure to write an output rather than bad input.
    pub fn is_write_failure(&self) -> bool {
        matches!(self, EnvError::Write { .. })
    }
}
