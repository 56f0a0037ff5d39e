//! The local backend: a pool of worker threads, each running one job at a time
//! as its own `macca train` process, and the sweep's `results.jsonl` (one line
//! per finished run).

use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::Mutex;

use macca_learn::records::read_summary;
use macca_learn::RunSummary;

use crate::grid::Job;
use crate::SweepError;

/// What the pool tells its caller as runs end, and asks it between them.
pub trait PoolProgress: Sync {
    fn finished(&self, job: &Job, summary: &RunSummary);
    fn failed(&self, job: &Job, error: &str);
    /// Whether to stop (Ctrl-C or TERM): no run is started after it, and the
    /// running ones are asked (TERM) to checkpoint and stop.
    fn interrupted(&self) -> bool {
        false
    }
}

/// How a pool's runs ended, of those that did not finish.
#[derive(Debug, Default)]
pub struct PoolOutcome {
    /// `run: last line of stderr` of each run that failed.
    pub failures: Vec<String>,
    /// The runs that stopped at a checkpoint as asked (they resume).
    pub stopped: Vec<PathBuf>,
}

/// Waits for `child`, polling `stop`; once it says stop, asks the child to
/// checkpoint and stop (TERM, once). Returns the exit status and its stderr.
fn wait_for(mut child: Child, stop: &dyn Fn() -> bool) -> std::io::Result<(ExitStatus, String)> {
    let mut stderr = child.stderr.take().expect("stderr is piped");
    let reader = std::thread::spawn(move || {
        let mut text = String::new();
        let _ = std::io::Read::read_to_string(&mut stderr, &mut text);
        text
    });
    let mut asked = false;
    let status = loop {
        if let Some(st) = child.try_wait()? {
            break st;
        }
        if !asked && stop() {
            asked = true;
            let _ = Command::new("kill")
                .args(["-TERM", &child.id().to_string()])
                .stderr(Stdio::null())
                .status();
        }
        std::thread::sleep(std::time::Duration::from_millis(50));
    };
    Ok((status, reader.join().unwrap_or_default()))
}

/// Appends one line `{"run": out, "summary": s}` to `results`, holding an
/// exclusive lock on `results.lock` beside it (so that processes on many
/// nodes of a shared file system append whole lines, one at a time).
pub fn append_result(results: &Path, out: &Path, s: &RunSummary) -> std::io::Result<()> {
    let line = serde_json::json!({"run": out.display().to_string(), "summary": s}).to_string();
    let lock = std::fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(results.with_extension("lock"))?;
    lock.lock()?;
    let mut f = std::fs::OpenOptions::new().create(true).append(true).open(results)?;
    // A line cut short (a full disk) is taken back, so that the file holds whole lines.
    let before = f.metadata()?.len();
    let written = std::io::Write::write_all(&mut f, format!("{line}\n").as_bytes()).and_then(|()| f.sync_data());
    if written.is_err() {
        let _ = f.set_len(before);
    }
    written
}

/// The runs `results` lists.
pub fn listed(results: &Path) -> std::collections::HashSet<String> {
    std::fs::read_to_string(results)
        .unwrap_or_default()
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter_map(|v| v["run"].as_str().map(str::to_string))
        .collect()
}

/// Adds the finished runs that `results` does not list yet (a sweep stopped
/// between a run's end and its line).
pub fn record_finished(results: &Path, finished: &[&Job]) -> Result<(), SweepError> {
    let listed = listed(results);
    for j in finished
        .iter()
        .filter(|j| !listed.contains(&j.out.display().to_string()))
    {
        let s = read_summary(&j.out)?;
        append_result(results, &j.out, &s).map_err(|e| SweepError::Write(format!("{}: {e}", results.display())))?;
    }
    Ok(())
}

/// Runs `jobs`, `workers` at a time, each as `exe train ...`; appends each
/// finished run to `results`. A run that exits with
/// [`macca_envs::STOPPED_EXIT`] stopped at its checkpoint (asked by
/// [`PoolProgress::interrupted`], or signalled with the pool).
pub fn run_local(
    jobs: Vec<Job>,
    workers: usize,
    exe: &Path,
    results: &Path,
    progress: &dyn PoolProgress,
) -> PoolOutcome {
    let queue = Mutex::new(jobs.into_iter());
    let outcome = Mutex::new(PoolOutcome::default());
    let writer = Mutex::new(());
    std::thread::scope(|sc| {
        for _ in 0..workers.max(1) {
            sc.spawn(|| loop {
                if progress.interrupted() {
                    break;
                }
                let Some(job) = queue.lock().expect("queue").next() else {
                    break;
                };
                let fail = |e: String| {
                    progress.failed(&job, &e);
                    outcome
                        .lock()
                        .expect("outcome")
                        .failures
                        .push(format!("{}: {e}", job.out.display()));
                };
                let ended = Command::new(exe)
                    .args(job.argv())
                    .stdout(Stdio::null())
                    .stderr(Stdio::piped())
                    .spawn()
                    .and_then(|c| wait_for(c, &|| progress.interrupted()));
                match ended {
                    Ok((st, _)) if st.success() => {
                        let recorded = read_summary(&job.out).map_err(|e| e.to_string()).and_then(|s| {
                            let _g = writer.lock().expect("writer");
                            append_result(results, &job.out, &s)
                                .map_err(|e| format!("{}: {e}", results.display()))
                                .map(|()| s)
                        });
                        match recorded {
                            Ok(s) => progress.finished(&job, &s),
                            Err(e) => fail(e),
                        }
                    }
                    Ok((st, _)) if st.code() == Some(i32::from(macca_envs::STOPPED_EXIT)) => {
                        outcome.lock().expect("outcome").stopped.push(job.out.clone());
                    }
                    Ok((_, err)) => {
                        let last = err.lines().rfind(|l| !l.trim().is_empty()).unwrap_or("").to_string();
                        fail(last);
                    }
                    Err(e) => fail(e.to_string()),
                }
            });
        }
    });
    outcome.into_inner().expect("outcome")
}

/// `OUT/results.jsonl` of a grid.
pub fn results_file(out: &Path) -> PathBuf {
    out.join("results.jsonl")
}
