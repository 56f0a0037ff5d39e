//! Per-agent deterministic tanh actors, batched over agents, and the
//! [`ActorPolicy`] that runs them in a [`macca_envs::BatchEnv`].

use std::path::Path;

use macca_envs::{AgentPolicy, Rng};
use tch::{nn, Device, Kind, Tensor};

use crate::nets::GroupMlp;
use crate::NnError;

/// `n` actors `obs_dim → hidden → hidden → act_dim`, tanh on the output.
pub struct Actors {
    pub vs: nn::VarStore,
    pub net: GroupMlp,
    pub n: i64,
    pub obs_dim: i64,
    pub act_dim: i64,
    pub hidden: i64,
}

impl Actors {
    pub fn new(n: usize, obs_dim: usize, act_dim: usize, hidden: usize) -> Self {
        let vs = nn::VarStore::new(Device::Cpu);
        let (n, obs_dim, act_dim, hidden) = (n as i64, obs_dim as i64, act_dim as i64, hidden as i64);
        let net = GroupMlp::new(&vs.root().sub("actor"), n, &[obs_dim, hidden, hidden, act_dim]);
        Actors {
            vs,
            net,
            n,
            obs_dim,
            act_dim,
            hidden,
        }
    }

    /// `obs`: `[n, B, obs_dim]` → actions `[n, B, act_dim]` in (-1, 1).
    pub fn forward(&self, obs: &Tensor) -> Tensor {
        self.net.forward(obs).tanh()
    }

    /// A copy holding only the agents `agents` (e.g. the prey).
    pub fn select(&self, agents: &[i64]) -> Actors {
        let out = Actors::new(
            agents.len(),
            self.obs_dim as usize,
            self.act_dim as usize,
            self.hidden as usize,
        );
        let idx = Tensor::from_slice(agents);
        tch::no_grad(|| {
            for (dst, src) in out.net.params().into_iter().zip(self.net.params()) {
                let mut d = dst.shallow_clone();
                d.copy_(&src.index_select(0, &idx));
            }
        });
        out
    }

    /// Copies weights from `other` (same shape).
    pub fn copy_from(&self, other: &Actors) {
        crate::nets::hard_update(&self.net, &other.net);
    }

    pub fn save(&self, path: &Path) -> Result<(), NnError> {
        let tmp = path.with_extension("tmp.safetensors");
        self.vs
            .save(&tmp)
            .map_err(|e| NnError::Io(format!("{}: {e}", path.display())))?;
        std::fs::rename(&tmp, path).map_err(|e| NnError::Io(format!("{}: {e}", path.display())))
    }

    /// Loads weights saved by [`Actors::save`]; the shapes must match.
    pub fn load(path: &Path, n: usize, obs_dim: usize, act_dim: usize, hidden: usize) -> Result<Self, NnError> {
        let mut a = Actors::new(n, obs_dim, act_dim, hidden);
        a.vs.load(path).map_err(|e| {
            NnError::BadInput(format!(
                "{}: cannot load actors ({n} agents, obs {obs_dim}, hidden {hidden}): {e}",
                path.display()
            ))
        })?;
        Ok(a)
    }

    /// Deterministic actions for a `[B, n, obs_dim]` buffer, written `[B, n, act_dim]`.
    pub fn act_into(&self, obs: &[f32], b: usize, out: &mut [f32]) {
        tch::no_grad(|| {
            let x = Tensor::from_slice(obs)
                .view([b as i64, self.n, self.obs_dim])
                .transpose(0, 1);
            let y = self.forward(&x.contiguous()).transpose(0, 1).contiguous();
            y.copy_data(out, out.len());
        })
    }
}

/// Runs [`Actors`] as an environment policy, with optional Gaussian
/// exploration noise (clipped to [-1, 1]) from its own seeded stream.
pub struct ActorPolicy {
    pub actors: Actors,
    pub noise_std: f32,
    rng: Rng,
    label: String,
}

impl ActorPolicy {
    pub fn new(actors: Actors, noise_std: f32, seed: u64, label: impl Into<String>) -> Self {
        ActorPolicy {
            actors,
            noise_std,
            rng: Rng::new(seed, 0xAC7),
            label: label.into(),
        }
    }
}

impl AgentPolicy for ActorPolicy {
    fn act(&mut self, obs: &[f32], n_envs: usize, n_agents: usize, obs_dim: usize, out: &mut [f32]) {
        debug_assert_eq!(n_agents as i64, self.actors.n);
        debug_assert_eq!(obs_dim as i64, self.actors.obs_dim);
        self.actors.act_into(obs, n_envs, out);
        if self.noise_std > 0.0 {
            for v in out.iter_mut() {
                *v = (*v + self.noise_std * self.rng.normal() as f32).clamp(-1.0, 1.0);
            }
        }
    }
    fn describe(&self) -> String {
        if self.noise_std > 0.0 {
            format!("{} (Gaussian noise std {})", self.label, self.noise_std)
        } else {
            self.label.clone()
        }
    }
}

/// Mean of `x` as f64.
pub(crate) fn mean_f64(x: &Tensor) -> f64 {
    f64::try_from(x.mean(Kind::Float)).unwrap_or(f64::NAN)
}
