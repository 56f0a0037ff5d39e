//! `macca._macca.VecEnv`: [`macca_behaviour::VecEnv`] with numpy arrays.

use macca_behaviour::{ActionSpec, Prey};
use numpy::{PyArray1, PyArrayDyn, PyArrayMethods, PyReadonlyArrayDyn, PyUntypedArrayMethods};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use std::sync::{Mutex, MutexGuard};

use crate::errors::{bad, OrPy};

/// The names `VecEnv` accepts.
#[pyfunction]
pub fn env_names() -> Vec<String> {
    macca_behaviour::vec_env::env_names()
}

/// `num_envs` environments of one scenario, stepped together in Rust.
#[pyclass(module = "macca._macca")]
pub struct VecEnv {
    /// (A Python object must be shareable between threads; the simulator is
    /// used by one at a time.)
    inner: Mutex<macca_behaviour::VecEnv>,
    /// The seed of the next `reset()` without one.
    next_seed: u64,
}

/// A new numpy array of `data` with `shape` (one copy, from Rust's buffer).
pub fn array<'py, T: numpy::Element + Copy>(
    py: Python<'py>,
    data: &[T],
    shape: &[usize],
) -> PyResult<Bound<'py, PyArrayDyn<T>>> {
    PyArray1::from_slice(py, data).reshape(shape)
}

/// A new numpy bool array of 0/1 bytes.
fn bools<'py>(py: Python<'py>, data: &[u8], shape: &[usize]) -> PyResult<Bound<'py, PyArrayDyn<bool>>> {
    PyArray1::from_iter(py, data.iter().map(|&v| v != 0)).reshape(shape)
}

impl VecEnv {
    fn env(&self) -> MutexGuard<'_, macca_behaviour::VecEnv> {
        self.inner.lock().unwrap_or_else(|p| p.into_inner())
    }
}

fn shape_obs(env: &macca_behaviour::VecEnv) -> [usize; 3] {
    let s = env.spec();
    [s.n_envs, s.n_agents, s.obs_width]
}

fn obs<'py>(py: Python<'py>, env: &macca_behaviour::VecEnv) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
    array(py, env.obs(), &shape_obs(env))
}

#[pymethods]
impl VecEnv {
    #[new]
    #[pyo3(signature = (name, num_envs = 1, seed = 0, threads = 1, prey = "frozen", auto_reset = true))]
    fn new(name: &str, num_envs: usize, seed: u64, threads: usize, prey: &str, auto_reset: bool) -> PyResult<Self> {
        let prey = Prey::parse(prey).py()?;
        let env = macca_behaviour::VecEnv::make(name, num_envs, seed, threads, prey, auto_reset).py()?;
        Ok(VecEnv {
            inner: Mutex::new(env),
            next_seed: seed.wrapping_add(1),
        })
    }

    /// The sizes and names, as JSON.
    #[getter]
    fn spec_json(&self) -> String {
        serde_json::to_string(self.env().spec()).expect("a spec serialises")
    }

    /// The policy of the prey of pp and world (None elsewhere).
    #[getter]
    fn prey_policy(&self) -> Option<String> {
        self.env().prey_policy()
    }

    /// Restarts every environment (with `seed`, else the construction seed
    /// plus the number of earlier resets); returns the observations.
    #[pyo3(signature = (seed = None))]
    fn reset<'py>(&mut self, py: Python<'py>, seed: Option<u64>) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
        let seed = seed.unwrap_or(self.next_seed.wrapping_sub(1));
        self.next_seed = seed.wrapping_add(1);
        let mut guard = self.env();
        let env: &mut macca_behaviour::VecEnv = &mut guard;
        py.allow_threads(move || env.reset(seed));
        obs(py, &guard)
    }

    /// One step: `actions` float32 `[E, N, A]` (SMAC: `[E, N]` action indices as
    /// float32). Returns obs, rewards, team_reward, terminals, truncations, info.
    #[allow(clippy::type_complexity)]
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        actions: PyReadonlyArrayDyn<'py, f32>,
    ) -> PyResult<(
        Bound<'py, PyArrayDyn<f32>>,
        Bound<'py, PyArrayDyn<f32>>,
        Bound<'py, PyArrayDyn<f32>>,
        Bound<'py, PyArrayDyn<bool>>,
        Bound<'py, PyArrayDyn<bool>>,
        Bound<'py, PyDict>,
    )> {
        let mut guard = self.env();
        let s = guard.spec().clone();
        let want: Vec<usize> = match s.action {
            ActionSpec::Continuous { dim, .. } => vec![s.n_envs, s.n_agents, dim],
            ActionSpec::Discrete { .. } => vec![s.n_envs, s.n_agents],
        };
        if actions.shape() != want.as_slice() {
            return Err(bad(format!(
                "actions: expected shape {want:?}, got {:?}",
                actions.shape()
            )));
        }
        let a = actions
            .as_slice()
            .map_err(|_| bad("actions: expected a C-contiguous array"))?;
        let env: &mut macca_behaviour::VecEnv = &mut guard;
        py.allow_threads(move || env.step(a)).py()?;
        let env = &*guard;
        let (e, n) = (s.n_envs, s.n_agents);
        let info = PyDict::new(py);
        // The last observations of the episodes that ended (as gymnasium's
        // vector environments give them): only on steps where one did.
        let ended = env.truncations().iter().zip(env.terminals()).any(|(a, b)| a | b != 0);
        if let (Some(f), true) = (env.final_obs(), ended) {
            info.set_item("final_obs", array(py, f, &shape_obs(env))?)?;
        }
        if let Some(w) = env.battle_won() {
            info.set_item("battle_won", bools(py, w, &[e])?)?;
        }
        Ok((
            obs(py, env)?,
            array(py, env.rewards(), &[e, n])?,
            array(py, env.team_rewards(), &[e])?,
            bools(py, env.terminals(), &[e])?,
            bools(py, env.truncations(), &[e])?,
            info,
        ))
    }

    /// The observations to act on, `[E, N, obs_width]` (zero-padded).
    fn obs<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
        obs(py, &self.env())
    }

    /// The joint state of the observations to act on, `[E, state_dim]`.
    fn state<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
        let mut env = self.env();
        let shape = [env.spec().n_envs, env.spec().state_dim];
        array(py, env.state(), &shape)
    }

    /// `[E, N, n_actions]` bool (SMAC maps; None in the particle scenarios,
    /// whose actions are continuous).
    fn avail_actions<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyArrayDyn<bool>>>> {
        let env = self.env();
        let s = env.spec();
        match (env.avail_actions(), &s.action) {
            (Some(a), ActionSpec::Discrete { n }) => Ok(Some(bools(py, a, &[s.n_envs, s.n_agents, *n])?)),
            _ => Ok(None),
        }
    }
}
