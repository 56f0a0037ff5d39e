//! # macca-data
//!
//! Offline datasets of cooperative multi-agent transitions, as macca's causal
//! model and offline learners read them.
//!
//! ## The format (`macca-dataset`, version 1)
//!
//! A dataset is a directory holding `card.json` (a [`Card`]) and `data.npz`
//! (numpy's zip of `.npy` arrays, readable with `numpy.load`). With `T`
//! transitions in time order (episodes contiguous), `N` agents, `O` the largest
//! observation size (smaller observations zero-padded; true sizes in the card),
//! `A` the action size and `S` the state size:
//!
//! | array | dtype | shape | |
//! |---|---|---|---|
//! | `obs`, `next_obs` | float32 | `[T, N, O]` | required |
//! | `actions` | float32 | `[T, N, A]` | required |
//! | `team_reward` | float32 | `[T]` | required |
//! | `individual_rewards` | float32 | `[T, N]` | optional; ground truth for evaluation only |
//! | `terminals`, `truncations` | uint8 | `[T]` | required; 0 or 1; an episode ends where either is 1 |
//! | `state`, `next_state` | float32 | `[T, S]` | optional, both or neither |
//!
//! Without `state`, the joint state is the concatenation of the agents'
//! true-size observations ([`Dataset::joint_state`]).
//!
//! ## Version 2: discrete, episodic data (the SMAC maps)
//!
//! The card's `action_space` is `{"kind": "discrete", "dim": 1, "low": 0,
//! "high": n - 1, "n": n}` and its `version` 2; `actions` are int64 action
//! indices `[T, N]` (int32 is read too), and three arrays join ([`Discrete`]):
//!
//! | array | dtype | shape | |
//! |---|---|---|---|
//! | `avail_actions`, `next_avail_actions` | uint8 | `[T, N, n]` | required; 0 or 1 |
//! | `battle_won` | uint8 | `[episodes]` | required by the metric `win_rate` |
//!
//! Every action was available in its step; every agent has an available
//! action at every step; only an episode that ends in a terminal is won. On
//! a `smac:MAP` card the sizes are the map's ([`smac`] collects them; [`cfcql`]
//! reads and writes the CFCQL/MACCA `.h5` layout).
//!
//! Strict rules, checked by [`Dataset::validate`] and [`Dataset::load`]:
//! - every value finite; padding beyond an agent's observation size exactly 0;
//! - no array other than those above (a misspelt optional array is an error,
//!   not silently absent);
//! - the last transition ends an episode; no episode longer than the card's
//!   `episode_length`; the card's `episodes` equals the number of episode ends;
//! - the card's return statistics agree with the arrays (relative tolerance
//!   1e-4), so a card cannot describe other data;
//! - the tier is a [`Tier`] (`random`, `medium-replay`, `medium`,
//!   `expert`, `synthetic`);
//! - for the built-in environments (`cn`, `cn-sparse`, `pp`, `world`) the card
//!   agrees with the simulator: agents, observation sizes, action space, metric.
//!
//! `data.npz` entries are written uncompressed (zip "stored", as `numpy.savez`
//! does); stored and deflated entries (`numpy.savez_compressed`) are read.
//! Arrays must be C-ordered; float32 arrays may be either byte order.
//!
//! The crate also holds the plumbing every long job shares: files and
//! directories written atomically ([`store`]), the run directory's
//! fresh / resume / finished rule ([`rundir`]) and settings with `--set`
//! overrides ([`settings`]).
//!
//! This crate has no neural-network dependency.

pub mod card;
pub mod cfcql;
pub mod collect;
pub mod dataset;
pub mod error;
#[doc(hidden)]
pub mod fuzzing;
pub mod lock;
pub mod npy;
pub mod omar;
pub mod rundir;
pub mod settings;
pub mod smac;
pub mod stats;
pub mod store;

pub use card::{
    ActionSpace, Card, Identifiability, Metric, ReferenceScores, ReturnStats, Returns, Tier, TrueParents, FORMAT_NAME,
    FORMAT_VERSION, FORMAT_VERSION_DISCRETE,
};
pub use collect::{card_for, collect, CollectMeta};
pub use dataset::{joint_state, joint_state_into, Arrays, Dataset, Discrete, Streamed, STREAMABLE};
pub use error::DataError;
pub use lock::DirLock;
pub use macca_envs::{EnvId, ErrorKind};
pub use omar::{export_omar, import_omar, ImportOptions};
pub use rundir::{RunLayout, RunState};
pub use stats::{episode_ranges, normalised_score, EpisodeReturns};
pub use store::{replace_dir, write_atomic, write_dir_atomically};

/// The version of macca that wrote a dataset (recorded in its card).
pub const MACCA_VERSION: &str = env!("CARGO_PKG_VERSION");
