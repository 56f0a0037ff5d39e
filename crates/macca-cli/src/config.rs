//! The configuration options of every command that trains something; the
//! resolution (defaults, then the TOML file, then each `--set`) is
//! `macca_data::settings`'.

use anyhow::Result;
use serde::{de::DeserializeOwned, Serialize};

/// `--config`, `--set`, `--threads`.
#[derive(clap::Args, Clone, Debug)]
pub(crate) struct Options {
    /// TOML file of options (defaults: the command's own; every run saves the resolved configuration).
    #[arg(long)]
    pub config: Option<std::path::PathBuf>,
    /// Override one option by its key in the saved configuration, e.g. `--set seed=1`
    /// (train: `--set rounds=500`, `--set causal.lambda1=0.01`; causal fit: `--set steps=5000`).
    /// An option the run would not use is refused.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub sets: Vec<String>,
    /// libtorch threads (results are reproducible for a fixed count).
    #[arg(long, default_value_t = 1, value_parser = threads_arg)]
    pub threads: usize,
}

impl Options {
    /// `defaults`, then `--config`, then each `--set`.
    pub(crate) fn resolve<T: Serialize + DeserializeOwned>(&self, defaults: T) -> Result<T> {
        Ok(macca_data::settings::resolve(
            defaults,
            self.config.as_deref(),
            &self.sets,
        )?)
    }

    /// Sets libtorch's thread count to `--threads`, refusing 0 and more than
    /// the machine can run.
    pub(crate) fn set_threads(&self) -> Result<()> {
        macca_envs::limits::check_threads("--threads", self.threads).map_err(crate::bad_input)?;
        macca_nn::set_threads(self.threads);
        Ok(())
    }
}

/// clap's parser of a count that must be at least 1 (`--stop-after`: 0 would
/// stop before the first step).
pub(crate) fn at_least_one(s: &str) -> std::result::Result<usize, String> {
    match s.parse::<usize>() {
        Ok(0) => Err("expected at least 1 (0 would stop before the first step)".into()),
        Ok(n) => Ok(n),
        Err(_) => Err(format!("expected a whole number, got '{s}'")),
    }
}

/// clap's parser of every `--threads`: a count from 1 to what the machine can
/// run ([`macca_envs::limits::max_threads`]).
pub(crate) fn threads_arg(s: &str) -> std::result::Result<usize, String> {
    let n: usize = s
        .parse()
        .map_err(|_| format!("expected a whole number of threads, got '{s}'"))?;
    macca_envs::limits::check_threads("--threads", n).map_err(|e| {
        let m = e.to_string();
        m.strip_prefix("--threads: ").unwrap_or(&m).to_string()
    })?;
    Ok(n)
}
