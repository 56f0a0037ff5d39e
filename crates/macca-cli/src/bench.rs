//! `macca bench ...`: speed measurements printed as figures.

use std::process::ExitCode;
use std::time::Instant;

use anyhow::Result;
use clap::Subcommand;
use macca_behaviour::Behaviour;
use macca_data::{EnvId, Tier};
use macca_envs::{AgentPolicy, BatchEnv, RandomPolicy, Scenario};

use crate::bad_input;

#[derive(Subcommand)]
pub(crate) enum BenchCommand {
    /// Transitions per second collecting the Expert tier with the shipped
    /// policies (`--env smac:MAP`: 5,000 greedy episodes; --transitions does not apply).
    Collect {
        #[arg(long, default_value = "cn")]
        env: String,
        #[arg(long, default_value_t = 1_000_000)]
        transitions: usize,
        #[arg(long, default_value_t = 2, value_parser = crate::config::threads_arg)]
        threads: usize,
    },
    /// Milliseconds per causal-model training step and per `assign` call (CN shapes).
    Causal {
        #[arg(long, default_value_t = 1, value_parser = crate::config::threads_arg)]
        threads: usize,
        #[arg(long, default_value_t = 20)]
        iterations: usize,
        /// Override a causal-model option, e.g. `--set hidden=128`.
        #[arg(long = "set", value_name = "KEY=VALUE")]
        sets: Vec<String>,
    },
    /// Seconds for OMAR and MACCA-OMAR runs on a CN-Expert dataset (evaluations
    /// included), by phase, at each thread count, and the fused kernels' path
    /// (`MACCA_KERNEL=avx512|avx2|portable` forces one). With `--env smac:MAP`:
    /// the discrete I-CQL, OMAR, MA-ICQ and MACCA-OMAR on the map's Expert episodes
    /// (batches of 128), milliseconds per round by phase and the time of a run
    /// of 2M and 10M transitions.
    Train {
        /// cn, or a SMAC map.
        #[arg(long, default_value = "cn")]
        env: String,
        /// Thread counts to time, comma-separated.
        #[arg(long, value_delimiter = ',', default_value = "1,2", value_parser = crate::config::threads_arg)]
        threads: Vec<usize>,
        /// Update rounds to time (OMAR's full run is 2,001; fewer are projected
        /// to 2,001; on a SMAC map, default 20, projected to the transition budgets).
        #[arg(long)]
        rounds: Option<usize>,
        /// Expert episodes collected on a SMAC map.
        #[arg(long, default_value_t = 1000)]
        episodes: usize,
        /// Transitions of the CN-Expert dataset collected for it (with the shipped policy).
        #[arg(long, default_value_t = 1_000_000)]
        transitions: usize,
        /// Times to run the whole set, the thread counts taking turns (every other
        /// set in reverse order), so that a machine's drift over minutes falls on
        /// all of them alike; the speed-ups are of the median times.
        #[arg(long, default_value_t = 1)]
        repeat: usize,
        /// On a SMAC map: a setting for every timed run (`causal.*` for MACCA-OMAR's), e.g. `--set causal.hidden=64`.
        #[arg(long = "set", value_name = "KEY=VALUE")]
        sets: Vec<String>,
        /// On a SMAC map: the learners to time, comma-separated (team reward;
        /// `macca-omar` is OMAR on MACCA's rewards), e.g. `--algo shaq,qmix-cql`.
        #[arg(long = "algo", value_delimiter = ',', default_value = "icql,omar,maicq,macca-omar")]
        algos: Vec<String>,
    },
    /// The cores' arithmetic together: fused multiply-adds per second on one
    /// thread and on each thread count at once (the ceiling of an arithmetic-bound
    /// kernel's speed-up; `bench train` prints it too).
    Cores {
        /// Thread counts to time together, comma-separated.
        #[arg(long, value_delimiter = ',', default_value = "1,2", value_parser = crate::config::threads_arg)]
        threads: Vec<usize>,
        /// Seconds of each measurement.
        #[arg(long, default_value_t = 1.0)]
        seconds: f64,
    },
    /// Milliseconds per MATD3 behaviour update round.
    Update {
        #[arg(long, default_value_t = 1, value_parser = crate::config::threads_arg)]
        threads: usize,
    },
    /// Milliseconds per QMIX update (batch 128 episodes) on a SMAC map, by phase.
    Qmix {
        #[arg(long, default_value = "smac:2s3z")]
        env: String,
        #[arg(long, default_value_t = 2, value_parser = crate::config::threads_arg)]
        threads: usize,
        #[arg(long, default_value_t = 10)]
        updates: usize,
    },
    /// Environment steps per second of the batched simulator.
    Env {
        #[arg(long, default_value = "cn")]
        scenario: String,
        /// Environments stepped together.
        #[arg(long, default_value_t = 4096)]
        envs: usize,
        #[arg(long, default_value_t = 1, value_parser = crate::config::threads_arg)]
        threads: usize,
        /// Seconds to measure for.
        #[arg(long, default_value_t = 3.0)]
        seconds: f64,
    },
}

/// Collection speed with the shipped behaviour policies (nothing is written).
fn bench_collect(env: &str, transitions: usize, threads: usize) -> Result<f64> {
    if env.starts_with("smac:") {
        return bench_collect_smac(env, threads);
    }
    let env = EnvId::parse(env)?;
    let b = Behaviour::load(&macca_behaviour::shipped_policies(env))?;
    macca_nn::set_threads(1);
    let episodes = transitions.div_ceil(macca_envs::EPISODE_LENGTH);
    let mut quiet = crate::progress::TrainBar {
        pb: indicatif::ProgressBar::hidden(),
        quiet: true,
    };
    let start = Instant::now();
    let ds = b.collect_tier(env, Tier::Expert, episodes, 0, 0.1, threads, &mut quiet)?;
    let secs = start.elapsed().as_secs_f64();
    let rate = ds.len() as f64 / secs;
    say!(
        "bench collect: {env} expert, {} transitions, {threads} env thread(s): {} transitions/s ({secs:.2} s)",
        ds.len(),
        group(rate as u64)
    );
    Ok(rate)
}

/// 5,000 greedy Expert episodes of a SMAC map with its shipped QMIX policy.
fn bench_collect_smac(env: &str, threads: usize) -> Result<f64> {
    let map = macca_envs::smac::SmacMap::parse(env)?;
    let b = macca_behaviour::smac_tiers::SmacBehaviour::load(&macca_behaviour::smac_tiers::shipped(map), map)?;
    let start = Instant::now();
    let ds = b.collect(map, Tier::Expert, 5000, 0, threads, &mut macca_behaviour::qmix::Silent)?;
    let secs = start.elapsed().as_secs_f64();
    let rate = ds.len() as f64 / secs;
    say!(
        "bench collect: {} expert, {} episodes, {} transitions, {threads} thread(s): {} transitions/s ({secs:.2} s)",
        map.id(),
        ds.card.episodes,
        ds.len(),
        group(rate as u64)
    );
    Ok(rate)
}

pub(crate) fn run(cmd: BenchCommand) -> Result<ExitCode> {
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
            env,
            threads,
            rounds,
            episodes,
            transitions,
            repeat,
            sets,
            algos,
        } => {
            if env.starts_with("smac:") {
                let rounds = rounds.unwrap_or(20);
                if threads.is_empty() || threads.contains(&0) || rounds < 2 || episodes == 0 {
                    return Err(bad_input(
                        "--threads and --episodes: expected at least 1; --rounds: at least 2",
                    ));
                }
                distinct_threads(&threads)?;
                let algos = algos
                    .iter()
                    .map(|a| match a.as_str() {
                        "macca-omar" => Ok((macca_learn::Algo::Omar, macca_learn::RewardMode::Macca)),
                        _ => macca_learn::Algo::parse(a)
                            .map(|a| (a, macca_learn::RewardMode::Team))
                            .map_err(|e| bad_input(format!("--algo: {e}"))),
                    })
                    .collect::<Result<Vec<_>>>()?;
                bench_train_smac(&env, &threads, rounds, episodes, &sets, &algos)?;
                return Ok(ExitCode::SUCCESS);
            }
            if env != "cn" {
                return Err(bad_input(format!(
                    "--env {env}: expected cn or a SMAC map (smac:2s3z, ...)"
                )));
            }
            let rounds = rounds.unwrap_or(2001);
            if threads.is_empty() || threads.contains(&0) || rounds == 0 || transitions == 0 || repeat == 0 {
                return Err(bad_input(
                    "--threads, --rounds, --transitions and --repeat: expected at least 1",
                ));
            }
            distinct_threads(&threads)?;
            bench_train(&threads, rounds, transitions, repeat)?;
            Ok(ExitCode::SUCCESS)
        }
        BenchCommand::Cores { threads, seconds } => {
            if threads.is_empty() || threads.contains(&0) || !(seconds > 0.0 && seconds <= 60.0) {
                return Err(bad_input(
                    "--threads: expected counts of at least 1; --seconds: expected a number in (0, 60]",
                ));
            }
            distinct_threads(&threads)?;
            bench_cores(&threads, seconds);
            Ok(ExitCode::SUCCESS)
        }
        BenchCommand::Causal {
            threads,
            iterations,
            sets,
        } => {
            crate::causal_cmd::bench(threads, iterations, &sets)?;
            Ok(ExitCode::SUCCESS)
        }
        BenchCommand::Qmix { env, threads, updates } => {
            let map = macca_envs::smac::SmacMap::parse(&env)?;
            if threads == 0 || updates == 0 {
                return Err(bad_input("--threads and --updates: expected at least 1"));
            }
            macca_nn::set_threads(threads);
            let cfg = macca_behaviour::qmix::QmixConfig::default();
            let mut q = macca_behaviour::qmix::Qmix::new(map, &cfg)?;
            let p = q.bench_updates(updates, threads)?;
            let ms = |x: f64| x * 1e3 / p.updates as f64;
            let total = p.batch + p.online + p.target + p.mixer + p.backward + p.optimiser;
            say!(
                "bench qmix: {} batch {} (mean padded length {:.0}), {threads} thread(s): {:.0} ms per update = batch {:.0} + \
                 online unroll {:.0} + target {:.0} + mixer and loss {:.0} + backward {:.0} + clip and Adam {:.0}",
                map.id(),
                cfg.batch,
                p.rows as f64 / (p.updates * cfg.batch) as f64,
                ms(total),
                ms(p.batch),
                ms(p.online),
                ms(p.target),
                ms(p.mixer),
                ms(p.backward),
                ms(p.optimiser)
            );
            Ok(ExitCode::SUCCESS)
        }
        BenchCommand::Update { threads } => {
            macca_nn::set_threads(threads);
            let cfg = macca_behaviour::Matd3Config::default();
            for (env, n, o) in [("cn", 3, 18), ("pp", 4, 16), ("world", 4, 24)] {
                let s = macca_behaviour::matd3::bench_update(n, o, 100, &cfg)?;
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
pub(crate) fn bench_env(scenario: &str, envs: usize, threads: usize, seconds: f64) -> Result<f64> {
    if envs == 0 || threads == 0 {
        return Err(bad_input("--envs and --threads must be at least 1"));
    }
    if !(seconds.is_finite() && seconds > 0.0) {
        return Err(bad_input(format!(
            "--seconds: expected a positive number, got {seconds}"
        )));
    }
    if scenario.starts_with("smac:") {
        return bench_smac(scenario, envs, threads, seconds);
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

/// SMAC battles with uniformly random available actions (drawn inside the
/// timing: the policy is part of what is measured).
fn bench_smac(scenario: &str, envs: usize, threads: usize, seconds: f64) -> Result<f64> {
    let map = macca_envs::smac::SmacMap::parse(scenario)?;
    let mut batch = macca_envs::smac::SmacBatch::new(map, envs, 0)?.with_threads(threads)?;
    let (n, na) = (batch.n_agents(), batch.n_actions());
    let mut rng = macca_envs::Rng::new(7, 7);
    let mut acts = vec![0usize; envs * n];
    let mut draw = |batch: &macca_envs::smac::SmacBatch, acts: &mut [usize]| {
        for (k, a) in acts.iter_mut().enumerate() {
            let av = &batch.avail_actions()[k * na..(k + 1) * na];
            let count = av.iter().filter(|&&v| v == 1).count() as u64;
            let mut pick = rng.next_u64() % count;
            for (j, &v) in av.iter().enumerate() {
                if v == 1 {
                    if pick == 0 {
                        *a = j;
                        break;
                    }
                    pick -= 1;
                }
            }
        }
    };
    for _ in 0..4 {
        draw(&batch, &mut acts);
        batch.step(&acts)?;
    }
    let start = Instant::now();
    let mut steps = 0u64;
    while start.elapsed().as_secs_f64() < seconds {
        draw(&batch, &mut acts);
        batch.step(&acts)?;
        steps += envs as u64;
    }
    let secs = start.elapsed().as_secs_f64();
    let rate = steps as f64 / secs;
    say!(
        "bench env: scenario {scenario}, {envs} envs, {threads} thread(s), random policy: {} env steps/s ({:.0} ns per env step, {steps} steps in {secs:.2} s)",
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
    rounds: usize,
}

impl RoundClock {
    fn start() -> RoundClock {
        RoundClock {
            start: Instant::now(),
            first: None,
            rounds: 0,
        }
    }
}

/// A timed run's options: no run directory.
fn bench_options() -> macca_learn::RunOptions<'static> {
    macca_learn::RunOptions {
        out: None,
        dataset_label: "bench".into(),
        fresh: true,
        stop_after: None,
        causal_init: None,
    }
}

impl macca_learn::TrainProgress for RoundClock {
    fn round(&mut self, _: usize, _: usize) {
        self.rounds += 1;
        if self.first.is_none() {
            self.first = Some(self.start.elapsed().as_secs_f64());
        }
    }
    fn eval(&mut self, _: &macca_learn::EvalRow) {}
    fn note(&mut self, _: &str) {}
}

/// Times OMAR (team reward) and MACCA-OMAR (TCPA) runs of `rounds` update rounds
/// on a CN-Expert dataset, evaluations included, at each thread count; prints
/// each run, its projection to OMAR's 2,001 rounds and its time per phase, then
/// the speed-up of every thread count over the first (of the median of
/// `repeat` runs, the thread counts taking turns).
fn bench_train(threads: &[usize], rounds: usize, transitions: usize, repeat: usize) -> Result<()> {
    use macca_learn::{Algo, OfflineData, RewardMode, TrainConfig};
    let path = macca_kernels::fused::KernelPath::current();
    let dir = std::env::temp_dir().join(format!("macca-bench-train-{}", std::process::id()));
    crate::behaviour_cmd::collect_into(EnvId::Cn, Tier::Expert, transitions, 0, &dir)?;
    let ds = macca_data::Dataset::load(&dir)?;
    let _ = std::fs::remove_dir_all(&dir);
    let data = OfflineData::new(macca_causal::DatasetTensors::new(ds))?;
    say!("bench train: {}; fused kernels: {} path", cpu_summary(), path.name());
    // What the cores give together, before the learners start libtorch's threads.
    bench_cores(threads, 1.0);
    let mut projected: Vec<(String, usize, f64)> = Vec::new();
    // Every other set in reverse order (1, 2, 2, 1, 1, 2, ...): a drift that is
    // linear in time then falls on every thread count alike.
    let order: Vec<usize> = (0..repeat)
        .flat_map(|r| {
            let mut v = threads.to_vec();
            if r % 2 == 1 {
                v.reverse();
            }
            v
        })
        .collect();
    for &t in &order {
        // After the collection, which runs libtorch on one thread.
        macca_nn::set_threads(t);
        for reward in [RewardMode::Team, RewardMode::Macca] {
            let mut cfg = TrainConfig::for_task(Algo::Omar, reward, Some(EnvId::Cn), Tier::Expert);
            cfg.rounds = rounds;
            let mut env = macca_behaviour::eval_env(EnvId::Cn, cfg.eval_episodes, 0)?;
            let opts = bench_options();
            let _ = macca_learn::phases::take();
            let mut clock = RoundClock::start();
            let start = clock.start;
            let s = macca_learn::train(&data, &cfg, &mut env, &opts, &mut clock)?;
            let secs = start.elapsed().as_secs_f64();
            let phases = macca_learn::phases::take();
            // Setup (tensors, networks, the first evaluation and round) once; the
            // later rounds' rate (evaluations and the final report included) for the rest.
            let first = clock.first.unwrap_or(secs);
            let per_round = if rounds > 1 {
                (secs - first) / (rounds - 1) as f64
            } else {
                secs
            };
            let full = first + per_round * 2000.0;
            say!(
                "bench train: {} on CN-Expert ({} transitions), {rounds} rounds with {} evaluations, {t} thread(s): {secs:.1} s (first round {first:.2} s, then {:.1} ms per round; 2,001 rounds: {full:.0} s)",
                s.column,
                data.len,
                // Before every `eval_every`-th round, and after the last.
                rounds.div_ceil(cfg.eval_every) + 1,
                per_round * 1e3,
            );
            say!("  ms per round by phase: {}", by_phase(&phases, secs, rounds, "other"));
            if phases
                .iter()
                .any(|(p, x)| *p == macca_learn::phases::Phase::Overlap && *x != 0.0)
            {
                say!(
                    "  (overlap is minus the time counted twice: the critics' and the TD targets' forward passes and the actors' run as a task \
                     of CQL's fused head, and the actors' value term as a task of OMAR's search, inside their time; under TCPA the causal \
                     step runs beside TD target, critic forward and CQL sampled actions)"
                );
            }
            projected.push((s.column.clone(), t, full));
        }
    }
    // The median projection of every (column, thread count), in the order first run.
    let mut medians: Vec<(String, usize, f64, Vec<f64>)> = Vec::new();
    for (col, t, full) in &projected {
        match medians.iter_mut().find(|(c, u, _, _)| c == col && u == t) {
            Some(m) => m.3.push(*full),
            None => medians.push((col.clone(), *t, 0.0, vec![*full])),
        }
    }
    for m in &mut medians {
        // The runs in the order they ran; sorted for the median.
        let runs: Vec<String> = m.3.iter().map(|x| format!("{x:.0}")).collect();
        m.3.sort_by(f64::total_cmp);
        let v = &m.3;
        m.2 = if v.len() % 2 == 1 {
            v[v.len() / 2]
        } else {
            (v[v.len() / 2 - 1] + v[v.len() / 2]) / 2.0
        };
        if repeat > 1 {
            say!(
                "bench train: {}, {} thread(s): median {:.0} s of {} runs ({} s)",
                m.0,
                m.1,
                m.2,
                v.len(),
                runs.join(", ")
            );
        }
    }
    for (col, t, full, _) in &medians {
        if let Some((_, t0, base, _)) = medians.iter().find(|(c, _, _, _)| c == col) {
            if t != t0 {
                say!("bench train: {col}: {t} threads {:.2}x faster than {t0}", base / full);
            }
        }
    }
    Ok(())
}

/// Times the discrete learners `algos` (by default the paper's three on the
/// team reward, and MACCA-OMAR) for `rounds` rounds of 128
/// episodes of `episodes` Expert battles of `env` at each thread count: ms per
/// round by phase, transitions per round, and the projected time of runs of
/// 2M and 10M transitions (evaluations every 10,000 at the measured cost),
/// with the settings `extra` on every run (those of the causal model on MACCA-OMAR's).
fn bench_train_smac(
    env: &str,
    threads: &[usize],
    rounds: usize,
    episodes: usize,
    extra: &[String],
    algos: &[(macca_learn::Algo, macca_learn::RewardMode)],
) -> Result<()> {
    use macca_learn::{Flags, RewardMode, TrainConfig};
    let ds = macca_behaviour::tiers::collect_smac(
        env,
        "expert",
        episodes,
        0,
        2,
        None,
        None,
        &mut macca_behaviour::qmix::Silent,
    )?;
    let data = macca_learn::discrete::EpisodeData::new(&ds)?;
    let steps: usize = data.episodes.iter().map(|e| e.len()).sum();
    say!(
        "bench train: {}; {env} Expert, {} episodes of {:.1} steps on average",
        cpu_summary(),
        data.episodes.len(),
        steps as f64 / data.episodes.len() as f64
    );
    for &t in threads {
        macca_nn::set_threads(t);
        for &(algo, reward) in algos {
            // A budget the rounds use up, one evaluation at the start (timed
            // apart, as the first round) and one after the last.
            let budget = rounds * 128.min(data.episodes.len()) * steps / data.episodes.len();
            let sets = vec![
                format!("episodes.transitions={budget}"),
                format!("episodes.eval_transitions={}", budget * 10),
                "episodes.final_battles=0".to_string(),
            ];
            let causal = |k: &String| k.starts_with("causal.");
            let ours = extra.iter().filter(|k| reward == RewardMode::Macca || !causal(k));
            let sets: Vec<String> = sets.into_iter().chain(ours.cloned()).collect();
            let cfg = TrainConfig::resolve(Flags::all(algo, reward, 0), &ds.card, None, &sets)?;
            let opts = bench_options();
            let _ = macca_learn::phases::take();
            let mut clock = RoundClock::start();
            let start = clock.start;
            let s = macca_learn::run::train_episodes(&data, &cfg, &opts, &mut clock)?;
            let secs = start.elapsed().as_secs_f64();
            let phases = macca_learn::phases::take();
            let eval: f64 = phases
                .iter()
                .filter(|(p, _)| *p == macca_learn::phases::Phase::Eval)
                .map(|(_, x)| x)
                .sum::<f64>()
                / 2.0;
            // Rounds after the first: the set-up (the episodes' causal rows, the
            // models) and the first evaluation come before the first round ends.
            let n = clock.rounds;
            let setup = clock.first.unwrap_or(0.0);
            let per_round = (secs - setup - eval) / (n.max(2) - 1) as f64;
            let per_transition = per_round * n as f64 / budget.max(1) as f64;
            let run = |total: f64| setup + total * per_transition + (total / 10_000.0) * eval;
            let timed: Vec<_> = phases
                .into_iter()
                .filter(|(p, _)| *p != macca_learn::phases::Phase::Eval)
                .collect();
            let parts = by_phase(&timed, per_round * n as f64, n, "the learner's update");
            say!(
                "bench train: {} on {env}, {t} thread(s): {n} rounds of about {} transitions, {:.0} ms per round ({}); set-up and the first round {:.2} s; an evaluation of 32 battles {:.2} s; 2M transitions {:.1} min, 10M {:.1} min",
                s.column,
                budget / n.max(1),
                per_round * 1e3,
                parts,
                setup,
                eval,
                run(2e6) / 60.0,
                run(1e7) / 60.0,
            );
        }
    }
    Ok(())
}

/// Each phase's milliseconds per round of `rounds`, and what `total` seconds
/// leave beside them, as `rest`.
fn by_phase(phases: &[(macca_learn::phases::Phase, f64)], total: f64, rounds: usize, rest: &str) -> String {
    let ms = |x: f64| x * 1e3 / rounds as f64;
    let known: f64 = phases.iter().map(|(_, x)| x).sum();
    let mut parts: Vec<String> = phases
        .iter()
        .filter(|(_, x)| *x != 0.0)
        .map(|(p, x)| format!("{} {:.1}", p.name(), ms(*x)))
        .collect();
    parts.push(format!("{rest} {:.1}", ms((total - known).max(0.0))));
    parts.join(", ")
}

/// Refuses a thread count given twice (`--repeat` is the way to time one again).
fn distinct_threads(threads: &[usize]) -> Result<()> {
    if let Some((i, t)) = threads.iter().enumerate().find(|(i, t)| threads[..*i].contains(t)) {
        return Err(bad_input(format!(
            "--threads: expected distinct counts, got {t} twice (at positions {} and {}); use --repeat to time again",
            threads.iter().position(|u| u == t).unwrap_or(0) + 1,
            i + 1
        )));
    }
    Ok(())
}

/// Prints the combined fused multiply-add rate of each thread count and its
/// ratio to one thread's.
fn bench_cores(threads: &[usize], seconds: f64) {
    let iters = macca_kernels::probe::iters_for(seconds);
    let lp = if macca_kernels::probe::vector_loop() {
        "AVX2 + FMA"
    } else {
        "portable"
    };
    let one = macca_kernels::probe::gflops(1, iters);
    let parts: Vec<String> = threads
        .iter()
        .map(|&t| {
            let r = if t == 1 {
                one
            } else {
                macca_kernels::probe::gflops(t, iters)
            };
            format!("{t} thread(s) {r:.1} GFLOP/s ({:.2}x)", r / one)
        })
        .collect();
    say!("bench cores: {}; {lp} loop: {}", cpu_summary(), parts.join(", "));
}

/// The processor's model and vector extensions, from `/proc/cpuinfo` where there is one.
fn cpu_summary() -> String {
    let info = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
    let field = |name: &str| {
        info.lines()
            .find(|l| l.starts_with(name))
            .and_then(|l| l.split_once(':'))
            .map(|(_, v)| v.trim().to_string())
    };
    let model = field("model name").unwrap_or_else(|| std::env::consts::ARCH.to_string());
    let flags = field("flags").unwrap_or_default();
    let vec: Vec<&str> = flags
        .split_whitespace()
        .filter(|f| ["avx", "avx2", "fma", "avx512f", "avx512bw", "avx512vl"].contains(f))
        .collect();
    let cores = std::thread::available_parallelism().map_or(0, |n| n.get());
    format!(
        "{model}, {cores} cores, flags {}",
        if vec.is_empty() { "-".into() } else { vec.join(" ") }
    )
}
