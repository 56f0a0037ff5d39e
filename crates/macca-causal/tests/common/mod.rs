//! Helpers shared by this crate's integration tests.

use std::path::PathBuf;

use macca_causal::CausalConfig;

/// A small, fast configuration on the synthetic tier (its warm-up and ramp
/// shortened to a quarter of the steps each).
pub fn tiny(steps: usize) -> CausalConfig {
    CausalConfig {
        steps,
        l1_warmup: steps / 4,
        l1_ramp: steps / 4,
        batch_size: 128,
        hidden: 32,
        mask_hidden: 32,
        log_every: 10,
        checkpoint_every: 20,
        snapshots: 4,
        snapshot_rows: 256,
        ..CausalConfig::for_tier(macca_data::Tier::Synthetic)
    }
}

/// A fresh (removed) scratch path for test `name`.
pub fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("macca-causal-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}
