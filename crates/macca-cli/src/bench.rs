//! `macca bench ...`: speed measurements printed as figures.

use std::process::ExitCode;
use std::time::Instant;

use anyhow::Result;
use clap::Subcommand;
use macca_envs::{AgentPolicy, BatchEnv, RandomPolicy, Scenario};

use crate::bad_input;

#[derive(Subcommand)]
pub enum BenchCommand {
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

pub fn run(cmd: BenchCommand) -> Result<ExitCode> {
    match cmd {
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
    println!(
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
