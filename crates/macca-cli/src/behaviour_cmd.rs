//! `macca behaviour train` and `macca collect`: behaviour policies and the four
//! dataset tiers.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Result;
use clap::{Args, Subcommand};
use macca_behaviour::{train_behaviour, Behaviour};
use macca_data::{EnvId, Tier};
use macca_envs::EPISODE_LENGTH;

use crate::config;
use crate::progress::{bar, TrainBar};

#[derive(Subcommand)]
pub(crate) enum BehaviourCommand {
    /// Draws a SMAC policy directory's learning curve (greedy win rate and mean team return
    /// against steps) as a PNG.
    Plot {
        /// The policy directory (behaviour.json), or a QMIX run still in
        /// training (its checkpoint's curve so far).
        policies: PathBuf,
        #[arg(long)]
        env: String,
        #[arg(long)]
        out: PathBuf,
    },
    /// Copies a SMAC QMIX run in training (`behaviour train --out RUN`) into a
    /// small run directory that can be committed and moved to another machine:
    /// its checkpoint without the replay buffer, and some of its snapshots.
    /// `behaviour train --out` on a copy of it trains on from there with an
    /// empty buffer (recorded in the config's `buffer_drops`, so a re-run
    /// reproduces it); the tiers are chosen among the snapshots kept.
    Carry {
        /// The run directory (its checkpoint/ and snapshots/).
        run: PathBuf,
        #[arg(long)]
        env: String,
        /// A new directory for the carried run.
        #[arg(long)]
        out: PathBuf,
        /// Keep the first snapshot at or after every this many steps.
        #[arg(long, default_value_t = 200_000)]
        keep_every: usize,
        /// Keep also this many snapshots with the best curve win rate (then return).
        #[arg(long, default_value_t = 5)]
        best: usize,
    },
    /// Trains behaviour policies online (MATD3; QMIX on the SMAC maps) and
    /// chooses the tier checkpoints. A SMAC run checkpoints into --out as it
    /// goes; the same command resumes it.
    Train {
        #[arg(long)]
        env: String,
        /// The run's seed (default 0; or `seed` in --config or --set, which must then agree).
        #[arg(long)]
        seed: Option<u64>,
        /// Directory for behaviour.json and the actors (safetensors).
        #[arg(long)]
        out: PathBuf,
        #[command(flatten)]
        options: config::Options,
    },
}

pub(crate) fn run(cmd: BehaviourCommand) -> Result<ExitCode> {
    match cmd {
        BehaviourCommand::Plot { policies, env, out } => {
            let map = macca_envs::smac::SmacMap::parse(&env)?;
            // A finished run (or shipped policies), else a run still in training.
            let record = policies.join(macca_behaviour::smac_tiers::RECORD_FILE);
            let (cfg, curve, state) = if record.is_file() || !policies.join("checkpoint").is_dir() {
                let b = macca_behaviour::smac_tiers::SmacBehaviour::load(&policies, map)?;
                (b.record.config, b.record.curve, "")
            } else {
                let (cfg, curve) = macca_behaviour::qmix::checkpoint_curve(&policies, map)?;
                (cfg, curve, " (in training)")
            };
            plot_smac(&map.id(), &cfg, &curve, state, &out)?;
            say!(
                "learning curve of {}{state} ({} points) written to {}",
                map.id(),
                curve.len(),
                out.display()
            );
            Ok(ExitCode::SUCCESS)
        }
        BehaviourCommand::Carry {
            run,
            env,
            out,
            keep_every,
            best,
        } => {
            let map = macca_envs::smac::SmacMap::parse(&env)?;
            let c = macca_behaviour::qmix::carry(&run, map, &out, keep_every, best)?;
            say!(
                "carried {} at {} steps ({} episodes): {} of {} snapshots, the checkpoint without its {} buffered \
                 episodes; written to {} (train into a copy of it to go on)",
                map.id(),
                c.steps,
                c.episodes,
                c.snapshots,
                c.points,
                c.dropped,
                out.display()
            );
            Ok(ExitCode::SUCCESS)
        }
        BehaviourCommand::Train {
            env,
            seed,
            out,
            options,
        } => {
            if env.starts_with("smac:") {
                return train_smac(&env, seed, &out, &options);
            }
            let env = EnvId::parse(&env)?;
            let cfg = macca_behaviour::resolve_matd3(env, seed, options.config.as_deref(), &options.sets)?;
            Behaviour::check_output(&out)?;
            let pb = bar(cfg.transitions as u64, "transitions");
            let mut progress = TrainBar { pb, quiet: false };
            let b = train_behaviour(env, &cfg, options.threads, &mut progress)?;
            progress.pb.finish_and_clear();
            b.write(&out)?;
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

/// `macca behaviour train --env smac:MAP`: QMIX, resumable, then the tiers.
fn train_smac(env: &str, seed: Option<u64>, out: &Path, options: &config::Options) -> Result<ExitCode> {
    let map = macca_envs::smac::SmacMap::parse(env)?;
    options.set_threads()?;
    let cfg = macca_behaviour::resolve_qmix(map, seed, options.config.as_deref(), &options.sets)?;
    let pb = bar(cfg.steps as u64, "steps");
    let mut progress = TrainBar { pb, quiet: false };
    // Ctrl-C and TERM: a checkpoint after the current round, then the stopped exit code.
    crate::signals::stop_on_signals(&[crate::signals::SIGINT, crate::signals::SIGTERM]);
    let b = macca_behaviour::smac_tiers::train_smac(map, &cfg, options.threads, out, &mut progress)?;
    progress.pb.finish_and_clear();
    let Some(b) = b else {
        say!("interrupted; resume with the same command ({})", out.display());
        return Ok(ExitCode::from(macca_envs::STOPPED_EXIT));
    };
    let r = &b.record;
    plot_smac(&r.env, &r.config, &r.curve, "", &out.join("curve.png"))?;
    say!(
        "behaviour {}: greedy win rate (mean return) over {} battles: random {:.3} ({:.2}), medium {:.3} ({:.2}; at {} steps, target {} {:.3}), expert {:.3} ({:.2}; at {} steps); {:.0} s of training; written to {}",
        r.env,
        r.expert.greedy.episodes,
        r.random.win_rate,
        r.random.mean_return,
        r.medium.greedy.win_rate,
        r.medium.greedy.mean_return,
        r.medium.steps,
        if r.medium_by_return { "return (Expert wins under 10%)" } else { "win rate" },
        r.medium_target,
        r.expert.greedy.win_rate,
        r.expert.greedy.mean_return,
        r.expert.steps,
        r.train_seconds,
        out.display()
    );
    Ok(ExitCode::SUCCESS)
}

/// A QMIX run's greedy evaluations against its steps: win rate and mean team
/// return side by side (a hard map's return rises long before its first win).
fn plot_smac(
    env: &str,
    cfg: &macca_behaviour::qmix::QmixConfig,
    curve: &[macca_behaviour::qmix::QmixPoint],
    state: &str,
    out: &Path,
) -> Result<()> {
    let win: Vec<(f64, f64)> = curve.iter().map(|p| (p.steps as f64, p.win_rate)).collect();
    let ret: Vec<(f64, f64)> = curve.iter().map(|p| (p.steps as f64, p.mean_return)).collect();
    let name = env.strip_prefix("smac:").unwrap_or(env);
    let (t1, t2) = (
        format!("QMIX on {name}{state}: greedy win rate"),
        format!(
            "mean team return (seed {}, {} battles per point)",
            cfg.seed, cfg.eval_episodes
        ),
    );
    macca_report::plot::xy_panels(
        out,
        "environment steps",
        &[
            (&t1, "greedy win rate", &win, Some((0.0, 1.0))),
            (&t2, "greedy mean team return", &ret, None),
        ],
    )?;
    Ok(())
}

#[derive(Args)]
pub(crate) struct CollectArgs {
    #[arg(long)]
    env: String,
    /// random, medium-replay, medium or expert.
    #[arg(long)]
    tier: String,
    /// The seed of the collection (default 0).
    #[arg(long)]
    seed: Option<u64>,
    /// Particle scenarios: transitions to collect (default 1,000,000, rounded up
    /// to whole 25-step episodes; medium-replay's size is the training buffer's
    /// up to Medium).
    #[arg(long)]
    transitions: Option<usize>,
    /// SMAC maps (`--env smac:MAP`): whole episodes to collect (CFCQL's 5,000
    /// by default; --transitions does not apply).
    #[arg(long)]
    episodes: Option<usize>,
    /// Dataset directory to create.
    #[arg(long)]
    out: PathBuf,
    /// Behaviour policies (default: the shipped ones, assets/behaviour/<env>).
    #[arg(long)]
    policies: Option<PathBuf>,
    /// Particle scenarios: Gaussian exploration noise added to the behaviour actions (default 0.1).
    #[arg(long)]
    noise: Option<f32>,
    /// Replace `out` if it exists.
    #[arg(long)]
    overwrite: bool,
    /// Threads stepping the environments.
    #[arg(long, default_value_t = 2, value_parser = crate::config::threads_arg)]
    threads: usize,
    /// Medium-Replay (particle environments): keep this processor's re-run of the behaviour
    /// training where its rounding drifts from the shipped record (the card says where and by how
    /// much) instead of refusing.
    #[arg(long)]
    accept_drift: bool,
}

/// Collects `transitions` of `tier` with the shipped policies into `out` (replacing it).
pub(crate) fn collect_into(env: EnvId, tier: Tier, transitions: usize, seed: u64, out: &Path) -> Result<()> {
    collect(CollectArgs {
        env: env.to_string(),
        tier: tier.to_string(),
        seed: Some(seed),
        transitions: Some(transitions),
        out: out.to_path_buf(),
        policies: None,
        noise: None,
        overwrite: true,
        threads: 2,
        episodes: None,
        accept_drift: false,
    })
    .map(|_| ())
}

pub(crate) fn collect(a: CollectArgs) -> Result<ExitCode> {
    let given = macca_behaviour::tiers::CollectGiven {
        transitions: a.transitions.is_some(),
        noise: a.noise.is_some(),
        seed: a.seed.is_some(),
        episodes: a.episodes.is_some(),
        policies: a.policies.is_some(),
        accept_drift: a.accept_drift,
    };
    macca_behaviour::tiers::check_collect_options(&a.env, &a.tier, given)?;
    crate::causal_cmd::refuse_existing(&a.out, a.overwrite)?;
    let _lock = macca_data::DirLock::take(&a.out)?;
    if a.env.starts_with("smac:") {
        return collect_smac(&a);
    }
    let tier = Tier::parse(&a.tier).ok();
    let env = a.env.as_str();
    let (transitions, noise) = (a.transitions.unwrap_or(1_000_000), a.noise.unwrap_or(0.1));
    let episodes = transitions.div_ceil(EPISODE_LENGTH);
    let start = std::time::Instant::now();
    let pb = bar(episodes as u64 * EPISODE_LENGTH as u64, "transitions");
    let mut progress = TrainBar { pb, quiet: true };
    if tier != Some(Tier::MediumReplay) {
        progress.pb.set_message("collecting");
    } else {
        progress.pb.set_message("re-running the behaviour training to Medium");
    }
    let ds = macca_behaviour::tiers::collect_dataset(
        env,
        &a.tier,
        transitions,
        a.seed.unwrap_or(0),
        noise,
        a.threads,
        a.policies.as_deref(),
        a.accept_drift,
        &mut progress,
    );
    progress.pb.finish_and_clear();
    let ds = ds?;
    let tier = ds.card.tier;
    let secs = start.elapsed().as_secs_f64();
    ds.save(&a.out, a.overwrite)?;
    let r = &ds.card.returns.metric;
    say!(
        "collected {} {} {}: {} transitions, {} episodes, return {:.2} ± {:.2} (min {:.2}, max {:.2}) in {:.1} s ({:.0} transitions/s); written to {}",
        env,
        tier,
        if tier == Tier::MediumReplay { "(training buffer)" } else { "" },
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

/// Where a SMAC Medium-Replay re-run for `out` checkpoints: `OUT.rerun` beside it.
fn rerun_dir(out: &Path) -> PathBuf {
    let mut name = out.file_name().unwrap_or_default().to_os_string();
    name.push(".rerun");
    out.with_file_name(name)
}

/// `macca collect --env smac:MAP`: whole episodes of a SMAC map.
fn collect_smac(a: &CollectArgs) -> Result<ExitCode> {
    let episodes = a.episodes.unwrap_or(5000);
    let start = std::time::Instant::now();
    let pb = bar(0, "steps");
    pb.set_message(if a.tier == "medium-replay" {
        "re-running the QMIX training to Medium"
    } else {
        "collecting"
    });
    let mut progress = TrainBar { pb, quiet: true };
    // Medium-Replay re-runs the training (hours on the large maps): it
    // checkpoints beside the output, and Ctrl-C or TERM stops it there.
    let work = (a.tier == "medium-replay").then(|| rerun_dir(&a.out));
    if work.is_some() {
        crate::signals::stop_on_signals(&[crate::signals::SIGINT, crate::signals::SIGTERM]);
    }
    let ds = macca_behaviour::tiers::collect_smac(
        &a.env,
        &a.tier,
        episodes,
        a.seed.unwrap_or(0),
        a.threads,
        a.policies.as_deref(),
        work.as_deref(),
        &mut progress,
    );
    progress.pb.finish_and_clear();
    let ds = ds?;
    let secs = start.elapsed().as_secs_f64();
    ds.save(&a.out, a.overwrite)?;
    if let Some(w) = &work {
        std::fs::remove_dir_all(w)
            .or_else(|e| if w.exists() { Err(e) } else { Ok(()) })
            .map_err(|e| anyhow::anyhow!("{}: cannot remove the finished re-run: {e}", w.display()))?;
    }
    let c = &ds.card;
    say!(
        "collected {} {}: {} episodes, {} transitions, win rate {:.3}, team return {:.2} ± {:.2} in {:.1} s ({:.0} \
         transitions/s); written to {}",
        c.env,
        c.tier,
        c.episodes,
        c.transitions,
        c.returns.metric.mean,
        c.returns.team.mean,
        c.returns.team.std,
        secs,
        c.transitions as f64 / secs,
        a.out.display()
    );
    Ok(ExitCode::SUCCESS)
}
