//! The run directory: where a long job (a causal fit, a learner run, a sweep's
//! run) keeps its identity, checkpoints, metrics and results, and the one rule
//! that decides, when the job is started again, whether it starts afresh,
//! resumes from its checkpoint, or is already finished.

use std::path::Path;

use crate::error::DataError;
use crate::store::remove_stale_temporaries;

/// The files that say where a run stands.
#[derive(Clone, Copy, Debug)]
pub struct RunLayout<'a> {
    /// Present once the run has finished (e.g. `summary.json`).
    pub finished: &'a str,
    /// Any of these present: the run has a checkpoint to resume from.
    pub checkpoints: &'a [&'a str],
    /// Every file the run writes at its top level: removed on a fresh start,
    /// their dead writers' temporaries removed on a resume.
    pub files: &'a [&'a str],
    /// Sub-directories the run writes, each with the files it writes there:
    /// removed on a fresh start, cleaned of dead writers' temporaries on a resume.
    pub dirs: &'a [(&'a str, &'a [&'a str])],
}

/// Where a run stands when it is opened.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RunState {
    /// Nothing to keep: the directory is empty of the run's files.
    Fresh,
    /// A checkpoint of the same run is there.
    Resume,
    /// The same run finished there.
    Finished,
}

impl<'a> RunLayout<'a> {
    /// Whether `dir` holds a finished run.
    pub fn is_finished(&self, dir: &Path) -> bool {
        dir.join(self.finished).is_file()
    }

    /// Whether `dir` holds a checkpoint (and has not finished).
    pub fn has_checkpoint(&self, dir: &Path) -> bool {
        !self.is_finished(dir) && self.checkpoints.iter().any(|c| dir.join(c).is_file())
    }

    /// Decides where the run in `dir` stands: with `fresh`, or when there is
    /// neither a finished run nor a checkpoint, it starts afresh (the run's files
    /// are removed and `dir` is created); otherwise `same_run(dir)` checks that the
    /// run there is the one asked for (an error otherwise: another configuration
    /// is refused, never taken for the requested one), and it is finished or
    /// resumes (dead writers' temporaries removed).
    pub fn open(
        &self,
        dir: &Path,
        fresh: bool,
        same_run: impl FnOnce(&Path) -> Result<(), DataError>,
    ) -> Result<RunState, DataError> {
        if dir.exists() && !dir.is_dir() {
            return Err(DataError::BadOutput {
                path: dir.display().to_string(),
                msg: "exists and is not a directory".into(),
            });
        }
        let state = if fresh {
            RunState::Fresh
        } else if self.is_finished(dir) {
            RunState::Finished
        } else if self.has_checkpoint(dir) {
            RunState::Resume
        } else {
            RunState::Fresh
        };
        match state {
            RunState::Fresh => self.clear(dir)?,
            RunState::Resume => {
                same_run(dir)?;
                remove_stale_temporaries(dir, self.files);
                for (sub, files) in self.dirs {
                    remove_stale_temporaries(&dir.join(sub), files);
                }
            }
            RunState::Finished => same_run(dir)?,
        }
        Ok(state)
    }

    /// Removes the run's files and sub-directories from `dir` and creates it.
    pub fn clear(&self, dir: &Path) -> Result<(), DataError> {
        if dir.exists() {
            for f in self.files {
                match std::fs::remove_file(dir.join(f)) {
                    Err(e) if e.kind() != std::io::ErrorKind::NotFound => {
                        return Err(DataError::write(dir.join(f).display(), e))
                    }
                    _ => {}
                }
            }
            for (sub, _) in self.dirs {
                let _ = std::fs::remove_dir_all(dir.join(sub));
            }
        }
        std::fs::create_dir_all(dir).map_err(|e| DataError::write(dir.display(), e))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const LAYOUT: RunLayout = RunLayout {
        finished: "summary.json",
        checkpoints: &["checkpoint.bin"],
        files: &["config.json", "checkpoint.bin", "summary.json"],
        dirs: &[("sub", &["model.bin"])],
    };

    fn same(dir: &Path) -> Result<(), DataError> {
        let c = std::fs::read_to_string(dir.join("config.json")).unwrap_or_default();
        if c == "a" {
            Ok(())
        } else {
            Err(DataError::Mismatch {
                path: dir.join("config.json").display().to_string(),
                msg: "another configuration".into(),
            })
        }
    }

    #[test]
    fn fresh_resume_finished_and_mismatch() {
        let dir = std::env::temp_dir().join(format!("macca-rundir-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        assert_eq!(LAYOUT.open(&dir, false, same).unwrap(), RunState::Fresh);
        assert!(dir.is_dir());
        std::fs::write(dir.join("config.json"), "a").unwrap();
        std::fs::write(dir.join("other.txt"), "kept").unwrap();
        std::fs::create_dir_all(dir.join("sub")).unwrap();
        std::fs::write(dir.join("sub/.model.bin.tmp-9999999999"), "dead").unwrap();
        // A config alone is no checkpoint: fresh again, the run's files removed.
        assert_eq!(LAYOUT.open(&dir, false, same).unwrap(), RunState::Fresh);
        assert!(!dir.join("config.json").exists() && dir.join("other.txt").exists() && !dir.join("sub").exists());
        std::fs::write(dir.join("config.json"), "a").unwrap();
        std::fs::write(dir.join("checkpoint.bin"), "1").unwrap();
        std::fs::create_dir_all(dir.join("sub")).unwrap();
        std::fs::write(dir.join("sub/.model.bin.tmp-9999999999"), "dead").unwrap();
        assert_eq!(LAYOUT.open(&dir, false, same).unwrap(), RunState::Resume);
        assert!(!dir.join("sub/.model.bin.tmp-9999999999").exists() || !Path::new("/proc/self").exists());
        std::fs::write(dir.join("config.json"), "b").unwrap();
        let e = LAYOUT.open(&dir, false, same).unwrap_err();
        assert_eq!(e.kind(), macca_envs::ErrorKind::Mismatch);
        assert!(e.to_string().contains("another configuration"), "{e}");
        std::fs::write(dir.join("config.json"), "a").unwrap();
        std::fs::write(dir.join("summary.json"), "{}").unwrap();
        assert_eq!(LAYOUT.open(&dir, false, same).unwrap(), RunState::Finished);
        assert!(!LAYOUT.has_checkpoint(&dir));
        assert_eq!(LAYOUT.open(&dir, true, same).unwrap(), RunState::Fresh);
        assert!(!dir.join("summary.json").exists() && !dir.join("checkpoint.bin").exists());
        std::fs::write(dir.join("file"), "x").unwrap();
        assert!(LAYOUT.open(&dir.join("file"), false, same).is_err());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
