//! `macca sweep`: a grid of `train` runs, on local workers or as a Slurm job
//! array (`--task K` is what each array task runs), and where each run stands.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use anyhow::Result;
use clap::Args;
use macca_learn::run::RunStatus;
use macca_learn::RunSummary;
use macca_sweep::{Grid, Job, PoolProgress};

use crate::progress::bar;
use crate::signals::{stop_on_signals, SIGTERM, SIGUSR1};
use crate::train_cmd::{fmt_score, train_run, TrainArgs};
use crate::{bad_input, config};

#[derive(Args)]
pub(crate) struct SweepArgs {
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
    fn interrupted(&self) -> bool {
        macca_learn::run::stop_requested()
    }
}

/// `macca sweep`: expands the grid, skips finished runs, resumes interrupted
/// ones, runs `workers` at a time, and appends each result to `OUT/results.jsonl`.
pub(crate) fn sweep(args: SweepArgs) -> Result<ExitCode> {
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
    // One local sweep of a grid at a time (Slurm's tasks, one run each, cooperate).
    let _lock = macca_data::DirLock::take(&grid.out)?;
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
    // Ctrl-C and TERM: no run is started after them, the running ones
    // checkpoint and stop, and the sweep exits with the stopped code.
    crate::signals::stop_on_signals(&[crate::signals::SIGINT, crate::signals::SIGTERM]);
    let outcome = macca_sweep::run_local(
        todo.into_iter().map(|(j, _)| j).collect(),
        args.workers,
        &exe,
        &results,
        &pb,
    );
    pb.0.finish_and_clear();
    let stopped = !outcome.stopped.is_empty() || macca_learn::run::stop_requested();
    if stopped {
        // Said below, after any failure.
    } else if results.is_file() {
        say!(
            "sweep: done in {:.0} s; results in {}",
            start.elapsed().as_secs_f64(),
            results.display()
        );
    } else {
        say!("sweep: done in {:.0} s; no run finished", start.elapsed().as_secs_f64());
    }
    let failures = &outcome.failures;
    if let Some(first) = failures.first() {
        return Err(anyhow::anyhow!("{} runs failed; first: {first}", failures.len()));
    }
    if stopped {
        say!(
            "sweep: stopped; {} runs at a checkpoint; rerun the same command to resume",
            outcome.stopped.len()
        );
        return Ok(ExitCode::from(macca_envs::STOPPED_EXIT));
    }
    Ok(ExitCode::SUCCESS)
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
    // One local sweep of a grid at a time (Slurm's tasks, one run each, cooperate).
    let _lock = macca_data::DirLock::take(&grid.out)?;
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
