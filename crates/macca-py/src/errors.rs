//! macca's errors as Python exceptions, with the message the CLI prints.

use macca_envs::ErrorKind;
use pyo3::exceptions::{PyKeyboardInterrupt, PyRuntimeError, PyValueError};
use pyo3::PyErr;

/// `ValueError` for bad input and mismatches, `KeyboardInterrupt` for a job
/// stopped at a checkpoint, `RuntimeError` for the rest; one line.
pub fn to_py(kind: ErrorKind, msg: impl std::fmt::Display) -> PyErr {
    let msg = msg.to_string().replace('\n', " ");
    match kind {
        ErrorKind::BadInput | ErrorKind::Mismatch => PyValueError::new_err(msg),
        ErrorKind::Stopped => PyKeyboardInterrupt::new_err(msg),
        ErrorKind::Diverged | ErrorKind::Write | ErrorKind::Internal => PyRuntimeError::new_err(msg),
    }
}

/// A bad argument.
pub fn bad(msg: impl std::fmt::Display) -> PyErr {
    PyValueError::new_err(msg.to_string())
}

/// Every library error of macca knows its kind.
pub trait Kinded: std::fmt::Display {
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
pub trait OrPy<T> {
    fn py(self) -> Result<T, PyErr>;
}

impl<T, E: Kinded> OrPy<T> for Result<T, E> {
    fn py(self) -> Result<T, PyErr> {
        self.map_err(|e| to_py(e.error_kind(), &e))
    }
}
