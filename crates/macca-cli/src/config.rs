//! The configuration options of every command that trains something; the
//! resolution (defaults, then the TOML file, then each `--set`) is
//! `macca_data::settings`'.

use anyhow::Result;
use serde::{de::DeserializeOwned, Serialize};

/// `--config`, `--set`, `--threads`.
#[derive(clap::Args, Clone, Debug)]
pub struct Options {
    /// TOML file of options (defaults: the command's own; every run saves the resolved configuration).
    #[arg(long)]
    pub config: Option<std::path::PathBuf>,
    /// Override one option, e.g. `--set seed=1` or `--set causal.steps=5000`.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub sets: Vec<String>,
    /// libtorch threads (results are reproducible for a fixed count).
    #[arg(long, default_value_t = 1)]
    pub threads: usize,
}

impl Options {
    /// `defaults`, then `--config`, then each `--set`.
    pub fn resolve<T: Serialize + DeserializeOwned>(&self, defaults: T) -> Result<T> {
        Ok(macca_data::settings::resolve(
            defaults,
            self.config.as_deref(),
            &self.sets,
        )?)
    }

    /// Sets libtorch's thread count to `--threads`, refusing 0.
    pub fn set_threads(&self) -> Result<()> {
        if self.threads == 0 {
            return Err(crate::bad_input("--threads: expected at least 1"));
        }
        macca_nn::set_threads(self.threads);
        Ok(())
    }
}
