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
    /// `input_norm`: an input BatchNorm per actor (MADDPG-PyTorch's `norm_in`).
    pub fn new(n: usize, obs_dim: usize, act_dim: usize, hidden: usize, input_norm: bool) -> Self {
        let vs = nn::VarStore::new(Device::Cpu);
        let (n, obs_dim, act_dim, hidden) = (n as i64, obs_dim as i64, act_dim as i64, hidden as i64);
        let sizes = [obs_dim, hidden, hidden, act_dim];
        let p = vs.root().sub("actor");
        let net = if input_norm {
            GroupMlp::with_input_norm(&p, n, &sizes)
        } else {
            GroupMlp::new(&p, n, &sizes)
        };
        Actors {
            vs,
            net,
            n,
            obs_dim,
            act_dim,
            hidden,
        }
    }

    /// `obs`: `[n, B, obs_dim]` → actions `[n, B, act_dim]` in (-1, 1); the input
    /// BatchNorm in training mode (updates).
    pub fn forward(&self, obs: &Tensor) -> Tensor {
        self.net.forward(obs).tanh()
    }

    /// As [`Actors::forward`] with the BatchNorm in evaluation mode (acting).
    pub fn forward_eval(&self, obs: &Tensor) -> Tensor {
        self.net.forward_t(obs, false).tanh()
    }

    /// A copy holding only the agents `agents` (e.g. the prey).
    pub fn select(&self, agents: &[i64]) -> Actors {
        let out = self.blank(agents.len());
        let idx = Tensor::from_slice(agents);
        tch::no_grad(|| {
            for (dst, src) in out.net.state().into_iter().zip(self.net.state()) {
                let mut d = dst.shallow_clone();
                d.copy_(&src.index_select(0, &idx));
            }
        });
        out
    }

    /// Overwrites agent `agent`'s network with `src`'s only agent (parameters and
    /// BatchNorm statistics), e.g. to hold a frozen prey fixed.
    pub fn put(&self, agent: i64, src: &Actors) {
        debug_assert_eq!(src.n, 1);
        tch::no_grad(|| {
            for (dst, s) in self.net.state().into_iter().zip(src.net.state()) {
                let mut d = dst.narrow(0, agent, 1);
                d.copy_(s);
            }
        });
    }

    /// Fresh actors of the same shape for `n` agents.
    pub fn blank(&self, n: usize) -> Actors {
        Actors::new(
            n,
            self.obs_dim as usize,
            self.act_dim as usize,
            self.hidden as usize,
            self.net.norm.is_some(),
        )
    }

    /// A copy (parameters and statistics).
    pub fn duplicate(&self) -> Actors {
        let a = self.blank(self.n as usize);
        a.copy_from(self);
        a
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
    pub fn load(
        path: &Path,
        n: usize,
        obs_dim: usize,
        act_dim: usize,
        hidden: usize,
        input_norm: bool,
    ) -> Result<Self, NnError> {
        let mut a = Actors::new(n, obs_dim, act_dim, hidden, input_norm);
        a.vs.load(path).map_err(|e| {
            NnError::BadInput(format!(
                "{}: cannot load actors ({n} agents, obs {obs_dim}, hidden {hidden}): {e}",
                path.display()
            ))
        })?;
        Ok(a)
    }

    /// Deterministic actions (BatchNorm in evaluation mode) for a `[B, n, width]`
    /// buffer, written `[B, n, act_dim]`; observations narrower than the actors'
    /// input (the prey's, in a buffer padded for predators) are zero-padded.
    pub fn act_into(&self, obs: &[f32], b: usize, out: &mut [f32]) {
        tch::no_grad(|| {
            let width = (obs.len() / (b * self.n as usize)) as i64;
            let mut x = Tensor::from_slice(obs).view([b as i64, self.n, width]);
            if width < self.obs_dim {
                x = x.constant_pad_nd([0, self.obs_dim - width]);
            }
            let y = self
                .forward_eval(&x.transpose(0, 1).contiguous())
                .transpose(0, 1)
                .contiguous();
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
        debug_assert!(obs_dim as i64 <= self.actors.obs_dim);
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
