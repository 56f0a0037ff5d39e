//! `macca env ...`: conformance check, replay, description.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Result;
use clap::Subcommand;
use macca_behaviour::{Prey, VecEnv};
use macca_envs::reference::{self, ReferenceFile};
use macca_envs::smac::render::render_episode;
use macca_envs::smac::{SmacMap, SmacPolicy};
use macca_envs::{BatchEnv, RandomPolicy, Scenario, EPISODE_LENGTH};

use crate::bad_input;

/// The reference trajectories committed in the repository: under the working
/// directory when it is a checkout, else in the checkout this binary was built from.
pub(crate) fn default_reference() -> PathBuf {
    let rel = Path::new("assets/reference/mpe/omar_fork_trajectories.json");
    if rel.exists() {
        return rel.to_path_buf();
    }
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..").join(rel)
}

#[derive(Subcommand)]
pub(crate) enum EnvCommand {
    /// Replays a reference file's episodes and compares every number.
    Check {
        /// Trajectories recorded from the Python fork (JSON).
        #[arg(long, default_value_os_t = default_reference())]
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
    /// Describes a scenario: agents, observation sizes, feature names (JSON);
    /// `smac:MAP` for the SMAC-style maps.
    Info {
        #[arg(long)]
        scenario: String,
    },
    /// Draws one SMAC battle as an animated GIF.
    Render {
        /// smac:2s3z, smac:5m_vs_6m, smac:6h_vs_8z, smac:MMM2, smac:3m or smac:8m.
        #[arg(long)]
        scenario: String,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// random (uniform over the available actions) or scripted (focus the
        /// weakest enemy in range, else advance).
        #[arg(long, default_value = "scripted")]
        policy: String,
        #[arg(long)]
        out: PathBuf,
    },
    /// Steps every environment of a scenario with given actions and writes what
    /// each step returned (the Python package's `step` is checked against it).
    Rollout {
        /// cn, cn-sparse, pp, world or smac:MAP.
        #[arg(long)]
        scenario: String,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        #[arg(long, default_value_t = 1)]
        envs: usize,
        #[arg(long, default_value_t = 1, value_parser = crate::config::threads_arg)]
        threads: usize,
        /// The prey of pp and world: frozen (the shipped policy, its network on one
        /// libtorch thread) or random.
        #[arg(long, default_value = "frozen")]
        prey: String,
        /// float32 .npy of shape [K, envs, agents, A] (A: the action size, or 1
        /// action index on SMAC maps).
        #[arg(long)]
        actions: PathBuf,
        /// .npz to write: obs0 and state0 (after the reset), then per step obs,
        /// rewards, team_reward, terminals, truncations and state, each [K, ...].
        #[arg(long)]
        out: PathBuf,
    },
    /// Win rates of a built-in policy over seeded SMAC battles.
    Rollouts {
        #[arg(long)]
        scenario: String,
        /// random or scripted (or spread: every agent its own target).
        #[arg(long, default_value = "random")]
        policy: String,
        #[arg(long, default_value_t = 1000)]
        episodes: usize,
        #[arg(long, default_value_t = 0)]
        seed: u64,
    },
}

fn smac_policy(p: &str) -> Result<SmacPolicy> {
    SmacPolicy::parse(p).ok_or_else(|| bad_input(format!("--policy: expected random, scripted or spread, got '{p}'")))
}

pub(crate) fn run(cmd: EnvCommand) -> Result<ExitCode> {
    match cmd {
        EnvCommand::Check {
            reference,
            tolerance,
            json,
        } => check(&reference, tolerance, json.as_deref()),
        EnvCommand::Replay { reference, out } => {
            let file = ReferenceFile::load(&reference)?;
            let ours = reference::replay(&file)?;
            macca_data::write_atomic(&out, &ours.to_json())?;
            say!("replayed {} episodes to {}", ours.episodes.len(), out.display());
            Ok(ExitCode::SUCCESS)
        }
        EnvCommand::Info { scenario } => {
            if scenario.starts_with("smac:") {
                say!("{}", serde_json::to_string_pretty(&SmacMap::parse(&scenario)?.info())?);
            } else {
                let s = Scenario::from_id(&scenario)?;
                say!("{}", serde_json::to_string_pretty(&s.info())?);
            }
            Ok(ExitCode::SUCCESS)
        }
        EnvCommand::Render {
            scenario,
            seed,
            policy,
            out,
        } => {
            let map = SmacMap::parse(&scenario)?;
            let (bytes, outcome, steps) = render_episode(map, seed, smac_policy(&policy)?)?;
            macca_data::write_atomic(&out, &bytes)?;
            say!(
                "{} seed {seed}, {policy} policy: {outcome:?} after {steps} steps; wrote {} ({} frames, {} kB)",
                map.id(),
                out.display(),
                steps + 1,
                bytes.len() / 1000
            );
            Ok(ExitCode::SUCCESS)
        }
        EnvCommand::Rollout {
            scenario,
            seed,
            envs,
            threads,
            prey,
            actions,
            out,
        } => {
            // The frozen prey's network on one libtorch thread, as collection runs it
            // (libtorch's sums depend on its thread count).
            macca_nn::set_threads(1);
            let mut env = VecEnv::make(&scenario, envs, seed, threads, Prey::parse(&prey)?, true)?;
            let label = actions.display().to_string();
            let (info, a) = macca_data::npy::read_npy_f32(&actions, &label, "actions")?;
            let s = env.spec().clone();
            let want = [s.n_envs as u64, s.n_agents as u64, s.action_width() as u64];
            if info.shape.len() != 4 || info.shape[1..] != want {
                return Err(bad_input(format!(
                    "{label}: actions: expected shape [K, {}, {}, {}], got {:?}",
                    want[0], want[1], want[2], info.shape
                )));
            }
            let k = info.shape[0];
            let r = macca_behaviour::rollout(&mut env, &a)?;
            let (e, n) = (s.n_envs as u64, s.n_agents as u64);
            let (o, sd) = (s.obs_width as u64, s.state_dim as u64);
            let label = out.display().to_string();
            macca_data::store::write_atomic_with(&out, |tmp| {
                let mut w = macca_data::npy::NpzWriter::create(tmp, &label)?;
                w.add_f32("obs0", &[e, n, o], &r.obs0)?;
                w.add_f32("state0", &[e, sd], &r.state0)?;
                w.add_f32("obs", &[k, e, n, o], &r.obs)?;
                w.add_f32("rewards", &[k, e, n], &r.rewards)?;
                w.add_f32("team_reward", &[k, e], &r.team_reward)?;
                w.add_u8("terminals", &[k, e], &r.terminals)?;
                w.add_u8("truncations", &[k, e], &r.truncations)?;
                w.add_f32("state", &[k, e, sd], &r.state)?;
                w.finish()
            })?;
            say!(
                "{} seed {seed}: {k} steps of {e} environments written to {}",
                s.name,
                out.display()
            );
            Ok(ExitCode::SUCCESS)
        }
        EnvCommand::Rollouts {
            scenario,
            policy,
            episodes,
            seed,
        } => {
            let map = SmacMap::parse(&scenario)?;
            if episodes == 0 {
                return Err(bad_input("--episodes: expected at least 1"));
            }
            let r = macca_envs::smac::rollouts(map, smac_policy(&policy)?, episodes, seed);
            say!(
                "{} {} policy, {} episodes (seed {seed}): win rate {:.3}, loss {:.3}, draw {:.3}, timeout {:.3}; \
                 mean return {:.2}, mean length {:.1} steps",
                map.id(),
                r.policy,
                r.episodes,
                r.win_rate,
                r.loss_rate,
                r.draw_rate,
                r.timeout_rate,
                r.mean_return,
                r.mean_length
            );
            Ok(ExitCode::SUCCESS)
        }
    }
}

/// Prints one line per scenario and the conformance line; true if all passed.
pub(crate) fn check_report(reference: &Path, tolerance: f64, json: Option<&Path>) -> Result<bool> {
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
        macca_data::write_atomic(p, &serde_json::to_vec_pretty(&results)?)?;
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

/// Mean and std of the evaluation-metric return of uniform random actions.
pub(crate) fn random_returns(scn: Scenario, episodes: usize, seed: u64) -> Result<(f64, f64)> {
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
