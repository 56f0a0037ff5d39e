//! `macca train`, `macca sweep` and `macca table`: offline learners on a
//! dataset, grids of runs, and the paper's tables.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use anyhow::Result;
use clap::{Args, Parser as _};
use macca_data::Dataset;
use macca_envs::{BatchEnv, Scenario};
use macca_learn::run::{EvalRow, RunOptions, TrainProgress};
use macca_learn::{Algo, LearnError, RewardMode, RunSummary, TrainConfig};
use serde::Deserialize;

use crate::progress::bar;
use crate::{bad_input, config};

#[derive(Args, Clone)]
pub struct TrainArgs {
    /// icql, omar or maicq.
    #[arg(long)]
    pub algo: String,
    /// team (every agent gets the team reward), individual (oracle: the true
    /// individual rewards) or macca (rewards assigned by the causal model).
    #[arg(long, default_value = "team")]
    pub reward: String,
    /// Dataset directory (card.json and data.npz).
    #[arg(long)]
    pub dataset: PathBuf,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Run directory: config.json, metrics.jsonl, checkpoints, summary.json, curve.png.
    /// A run directory holding a checkpoint of the same configuration is resumed.
    #[arg(long)]
    pub out: PathBuf,
    /// `--config`, `--set` (e.g. `--set rounds=500` or `--set schedule=tcb`; defaults: OMAR's,
    /// for the dataset's task), `--threads`.
    #[command(flatten)]
    pub options: config::Options,
    /// Start afresh even if `out` holds a checkpoint.
    #[arg(long)]
    pub fresh: bool,
    /// No per-evaluation lines.
    #[arg(long)]
    pub quiet: bool,
    /// Stop after this many rounds, leaving a checkpoint (rerun the same command to resume).
    #[arg(long)]
    pub stop_after: Option<usize>,
}

pub fn conv(e: LearnError) -> anyhow::Error {
    match e {
        LearnError::Data(d) => anyhow::Error::new(d),
        e if e.is_bad_input() => bad_input(e),
        e => anyhow::anyhow!("{e}"),
    }
}

/// The evaluation environment of a dataset: its scenario with the shipped frozen
/// prey where there is one, `episodes` environments.
pub fn eval_env(env_id: &str, episodes: usize, seed: u64) -> Result<BatchEnv> {
    let scn = Scenario::from_id(env_id).map_err(|e| {
        bad_input(format!(
            "dataset card: env '{env_id}' has no simulator to evaluate in ({e})"
        ))
    })?;
    let prey = if scn.n_controlled() < scn.n_agents() {
        let dir = crate::behaviour_cmd::shipped_policies(scn.id());
        macca_nn::behaviour::Behaviour::load(&dir)?.prey
    } else {
        None
    };
    Ok(macca_nn::behaviour::env_with_prey(&scn, episodes, seed, prey.as_ref())?)
}

/// The resolved configuration of `args` for dataset `ds`.
pub fn resolve_config(args: &TrainArgs, card: &macca_data::Card) -> Result<TrainConfig> {
    let algo = Algo::parse(&args.algo).map_err(conv)?;
    let reward = RewardMode::parse(&args.reward).map_err(conv)?;
    let defaults = TrainConfig::for_task(algo, reward, &card.env, &card.tier);
    let mut cfg: TrainConfig = args.options.resolve(defaults)?;
    cfg.algo = algo;
    cfg.reward = reward;
    cfg.seed = args.seed;
    cfg.validate().map_err(conv)?;
    Ok(cfg)
}

struct Bar {
    pb: indicatif::ProgressBar,
    quiet: bool,
}

impl TrainProgress for Bar {
    fn round(&mut self, done: usize, total: usize) {
        self.pb.set_length(total as u64);
        self.pb.set_position(done as u64);
    }
    fn eval(&mut self, r: &EvalRow) {
        let s = r.score.map(|s| format!("score {s:6.1}")).unwrap_or_default();
        self.pb.set_message(format!("return {:.1} {s}", r.ret));
        if !self.quiet {
            let line = format!("round {:>5}: return {:9.3} {s}", r.round, r.ret);
            if self.pb.is_hidden() {
                eprintln!("{line}");
            } else {
                self.pb.println(line);
            }
        }
    }
    fn note(&mut self, msg: &str) {
        if self.pb.is_hidden() {
            eprintln!("{msg}");
        } else {
            self.pb.println(msg);
        }
    }
}

/// Trains one run; returns its summary.
pub fn train_run(args: &TrainArgs) -> Result<RunSummary> {
    crate::causal_cmd::check_threads(args.options.threads)?;
    macca_nn::set_threads(args.options.threads);
    let ds = Dataset::load(&args.dataset)?;
    let cfg = resolve_config(args, &ds.card)?;
    if args.out.is_file() {
        return Err(bad_input(format!(
            "{}: exists and is not a directory",
            args.out.display()
        )));
    }
    let mut env = eval_env(&ds.card.env, cfg.eval_episodes, cfg.seed)?;
    let mut progress = Bar {
        pb: bar(cfg.rounds as u64, "rounds"),
        quiet: args.quiet,
    };
    let opts = RunOptions {
        out: Some(&args.out),
        dataset_label: args.dataset.display().to_string(),
        fresh: args.fresh,
        stop_after: args.stop_after,
    };
    let r = macca_learn::train(&ds, &cfg, &mut env, &opts, &mut progress);
    progress.pb.finish_and_clear();
    r.map_err(conv)
}

fn fmt_score(s: Option<f64>) -> String {
    s.map(|v| format!("{v:.1}")).unwrap_or_else(|| "n/a".into())
}

/// The card of dataset directory `d`.
fn read_card(d: &Path) -> Result<macca_data::Card> {
    Ok(Dataset::load_card(d)?)
}

/// Whether run directory `out` holds a finished run; an error when it was
/// finished with another configuration than `args` resolves to (a changed
/// `--set` must not be taken for the finished run).
fn finished_as_configured(args: &TrainArgs, card: &macca_data::Card) -> Result<bool> {
    if !args.out.join(macca_learn::run::SUMMARY_FILE).is_file() {
        return Ok(false);
    }
    let cfg = resolve_config(args, card)?;
    let p = args.out.join(macca_learn::run::CONFIG_FILE);
    let old: Option<macca_learn::run::RunConfig> = std::fs::read_to_string(&p)
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok());
    match old {
        Some(old) if old.config == cfg && old.env == card.env && old.tier == card.tier => Ok(true),
        _ => Err(bad_input(format!(
            "{}: finished with another configuration or dataset than this one; use another --out or --fresh",
            p.display()
        ))),
    }
}

pub fn train(args: TrainArgs) -> Result<ExitCode> {
    if !args.fresh && finished_as_configured(&args, &read_card(&args.dataset)?)? {
        let s = macca_learn::run::read_summary(&args.out).map_err(conv)?;
        say!(
            "{}: already finished ({} on {} {}, final score {}, best {}); --fresh to rerun",
            args.out.display(),
            s.column,
            s.env,
            s.tier,
            fmt_score(s.final_score),
            fmt_score(s.best_score)
        );
        return Ok(ExitCode::SUCCESS);
    }
    let s = match train_run(&args) {
        Err(e) if e.to_string().starts_with("stopped after round") => {
            say!("{e}");
            return Ok(ExitCode::SUCCESS);
        }
        r => r?,
    };
    say!(
        "{} ({} reward) on {} {} seed {}: {} rounds in {:.1} s",
        s.column,
        s.reward,
        s.env,
        s.tier,
        s.seed,
        s.rounds,
        s.seconds
    );
    if let Some(c) = &s.causal {
        let ind = c
            .individual_mse
            .as_ref()
            .map(|v| {
                format!(
                    ", individual MSE {}",
                    v.iter().map(|x| format!("{x:.4}")).collect::<Vec<_>>().join("/")
                )
            })
            .unwrap_or_default();
        say!(
            "causal model: team MSE {:.5}, rho_sr {:.3}, rho_ar {:.3}{ind}",
            c.team_mse,
            c.rho_sr,
            c.rho_ar
        );
    }
    say!(
        "final return {:.3} (normalised {}), best return {:.3} (normalised {})",
        s.final_return,
        fmt_score(s.final_score),
        s.best_return,
        fmt_score(s.best_score)
    );
    say!("wrote {}", args.out.display());
    Ok(ExitCode::SUCCESS)
}

#[derive(Args)]
pub struct SweepArgs {
    /// TOML grid: algos, rewards, datasets, seeds, out, optional threads and [set].
    pub grid: PathBuf,
    /// Runs trained at once (each its own process, one libtorch thread each by default).
    #[arg(long, default_value_t = 1)]
    pub workers: usize,
    /// Print where each run of the grid stands (finished with its final score, at a
    /// checkpoint, not started) and train nothing.
    #[arg(long)]
    pub status: bool,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Grid {
    algos: Vec<String>,
    #[serde(default = "default_rewards")]
    rewards: Vec<String>,
    datasets: Vec<PathBuf>,
    seeds: Vec<u64>,
    out: PathBuf,
    #[serde(default)]
    threads: Option<usize>,
    /// Extra `--set` overrides for every run, as key = value.
    #[serde(default)]
    set: toml::Table,
    /// Run-name suffix (e.g. to keep a TCB grid beside TCPA runs).
    #[serde(default)]
    tag: Option<String>,
    /// Ablation variants: each is run for every algorithm, reward, dataset and
    /// seed, with its own tag (run-name suffix) and overrides on top of `set`.
    #[serde(default)]
    variants: Vec<Variant>,
}

#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct Variant {
    tag: String,
    #[serde(default)]
    set: toml::Table,
}

fn default_rewards() -> Vec<String> {
    vec!["team".into(), "macca".into()]
}

/// `macca sweep`: expands the grid, skips finished runs, resumes interrupted
/// ones, runs `workers` at a time, and appends each result to `OUT/results.jsonl`.
pub fn sweep(args: SweepArgs) -> Result<ExitCode> {
    let text = std::fs::read_to_string(&args.grid).map_err(|e| bad_input(format!("{}: {e}", args.grid.display())))?;
    let grid: Grid = toml::from_str(&text)
        .map_err(|e| bad_input(format!("{}: {}", args.grid.display(), e.to_string().replace('\n', " "))))?;
    if args.workers == 0 {
        return Err(bad_input("--workers must be at least 1"));
    }
    for a in &grid.algos {
        Algo::parse(a).map_err(|e| bad_input(format!("{}: algos: {e}", args.grid.display())))?;
    }
    for r in &grid.rewards {
        RewardMode::parse(r).map_err(|e| bad_input(format!("{}: rewards: {e}", args.grid.display())))?;
    }
    let mut base_sets = Vec::new();
    crate::config::flatten_sets(&grid.set, "", &mut base_sets);
    // (tag, overrides) per variant; without variants, the grid's own tag.
    let variants: Vec<(Option<String>, Vec<String>)> = if grid.variants.is_empty() {
        vec![(grid.tag.clone(), base_sets.clone())]
    } else {
        grid.variants
            .iter()
            .map(|v| {
                let mut sets = base_sets.clone();
                crate::config::flatten_sets(&v.set, "", &mut sets);
                let tag = match &grid.tag {
                    Some(t) => format!("{t}-{}", v.tag),
                    None => v.tag.clone(),
                };
                (Some(tag), sets)
            })
            .collect()
    };
    let mut jobs: Vec<(String, Vec<String>)> = Vec::new();
    let mut cards = Vec::new();
    for d in &grid.datasets {
        let card = read_card(d)?;
        let task = format!("{}-{}", card.env, card.tier);
        for ((tag, sets), a) in variants.iter().flat_map(|v| grid.algos.iter().map(move |a| (v, a))) {
            for r in &grid.rewards {
                for s in &grid.seeds {
                    let tag = tag.as_ref().map(|t| format!("-{t}")).unwrap_or_default();
                    let out = grid
                        .out
                        .join(&task)
                        .join(format!("{a}-{r}{tag}"))
                        .join(format!("seed{s}"));
                    let mut argv = vec![
                        "train".to_string(),
                        "--algo".into(),
                        a.clone(),
                        "--reward".into(),
                        r.clone(),
                        "--dataset".into(),
                        d.display().to_string(),
                        "--seed".into(),
                        s.to_string(),
                        "--out".into(),
                        out.display().to_string(),
                        "--threads".into(),
                        grid.threads.unwrap_or(1).to_string(),
                        "--quiet".into(),
                    ];
                    for kv in sets {
                        argv.push("--set".into());
                        argv.push(kv.clone());
                    }
                    jobs.push((out.display().to_string(), argv));
                    cards.push(card.clone());
                }
            }
        }
    }
    let mut seen = std::collections::HashMap::new();
    for (out, argv) in &jobs {
        if let Some(first) = seen.insert(out.clone(), argv) {
            let dataset = |a: &[String]| a.get(6).cloned().unwrap_or_default();
            return Err(bad_input(format!(
                "{}: two runs would share the folder {out} (datasets {} and {} have the same env and tier, or a seed or variant is listed twice)",
                args.grid.display(),
                dataset(first),
                dataset(argv)
            )));
        }
    }
    let results = grid.out.join("results.jsonl");
    let total = jobs.len();
    let mut todo: Vec<(String, Vec<String>)> = Vec::new();
    let mut finished = Vec::new();
    for ((out, argv), card) in jobs.into_iter().zip(&cards) {
        let w = TrainWrapper::try_parse_from(&argv).map_err(|e| anyhow::anyhow!("sweep job {out}: {e}"))?;
        if finished_as_configured(&w.args, card)? {
            finished.push(out);
        } else {
            todo.push((out, argv));
        }
    }
    if args.status {
        print_status(&finished, &todo)?;
        return Ok(ExitCode::SUCCESS);
    }
    std::fs::create_dir_all(&grid.out).map_err(|e| anyhow::anyhow!("{}: {e}", grid.out.display()))?;
    record_finished(&results, &finished)?;
    say!(
        "sweep: {total} runs, {} finished, {} to train, {} at a time",
        total - todo.len(),
        todo.len(),
        args.workers
    );
    let exe = std::env::current_exe()?;
    let pb = bar(todo.len() as u64, "runs");
    let queue = std::sync::Mutex::new(todo.into_iter());
    let failures = std::sync::Mutex::new(Vec::<String>::new());
    let writer = std::sync::Mutex::new(());
    let start = Instant::now();
    std::thread::scope(|sc| {
        for _ in 0..args.workers {
            sc.spawn(|| loop {
                let Some((out, argv)) = queue.lock().expect("queue").next() else {
                    break;
                };
                let status = std::process::Command::new(&exe)
                    .args(&argv)
                    .stdout(std::process::Stdio::null())
                    .stderr(std::process::Stdio::piped())
                    .output();
                match status {
                    Ok(o) if o.status.success() => {
                        let recorded = macca_learn::run::read_summary(Path::new(&out))
                            .map_err(|e| e.to_string())
                            .and_then(|s| {
                                let _g = writer.lock().expect("writer");
                                append_result(&results, &out, &s)
                                    .map_err(|e| format!("{}: {e}", results.display()))
                                    .map(|()| s)
                            });
                        match recorded {
                            Ok(s) => pb.println(format!("{out}: final score {}", fmt_score(s.final_score))),
                            Err(e) => {
                                pb.println(format!("{out}: FAILED: {e}"));
                                failures.lock().expect("failures").push(format!("{out}: {e}"));
                            }
                        }
                    }
                    Ok(o) => {
                        let err = String::from_utf8_lossy(&o.stderr);
                        let last = err.lines().rfind(|l| !l.trim().is_empty()).unwrap_or("").to_string();
                        pb.println(format!("{out}: FAILED: {last}"));
                        failures.lock().expect("failures").push(format!("{out}: {last}"));
                    }
                    Err(e) => failures.lock().expect("failures").push(format!("{out}: {e}")),
                }
                pb.inc(1);
            });
        }
    });
    pb.finish_and_clear();
    let failures = failures.into_inner().expect("failures");
    say!(
        "sweep: done in {:.0} s; results in {}",
        start.elapsed().as_secs_f64(),
        results.display()
    );
    if failures.is_empty() {
        Ok(ExitCode::SUCCESS)
    } else {
        Err(anyhow::anyhow!(
            "{} runs failed; first: {}",
            failures.len(),
            failures[0]
        ))
    }
}

/// `macca sweep --status`: a line per run, then the totals.
fn print_status(finished: &[String], todo: &[(String, Vec<String>)]) -> Result<()> {
    for out in finished {
        let s = macca_learn::run::read_summary(Path::new(out))?;
        say!("{out}: finished, final score {}", fmt_score(s.final_score));
    }
    let mut partial = 0;
    for (out, _) in todo {
        match macca_learn::run::checkpoint_round(Path::new(out)) {
            Some(r) => {
                partial += 1;
                say!("{out}: at its checkpoint of round {r}");
            }
            None => say!("{out}: not started"),
        }
    }
    say!(
        "sweep status: {} runs, {} finished, {partial} at a checkpoint, {} not started",
        finished.len() + todo.len(),
        finished.len(),
        todo.len() - partial
    );
    Ok(())
}

#[derive(Args)]
pub struct TableArgs {
    /// Run directories or folders holding them (searched recursively for
    /// summary.json), and marl-eval JSON files written by an earlier `macca table`
    /// (layouts mpe and rewards; each seed's curve is read back).
    #[arg(required = true)]
    pub runs: Vec<PathBuf>,
    /// mpe (the paper's Table 1 columns), rewards (every reward mode found), or an
    /// ablation: lambda1, lambda2 (scores over training with density rates), h,
    /// graph, schedule (TCB vs TCPA), sparse (cn-sparse returns).
    #[arg(long, default_value = "mpe")]
    pub layout: String,
    /// Output path without extension: writes OUT.md, OUT.csv and OUT.marl-eval.json
    /// (and OUT-curves/ with a PNG per cell).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Use each run's best evaluation instead of its final one.
    #[arg(long)]
    pub best: bool,
    /// Use the mean of each run's last K evaluations instead of its final one.
    #[arg(long, value_name = "K")]
    pub last: Option<usize>,
}

pub fn table(args: TableArgs) -> Result<ExitCode> {
    let (files, dirs): (Vec<PathBuf>, Vec<PathBuf>) = args.runs.iter().cloned().partition(|p| p.is_file());
    let runs = macca_learn::table::find_runs(&dirs).map_err(conv)?;
    let mut imported = Vec::new();
    for f in &files {
        imported.extend(macca_learn::table::import_marl_eval(f).map_err(conv)?);
    }
    if runs.is_empty() && imported.is_empty() {
        return Err(bad_input("no finished runs (summary.json) under the given directories"));
    }
    let curves = args
        .out
        .as_ref()
        .map(|o| PathBuf::from(format!("{}-curves", o.display())));
    let pick = macca_learn::table::Pick::new(args.best, args.last).map_err(conv)?;
    let t = macca_learn::table::build(&runs, &imported, &args.layout, pick, curves.as_deref()).map_err(conv)?;
    say!("{}", t.markdown.trim_end_matches('\n'));
    if let Some(o) = &args.out {
        if let Some(dir) = o.parent().filter(|p| !p.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(|e| anyhow::anyhow!("{}: {e}", dir.display()))?;
        }
        let w = |ext: &str, text: &str| -> Result<()> {
            let p = PathBuf::from(format!("{}.{ext}", o.display()));
            macca_envs::io::write_atomic(&p, text.as_bytes())?;
            say!("wrote {}", p.display());
            Ok(())
        };
        w("md", &t.markdown)?;
        w("csv", &t.csv)?;
        w("marl-eval.json", &serde_json::to_string_pretty(&t.marl_eval)?)?;
    }
    Ok(ExitCode::SUCCESS)
}

/// `macca train`'s arguments, parsed from a sweep job's argument list.
#[derive(clap::Parser)]
struct TrainWrapper {
    #[command(flatten)]
    args: TrainArgs,
}

/// Appends one line `{"run": out, "summary": s}` to `results`.
fn append_result(results: &Path, out: &str, s: &RunSummary) -> std::io::Result<()> {
    let line = serde_json::json!({"run": out, "summary": s}).to_string();
    let mut f = std::fs::OpenOptions::new().create(true).append(true).open(results)?;
    std::io::Write::write_all(&mut f, format!("{line}\n").as_bytes())
}

/// Adds the finished runs that `results` does not list yet (a sweep stopped
/// between a run's end and its line).
fn record_finished(results: &Path, finished: &[String]) -> Result<()> {
    let listed: std::collections::HashSet<String> = std::fs::read_to_string(results)
        .unwrap_or_default()
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter_map(|v| v["run"].as_str().map(str::to_string))
        .collect();
    for out in finished.iter().filter(|o| !listed.contains(*o)) {
        let s = macca_learn::run::read_summary(Path::new(out)).map_err(conv)?;
        append_result(results, out, &s).map_err(|e| anyhow::anyhow!("{}: {e}", results.display()))?;
    }
    Ok(())
}
