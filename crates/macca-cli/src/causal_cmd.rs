//! `macca causal fit / plot / synth / eval` and the causal-model benchmark.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use anyhow::Result;
use clap::Subcommand;
use macca_causal::families::{family_dataset, Family};
use macca_causal::fit_run::{fit_run_dir, FitOutcome};
use macca_causal::{evaluate_run, plot::plot_run, CausalConfig, DatasetTensors, FitProgress, StepMetrics, SYNTH_NOISE};
use macca_data::{Dataset, Tier};

use crate::progress::bar;
use crate::{bad_input, config};

#[derive(Subcommand)]
pub(crate) enum CausalCommand {
    /// Trains the causal model (psi_g masks, psi_r individual rewards) on a dataset.
    Fit {
        /// Dataset directory (card.json and data.npz).
        #[arg(long)]
        dataset: PathBuf,
        /// Run directory to create: checkpoint, metrics.jsonl, masks.json, config.toml.
        #[arg(long)]
        out: PathBuf,
        #[command(flatten)]
        options: config::Options,
        /// Replace `out` if it exists (the old run stays until the new one is complete).
        #[arg(long)]
        overwrite: bool,
        /// Stop at the first checkpoint at or after this step (rerun the same command to resume).
        #[arg(long, value_parser = config::at_least_one)]
        stop_after: Option<usize>,
    },
    /// Draws a run's masks: s->r and a->r heatmaps and their evolution (PNG).
    Plot {
        /// Run directory (from `macca causal fit`).
        run: PathBuf,
        /// Directory for the PNG files (default: RUN/plots).
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Writes a synthetic dataset whose individual rewards have known parents.
    Synth {
        /// A benchmark family: linear, nonlinear, interaction, nonadditive,
        /// product, mixed, weak-S (S: signal-to-noise ratio), cross, wide,
        /// scale-K, small, cross-product, the symmetric offsets and spikes
        /// (each agent's reward one function of its own frame), or the
        /// discrete-action d-own, d-cross-product, d-offsets and d-spikes.
        #[arg(long)]
        task: String,
        /// Dataset directory to create.
        #[arg(long)]
        out: PathBuf,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Transitions, rounded up to whole 25-step episodes (default: the
        /// family's, 50,000; `small` 10,000).
        #[arg(long)]
        transitions: Option<usize>,
        /// Standard deviation of the reward noise.
        #[arg(long, default_value_t = SYNTH_NOISE)]
        noise: f64,
        /// Replace `out` if it exists.
        #[arg(long)]
        overwrite: bool,
    },
    /// The ground-truth benchmark: every task family fitted with one configuration
    /// (the defaults, then --config / --set) and scored.
    #[command(alias = "bench")]
    Benchmark {
        /// Families to run (default: all), e.g. linear,mixed,weak-3,scale-1000.
        #[arg(long, value_delimiter = ',')]
        tasks: Option<Vec<String>>,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        #[command(flatten)]
        options: config::Options,
        /// Output path without extension: OUT.md, OUT.csv and OUT.json.
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Writes the individual rewards a fitted model assigns to every transition
    /// of a dataset (float32 .npy [T, N]).
    Assign {
        /// Run directory (from `macca causal fit`).
        run: PathBuf,
        /// Dataset directory of the same task.
        #[arg(long)]
        dataset: PathBuf,
        /// .npy file to write.
        #[arg(long)]
        out: PathBuf,
        /// libtorch threads.
        #[arg(long, default_value_t = 1, value_parser = crate::config::threads_arg)]
        threads: usize,
    },
    /// Scores a fitted model against a dataset whose card has true_parents.
    Eval {
        /// Run directory (from `macca causal fit`).
        run: PathBuf,
        /// Dataset directory with true_parents in its card.
        #[arg(long)]
        dataset: PathBuf,
        /// JSON file for the figures (default: RUN/eval.json).
        #[arg(long)]
        out: Option<PathBuf>,
        /// libtorch threads.
        #[arg(long, default_value_t = 1, value_parser = crate::config::threads_arg)]
        threads: usize,
    },
}

struct FitBar {
    pb: indicatif::ProgressBar,
    stop_after: Option<usize>,
}

impl FitProgress for FitBar {
    fn step(&mut self, m: &StepMetrics, total: usize) {
        self.pb.set_length(total as u64);
        self.pb.set_position(m.step as u64);
        self.pb.set_message(format!(
            "loss {:.5} (reward {:.5}, sparsity {:.5})",
            m.loss, m.mse, m.reg
        ));
    }
    fn note(&mut self, msg: &str) {
        self.pb.set_message(msg.to_string());
    }
    fn stop_after_checkpoint(&mut self, step: usize) -> bool {
        self.stop_after.is_some_and(|s| step >= s)
    }
    /// After Ctrl-C or TERM, the fit checkpoints and stops.
    fn interrupted(&mut self) -> bool {
        macca_learn::run::stop_requested()
    }
}

pub(crate) fn check_threads(threads: usize) -> Result<()> {
    if threads == 0 {
        return Err(bad_input("--threads: expected at least 1"));
    }
    macca_nn::set_threads(threads);
    Ok(())
}

pub(crate) fn refuse_existing(out: &Path, overwrite: bool) -> Result<()> {
    if !overwrite && macca_data::store::holds_something(out) {
        return Err(bad_input(format!(
            "{}: exists (pass --overwrite to replace it)",
            out.display()
        )));
    }
    Ok(())
}

fn fmt_list(v: &[f64]) -> String {
    let parts: Vec<String> = v.iter().map(|x| format!("{x:.4}")).collect();
    format!("[{}]", parts.join(", "))
}

pub(crate) fn run(cmd: CausalCommand) -> Result<ExitCode> {
    match cmd {
        CausalCommand::Fit {
            dataset,
            out,
            options,
            overwrite,
            stop_after,
        } => fit(dataset, out, options, overwrite, stop_after),
        CausalCommand::Plot { run, out } => plot(run, out),
        CausalCommand::Synth {
            task,
            out,
            seed,
            transitions,
            noise,
            overwrite,
        } => synth(task, out, seed, transitions, noise, overwrite),
        CausalCommand::Benchmark {
            tasks,
            seed,
            options,
            out,
        } => benchmark(tasks, seed, options, out),
        CausalCommand::Assign {
            run,
            dataset,
            out,
            threads,
        } => assign(run, dataset, out, threads),
        CausalCommand::Eval {
            run,
            dataset,
            out,
            threads,
        } => eval(run, dataset, out, threads),
    }
}

/// `macca causal fit`: a fit of the dataset in its run directory (resumed, or found finished).
fn fit(
    dataset: PathBuf,
    out: PathBuf,
    options: config::Options,
    overwrite: bool,
    stop_after: Option<usize>,
) -> Result<ExitCode> {
    options.set_threads()?;
    // Ctrl-C and TERM: a checkpoint at the next logged step, then the stopped exit code.
    crate::signals::stop_on_signals(&[crate::signals::SIGINT, crate::signals::SIGTERM]);
    let ds = Dataset::load(&dataset)?;
    let cfg = CausalConfig::resolve_options(ds.card.tier, options.config.as_deref(), &options.sets)?;
    let data = DatasetTensors::new(ds);
    let mut progress = FitBar {
        pb: bar(cfg.steps as u64, "steps"),
        stop_after,
    };
    let start = Instant::now();
    let r = fit_run_dir(&data, &cfg, &out, overwrite, &mut progress);
    progress.pb.finish_and_clear();
    let r = match r? {
        FitOutcome::Trained(r) => r,
        FitOutcome::Finished { masks: m, .. } => {
            say!(
                "{}: already finished (causal fit of {} {}, team mse {:.5}, rho_sr {:.3}, rho_ar {:.3}); \
                 --overwrite to fit again",
                out.display(),
                data.card.env,
                data.card.tier,
                m.team_mse,
                m.rho_sr,
                m.rho_ar
            );
            return Ok(ExitCode::SUCCESS);
        }
    };
    let m = &r.masks;
    let ind = match (
        &m.individual_mse,
        &m.individual_mae,
        &m.equal_split_mse,
        &m.equal_split_mae,
    ) {
        (Some(v), Some(a), Some(ev), Some(ea)) => format!(
            ", individual mse {} (equal split {}), mae {} (equal split {})",
            fmt_list(v),
            fmt_list(ev),
            fmt_list(a),
            fmt_list(ea)
        ),
        (Some(v), ..) => format!(", individual mse {}", fmt_list(v)),
        _ => String::new(),
    };
    say!(
        "causal fit {} ({} {}): {} steps of {} in {:.1} s ({:.2} ms/step), graph {}, last loss {:.5}; \
         team mse {:.5}{ind}, rho_sr {:.3}, rho_ar {:.3}; total {:.1} s; written to {}",
        dataset.display(),
        data.card.env,
        data.card.tier,
        cfg.steps,
        cfg.batch_size,
        r.train_seconds,
        r.train_seconds * 1e3 / cfg.steps as f64,
        cfg.graph.name(),
        r.last.loss,
        m.team_mse,
        m.rho_sr,
        m.rho_ar,
        start.elapsed().as_secs_f64(),
        out.display()
    );
    Ok(ExitCode::SUCCESS)
}

/// `macca causal plot`: a run's mask heatmaps.
fn plot(run: PathBuf, out: Option<PathBuf>) -> Result<ExitCode> {
    let out = out.unwrap_or_else(|| run.join("plots"));
    let p = plot_run(&run, &out)?;
    for f in &p.files {
        say!("{}", f.display());
    }
    match &p.font {
        Some(f) => say!("plots of {} written (text in {})", run.display(), f.display()),
        None => say!(
            "plots of {} written without text: no TrueType font found (set MACCA_FONT=FILE.ttf, or install \
             fonts-dejavu-core)",
            run.display()
        ),
    }
    Ok(ExitCode::SUCCESS)
}

/// `macca causal synth`: a synthetic dataset of a benchmark family.
fn synth(
    task: String,
    out: PathBuf,
    seed: u64,
    transitions: Option<usize>,
    noise: f64,
    overwrite: bool,
) -> Result<ExitCode> {
    let t = Family::parse(&task)?;
    refuse_existing(&out, overwrite)?;
    let ds = family_dataset(t, transitions.unwrap_or(t.transitions()), seed, noise)?;
    ds.save(&out, overwrite)?;
    let tp = ds.card.true_parents.as_ref().expect("synthetic cards have parents");
    say!(
        "synth {}: {} transitions, {} episodes, {} agents, joint state {}, joint action {}, parents per agent \
         (state {:?}, action {:?}), noise {noise}, identifiability {}; written to {}",
        t.name(),
        ds.len(),
        ds.card.episodes,
        ds.n_agents(),
        ds.card.joint_state_dim(),
        ds.n_agents() * ds.action_dim(),
        tp.state,
        tp.action,
        t.identifiability().name(),
        out.display()
    );
    Ok(ExitCode::SUCCESS)
}

/// `macca causal benchmark`: every family fitted and scored.
fn benchmark(
    tasks: Option<Vec<String>>,
    seed: u64,
    options: config::Options,
    out: Option<PathBuf>,
) -> Result<ExitCode> {
    options.set_threads()?;
    let families = match tasks {
        Some(t) => t.iter().map(|n| Family::parse(n)).collect::<Result<Vec<_>, _>>()?,
        None => Family::benchmark(),
    };
    let cfg = CausalConfig::resolve_preset(Tier::Synthetic, |d| options.resolve(d))?;
    cfg.validate()?;
    // Finished families are kept in OUT.partial.json: the same command
    // (same configuration and seed) resumes after the last one.
    let partial = out
        .as_ref()
        .map(|o| PathBuf::from(format!("{}.partial.json", o.display())));
    let mut done: Vec<macca_causal::benchmark::BenchmarkRow> = Vec::new();
    if let Some(p) = partial.as_ref().filter(|p| p.exists()) {
        let v: serde_json::Value = std::fs::read(p)
            .ok()
            .and_then(|b| serde_json::from_slice(&b).ok())
            .ok_or_else(|| {
                bad_input(format!(
                    "{}: not a benchmark record (delete it to start over)",
                    p.display()
                ))
            })?;
        if v["config"] == serde_json::to_value(&cfg)? && v["seed"] == seed {
            done = serde_json::from_value(v["rows"].clone()).unwrap_or_default();
            say!("resuming: {} families already in {}", done.len(), p.display());
        }
    }
    let mut rows = Vec::new();
    for f in families {
        if let Some(r) = done.iter().find(|r| r.family == f.name()) {
            rows.push(r.clone());
            continue;
        }
        let pb = bar(cfg.steps as u64, "steps");
        pb.set_message(f.name());
        let mut progress = FitBar { pb, stop_after: None };
        let row = macca_causal::benchmark::run_family(f, &cfg, seed, &mut progress);
        progress.pb.finish_and_clear();
        let row = row?;
        say!(
            "{}: union F1 {:.2} (P {:.2}, R {:.2}), per-agent MSE {:.4} ({:.2}x the reference), rho_sr {:.2}, \
             rho_ar {:.2}, targets {}, {:.0} s",
            row.family,
            row.union.f1,
            row.union.precision,
            row.union.recall,
            row.per_agent_mse,
            row.ratio,
            row.rho_sr,
            row.rho_ar,
            if row.targets_met { "met" } else { "not met" },
            row.fit_seconds
        );
        rows.push(row);
        if let Some(p) = &partial {
            if let Some(dir) = p.parent().filter(|d| !d.as_os_str().is_empty()) {
                std::fs::create_dir_all(dir).map_err(|e| anyhow::anyhow!("{}: cannot write: {e}", dir.display()))?;
            }
            let mut all = done.clone();
            all.retain(|d| !rows.iter().any(|r| r.family == d.family));
            all.extend(rows.iter().cloned());
            let json = serde_json::json!({"config": cfg, "seed": seed, "rows": all});
            macca_data::write_atomic(p, serde_json::to_string_pretty(&json)?.as_bytes())?;
        }
    }
    let (md, csv) = macca_causal::benchmark::table(&rows);
    say!("{}", md.trim_end());
    let met = rows.iter().filter(|r| r.targets_met).count();
    say!("targets met on {met} of {} families", rows.len());
    if let Some(o) = out {
        if let Some(dir) = o.parent().filter(|p| !p.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(|e| anyhow::anyhow!("{}: cannot write: {e}", dir.display()))?;
        }
        let json = serde_json::json!({"config": cfg, "seed": seed, "rows": rows});
        for (ext, text) in [("md", md), ("csv", csv), ("json", serde_json::to_string_pretty(&json)?)] {
            let p = PathBuf::from(format!("{}.{ext}", o.display()));
            macca_data::write_atomic(&p, text.as_bytes())?;
            say!("wrote {}", p.display());
        }
        if let Some(p) = &partial {
            let _ = std::fs::remove_file(p);
        }
    }
    Ok(ExitCode::SUCCESS)
}

/// `macca causal assign`: the individual rewards of a dataset's transitions.
fn assign(run: PathBuf, dataset: PathBuf, out: PathBuf, threads: usize) -> Result<ExitCode> {
    check_threads(threads)?;
    let model = macca_causal::fit_run::load_fitted(&run)?;
    let data = DatasetTensors::new(Dataset::load(&dataset)?);
    model.check_dataset(&data.card, &dataset.display().to_string())?;
    let r = model.assign_dataset(&data)?;
    let (t, n) = (data.card.transitions as u64, data.card.n_agents as u64);
    let label = out.display().to_string();
    macca_data::store::write_atomic_with(&out, |tmp| macca_data::npy::write_npy_f32(tmp, &label, &[t, n], &r))?;
    say!(
        "assigned the rewards of {t} transitions of {n} agents; written to {}",
        out.display()
    );
    Ok(ExitCode::SUCCESS)
}

/// `macca causal eval` on a dataset without known parents whose simulator
/// records each agent's credit (a SMAC map's): the per-agent errors of the
/// model's split beside the equal split's.
fn eval_credit(run: PathBuf, dataset: PathBuf, data: DatasetTensors, out: Option<PathBuf>) -> Result<ExitCode> {
    let model = macca_causal::fit_run::load_fitted(&run)?;
    let r = macca_causal::credit_errors(
        &model,
        &data,
        (&run.display().to_string(), &dataset.display().to_string()),
    )?;
    let out = out.unwrap_or_else(|| run.join("eval.json"));
    let mut text = serde_json::to_string_pretty(&r)?;
    text.push('\n');
    macca_data::write_atomic(&out, text.as_bytes())?;
    let mean = macca_causal::CreditReport::mean;
    say!(
        "{} {} ({} rows; no true parents: scored against the simulator's per-agent credit): per-agent mse {:.6} \
         (equal split R/N {:.6}), mae {:.6} (equal split {:.6}); team mse {:.6}; per agent mse {} (equal split {}); \
         written to {}",
        r.env,
        r.tier,
        r.rows,
        mean(&r.per_agent_mse),
        mean(&r.equal_split_mse),
        mean(&r.per_agent_mae),
        mean(&r.equal_split_mae),
        r.team_mse,
        fmt_list(&r.per_agent_mse),
        fmt_list(&r.equal_split_mse),
        out.display()
    );
    Ok(ExitCode::SUCCESS)
}

/// `macca causal eval`: a fitted model scored against the true parents.
fn eval(run: PathBuf, dataset: PathBuf, out: Option<PathBuf>, threads: usize) -> Result<ExitCode> {
    check_threads(threads)?;
    let data = DatasetTensors::new(Dataset::load(&dataset)?);
    if data.card.true_parents.is_none() && data.individual.is_some() {
        return eval_credit(run, dataset, data, out);
    }
    let pb = bar(0, "steps");
    pb.set_message("fitting the true-parents reference");
    let mut progress = FitBar { pb, stop_after: None };
    let r = evaluate_run(&run, &data, &dataset.display().to_string(), &mut progress);
    progress.pb.finish_and_clear();
    let r = r?;
    let out = out.unwrap_or_else(|| run.join("eval.json"));
    let mut text = serde_json::to_string_pretty(&r)?;
    text.push('\n');
    macca_data::write_atomic(&out, text.as_bytes())?;
    let prf = |p: &macca_causal::Prf| {
        format!(
            "F1 {:.4} (precision {:.4}, recall {:.4}; {} of {} predicted are true, {} true)",
            p.f1, p.precision, p.recall, p.hits, p.predicted, p.actual
        )
    };
    say!("parents, union over agents, state and action: {}", prf(&r.union));
    say!("parents, union over agents, state: {}", prf(&r.union_state));
    say!("parents, union over agents, action: {}", prf(&r.union_action));
    for (i, p) in r.per_agent_parents.iter().enumerate() {
        say!(
            "agent {i} (matched to predicted agent {}): parents {}",
            r.permutation[i],
            prf(p)
        );
    }
    let scored = r.identifiability == "per-agent" && r.mse_basis == "individual";
    if r.mse_basis == "individual" {
        say!(
            "per-agent reward (best permutation {:?}, offsets removed): mse {:.6}, mae {:.6} (mse per agent {}; \
             without removing offsets {:.6})",
            r.permutation,
            r.per_agent_mse,
            r.per_agent_mae,
            fmt_list(&r.per_agent),
            r.per_agent_mse_raw
        );
        say!(
            "per-agent reward in the model's own agent order (as a learner receives it; offsets removed): \
             mse {:.6}, mae {:.6} (mse per agent {}; without removing offsets {:.6}); own parents F1 per agent {}",
            r.own_order_mse,
            r.own_order_mae,
            fmt_list(&r.own_order),
            r.own_order_mse_raw,
            fmt_list(&r.own_order_parents.iter().map(|p| p.f1).collect::<Vec<_>>())
        );
        say!(
            "equal split (every agent given R / {}; same convention): mse {:.6} (per agent {})",
            r.own_order.len(),
            r.equal_split_mse,
            fmt_list(&r.equal_split)
        );
    } else {
        say!(
            "the dataset has no individual rewards: reward mse {:.6} and mae {:.6} are the team reward's",
            r.per_agent_mse,
            r.per_agent_mae
        );
    }
    say!(
        "reference ({}): mse {:.6}, mae {:.6}; mse ratio {:.3}{}; team mse {:.6}",
        r.reference,
        r.reference_mse,
        r.reference_mae,
        r.ratio,
        if scored {
            " (target <= 2)"
        } else {
            " (not scored: the split is not identified)"
        },
        r.team_mse
    );
    say!(
        "identifiability class {}; targets (union F1 >= 0.9{}): {}; written to {}",
        r.identifiability,
        if scored { ", mse within 2x of the reference" } else { "" },
        if r.targets_met { "met" } else { "not met" },
        out.display()
    );
    say!("{}", r.summary_line());
    Ok(ExitCode::SUCCESS)
}

/// `macca bench causal`: milliseconds per training step and per `assign` call
/// on CN-shaped batches of 1024 (3 agents, D_s 54, D_a 6), default options.
pub(crate) fn bench(threads: usize, iterations: usize, sets: &[String]) -> Result<()> {
    if threads == 0 || iterations == 0 {
        return Err(bad_input("--threads and --iterations must be at least 1"));
    }
    let cfg = CausalConfig::resolve_preset(Tier::Expert, |d| macca_data::settings::resolve(d, None, sets))?;
    let r = macca_causal::bench(&cfg, threads, iterations)?;
    say!("{}", r.line());
    Ok(())
}
