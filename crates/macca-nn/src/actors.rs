//! Per-agent deterministic tanh actors, batched over agents.

use std::path::Path;

use tch::{nn, Device, Tensor};

use crate::checkpoint::{self, Checkpoint, CheckpointError};

use crate::nets::GroupMlp;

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
    pub(crate) fn blank(&self, n: usize) -> Actors {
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
    pub(crate) fn copy_from(&self, other: &Actors) {
        crate::nets::hard_update(&self.net, &other.net);
    }

    /// Writes the weights and `meta` to `path` in the one checkpoint format
    /// ([`crate::checkpoint`]): the caller makes the write atomic.
    pub fn save(&self, path: &Path, meta: &impl serde::Serialize) -> Result<(), CheckpointError> {
        checkpoint::write(path, &crate::checkpoint::variables(&self.vs), meta)
    }

    /// Loads weights saved by [`Actors::save`] (or, without a meta, by the
    /// versions before it); the shapes must match.
    pub fn load(
        path: &Path,
        n: usize,
        obs_dim: usize,
        act_dim: usize,
        hidden: usize,
        input_norm: bool,
    ) -> Result<Self, CheckpointError> {
        let a = Actors::new(n, obs_dim, act_dim, hidden, input_norm);
        Checkpoint::read(path, &[])?.load_into(&crate::checkpoint::variables(&a.vs), "actors")?;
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
