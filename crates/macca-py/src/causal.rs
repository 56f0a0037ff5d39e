//! The causal model from Python: fit (on a dataset directory or on arrays),
//! load a fitted run, assign individual rewards, read the masks.

use std::path::PathBuf;

use macca_causal::fit_run::fit_run_dir;
use macca_causal::{CausalConfig, DatasetTensors, FitProgress, MaskReport, StepMetrics};
use macca_data::{Card, Dataset};
use numpy::{PyArrayDyn, PyReadonlyArrayDyn, PyUntypedArrayMethods};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use std::sync::{Mutex, MutexGuard};

use crate::env::array;
use crate::errors::{bad, guard, OrPy};

/// A fitted causal model (psi_g's masks and psi_r's individual rewards).
#[pyclass(module = "macca._macca")]
pub(crate) struct CausalModel {
    /// (A Python object must be shareable between threads; libtorch tensors
    /// are used by one at a time.)
    inner: Mutex<macca_causal::CausalModel>,
    run: PathBuf,
}

impl CausalModel {
    fn new(model: macca_causal::CausalModel, run: PathBuf) -> CausalModel {
        CausalModel {
            inner: Mutex::new(model),
            run,
        }
    }
    /// The model; an error where an internal failure interrupted a call
    /// half-way (its state is then unknown).
    fn model(&self) -> PyResult<MutexGuard<'_, macca_causal::CausalModel>> {
        let g = self.inner.lock().map_err(|_| crate::errors::broken("CausalModel"))?;
        crate::errors::forced_inside("CausalModel.locked");
        Ok(g)
    }
    fn dims_of(&self) -> PyResult<(usize, usize, usize)> {
        let d = self.model()?.dims;
        Ok((d.n_agents, d.state_dim, d.action_dim))
    }
}

#[pymethods]
impl CausalModel {
    /// The run directory the model was fitted in or loaded from.
    #[getter]
    fn run_dir(&self) -> PyResult<PathBuf> {
        guard("CausalModel.run_dir", || Ok(self.run.clone()))
    }

    /// (N, D_s, D_a): agents, joint state size, joint action size.
    #[getter]
    fn dims(&self) -> PyResult<(usize, usize, usize)> {
        guard("CausalModel.dims", || self.dims_of())
    }

    /// The environment and tier of the dataset the model was fitted on.
    #[getter]
    fn origin(&self) -> PyResult<(String, String)> {
        guard("CausalModel.origin", || {
            let m = self.model()?;
            let (e, t) = m.origin();
            Ok((e.to_string(), t.to_string()))
        })
    }

    /// The resolved configuration, as JSON.
    #[getter]
    fn config_json(&self) -> PyResult<String> {
        guard("CausalModel.config_json", || {
            Ok(serde_json::to_string(&self.model()?.cfg).expect("a configuration serialises"))
        })
    }

    /// Individual rewards `[T, N]` of joint states `[T, D_s]` and joint
    /// actions `[T, D_a]` (float32, C-contiguous).
    fn assign<'py>(
        &self,
        py: Python<'py>,
        state: PyReadonlyArrayDyn<'py, f32>,
        actions: PyReadonlyArrayDyn<'py, f32>,
    ) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
        guard("CausalModel.assign", || {
            let (n, ds, da) = self.dims_of()?;
            if state.ndim() != 2 || state.shape()[1] != ds {
                return Err(bad(format!("state: expected shape [T, {ds}], got {:?}", state.shape())));
            }
            if actions.ndim() != 2 || actions.shape() != [state.shape()[0], da] {
                return Err(bad(format!(
                    "actions: expected shape [{}, {da}] (the joint action of each row of state), got {:?}",
                    state.shape()[0],
                    actions.shape()
                )));
            }
            let s = state
                .as_slice()
                .map_err(|_| bad("state: expected a C-contiguous array"))?;
            let a = actions
                .as_slice()
                .map_err(|_| bad("actions: expected a C-contiguous array"))?;
            for (name, v, w) in [("state", s, ds), ("actions", a, da)] {
                if let Some(k) = v.iter().position(|x| !x.is_finite()) {
                    return Err(bad(format!(
                        "{name}[{}][{}] is {} (expected finite numbers)",
                        k / w,
                        k % w,
                        v[k]
                    )));
                }
            }
            let t = state.shape()[0];
            if t == 0 {
                return array(py, &[], &[0, n]);
            }
            let mut guard = self.model()?;
            let model: &mut macca_causal::CausalModel = &mut guard;
            let r = py.allow_threads(move || model.assign_slices(s, a)).py()?;
            array(py, &r, &[t, n])
        })
    }

    /// Individual rewards `[T, N]` of every transition of a dataset (arrays and
    /// card JSON) of the task the model was fitted on, as `macca causal assign`.
    fn assign_dataset<'py>(
        &self,
        py: Python<'py>,
        arrays: &Bound<'py, PyDict>,
        card: &str,
    ) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
        guard("CausalModel.assign_dataset", || {
            let ds = crate::data::from_dict(arrays, card)?;
            let mut guard = self.model()?;
            guard.check_dataset(&ds.card, "dataset").py()?;
            let (t, n) = (ds.len(), ds.n_agents());
            let model: &mut macca_causal::CausalModel = &mut guard;
            let r = py
                .allow_threads(move || model.assign_dataset(&DatasetTensors::new(ds)))
                .py()?;
            array(py, &r, &[t, n])
        })
    }

    /// The run's masks.json (soft and binary masks with their feature names), as JSON.
    fn masks_json(&self) -> PyResult<String> {
        guard("CausalModel.masks_json", || {
            let m = MaskReport::load(&self.run).py()?;
            Ok(serde_json::to_string(&m).expect("a mask report serialises"))
        })
    }

    fn __repr__(&self) -> PyResult<String> {
        guard("CausalModel.__repr__", || {
            let (n, ds, da) = self.dims_of()?;
            let m = self.model()?;
            let (e, t) = m.origin();
            Ok(format!(
                "CausalModel({e} {t}: {n} agents, joint state {ds}, joint action {da}; {})",
                self.run.display()
            ))
        })
    }
}

/// Fit progress to a Python callable `(step, total, loss, reward_loss, sparsity)`;
/// a raised exception or a pending KeyboardInterrupt stops the fit at once with
/// a checkpoint.
struct Progress {
    callback: Option<PyObject>,
    error: Option<PyErr>,
}

impl FitProgress for Progress {
    fn step(&mut self, m: &StepMetrics, total: usize) {
        if self.error.is_some() {
            return;
        }
        if let Some(cb) = &self.callback {
            Python::with_gil(|py| {
                if let Err(e) = cb.call1(py, (m.step, total, m.loss, m.mse, m.reg)) {
                    self.error = Some(e);
                }
            });
        }
    }
    fn interrupted(&mut self) -> bool {
        if self.error.is_none() {
            Python::with_gil(|py| {
                if let Err(e) = py.check_signals() {
                    self.error = Some(e);
                }
            });
        }
        self.error.is_some()
    }
}

/// `macca causal fit`: fits the model on the dataset in `dataset` (a
/// directory) or of `arrays` and `card`, in run directory `out` (an unfinished
/// fit there resumes). Returns the model and its mask report (JSON).
#[pyfunction]
#[pyo3(signature = (out, dataset = None, arrays = None, card = None, config = None, sets = Vec::new(), overwrite = false, threads = 1, progress = None))]
pub(crate) fn fit(
    py: Python<'_>,
    out: PathBuf,
    dataset: Option<PathBuf>,
    arrays: Option<&Bound<'_, PyDict>>,
    card: Option<&str>,
    config: Option<PathBuf>,
    sets: Vec<String>,
    overwrite: bool,
    threads: usize,
    progress: Option<PyObject>,
) -> PyResult<(CausalModel, String)> {
    guard("fit", || {
        macca_envs::limits::check_threads("threads", threads).py()?;
        let ds = match (dataset, arrays, card) {
            (Some(dir), None, None) => py.allow_threads(|| Dataset::load(&dir)).py()?,
            (None, Some(a), Some(c)) => crate::data::from_dict(a, c)?,
            _ => return Err(bad("fit: expected a dataset directory, or arrays and a card")),
        };
        let cfg = CausalConfig::resolve_options(ds.card.tier, config.as_deref(), &sets).py()?;
        macca_nn::set_threads(threads);
        let data = DatasetTensors::new(ds);
        let mut p = Progress {
            callback: progress,
            error: None,
        };
        let (pr, outr) = (&mut p, &out);
        let r = py.allow_threads(move || fit_run_dir(&data, &cfg, outr, overwrite, pr));
        match (r, p.error) {
            (Err(macca_causal::CausalError::Interrupted(m)), Some(e)) => {
                let note = format!(
                    "{m}; the checkpoint in {} resumes: call fit again with the same out",
                    out.display()
                );
                // A KeyboardInterrupt keeps its type; another exception of the
                // progress callback too, with the note beside it.
                if e.is_instance_of::<pyo3::exceptions::PyKeyboardInterrupt>(py) {
                    Err(pyo3::exceptions::PyKeyboardInterrupt::new_err(note))
                } else {
                    eprintln!("macca: {note}");
                    Err(e)
                }
            }
            (Ok(_), Some(e)) => {
                // The callback raised at the last step: the fit is complete and saved.
                eprintln!(
                    "macca: the fit in {} finished; the progress callback raised",
                    out.display()
                );
                Err(e)
            }
            (r, _) => {
                let r = r.py()?;
                let masks = serde_json::to_string(r.masks()).expect("a mask report serialises");
                Ok((CausalModel::new(r.into_model(), out), masks))
            }
        }
    })
}

/// The model fitted in run directory `run` (by `macca causal fit` or `fit`).
#[pyfunction]
pub(crate) fn load(run: PathBuf) -> PyResult<CausalModel> {
    guard("load", || {
        let model = macca_causal::fit_run::load_fitted(&run).py()?;
        Ok(CausalModel::new(model, run))
    })
}

/// The feature names of a dataset card's joint state and joint action.
#[pyfunction]
pub(crate) fn feature_names(card: &str) -> PyResult<(Vec<String>, Vec<String>)> {
    guard("feature_names", || {
        let c = Card::from_json(card, "card").py()?;
        Ok((
            macca_causal::state_feature_names(&c),
            macca_causal::action_feature_names(&c),
        ))
    })
}
