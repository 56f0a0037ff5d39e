//! Plumbing every learner shares: per-agent actors and twin critics batched over
//! agents, their targets and optimisers, the clipped optimiser steps, soft target
//! updates, the loss terms a round reports, and the tensors a checkpoint holds.

use macca_nn::actors::Actors;
use macca_nn::critic::TwinCritic;
use macca_nn::nets::{clip_grad_norm_per_group, soft_update};
use macca_nn::optim::Adam;
use tch::{Kind, Tensor};

use crate::config::TrainConfig;

/// Actors, twin critics, their targets and Adam optimisers.
pub struct ActorCritic {
    pub n: i64,
    pub actors: Actors,
    pub target_actors: Actors,
    pub critic: TwinCritic,
    pub target_critic: TwinCritic,
    pub actor_opt: Adam,
    pub critic_opt: Adam,
    pub grad_clip: f64,
    pub tau: f64,
}

impl ActorCritic {
    /// Actors on observations of width `obs_dim`; critics on `(o_i, a_i)`.
    pub fn new(cfg: &TrainConfig, n: i64, obs_dim: i64, act_dim: i64) -> ActorCritic {
        let h = cfg.hidden;
        let actors = Actors::new(n as usize, obs_dim as usize, act_dim as usize, h, cfg.input_norm);
        // OMAR's `constrain_out`: the last layer starts in ±3e-3.
        actors.net.init_last_uniform(3e-3);
        let target_actors = actors.duplicate();
        let critic = TwinCritic::new(n, obs_dim + act_dim, h as i64, cfg.input_norm);
        let target_critic = TwinCritic::new(n, obs_dim + act_dim, h as i64, cfg.input_norm);
        target_critic.copy_from(&critic);
        let actor_opt = Adam::for_vars(actors.vs.trainable_variables(), cfg.lr);
        let critic_opt = Adam::for_vars(critic.vs.trainable_variables(), cfg.lr);
        ActorCritic {
            n,
            actors,
            target_actors,
            critic,
            target_critic,
            actor_opt,
            critic_opt,
            grad_clip: cfg.grad_clip,
            tau: cfg.target_tau,
        }
    }

    /// One clipped Adam step of the critics on `loss` (the sum of the agents' losses).
    pub fn critic_step(&mut self, loss: &Tensor) {
        self.critic_opt.zero_grad();
        loss.backward();
        clip_grad_norm_per_group(&self.critic.params(), self.n, self.grad_clip);
        self.critic_opt.step();
    }

    /// One clipped Adam step of the actors on `loss` (the sum of the agents' losses).
    pub(crate) fn actor_step(&mut self, loss: &Tensor) {
        self.actor_opt.zero_grad();
        loss.backward();
        clip_grad_norm_per_group(&self.actors.net.params(), self.n, self.grad_clip);
        self.actor_opt.step();
    }

    /// `θ' ← (1 − τ) θ' + τ θ` for actors and critics (parameters only, as OMAR).
    pub(crate) fn update_targets(&self) {
        soft_update(&self.target_actors.net, &self.actors.net, self.tau);
        self.target_critic.soft_update_from(&self.critic, self.tau);
    }

    /// Named tensors for a checkpoint (shallow: loading copies into them).
    pub(crate) fn state(&self) -> Vec<(String, Tensor)> {
        let mut v = Vec::new();
        let mut add = |prefix: &str, ts: Vec<&Tensor>| {
            for (k, t) in ts.into_iter().enumerate() {
                v.push((format!("{prefix}.{k}"), t.shallow_clone()));
            }
        };
        add("actor", self.actors.net.state());
        add("target_actor", self.target_actors.net.state());
        add("critic", self.critic.state());
        add("target_critic", self.target_critic.state());
        v.extend(self.actor_opt.state("actor_adam"));
        v.extend(self.critic_opt.state("critic_adam"));
        v
    }
}

/// Per-agent mean over every dimension but the agent one, summed over agents:
/// `x` `[N, ...]` → scalar. Each agent's loss is then its own mean, as if it had
/// its own optimiser (gradients do not mix across agents).
pub(crate) fn agent_mean_sum(x: &Tensor) -> Tensor {
    let n = x.size()[0];
    x.reshape([n, -1]).mean_dim(1, false, Kind::Float).sum(Kind::Float)
}

/// `f64` of a scalar tensor (NaN when it has none).
pub(crate) fn scalar(t: &Tensor) -> f64 {
    f64::try_from(t).unwrap_or(f64::NAN)
}

/// Loss terms of one update round, averaged over agents (I-CQL and OMAR: also
/// over the twin critics; MA-ICQ on the team reward: the mixed team value's loss).
#[derive(Clone, Debug, Default, serde::Serialize, serde::Deserialize, PartialEq)]
pub struct Terms {
    pub critic: f64,
    pub actor: f64,
    /// The CQL regulariser (before alpha), I-CQL and OMAR.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub cql: Option<f64>,
    /// OMAR: mean squared error (per action dimension) of the policy against the
    /// zeroth-order action, as OMAR's `F.mse_loss`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub mimic: Option<f64>,
    pub q_mean: f64,
}
