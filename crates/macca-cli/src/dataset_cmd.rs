//! `macca dataset ...`: describe, validate and convert offline datasets.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Result;
use clap::Subcommand;
use macca_data::{export_omar, import_omar, Dataset, ImportOptions, ReturnStats};

use crate::bad_input;

#[derive(Subcommand)]
pub(crate) enum DatasetCommand {
    /// Validates a dataset and prints its card with statistics computed from the arrays.
    Info {
        /// Dataset directory (card.json and data.npz).
        dir: PathBuf,
    },
    /// Writes a dataset in another layout (omar: OMAR's obs_i/acs_i/rews_i/next_obs_i/dones_i.npy;
    /// cfcql: the CFCQL/MACCA SMAC .h5 file).
    Export {
        /// Output layout: omar or cfcql.
        #[arg(long)]
        format: String,
        /// Dataset directory to read.
        dir: PathBuf,
        /// Directory to create (cfcql: the .h5 file).
        out: PathBuf,
        /// Replace `out` if it exists.
        #[arg(long)]
        overwrite: bool,
    },
    /// Reads a dataset in another layout (omar, or cfcql: a CFCQL/MACCA SMAC .h5
    /// file) and writes it as a macca dataset.
    Import {
        /// Input layout: omar or cfcql.
        #[arg(long)]
        format: String,
        /// Directory to read (cfcql: the .h5 file, named <map>_<quality>.h5).
        dir: PathBuf,
        /// Dataset directory to create.
        out: PathBuf,
        /// Environment id (cn, cn-sparse, pp, world, or any name for foreign data);
        /// default: from macca_export.json, else inferred from the observation sizes.
        #[arg(long)]
        env: Option<String>,
        /// Tier (random, medium-replay, medium, expert, synthetic); default: from
        /// macca_export.json, else the parent directory's name.
        #[arg(long)]
        tier: Option<String>,
        /// Seed; default: from macca_export.json, else N of a seed_N_data directory.
        #[arg(long)]
        seed: Option<u64>,
        /// cfcql: the SMAC map (default: from the file name <map>_<quality>.h5).
        #[arg(long)]
        map: Option<String>,
        /// Replace `out` if it exists.
        #[arg(long)]
        overwrite: bool,
    },
}

pub(crate) fn run(cmd: DatasetCommand) -> Result<ExitCode> {
    match cmd {
        DatasetCommand::Info { dir } => info(&dir),
        DatasetCommand::Export {
            format,
            dir,
            out,
            overwrite,
        } => {
            check_format(&format)?;
            let ds = Dataset::load(&dir)?;
            if format == "cfcql" {
                macca_data::cfcql::export_cfcql(&ds, &out, overwrite)?;
                say!(
                    "exported {} episodes ({} transitions, {} agents) to {} (CFCQL layout: [episodes, {}, ...]; \
                     timeouts as terminated, probs 0)",
                    ds.card.episodes,
                    ds.len(),
                    ds.n_agents(),
                    out.display(),
                    ds.card.episode_length + 1
                );
                return Ok(ExitCode::SUCCESS);
            }
            export_omar(&ds, &out, overwrite)?;
            let rews = if ds.individual_rewards.is_some() {
                "agent i's individual reward"
            } else {
                "the team reward"
            };
            say!(
                "exported {} transitions of {} agents to {} (OMAR layout, float32; rews_i = {rews}; dones_i = terminals)",
                ds.len(),
                ds.n_agents(),
                out.display()
            );
            Ok(ExitCode::SUCCESS)
        }
        DatasetCommand::Import {
            format,
            dir,
            out,
            env,
            tier,
            seed,
            map,
            overwrite,
        } => {
            check_format(&format)?;
            let ds = if format == "cfcql" {
                if env.is_some() {
                    return Err(bad_input("--env: not for --format cfcql (use --map)"));
                }
                let opts = macca_data::cfcql::CfcqlImport { map, tier, seed };
                macca_data::cfcql::import_cfcql(&dir, &opts)?
            } else {
                if map.is_some() {
                    return Err(bad_input("--map: only for --format cfcql"));
                }
                import_omar(&dir, &ImportOptions { env, tier, seed })?
            };
            ds.save(&out, overwrite)?;
            let c = &ds.card;
            say!(
                "imported {} transitions ({} episodes, {} agents) as env '{}', tier '{}' into {}",
                c.transitions,
                c.episodes,
                c.n_agents,
                c.env,
                c.tier,
                out.display()
            );
            Ok(ExitCode::SUCCESS)
        }
    }
}

fn check_format(format: &str) -> Result<()> {
    if format != "omar" && format != "cfcql" {
        return Err(bad_input(format!("--format: expected omar or cfcql, got '{format}'")));
    }
    Ok(())
}

fn stats_line(s: &ReturnStats) -> String {
    format!(
        "mean {:.4}, std {:.4}, min {:.4}, max {:.4}",
        s.mean, s.std, s.min, s.max
    )
}

fn info(dir: &Path) -> Result<ExitCode> {
    let ds = Dataset::load(dir)?;
    let c = &ds.card;
    let returns = ds.episode_returns();
    let computed = returns.stats();
    let (lo, hi) = (
        returns.lengths.iter().min().copied().unwrap_or(0),
        returns.lengths.iter().max().copied().unwrap_or(0),
    );
    let a = &c.action_space;
    say!("dataset: {}", dir.display());
    say!(
        "format: {} version {} (written by macca {})",
        c.format,
        c.version,
        c.macca_version
    );
    let seed = c.seed.map_or("none".to_string(), |s| s.to_string());
    say!("env: {}   tier: {}   seed: {seed}", c.env, c.tier);
    say!(
        "agents: {}   observation sizes: {:?} (arrays padded to {})",
        c.n_agents,
        c.obs_dims,
        c.obs_width()
    );
    match a.n_discrete() {
        Some(n) => say!("actions: discrete, one of {n} per agent (int64 indices; available actions recorded)"),
        None => say!("actions: {} {} per agent in [{}, {}]", a.kind, a.dim, a.low, a.high),
    }
    match c.state_dim {
        Some(s) => say!("state: {s} dimensions (arrays 'state', 'next_state')"),
        None => say!(
            "state: none (joint state = the concatenated observations, {} dimensions)",
            c.joint_state_dim()
        ),
    }
    say!(
        "transitions: {}   episodes: {} (lengths {lo}..={hi}, limit {})",
        c.transitions,
        c.episodes,
        c.episode_length
    );
    let ends = |v: &[u8]| v.iter().filter(|&&x| x != 0).count();
    say!(
        "episode ends: {} terminals, {} truncations",
        ends(&ds.terminals),
        ends(&ds.truncations)
    );
    match ds.discrete.as_ref().map(|d| d.battle_won.as_deref()) {
        Some(Some(w)) => {
            let won = w.iter().filter(|&&x| x != 0).count();
            say!(
                "battles: {won} of {} won (win rate {:.3})",
                w.len(),
                won as f64 / w.len().max(1) as f64
            );
        }
        Some(None) => say!("battles: outcomes not recorded (no battle_won array)"),
        None => {}
    }
    say!("team reward: {}", c.team_reward);
    say!(
        "individual rewards: {}",
        if ds.individual_rewards.is_some() {
            "present (ground truth for evaluation only)"
        } else {
            "absent"
        }
    );
    say!("behaviour policy: {}", c.behaviour_policy);
    say!("metric: {}", c.metric.name());
    say!("returns on the metric: {}", stats_line(&computed.metric));
    say!("returns on the team reward: {}", stats_line(&computed.team));
    let r = &c.reference_scores;
    let show = |v: Option<f64>| v.map_or("unknown".to_string(), |v| format!("{v}"));
    match c.normalise(computed.metric.mean) {
        Some(n) => say!(
            "reference scores: random {}, expert {}; normalised mean return: {n:.2}",
            show(r.random),
            show(r.expert)
        ),
        None => say!("reference scores: random {}, expert {}", show(r.random), show(r.expert)),
    }
    if let Some(tp) = &c.true_parents {
        let count = |l: &[Vec<usize>]| l.iter().map(Vec::len).collect::<Vec<_>>();
        say!(
            "true parents: state {:?}, action {:?} (per agent)",
            count(&tp.state),
            count(&tp.action)
        );
    }
    if !c.extra.is_empty() {
        let keys: Vec<&str> = c.extra.keys().map(String::as_str).collect();
        say!("extra: {}", keys.join(", "));
    }
    say!("validation: ok");
    Ok(ExitCode::SUCCESS)
}
