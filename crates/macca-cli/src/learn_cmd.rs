//! `macca train`, `macca sweep`, `macca table` and `macca record`: offline
//! learners on a dataset, grids of runs, the paper's tables, and the compact
//! record of every run's curve.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use anyhow::Result;
use clap::Args;
use macca_learn::records::CURVE_FILE;
use macca_learn::run::{RunStatus, TrainProgress, TrainRequest};
use macca_learn::{EvalRow, RunSummary};
use macca_report::Pick;
use macca_sweep::{Grid, Job, PoolProgress};

use crate::progress::bar;
use crate::{bad_input, config};

#[derive(Args, Clone)]
pub struct TrainArgs {
    /// icql, omar or maicq (or `algo` in --config or --set).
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

/// Trains (or resumes, or finds finished) one run and draws its learning curve;
/// returns its summary and whether it was finished already.
pub fn train_run(args: &TrainArgs) -> Result<(RunSummary, bool)> {
    args.options.set_threads()?;
    // The bar's length is set by the first round's report.
    let mut progress = Bar {
        pb: bar(0, "rounds"),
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

fn fmt_score(s: Option<f64>) -> String {
    s.map(|v| format!("{v:.1}")).unwrap_or_else(|| "n/a".into())
}

pub fn train(args: TrainArgs) -> Result<ExitCode> {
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
    /// checkpoint, not started; its Slurm state where a Slurm job was submitted)
    /// and train nothing.
    #[arg(long)]
    pub status: bool,
    /// local (a pool of processes on this machine) or slurm (one job array, one task per run).
    #[arg(long, default_value = "local")]
    pub backend: String,
    /// Slurm: the partition.
    #[arg(long)]
    pub partition: Option<String>,
    /// Slurm: wall-clock limit per run (task).
    #[arg(long, default_value = "24:00:00")]
    pub time: String,
    /// Slurm: CPUs per task (default: the grid's threads per run).
    #[arg(long)]
    pub cpus_per_task: Option<usize>,
    /// Slurm: memory per task (e.g. 4G).
    #[arg(long)]
    pub mem: Option<String>,
    /// Slurm: tasks running at once.
    #[arg(long)]
    pub max_parallel: Option<usize>,
    /// Slurm: the account to charge.
    #[arg(long)]
    pub account: Option<String>,
    /// Slurm: seconds before the time limit at which a run checkpoints, stops and is requeued.
    #[arg(long, default_value_t = 120)]
    pub signal_before: u32,
    /// Slurm: print the job script and submit nothing.
    #[arg(long)]
    pub dry_run: bool,
    /// Run only run K of the grid, as a local worker would (what each Slurm array task runs).
    #[arg(long, value_name = "K", hide = true)]
    pub task: Option<usize>,
}

struct SweepBar(indicatif::ProgressBar);

impl PoolProgress for SweepBar {
    fn finished(&self, job: &Job, s: &RunSummary) {
        self.0.println(format!(
            "{}: final score {}",
            job.out.display(),
            fmt_score(s.final_score)
        ));
        self.0.inc(1);
    }
    fn failed(&self, job: &Job, error: &str) {
        self.0.println(format!("{}: FAILED: {error}", job.out.display()));
        self.0.inc(1);
    }
}

/// `macca sweep`: expands the grid, skips finished runs, resumes interrupted
/// ones, runs `workers` at a time, and appends each result to `OUT/results.jsonl`.
pub fn sweep(args: SweepArgs) -> Result<ExitCode> {
    if args.workers == 0 {
        return Err(bad_input("--workers must be at least 1"));
    }
    if !matches!(args.backend.as_str(), "local" | "slurm") {
        return Err(bad_input(format!(
            "--backend: expected local or slurm, got '{}'",
            args.backend
        )));
    }
    let grid = Grid::load(&args.grid)?;
    let jobs = grid.jobs(&args.grid)?;
    // Every run's dataset and settings are checked before anything starts or
    // is written.
    for j in &jobs {
        j.check().map_err(|e| {
            bad_input(format!(
                "{}: run {}: {}",
                args.grid.display(),
                j.out.display(),
                e.to_string().replace("--set ", "[set] ")
            ))
        })?;
    }
    if let Some(k) = args.task {
        return sweep_task(&grid, jobs, k);
    }
    let total = jobs.len();
    if args.status {
        return sweep_status(&grid, &jobs);
    }
    let mut statuses = Vec::with_capacity(total);
    for j in &jobs {
        statuses.push(j.status().map_err(|e| in_sweep(&args.grid, e))?);
    }
    if args.backend == "slurm" {
        return sweep_slurm(&args, &grid, &jobs, &statuses);
    }
    std::fs::create_dir_all(&grid.out).map_err(|e| anyhow::anyhow!("{}: cannot write: {e}", grid.out.display()))?;
    let results = macca_sweep::pool::results_file(&grid.out);
    let (finished, todo): (Vec<(Job, RunStatus)>, Vec<(Job, RunStatus)>) = jobs
        .into_iter()
        .zip(statuses)
        .partition(|(_, st)| matches!(st, RunStatus::Finished(_)));
    let finished: Vec<&Job> = finished.iter().map(|(j, _)| j).collect();
    macca_sweep::pool::record_finished(&results, &finished)?;
    say!(
        "sweep: {total} runs, {} finished, {} to train, {} at a time",
        finished.len(),
        todo.len(),
        args.workers
    );
    let pb = SweepBar(bar(todo.len() as u64, "runs"));
    let start = Instant::now();
    let exe = std::env::current_exe()?;
    let failures = macca_sweep::run_local(
        todo.into_iter().map(|(j, _)| j).collect(),
        args.workers,
        &exe,
        &results,
        &pb,
    );
    pb.0.finish_and_clear();
    if results.is_file() {
        say!(
            "sweep: done in {:.0} s; results in {}",
            start.elapsed().as_secs_f64(),
            results.display()
        );
    } else {
        say!("sweep: done in {:.0} s; no run finished", start.elapsed().as_secs_f64());
    }
    match failures.first() {
        None => Ok(ExitCode::SUCCESS),
        Some(first) => Err(anyhow::anyhow!("{} runs failed; first: {first}", failures.len())),
    }
}

/// A run directory's error, as a sweep's user can act on it (a sweep has no
/// `--out` or `--fresh`: the grid names the directories).
fn in_sweep(grid: &std::path::Path, e: macca_sweep::SweepError) -> anyhow::Error {
    let msg = e
        .to_string()
        .replace(
            "or use another --out or --fresh",
            "or remove that run directory to train it afresh",
        )
        .replace(
            "use another --out or --fresh",
            "change the grid's out, or remove that run directory to train it afresh",
        )
        .replace("resume with --threads ", "set the grid's threads to ");
    crate::kinded(e.kind(), format!("{}: {msg}", grid.display()))
}

/// `macca sweep --status`: where each run of the grid stands (a run directory
/// that holds another run, e.g. after the grid changed, is reported as such).
fn sweep_status(grid: &Grid, jobs: &[Job]) -> Result<ExitCode> {
    let slurm_job = macca_sweep::slurm::read_job(&grid.out)?;
    let slurm_states = slurm_job
        .as_ref()
        .map(|j| macca_sweep::slurm::task_states(&j.job_id))
        .unwrap_or_default();
    let (mut done, mut partial, mut other, mut unreadable) = (0, 0, 0, 0);
    for (k, j) in jobs.iter().enumerate() {
        let out = j.out.display();
        let slurm = match (&slurm_job, slurm_states.get(&k)) {
            (Some(job), Some(state)) => format!(" (Slurm task {}_{k}: {state})", job.job_id),
            (Some(job), None) => format!(" (Slurm task {}_{k}: no longer queued)", job.job_id),
            (None, _) => String::new(),
        };
        match j.status() {
            Ok(RunStatus::Finished(s)) => {
                done += 1;
                say!("{out}: finished, final score {}{slurm}", fmt_score(s.final_score));
            }
            Ok(RunStatus::AtCheckpoint(r)) => {
                partial += 1;
                say!("{out}: at its checkpoint of round {r}{slurm}");
            }
            Ok(RunStatus::NotStarted) => say!("{out}: not started{slurm}"),
            Err(e) if e.kind() == macca_envs::ErrorKind::Mismatch => {
                other += 1;
                say!("{out}: holds another run than the grid's: {e}{slurm}");
            }
            Err(e) => {
                unreadable += 1;
                say!("{out}: cannot tell: {e}{slurm}");
            }
        }
    }
    let total = jobs.len();
    say!(
        "sweep status: {total} runs, {done} finished, {partial} at a checkpoint, {other} holding another run, {}{} \
         not started",
        if unreadable > 0 {
            format!("{unreadable} unreadable, ")
        } else {
            String::new()
        },
        total - done - partial - other - unreadable
    );
    Ok(ExitCode::SUCCESS)
}

/// `macca sweep --backend slurm`: writes the job-array script under the sweep
/// directory and submits it (or prints it, with --dry-run). Nothing is left
/// behind when the submission fails.
fn sweep_slurm(args: &SweepArgs, grid: &Grid, jobs: &[Job], statuses: &[RunStatus]) -> Result<ExitCode> {
    use macca_sweep::slurm;
    let exe = std::env::current_exe()?;
    let grid_path =
        std::fs::canonicalize(&args.grid).map_err(|e| bad_input(format!("{}: {e}", args.grid.display())))?;
    let out = std::path::absolute(&grid.out).map_err(|e| bad_input(format!("{}: {e}", grid.out.display())))?;
    let threads = jobs.first().map_or(1, |j| j.threads);
    let o = slurm::SlurmOptions {
        partition: args.partition.clone(),
        time: args.time.clone(),
        cpus_per_task: args.cpus_per_task.unwrap_or(threads),
        mem: args.mem.clone(),
        max_parallel: args.max_parallel,
        account: args.account.clone(),
        signal_before: args.signal_before,
    };
    if o.cpus_per_task == 0 || o.max_parallel == Some(0) {
        return Err(bad_input("--cpus-per-task and --max-parallel: expected at least 1"));
    }
    let script = slurm::script(&exe, &grid_path, jobs.len(), &out, &o);
    if args.dry_run {
        print!("{script}");
        return Ok(ExitCode::SUCCESS);
    }
    slurm::require_sbatch()?;
    let created = !out.exists();
    let dir = slurm::slurm_dir(&out);
    let had_dir = dir.exists();
    let cleanup = || {
        if created {
            let _ = std::fs::remove_dir_all(&out);
        } else if !had_dir {
            let _ = std::fs::remove_dir_all(&dir);
        }
    };
    let submitted = (|| -> Result<String> {
        std::fs::create_dir_all(dir.join("logs"))
            .map_err(|e| anyhow::anyhow!("{}: cannot write: {e}", dir.display()))?;
        let path = dir.join("sweep.sbatch");
        macca_data::write_atomic(&path, script.as_bytes())?;
        let id = slurm::submit(&path)?;
        let rec = slurm::SlurmJob {
            job_id: id.clone(),
            tasks: jobs.len(),
            grid: grid_path.display().to_string(),
        };
        let json = serde_json::to_vec_pretty(&rec).expect("a job record serialises");
        macca_data::write_atomic(&dir.join("job.json"), &json)?;
        Ok(id)
    })();
    let id = match submitted {
        Ok(id) => id,
        Err(e) => {
            cleanup();
            return Err(e);
        }
    };
    let finished: Vec<&Job> = jobs
        .iter()
        .zip(statuses)
        .filter(|(_, st)| matches!(st, RunStatus::Finished(_)))
        .map(|(j, _)| j)
        .collect();
    macca_sweep::pool::record_finished(&macca_sweep::pool::results_file(&grid.out), &finished)?;
    say!(
        "submitted Slurm job {id}: {} array tasks ({} finished runs are skipped); script {}, logs {}",
        jobs.len(),
        finished.len(),
        dir.join("sweep.sbatch").display(),
        dir.join("logs").display()
    );
    Ok(ExitCode::SUCCESS)
}

extern "C" fn on_stop_signal(_: i32) {
    macca_learn::run::request_stop();
}

extern "C" {
    fn signal(signum: i32, handler: extern "C" fn(i32)) -> usize;
}

/// From now on the given signals ask the running job to checkpoint and stop
/// (`macca_learn::run::request_stop`) instead of killing the process.
pub fn stop_on_signals(signals: &[i32]) {
    for &s in signals {
        // SAFETY: the handler only stores an atomic (async-signal-safe).
        unsafe {
            signal(s, on_stop_signal);
        }
    }
}

pub const SIGINT: i32 = 2;
pub const SIGUSR1: i32 = 10;
pub const SIGTERM: i32 = 15;

/// `macca sweep GRID --task K`: run `K` of the grid, as a local worker runs it
/// (skipped when finished; resumed from its checkpoint), then its result line.
/// USR1 and TERM make the run checkpoint after its current round and stop.
fn sweep_task(grid: &Grid, jobs: Vec<Job>, k: usize) -> Result<ExitCode> {
    let n = jobs.len();
    let Some(job) = jobs.into_iter().nth(k) else {
        return Err(bad_input(format!("--task: expected a run index below {n}, got {k}")));
    };
    stop_on_signals(&[SIGUSR1, SIGTERM]);
    std::fs::create_dir_all(&grid.out).map_err(|e| anyhow::anyhow!("{}: cannot write: {e}", grid.out.display()))?;
    let results = macca_sweep::pool::results_file(&grid.out);
    let args = TrainArgs {
        algo: Some(job.algo.name().into()),
        reward: Some(job.reward.name().into()),
        dataset: job.dataset.clone(),
        seed: Some(job.seed),
        out: job.out.clone(),
        causal: None,
        options: config::Options {
            config: None,
            sets: job.sets.clone(),
            threads: job.threads,
        },
        fresh: false,
        quiet: true,
        stop_after: None,
    };
    let (s, _) = train_run(&args)?;
    if !macca_sweep::pool::listed(&results).contains(&job.out.display().to_string()) {
        macca_sweep::pool::append_result(&results, &job.out, &s)
            .map_err(|e| anyhow::anyhow!("{}: {e}", results.display()))?;
    }
    say!("{}: final score {}", job.out.display(), fmt_score(s.final_score));
    Ok(ExitCode::SUCCESS)
}

#[derive(Args)]
pub struct TableArgs {
    /// Run directories or folders holding them (searched recursively for
    /// summary.json), marl-eval JSON files written by `macca table --marl-eval`
    /// and curve records (`.json.gz`, from `macca record`); the last two for the
    /// layouts mpe and rewards.
    #[arg(required = true)]
    pub runs: Vec<PathBuf>,
    /// mpe (the paper's Table 1 columns), rewards (every reward mode found), or an
    /// ablation: lambda1, lambda2 (scores over training with density rates), h,
    /// graph, schedule (TCB vs TCPA), sparse (cn-sparse returns).
    #[arg(long, default_value = "mpe")]
    pub layout: String,
    /// Only these rows, as ENV-TIER names (comma-separated, e.g. cn-expert,pp-expert).
    #[arg(long, value_delimiter = ',')]
    pub tasks: Option<Vec<String>>,
    /// Output path without extension: writes OUT.md and OUT.csv.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// With --out: also OUT.marl-eval.json (every seed's curve).
    #[arg(long)]
    pub marl_eval: bool,
    /// With --out: also OUT-curves/ with a learning-curve PNG per cell.
    #[arg(long)]
    pub curves: bool,
    /// Use each run's best evaluation instead of its final one.
    #[arg(long)]
    pub best: bool,
    /// Use the mean of each run's last K evaluations instead of its final one.
    #[arg(long, value_name = "K")]
    pub last: Option<usize>,
}

pub fn table(args: TableArgs) -> Result<ExitCode> {
    let runs = macca_report::read_inputs(&args.runs)?;
    let pick = Pick::new(args.best, args.last)?;
    let t = macca_report::build(&runs, &args.layout, pick, args.tasks.as_deref())?;
    say!("{}", t.markdown.trim_end_matches('\n'));
    if (args.marl_eval || args.curves) && args.out.is_none() {
        return Err(bad_input(
            "--marl-eval and --curves write next to --out, which is missing",
        ));
    }
    if let Some(o) = &args.out {
        if let Some(dir) = o.parent().filter(|p| !p.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(|e| anyhow::anyhow!("{}: cannot write: {e}", dir.display()))?;
        }
        let w = |ext: &str, text: &str| -> Result<()> {
            let p = PathBuf::from(format!("{}.{ext}", o.display()));
            macca_data::write_atomic(&p, text.as_bytes())?;
            say!("wrote {}", p.display());
            Ok(())
        };
        w("md", &t.markdown)?;
        w("csv", &t.csv)?;
        if args.marl_eval {
            w("marl-eval.json", &serde_json::to_string_pretty(&t.marl_eval)?)?;
        }
        if args.curves {
            let dir = PathBuf::from(format!("{}-curves", o.display()));
            let n = macca_report::plot::table_curves(&dir, &t)?;
            say!("wrote {n} figures in {}", dir.display());
        }
    }
    Ok(ExitCode::SUCCESS)
}

#[derive(Args)]
pub struct RecordArgs {
    /// Run directories, marl-eval JSON files and earlier records to pack.
    #[arg(required = true)]
    pub inputs: Vec<PathBuf>,
    /// The record to write (gzip'd JSON, `.json.gz`); it may be one of the inputs.
    #[arg(long)]
    pub out: PathBuf,
}

pub fn record(args: RecordArgs) -> Result<ExitCode> {
    let runs = macca_report::read_inputs(&args.inputs)?;
    let n = macca_report::record::write(&args.out, &runs)?;
    let bytes = std::fs::metadata(&args.out).map(|m| m.len()).unwrap_or(0);
    say!(
        "wrote {}: {n} runs ({} read), {:.2} MB",
        args.out.display(),
        runs.len(),
        bytes as f64 / 1e6
    );
    Ok(ExitCode::SUCCESS)
}

#[derive(Args)]
pub struct FigureArgs {
    /// Run directories, marl-eval JSON files or curve records, as `macca table` takes them.
    #[arg(required = true)]
    pub runs: Vec<PathBuf>,
    /// The table row, e.g. Exp(CN).
    #[arg(long)]
    pub row: String,
    /// The columns to draw side by side, comma-separated (e.g. OMAR,MACCA-OMAR,GT-OMAR).
    #[arg(long, value_delimiter = ',', required = true)]
    pub columns: Vec<String>,
    /// The PNG to write.
    #[arg(long)]
    pub out: PathBuf,
}

/// `macca figure`: the learning curves of some cells of one row, side by side.
pub fn figure(args: FigureArgs) -> Result<ExitCode> {
    let runs = macca_report::read_inputs(&args.runs)?;
    let mut panels: Vec<(String, Vec<&[EvalRow]>)> = Vec::new();
    for col in &args.columns {
        let curves: Vec<&[EvalRow]> = runs
            .iter()
            .filter(|r| {
                macca_report::cells::row_name(&r.summary.env, r.summary.tier) == args.row
                    && macca_report::runs::column_of(&r.summary, "rewards") == *col
            })
            .map(|r| r.curve.as_slice())
            .collect();
        if curves.is_empty() {
            return Err(bad_input(format!(
                "--columns: no run of {col} on {} in the inputs",
                args.row
            )));
        }
        let seeds = curves.len();
        panels.push((
            format!(
                "{col} on {} ({seeds} seed{})",
                args.row,
                if seeds == 1 { "" } else { "s" }
            ),
            curves,
        ));
    }
    let refs: Vec<(&str, &[&[EvalRow]])> = panels.iter().map(|(t, c)| (t.as_str(), c.as_slice())).collect();
    if let Some(dir) = args.out.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| anyhow::anyhow!("{}: cannot write: {e}", dir.display()))?;
    }
    macca_report::plot::side_by_side(&args.out, &refs)?;
    say!("wrote {}", args.out.display());
    Ok(ExitCode::SUCCESS)
}
