//! `macca bench ...`: speed measurements printed as figures.

use std::process::ExitCode;
use std::time::Instant;

use anyhow::Result;
use clap::Subcommand;
use macca_envs::{AgentPolicy, BatchEnv, RandomPolicy, Scenario};

use crate::bad_input;

#[derive(Subcommand)]
pub enum BenchCommand {
    /// Transitions per second collecting a tier with the shipped policies.
    Collect {
        #[arg(long, default_value = "cn")]
        env: String,
        #[arg(long, default_value_t = 1_000_000)]
        transitions: usize,
        #[arg(long, default_value_t = 2)]
        threads: usize,
    },
    /// Milliseconds per causal-model training step and per `assign` call (CN shapes).
    Causal {
        #[arg(long, default_value_t = 1)]
        threads: usize,
        #[arg(long, default_value_t = 20)]
        iterations: usize,
    },
    /// Seconds for OMAR and MACCA-OMAR runs on a CN-Expert dataset (evaluations included).
    Train {
        #[arg(long, default_value_t = 2)]
        threads: usize,
        /// Update rounds to time (OMAR's full run is 2,001; fewer are projected to 2,001).
        #[arg(long, default_value_t = 2001)]
        rounds: usize,
        /// Transitions of the CN-Expert dataset collected for it (with the shipped policy).
        #[arg(long, default_value_t = 1_000_000)]
        transitions: usize,
    },
    /// Milliseconds per MATD3 behaviour update round.
    Update {
        #[arg(long, default_value_t = 1)]
        threads: usize,
    },
    /// Environment steps per second of the batched simulator.
    Env {
        #[arg(long, default_value = "cn")]
        scenario: String,
        /// Environments stepped together.
        #[arg(long, default_value_t = 4096)]
        envs: usize,
        #[arg(long, default_value_t = 1)]
        threads: usize,
        /// Seconds to measure for.
        #[arg(long, default_value_t = 3.0)]
        seconds: f64,
    },
}

/// Collection speed with the shipped behaviour policies (nothing is written).
fn bench_collect(env: &str, transitions: usize, threads: usize) -> Result<f64> {
    let scn = Scenario::from_id(env)?;
    let b = macca_nn::behaviour::Behaviour::load(&crate::behaviour_cmd::shipped_policies(scn.id()))?;
    macca_nn::set_threads(1);
    let episodes = transitions.div_ceil(macca_envs::EPISODE_LENGTH);
    let mut quiet = crate::progress::TrainBar {
        pb: indicatif::ProgressBar::hidden(),
        quiet: true,
    };
    let start = Instant::now();
    let ds = b.collect_tier(scn.id(), "expert", episodes, 0, 0.1, threads, &mut quiet)?;
    let secs = start.elapsed().as_secs_f64();
    let rate = ds.len() as f64 / secs;
    say!(
        "bench collect: {env} expert, {} transitions, {threads} env thread(s): {} transitions/s ({secs:.2} s)",
        ds.len(),
        group(rate as u64)
    );
    Ok(rate)
}

pub fn run(cmd: BenchCommand) -> Result<ExitCode> {
    match cmd {
        BenchCommand::Collect {
            env,
            transitions,
            threads,
        } => {
            bench_collect(&env, transitions, threads)?;
            Ok(ExitCode::SUCCESS)
        }
        BenchCommand::Train {
            threads,
            rounds,
            transitions,
        } => {
            bench_train(threads, rounds, transitions)?;
            Ok(ExitCode::SUCCESS)
        }
        BenchCommand::Causal { threads, iterations } => {
            crate::causal_cmd::bench(threads, iterations)?;
            Ok(ExitCode::SUCCESS)
        }
        BenchCommand::Update { threads } => {
            macca_nn::set_threads(threads);
            let cfg = macca_nn::matd3::Matd3Config::default();
            for (env, n, o) in [("cn", 3, 18), ("pp", 4, 16), ("world", 4, 24)] {
                let s = macca_nn::matd3::bench_update(n, o, 100, &cfg)?;
                say!(
                    "bench update: MATD3 behaviour update round, {env} ({n} agents, batch {}), {threads} thread(s): {:.2} ms",
                    cfg.batch,
                    s * 1e3
                );
            }
            Ok(ExitCode::SUCCESS)
        }
        BenchCommand::Env {
            scenario,
            envs,
            threads,
            seconds,
        } => {
            bench_env(&scenario, envs, threads, seconds)?;
            Ok(ExitCode::SUCCESS)
        }
    }
}

/// Steps `envs` environments with pre-drawn random actions (the prey, where
/// there is one, runs its random policy inside the timing) and prints the rate.
pub fn bench_env(scenario: &str, envs: usize, threads: usize, seconds: f64) -> Result<f64> {
    if envs == 0 || threads == 0 {
        return Err(bad_input("--envs and --threads must be at least 1"));
    }
    if !(seconds.is_finite() && seconds > 0.0) {
        return Err(bad_input(format!(
            "--seconds: expected a positive number, got {seconds}"
        )));
    }
    let scn = Scenario::from_id(scenario)?;
    let mut env = BatchEnv::new(scn, envs, 0)?.with_threads(threads)?;
    let n = env.n_controlled();
    let mut pool = RandomPolicy::new(7);
    let batches: Vec<Vec<f32>> = (0..8)
        .map(|_| {
            let mut a = vec![0.0; envs * n * 2];
            pool.act(&[], envs, n, 0, &mut a);
            a
        })
        .collect();
    for a in batches.iter().take(4) {
        env.step(a)?;
    }
    let start = Instant::now();
    let mut steps = 0u64;
    let mut k = 0;
    while start.elapsed().as_secs_f64() < seconds {
        env.step(&batches[k % batches.len()])?;
        k += 1;
        steps += envs as u64;
    }
    let secs = start.elapsed().as_secs_f64();
    let rate = steps as f64 / secs;
    say!(
        "bench env: scenario {scenario}, {envs} envs, {threads} thread(s): {} env steps/s ({:.0} ns per env step, {steps} steps in {secs:.2} s)",
        group(rate as u64),
        1e9 / rate
    );
    Ok(rate)
}

/// 1234567 -> "1,234,567".
fn group(v: u64) -> String {
    let s = v.to_string();
    let mut out = String::new();
    for (i, c) in s.chars().enumerate() {
        if i > 0 && (s.len() - i).is_multiple_of(3) {
            out.push(',');
        }
        out.push(c);
    }
    out
}

/// Notes when the first update round of a run finished.
struct RoundClock {
    start: Instant,
    first: Option<f64>,
}

impl macca_learn::TrainProgress for RoundClock {
    fn round(&mut self, done: usize, _: usize) {
        if done == 1 && self.first.is_none() {
            self.first = Some(self.start.elapsed().as_secs_f64());
        }
    }
    fn eval(&mut self, _: &macca_learn::run::EvalRow) {}
    fn note(&mut self, _: &str) {}
}

/// Times OMAR (team reward) and MACCA-OMAR (TCPA) runs of `rounds` update rounds
/// on a CN-Expert dataset, evaluations included; prints each and its projection
/// to OMAR's 2,001 rounds.
fn bench_train(threads: usize, rounds: usize, transitions: usize) -> Result<()> {
    use macca_learn::{Algo, RewardMode, TrainConfig};
    let dir = std::env::temp_dir().join(format!("macca-bench-train-{}", std::process::id()));
    crate::behaviour_cmd::collect_into("cn", "expert", transitions, 0, &dir)?;
    let ds = macca_data::Dataset::load(&dir)?;
    let _ = std::fs::remove_dir_all(&dir);
    // After the collection, which runs libtorch on one thread.
    macca_nn::set_threads(threads);
    for reward in [RewardMode::Team, RewardMode::Macca] {
        let mut cfg = TrainConfig::for_task(Algo::Omar, reward, "cn", "expert");
        cfg.rounds = rounds;
        let mut env = crate::learn_cmd::eval_env("cn", cfg.eval_episodes, 0)?;
        let opts = macca_learn::run::RunOptions {
            out: None,
            dataset_label: "bench".into(),
            fresh: true,
            stop_after: None,
        };
        let start = Instant::now();
        let mut clock = RoundClock { start, first: None };
        let s = macca_learn::train(&ds, &cfg, &mut env, &opts, &mut clock).map_err(crate::learn_cmd::conv)?;
        let secs = start.elapsed().as_secs_f64();
        // Setup (tensors, networks, the first evaluation and round) once; the
        // later rounds' rate (evaluations and the final report included) for the rest.
        let first = clock.first.unwrap_or(secs);
        let per_round = if rounds > 1 {
            (secs - first) / (rounds - 1) as f64
        } else {
            secs
        };
        say!(
            "bench train: {} on CN-Expert ({} transitions), {rounds} rounds with {} evaluations, {threads} thread(s): {secs:.1} s (first round {first:.2} s, then {:.1} ms per round; 2,001 rounds: {:.0} s)",
            s.column,
            ds.len(),
            rounds / cfg.eval_every + 1,
            per_round * 1e3,
            first + per_round * 2000.0
        );
    }
    Ok(())
}
