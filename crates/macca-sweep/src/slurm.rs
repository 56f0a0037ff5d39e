//! The Slurm backend: one job array per sweep, one array task per run of the
//! grid. Each task runs `macca sweep GRID --task K`, the same code as a local
//! worker for run `K` (skip it when finished, else resume its checkpoint), and
//! appends its line to `results.jsonl` under a lock, so tasks on many nodes
//! can finish at once. Before the time limit Slurm signals the task (USR1,
//! `--signal`); the run checkpoints after its current round and stops, and the
//! task requeues itself (`--requeue`), to resume to the numbers an
//! uninterrupted run reaches.
//!
//! The sweep directory gets `slurm/sweep.sbatch` (the script), `slurm/job.json`
//! (the job id and the number of tasks, for `--status`) and `slurm/logs/`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

use serde::{Deserialize, Serialize};

use crate::SweepError;

/// What `sbatch` is asked for.
#[derive(Clone, Debug, Default)]
pub struct SlurmOptions {
    pub partition: Option<String>,
    /// Wall-clock limit per task, `HH:MM:SS` (or any form sbatch takes).
    pub time: String,
    pub cpus_per_task: usize,
    pub mem: Option<String>,
    /// Tasks running at once (`%K` throttling).
    pub max_parallel: Option<usize>,
    pub account: Option<String>,
    /// Seconds before the time limit at which Slurm sends USR1.
    pub signal_before: u32,
}

/// `slurm/job.json`.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct SlurmJob {
    pub job_id: String,
    pub tasks: usize,
    pub grid: String,
}

/// The Slurm files of a sweep directory.
pub fn slurm_dir(sweep: &Path) -> PathBuf {
    sweep.join("slurm")
}

/// Quotes `s` for bash (single quotes).
fn quote(s: &str) -> String {
    format!("'{}'", s.replace('\'', r"'\''"))
}

/// The job-array script running `tasks` runs of `grid` with the binary `exe`.
pub fn script(exe: &Path, grid: &Path, tasks: usize, sweep: &Path, o: &SlurmOptions) -> String {
    let name = grid
        .file_stem()
        .map_or("sweep".into(), |s| s.to_string_lossy().into_owned());
    let logs = slurm_dir(sweep).join("logs");
    let mut s = String::from("#!/bin/bash\n");
    s += &format!("#SBATCH --job-name=macca-{name}\n");
    s += &format!(
        "#SBATCH --array=0-{}{}\n",
        tasks.saturating_sub(1),
        o.max_parallel.map(|k| format!("%{k}")).unwrap_or_default()
    );
    s += &format!("#SBATCH --output={}/%A_%a.out\n", logs.display());
    s += "#SBATCH --open-mode=append\n";
    s += &format!("#SBATCH --cpus-per-task={}\n", o.cpus_per_task);
    s += &format!("#SBATCH --time={}\n", o.time);
    if let Some(m) = &o.mem {
        s += &format!("#SBATCH --mem={m}\n");
    }
    if let Some(p) = &o.partition {
        s += &format!("#SBATCH --partition={p}\n");
    }
    if let Some(a) = &o.account {
        s += &format!("#SBATCH --account={a}\n");
    }
    s += "#SBATCH --requeue\n";
    s += &format!("#SBATCH --signal=B:USR1@{}\n", o.signal_before);
    s += "\n# One run of the grid per array task: macca sweep --task trains it (skipped when\n";
    s += "# finished, resumed from its checkpoint otherwise) and appends its result line.\n";
    s += "# Before the time limit Slurm sends USR1: the run checkpoints and stops, and the\n";
    s += "# task requeues itself to resume where it stopped.\n";
    s += &format!(
        "{} sweep {} --task \"$SLURM_ARRAY_TASK_ID\" &\n",
        quote(&exe.display().to_string()),
        quote(&grid.display().to_string())
    );
    s += "pid=$!\n";
    s += "trap 'kill -USR1 \"$pid\"; wait \"$pid\"; scontrol requeue \"${SLURM_ARRAY_JOB_ID}_${SLURM_ARRAY_TASK_ID}\"; exit 0' USR1\n";
    s += "wait \"$pid\"\n";
    s
}

/// Whether `program` is on the PATH.
pub(crate) fn on_path(program: &str) -> bool {
    std::env::var_os("PATH").is_some_and(|p| std::env::split_paths(&p).any(|d| d.join(program).is_file()))
}

/// Refuses a machine without `sbatch` on the PATH (check before writing anything).
pub fn require_sbatch() -> Result<(), SweepError> {
    if !on_path("sbatch") {
        return Err(SweepError::BadInput(
            "--backend slurm: sbatch is not on the PATH (run on a Slurm login node, or start a local cluster with \
             scripts/slurm-local.sh start)"
                .into(),
        ));
    }
    Ok(())
}

/// Submits `script` with `sbatch --parsable` (after [`require_sbatch`]); returns the job id.
pub fn submit(script: &Path) -> Result<String, SweepError> {
    let o = Command::new("sbatch")
        .arg("--parsable")
        .arg(script)
        .output()
        .map_err(|e| SweepError::BadInput(format!("sbatch: cannot run: {e}")))?;
    let err = String::from_utf8_lossy(&o.stderr);
    if !o.status.success() {
        let line = err.lines().rfind(|l| !l.trim().is_empty()).unwrap_or("no message");
        return Err(SweepError::BadInput(format!(
            "sbatch rejected the sweep: {}",
            line.trim()
        )));
    }
    let out = String::from_utf8_lossy(&o.stdout);
    let id = out.trim().split(';').next().unwrap_or("").to_string();
    if id.is_empty() || !id.chars().all(|c| c.is_ascii_digit()) {
        return Err(SweepError::BadInput(format!(
            "sbatch: expected a job id, got {:?}",
            out.trim()
        )));
    }
    Ok(id)
}

/// Reads `slurm/job.json` of a sweep directory, when a Slurm job was submitted.
pub fn read_job(sweep: &Path) -> Result<Option<SlurmJob>, SweepError> {
    let p = slurm_dir(sweep).join("job.json");
    match std::fs::read_to_string(&p) {
        Ok(t) => serde_json::from_str(&t)
            .map(Some)
            .map_err(|e| SweepError::BadInput(format!("{}: invalid Slurm job record: {e}", p.display()))),
        Err(_) => Ok(None),
    }
}

/// Each array task's Slurm state (PENDING, RUNNING, ...), from `sacct` where
/// accounting is on, else from `squeue` (tasks no longer queued are absent).
pub fn task_states(job_id: &str) -> BTreeMap<usize, String> {
    let mut states = BTreeMap::new();
    let parse = |text: &str, states: &mut BTreeMap<usize, String>| {
        for line in text.lines() {
            let mut f = line.split('|');
            let (Some(id), Some(state)) = (f.next(), f.next()) else {
                continue;
            };
            // sacct: JOB_TASK; squeue %i: JOB_TASK, pending ranges JOB_[0-3%2] are expanded by -r.
            let Some(task) = id.trim().rsplit('_').next().and_then(|t| t.parse::<usize>().ok()) else {
                continue;
            };
            if id.trim().starts_with(&format!("{job_id}_")) {
                states.insert(task, state.trim().split(' ').next().unwrap_or("").to_string());
            }
        }
    };
    if let Ok(o) = Command::new("sacct")
        .args(["-j", job_id, "-n", "-P", "-X", "-o", "JobID,State"])
        .output()
    {
        if o.status.success() {
            parse(&String::from_utf8_lossy(&o.stdout), &mut states);
        }
    }
    if let Ok(o) = Command::new("squeue")
        .args(["-j", job_id, "-h", "-r", "-o", "%i|%T"])
        .output()
    {
        if o.status.success() {
            parse(&String::from_utf8_lossy(&o.stdout), &mut states);
        }
    }
    states
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_script_asks_for_what_the_options_say() {
        let o = SlurmOptions {
            partition: Some("gpu".into()),
            time: "01:00:00".into(),
            cpus_per_task: 2,
            mem: Some("4G".into()),
            max_parallel: Some(3),
            account: None,
            signal_before: 90,
        };
        let s = script(
            Path::new("/opt/macca"),
            Path::new("/g/it's.toml"),
            8,
            Path::new("/runs/x"),
            &o,
        );
        for line in [
            "#SBATCH --array=0-7%3",
            "#SBATCH --output=/runs/x/slurm/logs/%A_%a.out",
            "#SBATCH --cpus-per-task=2",
            "#SBATCH --time=01:00:00",
            "#SBATCH --mem=4G",
            "#SBATCH --partition=gpu",
            "#SBATCH --requeue",
            "#SBATCH --signal=B:USR1@90",
            "'/opt/macca' sweep '/g/it'\\''s.toml' --task \"$SLURM_ARRAY_TASK_ID\" &",
        ] {
            assert!(s.lines().any(|l| l == line), "missing {line:?} in\n{s}");
        }
        assert!(!s.contains("--account"));
    }
}
