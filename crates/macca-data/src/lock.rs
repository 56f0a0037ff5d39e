//! One writer per output: a long job holds an exclusive lock on its output
//! directory for as long as it writes there, so that a second job on the same
//! directory (a second `macca train --out` of one run, two sweeps of one grid)
//! is refused with a one-line error naming the holder instead of writing the
//! same checkpoint.
//!
//! The lock is `flock` on a file beside the directory, `.NAME.lock` (beside it,
//! not in it, so that a directory replaced whole keeps its lock and an empty
//! directory stays empty). The kernel lets go of it when its process ends, so a
//! job killed with SIGKILL leaves no lock to clear by hand; the file holds the
//! holder's process id, host and command line for the error. On file systems
//! whose `flock` is local to one host (older NFS), jobs of two hosts are not
//! kept apart.

use std::fs::{File, OpenOptions, TryLockError};
use std::io::{Read, Seek, Write};
use std::path::{Path, PathBuf};

use crate::error::DataError;

/// An exclusive lock on an output directory, held until dropped.
#[derive(Debug)]
pub struct DirLock {
    file: File,
    path: PathBuf,
}

impl DirLock {
    /// The lock file of directory `dir`: `.NAME.lock` beside it.
    pub fn path_for(dir: &Path) -> PathBuf {
        let name = dir
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_else(|| "output".into());
        dir.with_file_name(format!(".{name}.lock"))
    }

    /// Takes the lock of `dir` (its parent is created where missing), or
    /// refuses with [`DataError::Busy`] naming the process that holds it.
    /// Errors name `dir`, the output the user gave, not the lock file.
    pub fn take(dir: &Path) -> Result<DirLock, DataError> {
        let path = DirLock::path_for(dir);
        if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
            std::fs::create_dir_all(parent).map_err(|e| DataError::write(dir.display(), e))?;
        }
        // The holder removes the file when it lets go: a lock taken on a file
        // that was removed meanwhile guards nothing, so take it again.
        for _ in 0..100 {
            let mut file = OpenOptions::new()
                .read(true)
                .write(true)
                .create(true)
                .truncate(false)
                .open(&path)
                .map_err(|e| DataError::write(dir.display(), e))?;
            match file.try_lock() {
                Ok(()) => {}
                Err(TryLockError::WouldBlock) => {
                    let mut holder = String::new();
                    let _ = file.read_to_string(&mut holder);
                    return Err(DataError::Busy {
                        path: dir.display().to_string(),
                        holder: match holder.trim() {
                            "" => "another process".into(),
                            h => h.to_string(),
                        },
                    });
                }
                Err(TryLockError::Error(e)) => return Err(DataError::write(dir.display(), e)),
            }
            if !same_file(&file, &path) {
                continue;
            }
            let me = holder_line();
            let written = file
                .set_len(0)
                .and_then(|()| file.rewind())
                .and_then(|()| file.write_all(me.as_bytes()))
                .and_then(|()| file.flush());
            written.map_err(|e| DataError::write(dir.display(), e))?;
            return Ok(DirLock { file, path });
        }
        Err(DataError::write(
            dir.display(),
            std::io::Error::other("the lock file kept being replaced"),
        ))
    }
}

impl Drop for DirLock {
    fn drop(&mut self) {
        // Removed while still held, so that nobody locks the removed file.
        let _ = std::fs::remove_file(&self.path);
        let _ = self.file.unlock();
    }
}

/// Whether the open `file` is what `path` names now.
fn same_file(file: &File, path: &Path) -> bool {
    use std::os::unix::fs::MetadataExt;
    match (file.metadata(), std::fs::metadata(path)) {
        (Ok(a), Ok(b)) => a.dev() == b.dev() && a.ino() == b.ino(),
        _ => false,
    }
}

/// "process PID on HOST: COMMAND LINE".
fn holder_line() -> String {
    let args: Vec<String> = std::env::args().collect();
    let mut cmd = args.join(" ");
    if cmd.len() > 300 {
        let cut = (0..=300).rev().find(|&i| cmd.is_char_boundary(i)).unwrap_or(0);
        cmd.truncate(cut);
        cmd.push_str(" ...");
    }
    format!("process {} on {}: {cmd}", std::process::id(), crate::store::host_tag())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_second_taker_is_refused_naming_the_holder_until_the_first_lets_go() {
        let base = std::env::temp_dir().join(format!("macca-lock-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&base);
        let dir = base.join("run");
        let first = DirLock::take(&dir).unwrap();
        let lock_file = base.join(".run.lock");
        assert!(lock_file.is_file(), "the lock lies beside the directory");
        assert!(!dir.exists(), "taking a lock creates nothing in the directory");
        let e = DirLock::take(&dir).unwrap_err();
        assert_eq!(e.kind(), macca_envs::ErrorKind::Busy);
        let msg = e.to_string();
        assert!(!msg.contains('\n'), "{msg}");
        assert!(msg.contains(&format!("process {}", std::process::id())), "{msg}");
        assert!(msg.contains(&dir.display().to_string()), "{msg}");
        drop(first);
        assert!(!lock_file.exists(), "a lock let go leaves no file");
        let again = DirLock::take(&dir).unwrap();
        // Another directory beside it is locked on its own.
        let other = DirLock::take(&base.join("run2")).unwrap();
        drop((again, other));
        std::fs::remove_dir_all(&base).unwrap();
    }

    #[test]
    fn a_killed_holder_leaves_a_lock_that_the_next_taker_takes() {
        let base = std::env::temp_dir().join(format!("macca-lock-dead-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&base);
        std::fs::create_dir_all(&base).unwrap();
        let dir = base.join("run");
        // What a holder killed with SIGKILL leaves: its file, with no lock on it.
        std::fs::write(DirLock::path_for(&dir), "process 1 on elsewhere: macca train").unwrap();
        let l = DirLock::take(&dir).unwrap();
        let text = std::fs::read_to_string(DirLock::path_for(&dir)).unwrap();
        assert!(
            text.starts_with(&format!("process {} on ", std::process::id())),
            "{text}"
        );
        drop(l);
        std::fs::remove_dir_all(&base).unwrap();
    }
}
