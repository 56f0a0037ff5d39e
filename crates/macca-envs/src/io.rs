//! Small file helpers shared by every macca crate.

use std::io::Write;
use std::path::Path;

use crate::EnvError;

/// Writes `bytes` to `path` atomically: a temporary file beside it, flushed,
/// then renamed over `path`. On error nothing is left at `path` that was not
/// there before.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), EnvError> {
    let io_err = |source| EnvError::Write {
        path: path.display().to_string(),
        source,
    };
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let tmp = dir.join(format!(".{name}.tmp-{}", std::process::id()));
    let result = (|| {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result.map_err(io_err)
}

/// Removes the temporary files a killed writer left in `dir` (`.NAME.tmp-PID...`,
/// from [`write_atomic`] and the checkpoint writers) whose process is no longer
/// running, and returns how many. Only where `/proc` can tell (Linux); elsewhere
/// it removes nothing.
pub fn remove_stale_temporaries(dir: &Path) -> usize {
    if !Path::new("/proc/self").exists() {
        return 0;
    }
    let Ok(entries) = std::fs::read_dir(dir) else { return 0 };
    let mut removed = 0;
    for e in entries.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        let Some(at) = name.find(".tmp-").filter(|_| name.starts_with('.')) else {
            continue;
        };
        let pid: String = name[at + 5..].chars().take_while(|c| c.is_ascii_digit()).collect();
        let alive = pid.is_empty() || Path::new("/proc").join(&pid).exists();
        if !alive && e.file_type().is_ok_and(|t| t.is_file()) && std::fs::remove_file(e.path()).is_ok() {
            removed += 1;
        }
    }
    removed
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn writes_and_replaces_and_leaves_nothing_on_error() {
        let dir = std::env::temp_dir().join(format!("macca-io-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("a.json");
        write_atomic(&p, b"one").unwrap();
        write_atomic(&p, b"two").unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), b"two");
        let bad = dir.join("missing-dir").join("b.json");
        let e = write_atomic(&bad, b"x").unwrap_err().to_string();
        assert!(e.contains("missing-dir"), "{e}");
        let leftovers: Vec<_> = std::fs::read_dir(&dir).unwrap().collect();
        assert_eq!(leftovers.len(), 1);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn removes_only_the_temporaries_of_dead_processes() {
        let dir = std::env::temp_dir().join(format!("macca-io-stale-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let own = format!(".a.json.tmp-{}", std::process::id());
        // Above Linux's largest pid_max, so no process has it.
        let dead = ".checkpoint.safetensors.tmp-9999999999";
        let dead_model = ".model.tmp-9999999999.safetensors";
        for f in [own.as_str(), dead, dead_model, ".b.tmp-", "c.tmp-9999999999", "d.json"] {
            std::fs::write(dir.join(f), b"x").unwrap();
        }
        let removed = remove_stale_temporaries(&dir);
        let mut left: Vec<String> = std::fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        left.sort();
        if Path::new("/proc/self").exists() {
            assert_eq!(removed, 2);
            let mut want = vec![
                own.clone(),
                ".b.tmp-".into(),
                "c.tmp-9999999999".into(),
                "d.json".into(),
            ];
            want.sort();
            assert_eq!(left, want);
        } else {
            assert_eq!((removed, left.len()), (0, 6));
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
