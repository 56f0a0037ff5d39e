//! macca's errors as Python exceptions, with the message the CLI prints.

use macca_envs::ErrorKind;
use pyo3::exceptions::{PyKeyboardInterrupt, PyRuntimeError, PyValueError};
use pyo3::PyErr;

/// `ValueError` for bad input and mismatches, `KeyboardInterrupt` for a job
/// stopped at a checkpoint, `RuntimeError` for the rest; one line.
pub(crate) fn to_py(kind: ErrorKind, msg: impl std::fmt::Display) -> PyErr {
    let msg = for_python(&msg.to_string().replace('\n', " "));
    match kind {
        ErrorKind::BadInput | ErrorKind::Mismatch => PyValueError::new_err(msg),
        ErrorKind::Stopped => PyKeyboardInterrupt::new_err(msg),
        ErrorKind::Diverged | ErrorKind::Write | ErrorKind::Internal | ErrorKind::Busy => PyRuntimeError::new_err(msg),
    }
}

/// A bad argument.
pub(crate) fn bad(msg: impl std::fmt::Display) -> PyErr {
    PyValueError::new_err(msg.to_string())
}

/// Every library error of macca knows its kind.
pub(crate) trait Kinded: std::fmt::Display {
    fn error_kind(&self) -> ErrorKind;
}

macro_rules! kinded {
    ($($t:ty),*) => {$(
        impl Kinded for $t {
            fn error_kind(&self) -> ErrorKind {
                self.kind()
            }
        }
    )*};
}
kinded!(
    macca_envs::EnvError,
    macca_data::DataError,
    macca_behaviour::BehaviourError,
    macca_causal::CausalError,
    macca_learn::LearnError,
    macca_report::ReportError
);

/// `result?` as a Python exception.
pub(crate) trait OrPy<T> {
    fn py(self) -> Result<T, PyErr>;
}

impl<T, E: Kinded> OrPy<T> for Result<T, E> {
    fn py(self) -> Result<T, PyErr> {
        self.map_err(|e| to_py(e.error_kind(), &e))
    }
}

/// Every entry point of the native module, as [`guard`] names it.
pub(crate) const ENTRY_POINTS: &[&str] = &[
    "env_names",
    "VecEnv",
    "VecEnv.spec_json",
    "VecEnv.prey_policy",
    "VecEnv.reset",
    "VecEnv.step",
    "VecEnv.obs",
    "VecEnv.state",
    "VecEnv.avail_actions",
    "VecEnv.unit_health",
    "VecEnv.smac_frame",
    "smac_map_info",
    "smac_replay_gif",
    "load_dataset",
    "save_dataset",
    "validate_dataset",
    "collect",
    "feature_names",
    "CausalModel.run_dir",
    "CausalModel.dims",
    "CausalModel.origin",
    "CausalModel.config_json",
    "CausalModel.assign",
    "CausalModel.assign_dataset",
    "CausalModel.masks_json",
    "CausalModel.__repr__",
    "fit",
    "load",
    "train",
    "set_threads",
];

/// The entry point where calls panic on purpose (tests), or "*" for all.
static FORCED_PANIC: std::sync::Mutex<Option<String>> = std::sync::Mutex::new(None);
/// Whether [`FORCED_PANIC`] is set (so that an ordinary call reads one atomic).
static ARMED: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

/// Makes entry point `entry` (one of [`ENTRY_POINTS`], or "*") panic on purpose
/// from now on, or none with `None` (to test that no panic crosses into Python).
#[pyo3::pyfunction]
#[pyo3(signature = (entry = None))]
pub(crate) fn _force_panic(entry: Option<String>) -> pyo3::PyResult<()> {
    if let Some(e) = &entry {
        if e != "*" && !ENTRY_POINTS.contains(&e.as_str()) && !LOCKED.contains(&e.as_str()) {
            return Err(bad(format!(
                "entry: expected one of {}, {}, got {e:?}",
                ENTRY_POINTS.join(", "),
                LOCKED.join(", ")
            )));
        }
    }
    ARMED.store(entry.is_some(), std::sync::atomic::Ordering::SeqCst);
    *FORCED_PANIC.lock().unwrap_or_else(|p| p.into_inner()) = entry;
    Ok(())
}

/// Where [`_force_panic`] can also make a call panic while it holds an
/// object's lock (the object is then broken: see [`broken`]).
pub(crate) const LOCKED: &[&str] = &["VecEnv.locked", "CausalModel.locked"];

/// Panics on purpose where [`_force_panic`] asked for `place` (one of [`LOCKED`]).
pub(crate) fn forced_inside(place: &'static str) {
    if ARMED.load(std::sync::atomic::Ordering::Relaxed)
        && FORCED_PANIC.lock().unwrap_or_else(|p| p.into_inner()).as_deref() == Some(place)
    {
        panic!("a panic forced at {place} (macca._macca._force_panic)");
    }
}

/// The entry points' names (see [`ENTRY_POINTS`]).
#[pyo3::pyfunction]
pub(crate) fn _entry_points() -> Vec<&'static str> {
    ENTRY_POINTS.to_vec()
}

/// Runs the body of entry point `entry`, turning a Rust panic into a
/// `RuntimeError` with its message (pyo3 would raise `PanicException`, a
/// `BaseException` that `except Exception` does not catch).
pub(crate) fn guard<T>(entry: &'static str, body: impl FnOnce() -> pyo3::PyResult<T>) -> pyo3::PyResult<T> {
    debug_assert!(ENTRY_POINTS.contains(&entry), "{entry} is not in ENTRY_POINTS");
    let run = std::panic::AssertUnwindSafe(move || {
        if ARMED.load(std::sync::atomic::Ordering::Relaxed) {
            let forced = FORCED_PANIC.lock().unwrap_or_else(|p| p.into_inner()).clone();
            if forced.is_some_and(|f| f == entry || f == "*") {
                panic!("a panic forced at {entry} (macca._macca._force_panic)");
            }
        }
        body()
    });
    std::panic::catch_unwind(run).unwrap_or_else(|p| {
        let msg = p
            .downcast_ref::<&str>()
            .map(|s| s.to_string())
            .or_else(|| p.downcast_ref::<String>().cloned())
            .unwrap_or_else(|| "(no message)".into());
        Err(PyRuntimeError::new_err(format!(
            "{entry}: internal error (a bug in macca; please report it): {}",
            msg.replace('\n', " ")
        )))
    })
}

/// The error of an object whose state an interrupted call left unknown (a
/// caught panic poisoned its lock).
pub(crate) fn broken(what: &str) -> PyErr {
    PyRuntimeError::new_err(format!(
        "{what}: an earlier internal error interrupted a call on this object, so its state is unknown; make a new one"
    ))
}

/// A message of the library as a Python user reads it: the command's flags
/// become the function's keyword arguments.
pub(crate) fn for_python(msg: &str) -> String {
    msg.replace(
        "(rerun 'macca causal fit' with this --out)",
        "(call macca.causal.fit again with this out)",
    )
    .replace("--set ", "")
    .replace("--algo ", "algo ")
    .replace("--reward ", "reward ")
    .replace("--algo:", "algo:")
    .replace("in --config or --set", "in config or the options")
    .replace("(--causal)", "(causal)")
    .replace("--causal ", "causal ")
    .replace("pass --overwrite", "pass overwrite=True")
    .replace("use --overwrite", "use overwrite=True")
    .replace("or --overwrite", "or overwrite=True")
    .replace("--overwrite to", "overwrite=True to")
    .replace("rerun with --fresh", "rerun with fresh=True")
    .replace("or --fresh", "or fresh=True")
    .replace("resume with --threads ", "resume with threads=")
    .replace("--stop-after", "stop_after")
    .replace("--accept-drift", "accept_drift")
    .replace("--transitions", "transitions")
    .replace("--episodes", "episodes")
    .replace("--noise", "noise")
    .replace("--policies", "policies")
    .replace("--seed", "seed")
    .replace("another --out", "another out")
    .replace("with this --out", "with this out")
}
