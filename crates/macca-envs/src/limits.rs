//! What the machine can hold: bounds on the sizes a user's arguments ask for
//! (thread counts, numbers of environments, episodes, transitions), checked
//! before anything is allocated, so that an impossible request is a one-line
//! error instead of an abort or a hang.

use crate::EnvError;

/// Threads a job may ask for per core the process may run on: more than one
/// costs only switching, far more is a mistake (and each OS thread holds a
/// stack).
pub(crate) const THREADS_PER_CORE: usize = 4;

/// The cores this process may run on (its affinity mask, as the standard
/// library reads it; 1 when unknown).
pub(crate) fn cores() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

/// The most threads a job may ask for here: [`THREADS_PER_CORE`] per core, and
/// at least 8 (so that a test of a few threads runs on any machine).
pub(crate) fn max_threads() -> usize {
    (THREADS_PER_CORE * cores()).max(8)
}

/// Checks a thread count named `what` (`--threads`, `threads`): at least 1 and
/// at most [`max_threads`].
pub fn check_threads(what: &str, threads: usize) -> Result<(), EnvError> {
    if threads == 0 {
        return Err(EnvError::Invalid(format!("{what}: expected at least 1 thread, got 0")));
    }
    let max = max_threads();
    if threads > max {
        return Err(EnvError::Invalid(format!(
            "{what}: expected at most {max} threads on this machine ({THREADS_PER_CORE} per core of {}), got {threads}",
            cores()
        )));
    }
    Ok(())
}

/// The memory this machine can give a new allocation, in bytes: Linux's
/// `MemAvailable`, capped by the process's cgroup limit where one is set;
/// `None` where neither can be read (then nothing is refused).
pub(crate) fn available_memory() -> Option<u64> {
    let meminfo = std::fs::read_to_string("/proc/meminfo").ok().and_then(|t| {
        t.lines()
            .find_map(|l| l.strip_prefix("MemAvailable:"))
            .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<u64>().ok())
            .map(|kb| kb * 1024)
    });
    let cgroup = std::fs::read_to_string("/sys/fs/cgroup/memory.max")
        .ok()
        .and_then(|t| t.trim().parse::<u64>().ok());
    match (meminfo, cgroup) {
        (Some(a), Some(b)) => Some(a.min(b)),
        (a, b) => a.or(b),
    }
}

/// A size in bytes for a message ("3.2 GB").
pub(crate) fn human_bytes(b: u128) -> String {
    let gb = b as f64 / 1e9;
    if gb >= 0.1 {
        format!("{gb:.1} GB")
    } else {
        format!("{:.1} MB", b as f64 / 1e6)
    }
}

/// Refuses `count` items of `bytes_each` bytes (named `what`, e.g.
/// `num_envs`, described by `of`, e.g. "environments of cn") when together they
/// need more memory than [`available_memory`] reports.
pub fn check_memory(what: &str, count: usize, of: &str, bytes_each: u64) -> Result<(), EnvError> {
    check_memory_with(what, count, of, bytes_each, available_memory())
}

/// [`check_memory`] against `available` bytes.
pub(crate) fn check_memory_with(
    what: &str,
    count: usize,
    of: &str,
    bytes_each: u64,
    available: Option<u64>,
) -> Result<(), EnvError> {
    let need = count as u128 * bytes_each as u128;
    match available {
        Some(avail) if need > avail as u128 => Err(EnvError::Invalid(format!(
            "{what}: {count} {of} need about {}, more than the {} this machine has available",
            human_bytes(need),
            human_bytes(avail as u128)
        ))),
        _ => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn thread_counts_are_bounded() {
        assert!(check_threads("--threads", 1).is_ok());
        assert!(check_threads("--threads", max_threads()).is_ok());
        let e = check_threads("--threads", 0).unwrap_err().to_string();
        assert!(e.starts_with("--threads: expected at least 1"), "{e}");
        let e = check_threads("threads", 1_000_000).unwrap_err().to_string();
        assert!(
            e.starts_with("threads: expected at most") && e.ends_with("got 1000000"),
            "{e}"
        );
    }

    #[test]
    fn memory_is_checked_without_overflow() {
        assert!(check_memory_with("n", 10, "things", 100, Some(1000)).is_ok());
        let e = check_memory_with("num_envs", usize::MAX, "environments of cn", u64::MAX, Some(1 << 30))
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("num_envs: ") && e.contains("more than the 1.1 GB"), "{e}");
        assert!(check_memory_with("n", usize::MAX, "x", u64::MAX, None).is_ok());
        assert!(available_memory().is_some_and(|m| m > 0));
    }
}
