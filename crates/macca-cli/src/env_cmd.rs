//! `macca env ...` and the quickstart.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Result;
use clap::{Args, Subcommand};
use macca_envs::reference::{self, ReferenceFile};
use macca_envs::{BatchEnv, RandomPolicy, Scenario, EPISODE_LENGTH};

use crate::bad_input;

#[derive(Subcommand)]
pub enum EnvCommand {
    /// Replays a reference file's episodes and compares every number.
    Check {
        /// Trajectories recorded from the Python fork (JSON).
        #[arg(long)]
        reference: PathBuf,
        /// Absolute tolerance on observations, rewards, positions and velocities.
        #[arg(long, default_value_t = 1e-6)]
        tolerance: f64,
        /// Also write the per-episode results as JSON here.
        #[arg(long)]
        json: Option<PathBuf>,
    },
    /// Writes a reference file's episodes as macca simulates them (same format).
    Replay {
        #[arg(long)]
        reference: PathBuf,
        #[arg(long)]
        out: PathBuf,
    },
    /// Describes a scenario: agents, observation sizes, feature names (JSON).
    Info {
        #[arg(long)]
        scenario: String,
    },
}

pub fn run(cmd: EnvCommand) -> Result<ExitCode> {
    match cmd {
        EnvCommand::Check {
            reference,
            tolerance,
            json,
        } => check(&reference, tolerance, json.as_deref()),
        EnvCommand::Replay { reference, out } => {
            let file = ReferenceFile::load(&reference)?;
            let ours = reference::replay(&file)?;
            ours.save(&out)?;
            say!("replayed {} episodes to {}", ours.episodes.len(), out.display());
            Ok(ExitCode::SUCCESS)
        }
        EnvCommand::Info { scenario } => {
            let s = Scenario::from_id(&scenario)?;
            say!("{}", serde_json::to_string_pretty(&s.info())?);
            Ok(ExitCode::SUCCESS)
        }
    }
}

/// Prints one line per scenario and the conformance line; true if all passed.
fn check_report(reference: &Path, tolerance: f64, json: Option<&Path>) -> Result<bool> {
    if !(tolerance.is_finite() && tolerance >= 0.0) {
        return Err(bad_input(format!(
            "--tolerance: expected a non-negative number, got {tolerance}"
        )));
    }
    let file = ReferenceFile::load(reference)?;
    if file.episodes.is_empty() {
        return Err(bad_input(format!(
            "{}: episodes: expected at least one episode",
            reference.display()
        )));
    }
    let results = reference::check(&file, tolerance)?;
    let mut by_scn: BTreeMap<&str, (usize, usize, f64)> = BTreeMap::new();
    for r in &results {
        let e = by_scn.entry(r.scenario.as_str()).or_insert((0, 0, 0.0));
        e.0 += r.passed as usize;
        e.1 += 1;
        e.2 = e.2.max(r.max_abs_error);
    }
    for (name, (p, t, e)) in &by_scn {
        let id = match *name {
            "simple_spread" => "cn",
            "simple_tag" => "pp",
            _ => "world",
        };
        say!("{name} ({id}): {p}/{t} episodes within {tolerance:e} (max abs error {e:.3e})");
    }
    for r in results.iter().filter(|r| !r.passed) {
        say!(
            "  FAILED episode {} ({} seed {} {}): max abs error {:.3e} at {}",
            r.index,
            r.scenario,
            r.seed,
            r.actions_kind,
            r.max_abs_error,
            r.worst
        );
    }
    let passed = results.iter().filter(|r| r.passed).count();
    let max_err = results.iter().map(|r| r.max_abs_error).fold(0.0, f64::max);
    say!(
        "conformance: {passed}/{} episodes within {tolerance:e} (max abs error {max_err:.3e})",
        results.len()
    );
    if let Some(p) = json {
        macca_envs::io::write_atomic(p, &serde_json::to_vec_pretty(&results)?)?;
    }
    Ok(passed == results.len())
}

fn check(reference: &Path, tolerance: f64, json: Option<&Path>) -> Result<ExitCode> {
    Ok(if check_report(reference, tolerance, json)? {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}

#[derive(Args)]
pub struct QuickstartArgs {
    /// Reference trajectories to check against (skipped if absent).
    #[arg(long, default_value = "../shared/reference/mpe/omar_fork_trajectories.json")]
    reference: PathBuf,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Where the quickstart writes its dataset and figures.
    #[arg(long, default_value = "runs/quickstart")]
    out: PathBuf,
    /// Update rounds of the OMAR and MACCA-OMAR runs.
    #[arg(long, default_value_t = 300)]
    rounds: usize,
}

/// What works today, end to end: the conformance check, a random-policy rollout
/// of every scenario, and the environment benchmark.
pub fn quickstart(a: QuickstartArgs) -> Result<ExitCode> {
    say!("== conformance against the Python fork");
    let mut ok = true;
    if a.reference.exists() {
        ok = check_report(&a.reference, 1e-6, None)?;
    } else {
        say!("skipped: {} not found", a.reference.display());
    }
    say!("== random-policy episodes (1,000 per scenario, seed {})", a.seed);
    for id in Scenario::IDS {
        let (mean, std) = random_returns(Scenario::from_id(id)?, 1000, a.seed)?;
        say!("{id:>9}: evaluation-metric return {mean:8.2} ± {std:.2}");
    }
    say!("== environment speed (1 thread)");
    crate::bench::bench_env("cn", 4096, 1, 1.0)?;
    say!("== a CN-Expert dataset from the shipped behaviour policy");
    let ds_dir = a.out.join("cn-expert");
    crate::behaviour_cmd::collect_into("cn", "expert", 50_000, a.seed, &ds_dir)?;
    say!("== the causal model on it (a short fit), with its heatmaps");
    let run = a.out.join("causal");
    crate::causal_cmd::run(crate::causal_cmd::CausalCommand::Fit {
        dataset: ds_dir.clone(),
        out: run.clone(),
        options: crate::config::Options {
            config: None,
            sets: vec![format!("seed={}", a.seed), "steps=1500".into()],
            threads: 1,
        },
        overwrite: true,
        stop_after: None,
    })?;
    crate::causal_cmd::run(crate::causal_cmd::CausalCommand::Plot { run, out: None })?;
    say!(
        "== OMAR and MACCA-OMAR on it, briefly ({} update rounds each, 2 threads)",
        a.rounds
    );
    for reward in ["team", "macca"] {
        let args = crate::learn_cmd::TrainArgs {
            algo: "omar".into(),
            reward: reward.into(),
            dataset: ds_dir.clone(),
            seed: a.seed,
            out: a.out.join(format!("omar-{reward}")),
            options: crate::config::Options {
                config: None,
                sets: vec![format!("rounds={}", a.rounds), "eval_every=50".into()],
                threads: 2,
            },
            fresh: true,
            quiet: true,
            stop_after: None,
        };
        let s = crate::learn_cmd::train_run(&args)?;
        say!(
            "{:>10}: final normalised score {:6.1} (return {:.1}), best {:6.1}, {:.0} s",
            s.column,
            s.final_score.unwrap_or(f64::NAN),
            s.final_return,
            s.best_score.unwrap_or(f64::NAN),
            s.seconds
        );
    }
    say!(
        "runs in {} (curve.png, metrics.jsonl, summary.json); the causal heatmaps in {}",
        a.out.display(),
        a.out.join("causal/plots").display()
    );
    Ok(if ok { ExitCode::SUCCESS } else { ExitCode::from(1) })
}

/// Mean and std of the evaluation-metric return of uniform random actions.
pub fn random_returns(scn: Scenario, episodes: usize, seed: u64) -> Result<(f64, f64)> {
    let mut env = BatchEnv::new(scn.clone(), episodes, seed)?.with_policy(Box::new(RandomPolicy::new(seed ^ 1)));
    let mut actor = RandomPolicy::new(seed ^ 2);
    let n = env.n_controlled();
    let mut actions = vec![0.0f32; episodes * n * 2];
    let mut ret = vec![0.0f64; episodes];
    let mut ind = vec![0.0f64; n];
    for _ in 0..EPISODE_LENGTH {
        macca_envs::AgentPolicy::act(&mut actor, env.obs(), episodes, n, env.obs_dim(), &mut actions);
        env.step(&actions)?;
        for (b, r) in ret.iter_mut().enumerate() {
            for (i, v) in ind.iter_mut().enumerate() {
                *v = env.rewards()[b * n + i] as f64;
            }
            *r += scn.metric_step(&ind, env.team_rewards()[b] as f64);
        }
    }
    let mean = ret.iter().sum::<f64>() / episodes as f64;
    let var = ret.iter().map(|r| (r - mean).powi(2)).sum::<f64>() / episodes as f64;
    Ok((mean, var.sqrt()))
}
