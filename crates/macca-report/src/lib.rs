//! # macca-report
//!
//! Reports of finished runs, apart from the training loop: the runs a report
//! reads ([`runs`]: run directories, marl-eval JSON, the compact record), what
//! every table shares ([`cells`]), the paper's Table 1 and reward-mode layouts
//! ([`table`]), the ablation layouts ([`ablation`]), the SMAC tables
//! ([`smac`]), marl-eval JSON
//! ([`marl_eval`]), the compact record of every run's curve ([`record`]) and
//! learning-curve figures ([`plot`]).

pub mod ablation;
pub mod cells;
pub mod fuzzing;
pub mod inputs;
pub mod marl_eval;
pub mod plot;
pub mod record;
pub mod runs;
pub mod smac;
pub mod table;

pub use cells::{Pick, Table};
pub use inputs::read_inputs;
pub use runs::Run;

use macca_envs::ErrorKind;

/// The layouts [`build`] accepts.
pub(crate) fn layouts() -> Vec<&'static str> {
    let mut v = vec!["mpe", "rewards"];
    v.extend(ablation::LAYOUTS);
    v.extend(smac::LAYOUTS);
    v
}

/// Builds table `layout` of `runs` (see [`table::build`] and [`ablation::build`]).
pub fn build(runs: &[Run], layout: &str, pick: Pick, tasks: Option<&[String]>) -> Result<Table, ReportError> {
    if runs.is_empty() {
        return Err(ReportError::BadInput("no finished runs in the given inputs".into()));
    }
    match layout {
        "mpe" | "rewards" => table::build(runs, layout, pick, tasks),
        l if ablation::LAYOUTS.contains(&l) => ablation::build(runs, layout, pick),
        l if smac::LAYOUTS.contains(&l) => smac::build(runs, layout, pick),
        _ => Err(ReportError::BadInput(format!(
            "unknown table layout '{layout}' (expected one of: {})",
            layouts().join(", ")
        ))),
    }
}

/// Errors of the reports; each is a one-line message.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    /// An input is wrong: a missing run, a malformed file, a seed given twice.
    #[error("{0}")]
    BadInput(String),
    /// An output could not be written.
    #[error("{0}")]
    Write(String),
    /// An error inside a library.
    #[error("{0}")]
    Internal(String),
    #[error(transparent)]
    Learn(#[from] macca_learn::LearnError),
    #[error(transparent)]
    Data(#[from] macca_data::DataError),
}

impl ReportError {
    pub fn kind(&self) -> ErrorKind {
        match self {
            ReportError::BadInput(_) => ErrorKind::BadInput,
            ReportError::Write(_) => ErrorKind::Write,
            ReportError::Internal(_) => ErrorKind::Internal,
            ReportError::Learn(e) => e.kind(),
            ReportError::Data(e) => e.kind(),
        }
    }
}
