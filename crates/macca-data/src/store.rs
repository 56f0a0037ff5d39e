//! Files and directories written so that nothing partial is ever left: one
//! file through a temporary sibling, flushed, then renamed ([`write_atomic`],
//! [`sync_and_rename`]); one directory built in a temporary sibling, then
//! swapped in ([`write_dir_atomically`], [`replace_dir`]); and the temporaries
//! of writers that were killed ([`remove_stale_temporaries`]). Every macca
//! writer goes through these.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use crate::error::DataError;

static COUNTER: AtomicU64 = AtomicU64::new(0);

/// This host's name as temporary names carry it (`@HOST`: letters, digits
/// and `-`, anything else `_`), so that a writer's liveness is judged only on
/// the host that can see its process.
pub(crate) fn host_tag() -> &'static str {
    static TAG: std::sync::OnceLock<String> = std::sync::OnceLock::new();
    TAG.get_or_init(|| {
        let name = std::fs::read_to_string("/proc/sys/kernel/hostname").unwrap_or_default();
        let tag: String = name
            .trim()
            .chars()
            .map(|c| if c.is_ascii_alphanumeric() || c == '-' { c } else { '_' })
            .collect();
        if tag.is_empty() {
            "host".into()
        } else {
            tag
        }
    })
}

fn sibling(parent: &Path, name: &str, what: &str) -> PathBuf {
    let n = COUNTER.fetch_add(1, Ordering::Relaxed);
    parent.join(format!(".{name}.{what}-{}-{n}@{}", std::process::id(), host_tag()))
}

/// Whether the temporary whose name continues with `rest` after its
/// `.NAME.tmp-` (or `.NAME.old-`) prefix was left by a writer that is gone:
/// its process id, then (`dir`) `-N`, then `@HOST` (absent in names written
/// before hosts were recorded, which count as this host's). A writer of
/// another host is never judged gone.
fn left_by_a_dead_writer(rest: &str, dir: bool) -> bool {
    let pid: String = rest.chars().take_while(|c| c.is_ascii_digit()).collect();
    let mut tail = &rest[pid.len()..];
    if pid.is_empty() {
        return false;
    }
    if dir {
        let Some(t) = tail.strip_prefix('-') else { return false };
        let n = t.chars().take_while(|c| c.is_ascii_digit()).count();
        if n == 0 {
            return false;
        }
        tail = &t[n..];
    }
    if let Some(h) = tail.strip_prefix('@') {
        let host = if dir { h } else { h.split('.').next().unwrap_or(h) };
        if host != host_tag() {
            return false;
        }
    } else if dir && !tail.is_empty() {
        return false;
    }
    !running(&pid)
}

/// Whether `path` exists and is not an empty directory (a file, an unreadable
/// directory or one with entries): what a new output must not replace
/// without `overwrite`.
pub fn holds_something(path: &Path) -> bool {
    path.exists() && std::fs::read_dir(path).map(|mut d| d.next().is_some()).unwrap_or(true)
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
    let parent = match dir.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    remove_stale_siblings(&parent, &name, dir);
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
    std::fs::create_dir_all(&parent).map_err(|e| DataError::write(parent.display(), e))?;
    let tmp = sibling(&parent, &name, "tmp");
    std::fs::create_dir(&tmp).map_err(|e| DataError::write(&shown, e))?;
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

/// Whether `pid` names a process that is still running (as `/proc` shows it;
/// where `/proc` cannot tell, every process counts as running).
fn running(pid: &str) -> bool {
    !Path::new("/proc/self").exists() || pid.is_empty() || Path::new("/proc").join(pid).exists()
}

/// When `path` was last renamed (its inode's change time, in nanoseconds;
/// where that is not known, its modification time).
fn moved_at(path: &Path) -> i128 {
    let Ok(m) = std::fs::symlink_metadata(path) else {
        return 0;
    };
    #[cfg(unix)]
    {
        use std::os::unix::fs::MetadataExt;
        m.ctime() as i128 * 1_000_000_000 + m.ctime_nsec() as i128
    }
    #[cfg(not(unix))]
    {
        m.modified()
            .ok()
            .and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok())
            .map_or(0, |d| d.as_nanos() as i128)
    }
}

/// Cleans up after writers of directory `dir` (named `name` in `parent`) that
/// were killed on this host: their half-built `.NAME.tmp-PID-N@HOST` siblings
/// are removed, and where `dir` is missing, the newest `.NAME.old-PID-N@HOST`
/// (the previous directory, moved aside just before the new one was renamed
/// in; the newest by when it was moved) is put back; other such leftovers are
/// removed.
fn remove_stale_siblings(parent: &Path, name: &str, dir: &Path) {
    let Ok(entries) = std::fs::read_dir(parent) else { return };
    let (mut tmps, mut olds): (Vec<PathBuf>, Vec<(i128, PathBuf)>) = (Vec::new(), Vec::new());
    for e in entries.flatten() {
        let file = e.file_name().to_string_lossy().into_owned();
        if !e.file_type().is_ok_and(|t| t.is_dir()) {
            continue;
        }
        if let Some(rest) = file.strip_prefix(&format!(".{name}.tmp-")) {
            if left_by_a_dead_writer(rest, true) {
                tmps.push(e.path());
            }
        } else if let Some(rest) = file.strip_prefix(&format!(".{name}.old-")) {
            if left_by_a_dead_writer(rest, true) {
                olds.push((moved_at(&e.path()), e.path()));
            }
        }
    }
    olds.sort();
    if !dir.exists() {
        if let Some((_, newest)) = olds.pop() {
            let _ = std::fs::rename(&newest, dir);
        }
    }
    for p in tmps.into_iter().chain(olds.into_iter().map(|(_, p)| p)) {
        let _ = std::fs::remove_dir_all(&p);
    }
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

/// The temporary name of `path` for this process: `.NAME.tmp-PID.EXT` beside it,
/// keeping the extension (writers that choose a format by it, such as libtorch's
/// and the PNG encoder, write the right one; [`remove_stale_temporaries`] knows
/// the pattern).
pub fn temporary_for(path: &Path) -> PathBuf {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let ext = path
        .extension()
        .map(|e| format!(".{}", e.to_string_lossy()))
        .unwrap_or_default();
    path.with_file_name(format!(".{name}.tmp-{}@{}{ext}", std::process::id(), host_tag()))
}

/// Writes `bytes` to `path` atomically: a temporary file beside it, flushed to
/// disk, then renamed over `path`. On error nothing is left at `path` that was
/// not there before, and the temporary file is removed.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), DataError> {
    let tmp = temporary_for(path);
    let result = (|| {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result.map_err(|e| DataError::write(path.display(), e))
}

/// Writes `path` atomically through `write`, which fills the temporary file it
/// is given (a writer that takes a path, e.g. libtorch's safetensors writer).
pub fn write_atomic_with<E: std::fmt::Display>(
    path: &Path,
    write: impl FnOnce(&Path) -> Result<(), E>,
) -> Result<(), DataError> {
    let tmp = temporary_for(path);
    if let Err(e) = write(&tmp) {
        let _ = std::fs::remove_file(&tmp);
        return Err(DataError::write(
            path.display(),
            writer_cause(&e.to_string(), &tmp, path),
        ));
    }
    sync_and_rename(&tmp, path).map_err(|e| DataError::write(path.display(), e))
}

/// The cause in a writer's message, as an I/O error: the operating system's
/// error where the message carries one (libtorch's safetensors writer says
/// `IoError(Os { code: 28, .. })` for a full disk), else the message with the
/// temporary `tmp` named as the output `path`.
fn writer_cause(msg: &str, tmp: &Path, path: &Path) -> std::io::Error {
    let code = msg.split("Os { code: ").nth(1).and_then(|rest| {
        let digits: String = rest.chars().take_while(char::is_ascii_digit).collect();
        digits.parse::<i32>().ok()
    });
    match code {
        Some(c) => std::io::Error::from_raw_os_error(c),
        None => std::io::Error::other(
            msg.replace('\n', " ")
                .replace(&tmp.display().to_string(), &path.display().to_string()),
        ),
    }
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
/// [`temporary_for`] names them) for the `names` given. Only where `/proc` can
/// tell (Linux; one host: a writer on another host sharing the directory is not
/// seen); elsewhere it removes nothing.
pub(crate) fn remove_stale_temporaries(dir: &Path, names: &[&str]) -> usize {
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
        if left_by_a_dead_writer(rest, false)
            && e.file_type().is_ok_and(|t| t.is_file())
            && std::fs::remove_file(e.path()).is_ok()
        {
            removed += 1;
        }
    }
    removed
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

/// Writes a whole file and flushes it to disk (inside a directory that
/// [`write_dir_atomically`] is building).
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
        let d = std::env::temp_dir().join(format!("macca-data-store-{tag}-{}", std::process::id()));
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
        assert!(
            matches!(e, DataError::Write { .. }) && e.kind() == macca_envs::ErrorKind::Write,
            "{e}"
        );
        assert!(e.to_string().starts_with("/dev/full: cannot write: "), "{e}");
        let e = read_file(Path::new("/proc/self/no-such-file"), "in", "a test").unwrap_err();
        assert_eq!(e.kind(), macca_envs::ErrorKind::BadInput, "{e}");
    }

    #[test]
    fn writes_and_replaces_and_leaves_nothing_on_error() {
        let dir = scratch("atomic");
        let p = dir.join("a.json");
        write_atomic(&p, b"one").unwrap();
        write_atomic(&p, b"two").unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), b"two");
        let bad = dir.join("missing-dir").join("b.json");
        let e = write_atomic(&bad, b"x").unwrap_err();
        assert!(
            e.to_string().contains("missing-dir") && e.kind() == macca_envs::ErrorKind::Write,
            "{e}"
        );
        let e = write_atomic_with(&dir.join("c.bin"), |_| Err("no space")).unwrap_err();
        assert!(e.to_string().contains("c.bin: cannot write: no space"), "{e}");
        let leftovers: Vec<_> = std::fs::read_dir(&dir).unwrap().collect();
        assert_eq!(leftovers.len(), 1);
        let t = temporary_for(&dir.join("m.safetensors"));
        let name = t.file_name().unwrap().to_string_lossy().into_owned();
        assert_eq!(
            name,
            format!(".m.safetensors.tmp-{}@{}.safetensors", std::process::id(), host_tag())
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn removes_only_the_temporaries_of_dead_processes() {
        let dir = scratch("stale");
        let own = format!(".a.json.tmp-{}", std::process::id());
        // Above Linux's largest pid_max, so no process has it.
        let dead = ".checkpoint.safetensors.tmp-9999999999";
        let dead_model = ".model.tmp-9999999999.safetensors";
        // Not among the names given: kept whatever its pid.
        let other = ".notes.txt.tmp-9999999999";
        // A dead pid of this host (named with it), and one of another host:
        // only the first is judged (the other host's process is not seen here).
        let dead_here = format!(".h.json.tmp-9999999999@{}.json", host_tag());
        let other_host = ".h.json.tmp-9999999999@some-other-node.json";
        for f in [
            own.as_str(),
            dead,
            dead_model,
            ".b.tmp-",
            "c.tmp-9999999999",
            "d.json",
            other,
            dead_here.as_str(),
            other_host,
        ] {
            std::fs::write(dir.join(f), b"x").unwrap();
        }
        let removed =
            remove_stale_temporaries(&dir, &["a.json", "checkpoint.safetensors", "model", "b", "c", "h.json"]);
        let mut left: Vec<String> = std::fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        left.sort();
        if Path::new("/proc/self").exists() {
            assert_eq!(removed, 3);
            let mut want = vec![
                own.clone(),
                ".b.tmp-".into(),
                "c.tmp-9999999999".into(),
                "d.json".into(),
                other.into(),
                other_host.into(),
            ];
            want.sort();
            assert_eq!(left, want);
        } else {
            assert_eq!((removed, left.len()), (0, 9));
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_killed_directory_writers_leftovers_go_and_a_moved_aside_old_one_comes_back() {
        let root = scratch("stale-dirs");
        let out = root.join("ds");
        // A writer killed while filling (dead pid), one alive (ours), and an
        // unrelated directory.
        let dead_tmp = root.join(format!(".ds.tmp-9999999999-0@{}", host_tag()));
        let live_tmp = root.join(format!(".ds.tmp-{}-77@{}", std::process::id(), host_tag()));
        let other = root.join(".other.tmp-9999999999-0");
        // Another host's writer on a shared file system: its process is not
        // seen here, so its directory is left alone.
        let other_host = root.join(".ds.tmp-9999999999-0@some-other-node");
        for d in [&dead_tmp, &live_tmp, &other, &other_host] {
            std::fs::create_dir_all(d).unwrap();
            std::fs::write(d.join("data.npz"), vec![0u8; 1000]).unwrap();
        }
        write_dir_atomically::<DataError>(&out, false, |d| write_file(&d.join("f"), "f", b"new")).unwrap();
        if Path::new("/proc/self").exists() {
            assert!(!dead_tmp.exists(), "the dead writer's half-built directory is removed");
        }
        assert!(live_tmp.exists() && other.exists() && other_host.exists());
        std::fs::remove_dir_all(&live_tmp).unwrap();
        // Killed between the two renames of a replacement: `ds` is gone and the
        // old one sits aside; the next write puts the newest such one back
        // before replacing it (an older leftover goes).
        let older = root.join(format!(".ds.old-9999999998-1@{}", host_tag()));
        std::fs::create_dir_all(&older).unwrap();
        std::fs::write(older.join("f"), b"older").unwrap();
        // (Moved aside later than `older`: the rename below is the newer move.)
        std::thread::sleep(std::time::Duration::from_millis(20));
        let aside = root.join(format!(".ds.old-9999999999-3@{}", host_tag()));
        std::fs::rename(&out, &aside).unwrap();
        let e = write_dir_atomically::<DataError>(&out, false, |d| write_file(&d.join("f"), "f", b"x")).unwrap_err();
        if Path::new("/proc/self").exists() {
            assert!(matches!(e, DataError::Exists { .. }), "{e}");
            assert_eq!(std::fs::read(out.join("f")).unwrap(), b"new");
            assert!(!aside.exists() && !older.exists());
        }
        std::fs::remove_dir_all(&root).unwrap();
    }
}
