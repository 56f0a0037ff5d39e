//! Writing a whole directory atomically.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use crate::error::DataError;

static COUNTER: AtomicU64 = AtomicU64::new(0);

fn sibling(parent: &Path, name: &str, what: &str) -> PathBuf {
    let n = COUNTER.fetch_add(1, Ordering::Relaxed);
    parent.join(format!(".{name}.{what}-{}-{n}", std::process::id()))
}

/// Whether `dir` exists and holds at least one entry.
fn non_empty(dir: &Path) -> Result<bool, DataError> {
    let mut it = std::fs::read_dir(dir).map_err(|e| DataError::io(dir.display(), e))?;
    Ok(it.next().is_some())
}

/// Builds directory `dir`: `fill` writes its files into a fresh temporary
/// sibling directory, which is then renamed to `dir`. An existing non-empty
/// `dir` is refused unless `overwrite` (then it is replaced whole, after the
/// new one is complete). On error the temporary directory is removed and `dir`
/// is as it was: never partial. `fill` may fail with any error a [`DataError`]
/// converts into (the CLI's writers use it too).
pub fn write_dir_atomically<E: From<DataError>>(
    dir: &Path,
    overwrite: bool,
    fill: impl FnOnce(&Path) -> Result<(), E>,
) -> Result<(), E> {
    let shown = dir.display().to_string();
    let name = match dir.file_name() {
        Some(n)
            if dir
                .components()
                .next_back()
                .is_some_and(|c| matches!(c, std::path::Component::Normal(_))) =>
        {
            n.to_string_lossy().into_owned()
        }
        _ => {
            return Err(DataError::BadOutput {
                path: shown,
                msg: "expected a directory path ending in a name".into(),
            }
            .into())
        }
    };
    let exists = match std::fs::symlink_metadata(dir) {
        Ok(m) if m.is_dir() => true,
        Ok(_) => {
            return Err(DataError::BadOutput {
                path: shown,
                msg: "exists and is not a directory".into(),
            }
            .into())
        }
        Err(_) => false,
    };
    if exists && !overwrite && non_empty(dir)? {
        return Err(DataError::Exists { path: shown }.into());
    }
    let parent = match dir.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    std::fs::create_dir_all(&parent).map_err(|e| DataError::write(parent.display(), e))?;
    let tmp = sibling(&parent, &name, "tmp");
    std::fs::create_dir(&tmp).map_err(|e| DataError::write(tmp.display(), e))?;
    let result = fill(&tmp).and_then(|_| {
        if let Ok(f) = std::fs::File::open(&tmp) {
            let _ = f.sync_all();
        }
        replace_dir(&tmp, dir).map_err(E::from)
    });
    if result.is_err() {
        let _ = std::fs::remove_dir_all(&tmp);
    }
    result
}

/// Renames the complete directory `new` to `dir`, replacing an existing `dir`
/// (moved aside first, restored if the second rename fails, then removed).
pub fn replace_dir(new: &Path, dir: &Path) -> Result<(), DataError> {
    let shown = dir.display().to_string();
    if dir.exists() {
        let parent = match dir.parent() {
            Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
            _ => PathBuf::from("."),
        };
        let name = dir
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        let old = sibling(&parent, &name, "old");
        std::fs::rename(dir, &old).map_err(|e| DataError::write(&shown, e))?;
        if let Err(e) = std::fs::rename(new, dir) {
            let _ = std::fs::rename(&old, dir);
            return Err(DataError::write(&shown, e));
        }
        let _ = std::fs::remove_dir_all(&old);
        Ok(())
    } else {
        std::fs::rename(new, dir).map_err(|e| DataError::write(&shown, e))
    }
}

/// Reads a whole file, naming it `label` in errors; a missing file is
/// [`DataError::MissingFile`] with `what`.
pub(crate) fn read_file(path: &Path, label: &str, what: &str) -> Result<Vec<u8>, DataError> {
    match std::fs::read(path) {
        Ok(b) => Ok(b),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Err(DataError::MissingFile {
            path: label.to_string(),
            what: what.to_string(),
        }),
        Err(e) => Err(DataError::io(label, e)),
    }
}

/// Writes a whole file and flushes it to disk.
pub(crate) fn write_file(path: &Path, label: &str, bytes: &[u8]) -> Result<(), DataError> {
    use std::io::Write;
    let mut f = std::fs::File::create(path).map_err(|e| DataError::write(label, e))?;
    f.write_all(bytes)
        .and_then(|_| f.sync_all())
        .map_err(|e| DataError::write(label, e))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(tag: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("macca-data-fsutil-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn creates_refuses_replaces_and_cleans_up() {
        let root = scratch("a");
        let out = root.join("ds");
        write_dir_atomically(&out, false, |d| write_file(&d.join("x"), "x", b"1")).unwrap();
        assert_eq!(std::fs::read(out.join("x")).unwrap(), b"1");
        let e = write_dir_atomically(&out, false, |d| write_file(&d.join("x"), "x", b"2")).unwrap_err();
        assert!(matches!(e, DataError::Exists { .. }), "{e}");
        write_dir_atomically(&out, true, |d| write_file(&d.join("y"), "y", b"2")).unwrap();
        assert!(!out.join("x").exists() && out.join("y").exists());
        let e = write_dir_atomically(&root.join("new"), false, |_| Err(DataError::Invalid("boom".into())));
        assert!(e.is_err());
        let names: Vec<String> = std::fs::read_dir(&root)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        assert_eq!(names, vec!["ds".to_string()], "no temporary or partial directory left");
        std::fs::create_dir(root.join("empty")).unwrap();
        write_dir_atomically(&root.join("empty"), false, |d| write_file(&d.join("z"), "z", b"3")).unwrap();
        assert!(root.join("empty/z").exists());
        std::fs::remove_dir_all(&root).unwrap();
    }

    #[test]
    fn write_failures_are_not_bad_input() {
        // /dev/full accepts the open and fails every write with ENOSPC (disk full).
        let full = Path::new("/dev/full");
        if !full.exists() {
            eprintln!("skipped: no /dev/full on this machine");
            return;
        }
        let e = write_file(full, "/dev/full", b"x").unwrap_err();
        assert!(matches!(e, DataError::Write { .. }) && e.is_write_failure(), "{e}");
        assert!(e.to_string().starts_with("/dev/full: cannot write: "), "{e}");
        let e = read_file(Path::new("/proc/self/no-such-file"), "in", "a test").unwrap_err();
        assert!(!e.is_write_failure(), "{e}");
    }
}
