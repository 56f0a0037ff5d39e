//! Every environment's behaviour defaults and where its shipped policies are.

use std::path::{Path, PathBuf};

use macca_envs::smac::SmacMap;
use macca_envs::EnvId;

use crate::matd3::Matd3Config;
use crate::qmix::QmixConfig;
use crate::BehaviourError;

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

/// Why MATD3 option `key` would change nothing in a training of `env`.
pub fn matd3_unused(env: EnvId, key: &str) -> Option<String> {
    (key == "prey_freeze_at" && !env.has_prey()).then(|| format!("only for the scenarios with prey ({env} has none)"))
}

/// The options of a behaviour training: `defaults` of the seed of `--seed`
/// (`seed`, else the file's or a `--set`'s, else 0), then the TOML `file`,
/// then the `sets`; an option `unused` says would change nothing is refused.
fn resolve_seeded<T: serde::Serialize + serde::de::DeserializeOwned + Clone>(
    seed: Option<u64>,
    file: Option<&Path>,
    sets: &[String],
    defaults: impl FnOnce(u64) -> T,
    unused: impl Fn(&T, &str) -> Option<String>,
) -> Result<T, BehaviourError> {
    let seed = macca_data::settings::flag_or_setting(seed, "--seed", "seed", file, sets)?.unwrap_or(0);
    let base = defaults(seed);
    let cfg = macca_data::settings::resolve(base.clone(), file, sets)?;
    macca_data::settings::refuse_unused(&base, file, sets, |k| unused(&cfg, k))?;
    Ok(cfg)
}

/// The MATD3 options of `macca behaviour train --env ENV` (`env`'s defaults).
pub fn resolve_matd3(
    env: EnvId,
    seed: Option<u64>,
    file: Option<&Path>,
    sets: &[String],
) -> Result<Matd3Config, BehaviourError> {
    resolve_seeded(
        seed,
        file,
        sets,
        |s| default_config(env, s),
        |_, k| matd3_unused(env, k),
    )
}

/// The QMIX options of `macca behaviour train --env smac:MAP` (PyMARL2's
/// settings for `map`), checked.
pub fn resolve_qmix(
    map: SmacMap,
    seed: Option<u64>,
    file: Option<&Path>,
    sets: &[String],
) -> Result<QmixConfig, BehaviourError> {
    let defaults = |seed| QmixConfig {
        seed,
        ..QmixConfig::for_map(map)
    };
    let cfg = resolve_seeded(seed, file, sets, defaults, |c: &QmixConfig, k| c.unused(k))?;
    cfg.check()?;
    Ok(cfg)
}
