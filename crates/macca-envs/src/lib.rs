//! # macca-envs
//!
//! The multi-agent particle environments exactly as the MACCA and OMAR papers used
//! them (the fork in the OMAR repository), ported to Rust: `cn` (Cooperative
//! Navigation), `cn-sparse` (its non-additive variant), `pp` (Predator-Prey) and
//! `world`. Many environments step at once through [`BatchEnv`]; one environment
//! steps through the same code in [`SingleEnv`]. [`reference`] replays and checks
//! trajectories recorded from the Python fork.
//!
//! This crate has no neural-network dependency and writes no files.

pub mod batch;
pub mod catalog;
pub mod core;
pub mod error;
pub mod id;
pub mod limits;
pub mod reference;
pub mod rng;
pub mod scenarios;
pub mod smac;

pub use batch::{AgentPolicy, BatchEnv, RandomPolicy, SingleEnv, ZeroPolicy};
pub use error::{EnvError, ErrorKind, BUSY_EXIT, STOPPED_EXIT};
pub use id::EnvId;
pub use rng::Rng;
pub use scenarios::{Scenario, ScenarioInfo, EPISODE_LENGTH};
