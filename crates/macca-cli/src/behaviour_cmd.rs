//! `macca behaviour train` and `macca collect`: behaviour policies and the four
//! dataset tiers.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Result;
use clap::{Args, Subcommand};
use macca_envs::{Scenario, EPISODE_LENGTH};
use macca_nn::behaviour::{train_behaviour, Behaviour};
use macca_nn::matd3::Matd3Config;

use crate::progress::{bar, TrainBar};
use crate::{bad_input, config};

#[derive(Subcommand)]
pub enum BehaviourCommand {
    /// Trains behaviour policies online (MATD3) and chooses the tier checkpoints.
    Train {
        #[arg(long)]
        env: String,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Directory for behaviour.json and the actors (safetensors).
        #[arg(long)]
        out: PathBuf,
        #[command(flatten)]
        options: config::Options,
    },
}

/// The behaviour defaults of an environment.
pub fn default_config(env: &str, seed: u64) -> Matd3Config {
    let mut c = Matd3Config {
        seed,
        ..Matd3Config::default()
    };
    // Four update rounds per 100 transitions (MADDPG-PyTorch: one); see the README.
    c.steps_per_update = 25;
    c.transitions = if env == "cn" { 1_000_000 } else { 500_000 };
    // pp and world: the prey is frozen from the start (at its random initial
    // network) and only the predators learn; see the README for why.
    if matches!(env, "pp" | "world") {
        c.prey_freeze_at = Some(0);
    }
    c
}

pub fn run(cmd: BehaviourCommand) -> Result<ExitCode> {
    match cmd {
        BehaviourCommand::Train {
            env,
            seed,
            out,
            options,
        } => {
            let scn = Scenario::from_id(&env)?;
            let cfg = options.resolve(default_config(scn.id(), seed))?;
            // The new policies replace `out` whole: refuse a directory that holds anything else.
            let non_empty = std::fs::read_dir(&out).is_ok_and(|mut d| d.next().is_some());
            if non_empty && !out.join("behaviour.json").is_file() {
                return Err(bad_input(format!(
                    "{}: exists, is not empty and holds no behaviour.json (expected a new, empty or behaviour \
                     directory, which is replaced)",
                    out.display()
                )));
            }
            let pb = bar(cfg.transitions as u64, "transitions");
            let mut progress = TrainBar { pb, quiet: false };
            let b = train_behaviour(scn.id(), &cfg, options.threads, &mut progress)?;
            progress.pb.finish_and_clear();
            // Written whole: a fresh sibling, renamed over `out` once complete.
            macca_data::write_dir_atomically(&out, true, |dir| -> Result<()> {
                b.save(dir)?;
                macca_envs::io::write_atomic(&dir.join("config.toml"), config::to_toml(&cfg)?.as_bytes())?;
                Ok(())
            })?;
            let r = &b.record;
            say!(
                "behaviour {}: random {:.2}, medium {:.2} (at {} transitions, target {:.2}), expert {:.2}; {:.0} s; written to {}",
                r.env,
                r.random.ret,
                r.medium.ret,
                r.medium.transitions,
                r.medium_target,
                r.expert.ret,
                r.seconds,
                out.display()
            );
            Ok(ExitCode::SUCCESS)
        }
    }
}

#[derive(Args)]
pub struct CollectArgs {
    #[arg(long)]
    env: String,
    /// random, medium-replay, medium or expert.
    #[arg(long)]
    tier: String,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Transitions to collect (rounded up to whole 25-step episodes); ignored for
    /// medium-replay, whose size is the training buffer's up to Medium.
    #[arg(long, default_value_t = 1_000_000)]
    transitions: usize,
    /// Dataset directory to create.
    #[arg(long)]
    out: PathBuf,
    /// Behaviour policies (default: the shipped ones, assets/behaviour/<env>).
    #[arg(long)]
    policies: Option<PathBuf>,
    /// Gaussian exploration noise added to the behaviour actions.
    #[arg(long, default_value_t = 0.1)]
    noise: f32,
    /// Replace `out` if it exists.
    #[arg(long)]
    overwrite: bool,
    /// Threads stepping the environments.
    #[arg(long, default_value_t = 2)]
    threads: usize,
}

/// The shipped behaviour policies of `env` (`cn-sparse` uses `cn`'s).
pub fn shipped_policies(env: &str) -> PathBuf {
    let base = if env == "cn-sparse" { "cn" } else { env };
    let rel = Path::new("assets/behaviour").join(base);
    if rel.exists() {
        return rel;
    }
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../assets/behaviour")
        .join(base)
}

/// Collects `transitions` of `tier` with the shipped policies into `out` (replacing it).
pub fn collect_into(env: &str, tier: &str, transitions: usize, seed: u64, out: &Path) -> Result<()> {
    collect(CollectArgs {
        env: env.into(),
        tier: tier.into(),
        seed,
        transitions,
        out: out.to_path_buf(),
        policies: None,
        noise: 0.1,
        overwrite: true,
        threads: 2,
    })
    .map(|_| ())
}

pub fn collect(a: CollectArgs) -> Result<ExitCode> {
    let scn = Scenario::from_id(&a.env)?;
    if !["random", "medium-replay", "medium", "expert"].contains(&a.tier.as_str()) {
        return Err(bad_input(format!(
            "--tier: unknown tier '{}' (expected random, medium-replay, medium or expert)",
            a.tier
        )));
    }
    if a.tier == "medium-replay" && scn.id() == "cn-sparse" {
        return Err(bad_input(
            "--tier medium-replay is not available for cn-sparse (the training buffer holds cn's rewards)",
        ));
    }
    if a.transitions == 0 {
        return Err(bad_input("--transitions: expected at least 1"));
    }
    if !(a.noise.is_finite() && a.noise >= 0.0) {
        return Err(bad_input(format!(
            "--noise: expected a non-negative number, got {}",
            a.noise
        )));
    }
    if a.out.exists()
        && !a.overwrite
        && std::fs::read_dir(&a.out)
            .map(|mut d| d.next().is_some())
            .unwrap_or(true)
    {
        return Err(bad_input(format!(
            "{}: exists (pass --overwrite to replace it)",
            a.out.display()
        )));
    }
    let dir = a.policies.clone().unwrap_or_else(|| shipped_policies(scn.id()));
    let b = Behaviour::load(&dir)?;
    let episodes = a.transitions.div_ceil(EPISODE_LENGTH);
    let start = std::time::Instant::now();
    let pb = bar(episodes as u64 * EPISODE_LENGTH as u64, "transitions");
    let mut progress = TrainBar { pb, quiet: true };
    if a.tier != "medium-replay" {
        progress.pb.set_message("collecting");
    } else {
        progress.pb.set_message("re-running the behaviour training to Medium");
    }
    macca_nn::set_threads(1);
    let ds = b.collect_tier(
        scn.id(),
        &a.tier,
        episodes,
        a.seed,
        a.noise,
        a.threads.max(1),
        &mut progress,
    )?;
    progress.pb.finish_and_clear();
    let secs = start.elapsed().as_secs_f64();
    ds.save(&a.out, a.overwrite)?;
    let r = &ds.card.returns.metric;
    say!(
        "collected {} {} {}: {} transitions, {} episodes, return {:.2} ± {:.2} (min {:.2}, max {:.2}) in {:.1} s ({:.0} transitions/s); written to {}",
        scn.id(),
        a.tier,
        if a.tier == "medium-replay" { "(training buffer)" } else { "" },
        ds.card.transitions,
        ds.card.episodes,
        r.mean,
        r.std,
        r.min,
        r.max,
        secs,
        ds.card.transitions as f64 / secs,
        a.out.display()
    );
    Ok(ExitCode::SUCCESS)
}
