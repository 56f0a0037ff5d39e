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

/// Flushes the finished temporary file `tmp` to disk and renames it to `path`
/// (so that a crash leaves the old file or the whole new one); on an error,
/// removes `tmp`.
pub fn sync_and_rename(tmp: &Path, path: &Path) -> std::io::Result<()> {
    let result = std::fs::File::open(tmp)
        .and_then(|f| f.sync_all())
        .and_then(|()| std::fs::rename(tmp, path));
    if result.is_err() {
        let _ = std::fs::remove_file(tmp);
    }
    result
}

/// Removes the temporary files a killed writer left in `dir` whose process is no
/// longer running, and returns how many: files named `.NAME.tmp-PID...` (as
/// [`write_atomic`] and the checkpoint writers name them) for the `names` given.
/// Only where `/proc` can tell (Linux; one host: a writer on another host sharing
/// the directory is not seen); elsewhere it removes nothing.
pub fn remove_stale_temporaries(dir: &Path, names: &[&str]) -> usize {
    if !Path::new("/proc/self").exists() {
        return 0;
    }
    let Ok(entries) = std::fs::read_dir(dir) else { return 0 };
    let mut removed = 0;
    for e in entries.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        let Some(rest) = names.iter().find_map(|n| name.strip_prefix(&format!(".{n}.tmp-"))) else {
            continue;
        };
        let pid: String = rest.chars().take_while(|c| c.is_ascii_digit()).collect();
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
        // Not among the names given: kept whatever its pid.
        let other = ".notes.txt.tmp-9999999999";
        for f in [
            own.as_str(),
            dead,
            dead_model,
            ".b.tmp-",
            "c.tmp-9999999999",
            "d.json",
            other,
        ] {
            std::fs::write(dir.join(f), b"x").unwrap();
        }
        let removed = remove_stale_temporaries(&dir, &["a.json", "checkpoint.safetensors", "model", "b", "c"]);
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
                other.into(),
            ];
            want.sort();
            assert_eq!(left, want);
        } else {
            assert_eq!((removed, left.len()), (0, 7));
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
