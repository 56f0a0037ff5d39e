//! `macca causal fit / plot / synth / eval` and the causal-model benchmark.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use anyhow::Result;
use clap::Subcommand;
use macca_causal::{
    evaluate_run, fit, plot::plot_run, resumable, resume_fit, synth, CausalConfig, CausalError, FitProgress,
    StepMetrics, SynthTask, SYNTH_NOISE,
};
use macca_data::Dataset;

use crate::progress::bar;
use crate::{bad_input, config};

#[derive(Subcommand)]
pub enum CausalCommand {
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
        #[arg(long)]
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
        /// linear, nonlinear, interaction or nonadditive.
        #[arg(long)]
        task: String,
        /// Dataset directory to create.
        #[arg(long)]
        out: PathBuf,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Transitions (rounded up to whole 25-step episodes).
        #[arg(long, default_value_t = 50_000)]
        transitions: usize,
        /// Standard deviation of the reward noise.
        #[arg(long, default_value_t = SYNTH_NOISE)]
        noise: f64,
        /// Replace `out` if it exists.
        #[arg(long)]
        overwrite: bool,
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
        #[arg(long, default_value_t = 1)]
        threads: usize,
    },
}

/// A causal-model error as the CLI reports it: bad input (exit 2) or not.
fn conv(e: CausalError) -> anyhow::Error {
    match e {
        CausalError::Data(d) => anyhow::Error::new(d),
        e if e.is_bad_input() => bad_input(e),
        e => anyhow::anyhow!("{e}"),
    }
}

struct FitBar {
    pb: indicatif::ProgressBar,
    stop_after: Option<usize>,
}

/// The sibling `.{name}.{what}` of directory `out`.
fn sibling(out: &Path, what: &str) -> Result<std::path::PathBuf> {
    let name = out
        .file_name()
        .ok_or_else(|| bad_input(format!("{}: expected a directory path ending in a name", out.display())))?;
    Ok(out.with_file_name(format!(".{}.{what}", name.to_string_lossy())))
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
}

pub fn check_threads(threads: usize) -> Result<()> {
    if threads == 0 {
        return Err(bad_input("--threads: expected at least 1"));
    }
    macca_causal::set_threads(threads);
    Ok(())
}

fn refuse_existing(out: &Path, overwrite: bool) -> Result<()> {
    if out.exists() && !overwrite && std::fs::read_dir(out).map(|mut d| d.next().is_some()).unwrap_or(true) {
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

pub fn run(cmd: CausalCommand) -> Result<ExitCode> {
    match cmd {
        CausalCommand::Fit {
            dataset,
            out,
            options,
            overwrite,
            stop_after,
        } => {
            let threads = options.threads;
            check_threads(threads)?;
            let ds = Dataset::load(&dataset)?;
            let cfg = options.resolve(CausalConfig::for_tier(&ds.card.tier))?;
            cfg.validate().map_err(conv)?;
            if out.is_file() {
                return Err(bad_input(format!("{}: exists and is not a directory", out.display())));
            }
            // A swap of an --overwrite cut off between its two renames: finish it.
            let new = sibling(&out, "new")?;
            if !out.exists() && new.join(macca_causal::fit::MASKS_FILE).is_file() && !resumable(&new) {
                std::fs::rename(&new, &out).map_err(|e| anyhow::anyhow!("{}: cannot write: {e}", out.display()))?;
            }
            // An unfinished fit in `out` is resumed; --overwrite fits beside the old run
            // (in a sibling that a rerun of the same command resumes) and swaps at the end.
            let replacing = overwrite && out.is_dir() && !resumable(&out);
            let work = if replacing { new } else { out.clone() };
            if !resumable(&out) {
                refuse_existing(&out, overwrite)?;
            }
            let mut progress = FitBar {
                pb: bar(cfg.steps as u64, "steps"),
                stop_after,
            };
            let fresh = |progress: &mut FitBar| -> Result<Result<macca_causal::FitResult, CausalError>> {
                if work != out {
                    let _ = std::fs::remove_dir_all(&work);
                }
                std::fs::create_dir_all(&work).map_err(|e| anyhow::anyhow!("{}: cannot write: {e}", work.display()))?;
                macca_envs::io::write_atomic(&work.join("config.toml"), config::to_toml(&cfg)?.as_bytes())?;
                Ok(fit(&ds, &cfg, Some(&work), progress))
            };
            let start = Instant::now();
            let resumed = resumable(&work);
            let r = match resumed {
                true => match resume_fit(&ds, &cfg, &work, &mut progress) {
                    // --overwrite of an unfinished fit of another configuration: start afresh.
                    Err(CausalError::Mismatch(_)) if overwrite => fresh(&mut progress)?,
                    r => r,
                },
                false => fresh(&mut progress)?,
            };
            progress.pb.finish_and_clear();
            let r = match r {
                Err(CausalError::Interrupted(msg)) => {
                    say!("{msg}: rerun the same command to resume");
                    return Ok(ExitCode::SUCCESS);
                }
                Err(e @ CausalError::Mismatch(_)) if resumed => {
                    return Err(bad_input(format!("{e} (the unfinished fit in {})", work.display())))
                }
                r => r.map_err(conv),
            };
            if replacing && r.is_ok() {
                macca_data::replace_dir(&work, &out)?;
            }
            let r = r?;
            let m = &r.masks;
            let ind = match &m.individual_mse {
                Some(v) => format!(", individual mse {}", fmt_list(v)),
                None => String::new(),
            };
            say!(
                "causal fit {} ({} {}): {} steps of {} in {:.1} s ({:.2} ms/step), graph {}, last loss {:.5}; \
                 team mse {:.5}{ind}, rho_sr {:.3}, rho_ar {:.3}; total {:.1} s; written to {}",
                dataset.display(),
                ds.card.env,
                ds.card.tier,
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
        CausalCommand::Plot { run, out } => {
            let out = out.unwrap_or_else(|| run.join("plots"));
            let p = plot_run(&run, &out).map_err(conv)?;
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
        CausalCommand::Synth {
            task,
            out,
            seed,
            transitions,
            noise,
            overwrite,
        } => {
            let t = SynthTask::from_name(&task).map_err(conv)?;
            refuse_existing(&out, overwrite)?;
            let ds = synth(t, transitions, seed, noise).map_err(conv)?;
            ds.save(&out, overwrite)?;
            let tp = ds.card.true_parents.as_ref().expect("synthetic cards have parents");
            say!(
                "synth {}: {} transitions, {} episodes, {} agents, joint state {}, joint action {}, parents per agent \
                 (state {:?}, action {:?}), noise {noise}; written to {}",
                t.name(),
                ds.len(),
                ds.card.episodes,
                ds.n_agents(),
                ds.card.joint_state_dim(),
                ds.n_agents() * ds.action_dim(),
                tp.state,
                tp.action,
                out.display()
            );
            Ok(ExitCode::SUCCESS)
        }
        CausalCommand::Eval {
            run,
            dataset,
            out,
            threads,
        } => {
            check_threads(threads)?;
            let ds = Dataset::load(&dataset)?;
            let pb = bar(0, "steps");
            pb.set_message("fitting the true-parents reference");
            let mut progress = FitBar { pb, stop_after: None };
            let r = evaluate_run(&run, &ds, &dataset.display().to_string(), &mut progress).map_err(conv);
            progress.pb.finish_and_clear();
            let r = r?;
            let out = out.unwrap_or_else(|| run.join("eval.json"));
            let mut text = serde_json::to_string_pretty(&r)?;
            text.push('\n');
            macca_envs::io::write_atomic(&out, text.as_bytes())?;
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
            if r.mse_basis == "individual" {
                say!(
                    "per-agent reward mse (best permutation {:?}, offsets removed): {:.6} (per agent {}; without \
                     removing offsets {:.6})",
                    r.permutation,
                    r.per_agent_mse,
                    fmt_list(&r.per_agent),
                    r.per_agent_mse_raw
                );
            } else {
                say!(
                    "the dataset has no individual rewards: reward mse is the team reward's, {:.6}",
                    r.per_agent_mse
                );
            }
            say!(
                "reference ({}): mse {:.6}; ratio {:.3} (target <= 2); team mse {:.6}",
                r.reference,
                r.reference_mse,
                r.ratio,
                r.team_mse
            );
            say!(
                "targets (union F1 >= 0.95, mse within 2x of the reference): {}; written to {}",
                if r.targets_met { "met" } else { "not met" },
                out.display()
            );
            say!("{}", r.summary_line());
            Ok(ExitCode::SUCCESS)
        }
    }
}

/// `macca bench causal`: milliseconds per training step and per `assign` call
/// on CN-shaped batches of 1024 (3 agents, D_s 54, D_a 6), default options.
pub fn bench(threads: usize, iterations: usize) -> Result<()> {
    if threads == 0 || iterations == 0 {
        return Err(bad_input("--threads and --iterations must be at least 1"));
    }
    let cfg = CausalConfig::for_tier("expert");
    let r = macca_causal::bench(&cfg, threads, iterations).map_err(conv)?;
    say!("{}", r.line());
    Ok(())
}
