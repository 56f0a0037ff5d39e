//! A QMIX run's episode log: every episode its training put into the buffer,
//! appended in order to `episodes.log` in the run directory (records as
//! [`Episode::write_to`] writes them). The buffer at any snapshot is a range of
//! it (the last ≤ `buffer` episodes before the snapshot), so the tiers can take
//! Medium-Replay from the log instead of re-running the training to Medium.
//!
//! The checkpoint records how far the log went ([`LogState`]); a run resumed
//! from it cuts off what was appended after that checkpoint, so the log always
//! matches the buffer's history. A log that is missing or shorter than its
//! record (deleted, or a run from before logs existed) starts afresh at the
//! resumed episode: it then covers only the snapshots after that.

use std::fs::{File, OpenOptions};
use std::io::{BufReader, BufWriter, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

use macca_data::smac::Episode;
use serde::{Deserialize, Serialize};

use crate::{io_err, BehaviourError};

/// The log's file in a run directory.
pub(crate) const LOG_FILE: &str = "episodes.log";

/// How far a run's log went (checkpointed with the run).
#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct LogState {
    /// The run's index of the log's first episode (0 unless the log started at a resume).
    pub first_episode: usize,
    /// Episodes in the log.
    pub episodes: usize,
    /// Its length in bytes.
    pub bytes: u64,
}

impl LogState {
    /// Whether the log holds the run's episodes `from..to`.
    pub(crate) fn holds(&self, from: usize, to: usize) -> bool {
        self.first_episode <= from && from <= to && to <= self.first_episode + self.episodes
    }
}

/// The log, open for appending.
pub(crate) struct EpisodeLog {
    w: BufWriter<File>,
    path: PathBuf,
    pub state: LogState,
    record: Vec<u8>,
}

impl EpisodeLog {
    /// Opens `dir`'s log to continue where `state` (the checkpoint's) says it
    /// was, cutting off anything after that; starts a new log at the run's
    /// episode `at` where there is no state, or no file as long as it says.
    pub(crate) fn open(dir: &Path, state: Option<&LogState>, at: usize) -> Result<EpisodeLog, BehaviourError> {
        let path = dir.join(LOG_FILE);
        std::fs::create_dir_all(dir).map_err(|e| io_err(dir, e))?;
        let have = std::fs::metadata(&path).map(|m| m.len()).ok();
        let state = match state {
            Some(s) if have.is_some_and(|n| n >= s.bytes) && s.first_episode + s.episodes == at => s.clone(),
            _ => LogState {
                first_episode: at,
                episodes: 0,
                bytes: 0,
            },
        };
        let f = OpenOptions::new()
            .create(true)
            .write(true)
            .truncate(false)
            .open(&path)
            .map_err(|e| io_err(&path, e))?;
        f.set_len(state.bytes).map_err(|e| io_err(&path, e))?;
        let mut w = BufWriter::with_capacity(1 << 20, f);
        w.seek(SeekFrom::Start(state.bytes)).map_err(|e| io_err(&path, e))?;
        Ok(EpisodeLog {
            w,
            path,
            state,
            record: Vec::new(),
        })
    }

    /// Appends the run's next episode.
    pub(crate) fn append(&mut self, e: &Episode) -> Result<(), BehaviourError> {
        self.record.clear();
        e.write_to(&mut self.record).map_err(|e| io_err(&self.path, e))?;
        self.w.write_all(&self.record).map_err(|e| io_err(&self.path, e))?;
        self.state.episodes += 1;
        self.state.bytes += self.record.len() as u64;
        Ok(())
    }

    /// Writes what is buffered through to the file (before a checkpoint records the state).
    pub(crate) fn flush(&mut self) -> Result<LogState, BehaviourError> {
        self.w.flush().map_err(|e| io_err(&self.path, e))?;
        Ok(self.state.clone())
    }
}

/// Hands the run's episodes `from..to` from the log in `dir` that `state`
/// describes to `each`, one at a time, in order (memory: one episode).
pub(crate) fn for_each_in_range(
    dir: &Path,
    state: &LogState,
    from: usize,
    to: usize,
    each: &mut dyn FnMut(Episode) -> Result<(), BehaviourError>,
) -> Result<(), BehaviourError> {
    let path = dir.join(LOG_FILE);
    if !state.holds(from, to) {
        return Err(BehaviourError::BadInput(format!(
            "{}: holds episodes {}..{}, expected {from}..{to}",
            path.display(),
            state.first_episode,
            state.first_episode + state.episodes
        )));
    }
    let f = File::open(&path).map_err(|e| io_err(&path, e))?;
    let mut r = BufReader::with_capacity(1 << 20, f);
    let corrupt = |k: usize, e: std::io::Error| {
        BehaviourError::BadInput(format!(
            "{}: episode {k}: truncated or corrupt record: {e}",
            path.display()
        ))
    };
    for k in state.first_episode..from {
        Episode::skip_from(&mut r).map_err(|e| corrupt(k, e))?;
    }
    for k in from..to {
        each(Episode::read_from(&mut r).map_err(|e| corrupt(k, e))?)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use macca_envs::smac::Outcome;

    /// The run's episodes `from..to` from the log in `dir` that `state` describes.
    fn read_range(dir: &Path, state: &LogState, from: usize, to: usize) -> Result<Vec<Episode>, BehaviourError> {
        let mut eps = Vec::with_capacity(to.saturating_sub(from));
        for_each_in_range(dir, state, from, to, &mut |e| {
            eps.push(e);
            Ok(())
        })?;
        Ok(eps)
    }

    fn episode(k: usize) -> Episode {
        let n = 1 + k % 3;
        Episode {
            obs: (0..2 * (n + 1)).map(|i| (k * 100 + i) as f32).collect(),
            state: vec![k as f32; n + 1],
            avail: vec![1; 3 * (n + 1)],
            actions: vec![k as u16; 2 * n],
            team: vec![0.5; n],
            credit: vec![0.25; 2 * n],
            outcome: if k.is_multiple_of(2) {
                Outcome::Won
            } else {
                Outcome::Timeout
            },
        }
    }

    #[test]
    fn a_resumed_log_cuts_off_what_followed_its_checkpoint_and_reads_back_any_range() {
        let dir = std::env::temp_dir().join(format!("macca-log-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let mut log = EpisodeLog::open(&dir, None, 0).unwrap();
        for k in 0..5 {
            log.append(&episode(k)).unwrap();
        }
        let at5 = log.flush().unwrap();
        // Appended after the checkpoint at 5, then the run stopped.
        log.append(&episode(99)).unwrap();
        log.flush().unwrap();
        drop(log);
        let mut log = EpisodeLog::open(&dir, Some(&at5), 5).unwrap();
        assert_eq!(log.state, at5);
        for k in 5..9 {
            log.append(&episode(k)).unwrap();
        }
        let state = log.flush().unwrap();
        assert_eq!(state.episodes, 9);
        let want: Vec<Episode> = (3..8).map(episode).collect();
        assert_eq!(read_range(&dir, &state, 3, 8).unwrap(), want);
        assert_eq!(
            read_range(&dir, &state, 0, 9).unwrap(),
            (0..9).map(episode).collect::<Vec<_>>()
        );
        let e = read_range(&dir, &state, 4, 10).unwrap_err().to_string();
        assert!(e.contains("holds episodes 0..9, expected 4..10"), "{e}");
        // A log shorter than its record starts afresh at the resumed episode.
        std::fs::write(dir.join(LOG_FILE), b"").unwrap();
        let log = EpisodeLog::open(&dir, Some(&state), 9).unwrap();
        assert_eq!((log.state.first_episode, log.state.episodes), (9, 0));
        drop(log);
        // A record cut short is named.
        std::fs::write(dir.join(LOG_FILE), &std::fs::read(dir.join(LOG_FILE)).unwrap()[..0]).unwrap();
        let e = read_range(&dir, &state, 1, 2).unwrap_err().to_string();
        assert!(e.contains("episode 0: truncated or corrupt record"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
