//! `macca train`: one offline learner on a dataset (or its run resumed, or
//! found finished), with its learning curve drawn.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Result;
use clap::Args;
use macca_learn::records::CURVE_FILE;
use macca_learn::run::{TrainProgress, TrainRequest};
use macca_learn::{EvalRow, RunSummary};

use crate::config;
use crate::progress::bar;

#[derive(Args, Clone)]
pub(crate) struct TrainArgs {
    /// icql, omar or maicq; on a SMAC map also the credit baselines qmix-cql,
    /// shaq, shaq-cql and sqddpg (or `algo` in --config or --set).
    #[arg(long)]
    pub algo: Option<String>,
    /// team (every agent gets the team reward; the default), individual (oracle:
    /// the true individual rewards) or macca (rewards assigned by the causal model).
    #[arg(long)]
    pub reward: Option<String>,
    /// Dataset directory (card.json and data.npz).
    #[arg(long)]
    pub dataset: PathBuf,
    /// The run's seed (default 0; or `seed` in --config or --set, which must then agree).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Run directory: config.json, metrics.jsonl, checkpoints, summary.json, curve.png.
    /// A run directory holding a checkpoint of the same configuration is resumed.
    #[arg(long)]
    pub out: PathBuf,
    /// Reward mode macca: start from the causal model `macca causal fit` wrote in
    /// this run directory (TCB assigns with it as it is; TCPA trains on from it).
    #[arg(long, value_name = "RUN")]
    pub causal: Option<PathBuf>,
    /// `--config`, `--set` (e.g. `--set rounds=500`, or with --reward macca `--set schedule=tcb`; defaults: OMAR's,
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
    #[arg(long, value_parser = config::at_least_one)]
    pub stop_after: Option<usize>,
}

impl TrainArgs {
    fn request(&self) -> TrainRequest<'_> {
        TrainRequest {
            algo: self.algo.as_deref(),
            reward: self.reward.as_deref(),
            dataset: &self.dataset,
            seed: self.seed,
            out: &self.out,
            causal: self.causal.as_deref(),
            config: self.options.config.as_deref(),
            sets: &self.options.sets,
            fresh: self.fresh,
            stop_after: self.stop_after,
        }
    }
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
        let s = match (r.score, r.win_rate) {
            (Some(s), _) => format!("score {s:6.1}"),
            (None, Some(w)) => format!("win rate {w:.3}"),
            (None, None) => String::new(),
        };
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

/// Trains (or resumes, or finds finished) one run and draws its learning curve;
/// returns its summary and whether it was finished already.
pub(crate) fn train_run(args: &TrainArgs) -> Result<(RunSummary, bool)> {
    args.options.set_threads()?;
    // The bar's length is set by the first round's report: rounds, or on a
    // SMAC map's dataset the transitions its budget counts.
    let discrete = macca_data::Dataset::load_card(&args.dataset).is_ok_and(|c| c.action_space.n_discrete().is_some());
    let mut progress = Bar {
        pb: bar(0, if discrete { "transitions" } else { "rounds" }),
        quiet: args.quiet,
    };
    let r = macca_learn::run::train_request(&args.request(), &mut progress);
    progress.pb.finish_and_clear();
    let (s, finished) = r?;
    if !finished {
        let curve = macca_learn::records::read_curve(&args.out)?;
        macca_report::plot::learning_curve(&args.out.join(CURVE_FILE), &s.column, &[&curve])?;
    }
    Ok((s, finished))
}

pub(crate) fn fmt_score(s: Option<f64>) -> String {
    s.map(|v| format!("{v:.1}")).unwrap_or_else(|| "n/a".into())
}

pub(crate) fn train(args: TrainArgs) -> Result<ExitCode> {
    // Ctrl-C and TERM: a checkpoint after the current round, then the stopped exit code.
    crate::signals::stop_on_signals(&[crate::signals::SIGINT, crate::signals::SIGTERM]);
    let (s, finished) = train_run(&args)?;
    if finished {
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
    if let (Some(f), Some(b)) = (s.final_win_rate, s.best_win_rate) {
        say!("final win rate {f:.3}, best win rate {b:.3}");
    }
    say!("wrote {}", args.out.display());
    Ok(ExitCode::SUCCESS)
}
