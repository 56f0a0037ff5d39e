//! `macca train` from Python: the same run code, the same run directory.

use std::path::PathBuf;

use macca_learn::records::CURVE_FILE;
use macca_learn::run::{TrainProgress, TrainRequest};
use macca_learn::EvalRow;
use pyo3::prelude::*;

use crate::errors::{guard, OrPy};

/// Run progress to a Python callable `(round, total, return, score)` at every
/// evaluation; a KeyboardInterrupt is kept and raised once the run stops.
struct Progress {
    callback: Option<PyObject>,
    total: usize,
    error: Option<PyErr>,
}

impl TrainProgress for Progress {
    fn round(&mut self, _done: usize, total: usize) {
        self.total = total;
    }
    fn eval(&mut self, r: &EvalRow) {
        if self.error.is_some() {
            return;
        }
        if let Some(cb) = &self.callback {
            Python::with_gil(|py| {
                if let Err(e) = cb.call1(py, (r.round, self.total, r.ret, r.score)) {
                    self.error = Some(e);
                }
            });
        }
    }
    fn note(&mut self, _msg: &str) {}
}

/// `macca train`: trains (or resumes, or finds finished) one run in `out`;
/// returns its summary (JSON) and whether it was finished already.
#[pyfunction]
#[pyo3(signature = (algo, dataset, out, reward = None, seed = None, causal = None, config = None, sets = Vec::new(), threads = 1, fresh = false, stop_after = None, progress = None))]
pub(crate) fn train(
    py: Python<'_>,
    algo: Option<&str>,
    dataset: PathBuf,
    out: PathBuf,
    reward: Option<&str>,
    seed: Option<u64>,
    causal: Option<PathBuf>,
    config: Option<PathBuf>,
    sets: Vec<String>,
    threads: usize,
    fresh: bool,
    stop_after: Option<usize>,
    progress: Option<PyObject>,
) -> PyResult<(String, bool)> {
    guard("train", || {
        macca_envs::limits::check_threads("threads", threads).py()?;
        macca_nn::set_threads(threads);
        let req = TrainRequest {
            algo,
            reward,
            dataset: &dataset,
            seed,
            out: &out,
            causal: causal.as_deref(),
            config: config.as_deref(),
            sets: &sets,
            fresh,
            stop_after,
        };
        let mut p = Progress {
            callback: progress,
            total: 0,
            error: None,
        };
        let r = py.allow_threads(|| macca_learn::run::train_request(&req, &mut p));
        if let Some(e) = p.error {
            return Err(e);
        }
        let (s, finished) = r.py()?;
        if !finished {
            let curve = macca_learn::records::read_curve(&out).py()?;
            macca_report::plot::learning_curve(&out.join(CURVE_FILE), &s.column, &[&curve]).py()?;
        }
        Ok((serde_json::to_string(&s).expect("a summary serialises"), finished))
    })
}
