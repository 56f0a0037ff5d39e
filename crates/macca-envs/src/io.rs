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
}
