//! Every environment's behaviour defaults and where its shipped policies are.

use std::path::{Path, PathBuf};

use macca_envs::EnvId;

use crate::matd3::Matd3Config;

/// The behaviour-training defaults of `env` (the shipped policies were trained
/// with these): four update rounds per 100 transitions (MADDPG-PyTorch: one);
/// 1M transitions for `cn`, 500k for `pp` and `world`, whose prey is frozen from
/// the start at its random initial network while only the predators learn.
pub fn default_config(env: EnvId, seed: u64) -> Matd3Config {
    let mut c = Matd3Config {
        seed,
        ..Matd3Config::default()
    };
    c.steps_per_update = 25;
    c.transitions = if env.base() == EnvId::Cn { 1_000_000 } else { 500_000 };
    if env.has_prey() {
        c.prey_freeze_at = Some(0);
    }
    c
}

/// The shipped behaviour policies of `env` (`cn-sparse` uses `cn`'s):
/// `assets/behaviour/ENV` under the working directory when it is a checkout,
/// else the checkout this binary was built from.
pub fn shipped_policies(env: EnvId) -> PathBuf {
    let rel = Path::new("assets/behaviour").join(env.base().as_str());
    if rel.exists() {
        return rel;
    }
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../assets/behaviour")
        .join(env.base().as_str())
}
