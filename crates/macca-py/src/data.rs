//! Datasets between numpy and macca's format: load (validated as the CLI
//! validates), save (atomically, the card's statistics computed from the
//! arrays), collect with the behaviour policies.

use std::path::PathBuf;

use macca_behaviour::matd3::EvalPoint;
use macca_data::{Arrays, Card, Dataset};
use numpy::{PyArrayMethods, PyReadonlyArrayDyn, PyUntypedArrayMethods};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::env::array;
use crate::errors::{bad, guard, OrPy};

/// A dataset's arrays (numpy, by name) and its card (JSON text under "card").
pub(crate) fn to_dict<'py>(py: Python<'py>, ds: &Dataset) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    let t = ds.len();
    let [_, n, o] = ds.obs_shape();
    let a = ds.action_dim();
    d.set_item("obs", array(py, &ds.obs, &[t, n, o])?)?;
    d.set_item("next_obs", array(py, &ds.next_obs, &[t, n, o])?)?;
    match &ds.discrete {
        // Action indices, as numpy's default integers.
        Some(_) => {
            let idx: Vec<i64> = ds.actions.iter().map(|&v| v as i64).collect();
            d.set_item("actions", array(py, &idx, &[t, n])?)?;
        }
        None => d.set_item("actions", array(py, &ds.actions, &[t, n, a])?)?,
    }
    d.set_item("team_reward", array(py, &ds.team_reward, &[t])?)?;
    if let Some(r) = &ds.individual_rewards {
        d.set_item("individual_rewards", array(py, r, &[t, n])?)?;
    }
    d.set_item("terminals", array(py, &ds.terminals, &[t])?)?;
    d.set_item("truncations", array(py, &ds.truncations, &[t])?)?;
    if let (Some(s), Some(ns), Some(sd)) = (&ds.state, &ds.next_state, ds.state_dim()) {
        d.set_item("state", array(py, s, &[t, sd])?)?;
        d.set_item("next_state", array(py, ns, &[t, sd])?)?;
    }
    if let (Some(x), Some(k)) = (&ds.discrete, ds.card.action_space.n_discrete()) {
        d.set_item("avail_actions", array(py, &x.avail_actions, &[t, n, k])?)?;
        d.set_item("next_avail_actions", array(py, &x.next_avail_actions, &[t, n, k])?)?;
        if let Some(w) = &x.battle_won {
            d.set_item("battle_won", array(py, w, &[w.len()])?)?;
        }
    }
    d.set_item("card", ds.card.to_json())?;
    Ok(d)
}

/// The array `name` of `arrays` as a flat vector, checked against `shape`.
fn take<T: numpy::Element + Copy>(
    arrays: &Bound<'_, PyDict>,
    name: &str,
    shape: &[usize],
    dtype: &str,
) -> PyResult<Option<Vec<T>>> {
    let Some(v) = arrays.get_item(name)? else {
        return Ok(None);
    };
    if v.is_none() {
        return Ok(None);
    }
    let a: PyReadonlyArrayDyn<'_, T> = v
        .extract()
        .map_err(|_| bad(format!("{name}: expected a numpy array of dtype {dtype}")))?;
    if a.shape() != shape {
        return Err(bad(format!(
            "{name}: expected shape {shape:?} (from the card and team_reward), got {:?}",
            a.shape()
        )));
    }
    Ok(Some(a.to_vec().map_err(|_| bad(format!("{name}: not readable")))?))
}

/// The one-dimensional array `name` of `arrays` (of length `len`, for messages),
/// `None` where it is absent.
fn take_1d<T: numpy::Element + Copy>(
    arrays: &Bound<'_, PyDict>,
    name: &str,
    len: &str,
    dtype: &str,
) -> PyResult<Option<Vec<T>>> {
    let Some(v) = arrays.get_item(name)?.filter(|v| !v.is_none()) else {
        return Ok(None);
    };
    let a: PyReadonlyArrayDyn<'_, T> = v
        .extract()
        .map_err(|_| bad(format!("{name}: expected a numpy array of dtype {dtype}")))?;
    if a.ndim() != 1 {
        return Err(bad(format!("{name}: expected shape [{len}], got {:?}", a.shape())));
    }
    Ok(Some(a.to_vec().map_err(|_| bad(format!("{name}: not readable")))?))
}

/// The [`Dataset`] of a card (JSON) and arrays (numpy, by name): the card's
/// transitions, episodes and returns are computed from the arrays, then the
/// whole is validated as `macca dataset info` validates it.
pub(crate) fn from_dict(arrays: &Bound<'_, PyDict>, card: &str) -> PyResult<Dataset> {
    let card = Card::from_json(card, "card").py()?;
    let team_reward: Vec<f32> =
        take_1d(arrays, "team_reward", "T", "float32")?.ok_or_else(|| bad("team_reward: missing (required)"))?;
    let t = team_reward.len();
    let (n, o, a) = (card.n_agents, card.obs_width(), card.action_space.dim);
    let need = |name: &str, v: Option<Vec<f32>>| v.ok_or_else(|| bad(format!("{name}: missing (required)")));
    let obs = need("obs", take(arrays, "obs", &[t, n, o], "float32")?)?;
    let next_obs = need("next_obs", take(arrays, "next_obs", &[t, n, o], "float32")?)?;
    let k = card.action_space.n_discrete();
    // Discrete actions come as float32 [T, N] indices (the Python layer converts).
    let actions = match k {
        Some(_) => need("actions", take(arrays, "actions", &[t, n], "float32")?)?,
        None => need("actions", take(arrays, "actions", &[t, n, a], "float32")?)?,
    };
    let individual_rewards = take(arrays, "individual_rewards", &[t, n], "float32")?;
    let terminals: Vec<u8> = take(arrays, "terminals", &[t], "uint8")?.unwrap_or_default();
    let truncations: Vec<u8> = take(arrays, "truncations", &[t], "uint8")?.unwrap_or_default();
    let sd = card.state_dim.unwrap_or(0);
    let state = take(arrays, "state", &[t, sd], "float32")?;
    let next_state = take(arrays, "next_state", &[t, sd], "float32")?;
    let discrete = match k {
        Some(k) => {
            let need8 = |name: &str, v: Option<Vec<u8>>| {
                v.ok_or_else(|| {
                    bad(format!(
                        "{name}: missing (required by the card's discrete action space)"
                    ))
                })
            };
            let avail = need8("avail_actions", take(arrays, "avail_actions", &[t, n, k], "uint8")?)?;
            let next = need8(
                "next_avail_actions",
                take(arrays, "next_avail_actions", &[t, n, k], "uint8")?,
            )?;
            let won: Option<Vec<u8>> = take_1d(arrays, "battle_won", "episodes", "uint8")?;
            Some(macca_data::Discrete {
                avail_actions: avail,
                next_avail_actions: next,
                battle_won: won,
            })
        }
        None => {
            if let Some(x) = macca_data::dataset::DISCRETE_ARRAYS
                .iter()
                .find(|x| arrays.contains(**x).unwrap_or(false))
            {
                return Err(bad(format!(
                    "{x}: only for discrete datasets (the card's action space is continuous)"
                )));
            }
            None
        }
    };
    for k in arrays.keys() {
        let k: String = k.extract()?;
        if !macca_data::dataset::ARRAYS.contains(&k.as_str()) {
            return Err(bad(format!(
                "{k}: not an array of the format (expected: {})",
                macca_data::dataset::ARRAYS.join(", ")
            )));
        }
    }
    let mut a = Arrays::new(obs, next_obs, actions, team_reward);
    (a.individual_rewards, a.terminals, a.truncations) = (individual_rewards, terminals, truncations);
    (a.state, a.next_state, a.discrete) = (state, next_state, discrete);
    let ds = Dataset::from_arrays(card, a);
    ds.validate().py()?;
    Ok(ds)
}

/// Reads and validates the dataset in `dir`.
#[pyfunction]
pub(crate) fn load_dataset(py: Python<'_>, dir: PathBuf) -> PyResult<Bound<'_, PyDict>> {
    guard("load_dataset", || {
        let ds = py.allow_threads(|| Dataset::load(&dir)).py()?;
        to_dict(py, &ds)
    })
}

/// Validates `arrays` and `card`, and writes them to `dir` atomically (the old
/// directory, with `overwrite`, stays until the new one is complete). Returns
/// the card as written (JSON).
#[pyfunction]
#[pyo3(signature = (dir, arrays, card, overwrite = false))]
pub(crate) fn save_dataset(dir: PathBuf, arrays: &Bound<'_, PyDict>, card: &str, overwrite: bool) -> PyResult<String> {
    guard("save_dataset", || {
        let ds = from_dict(arrays, card)?;
        let py = arrays.py();
        py.allow_threads(|| ds.save(&dir, overwrite)).py()?;
        Ok(ds.card.to_json())
    })
}

/// The card with its statistics computed from the arrays, after validation (JSON).
#[pyfunction]
pub(crate) fn validate_dataset(arrays: &Bound<'_, PyDict>, card: &str) -> PyResult<String> {
    guard("validate_dataset", || Ok(from_dict(arrays, card)?.card.to_json()))
}

/// Reports collection progress to a Python callable `(done, total)`.
struct Collecting {
    callback: Option<PyObject>,
    error: Option<PyErr>,
}

impl macca_behaviour::Progress for Collecting {
    fn transitions(&mut self, done: usize, total: usize) {
        if self.error.is_some() {
            return;
        }
        Python::with_gil(|py| {
            if let Err(e) = py.check_signals() {
                self.error = Some(e);
            } else if let Some(cb) = &self.callback {
                if let Err(e) = cb.call1(py, (done, total)) {
                    self.error = Some(e);
                }
            }
        });
    }
    fn eval(&mut self, _point: &EvalPoint) {}
}

/// `macca collect`: a dataset tier collected with the shipped behaviour
/// policies (or those in `policies`); written to `out` when given.
#[pyfunction]
#[pyo3(signature = (env, tier, transitions = None, seed = None, noise = None, threads = 2, policies = None, out = None, overwrite = false, progress = None, episodes = None, accept_drift = false))]
pub(crate) fn collect<'py>(
    py: Python<'py>,
    env: &str,
    tier: &str,
    transitions: Option<usize>,
    seed: Option<u64>,
    noise: Option<f32>,
    threads: usize,
    policies: Option<PathBuf>,
    out: Option<PathBuf>,
    overwrite: bool,
    progress: Option<PyObject>,
    episodes: Option<usize>,
    accept_drift: bool,
) -> PyResult<Bound<'py, PyDict>> {
    guard("collect", || {
        if let Some(o) = &out {
            if !overwrite && macca_data::store::holds_something(o) {
                return Err(bad(format!(
                    "{}: exists (pass overwrite=True to replace it)",
                    o.display()
                )));
            }
        }
        let mut p = Collecting {
            callback: progress,
            error: None,
        };
        let smac = env.starts_with("smac:");
        let given = macca_behaviour::tiers::CollectGiven {
            transitions: transitions.is_some(),
            noise: noise.is_some(),
            seed: seed.is_some(),
            episodes: episodes.is_some(),
            policies: policies.is_some(),
            accept_drift,
        };
        macca_behaviour::tiers::check_collect_options(env, tier, given).py()?;
        let (transitions, noise, seed) = (
            transitions.unwrap_or(1_000_000),
            noise.unwrap_or(0.1),
            seed.unwrap_or(0),
        );
        let ds = py.allow_threads(|| {
            if smac {
                return macca_behaviour::tiers::collect_smac(
                    env,
                    tier,
                    episodes.unwrap_or(5000),
                    seed,
                    threads,
                    policies.as_deref(),
                    None,
                    &mut macca_behaviour::qmix::Silent,
                );
            }
            macca_behaviour::tiers::collect_dataset(
                env,
                tier,
                transitions,
                seed,
                noise,
                threads,
                policies.as_deref(),
                accept_drift,
                &mut p,
            )
        });
        if let Some(e) = p.error {
            return Err(e);
        }
        let ds = ds.py()?;
        if let Some(o) = &out {
            py.allow_threads(|| ds.save(o, overwrite)).py()?;
        }
        to_dict(py, &ds)
    })
}
