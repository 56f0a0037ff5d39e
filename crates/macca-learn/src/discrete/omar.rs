//! OMAR on the SMAC maps, as MACCA's and CFCQL's discrete code: a critic per
//! agent on `(s, o_i, i)` (one network shared by the agents, hidden 256, two
//! heads of `Q_i(s, o_i, ·)`, the minimum taken) and a recurrent softmax actor
//! `π_i(· | τ_i)` over the available actions (the GRU agent network's logits,
//! masked before the softmax).
//!
//! Critic, for each head `k`, with `G_{i,t}` the TD(λ) return of `r_i`
//! bootstrapped from the target critic's minimum at the target actor's arg-max:
//!
//!   L_Q = Σ_k E_m[(Q_i^k(a_t) − G_{i,t})²] + α · Σ_k E_m[log Σ_{a available} exp Q_i^k(a) − Q_i^k(a_t)]
//!
//! Actor, with `Q_i = min_k Q_i^k` (no gradient) and `c` = `omar.coe`:
//!
//!   L_π = (1 − c) · E_m[−log π_i(a_t) (Q_i(a_t) − Σ_a π_i(a) Q_i(a))] + c · E_m[mean_a (π_i(a) − 1[a = arg max_{available} Q_i])²]
//!
//! `E_m` averages over the agents and the steps the episodes have. Both target
//! networks are copied every `episodes.target_every` rounds. Unlike their code,
//! the critic takes one step on the whole batch (theirs, one per time step).

use macca_behaviour::discrete::{masked, EpisodeBatch};
use macca_nn::checkpoint::{CheckpointError, PolicyMeta};
use macca_nn::optim::Adam;
use macca_nn::qnets::RnnAgent;
use tch::{Kind, Tensor};

use super::{
    agent_mask, learner_state, policy, returns, step, At, CriticInputs, DiscretePolicy, EpisodeData, StateCritic,
    Updates,
};
use crate::config::TrainConfig;
use crate::learner::OfflineLearner;
use crate::plumbing::{scalar, Terms};

pub struct DiscreteOmar {
    cfg: TrainConfig,
    actor: RnnAgent,
    target_actor: RnnAgent,
    critic: StateCritic,
    target_critic: StateCritic,
    actor_adam: Adam,
    critic_adam: Adam,
    n: usize,
    obs: usize,
    actions: usize,
    updates: Updates,
}

impl DiscreteOmar {
    pub fn new(cfg: &TrainConfig, data: &EpisodeData) -> DiscreteOmar {
        let input = data.obs + data.actions + data.n;
        let actor = RnnAgent::new(input, cfg.hidden, data.actions);
        let mut target_actor = RnnAgent::new(input, cfg.hidden, data.actions);
        target_actor.copy_from(&actor);
        let critic_in = (data.state + data.obs + data.n) as i64;
        let critic = StateCritic::new(critic_in, data.actions as i64, 2);
        let mut target_critic = StateCritic::new(critic_in, data.actions as i64, 2);
        target_critic.copy_from(&critic);
        let actor_adam = Adam::for_vars(actor.vs.trainable_variables(), cfg.lr);
        let critic_adam = Adam::for_vars(critic.vs.trainable_variables(), cfg.lr);
        DiscreteOmar {
            cfg: cfg.clone(),
            actor,
            target_actor,
            critic,
            target_critic,
            actor_adam,
            critic_adam,
            n: data.n,
            obs: data.obs,
            actions: data.actions,
            updates: Updates::new(),
        }
    }
}

impl DiscretePolicy for DiscreteOmar {
    fn agent(&self) -> &RnnAgent {
        &self.actor
    }
}

impl OfflineLearner for DiscreteOmar {
    type Batch = EpisodeBatch;
    type Part = ();

    fn before_reward(&mut self, _b: &EpisodeBatch) {}

    /// One update of the critic, then the actor, on `b` with rewards `r` `[T, B, N]`.
    fn after_reward(&mut self, _part: (), b: &EpisodeBatch, r: &Tensor) -> Terms {
        let (t, bn, n) = (b.t as i64, (b.b * self.n) as i64, self.n);
        let cin = CriticInputs::of(b, n, self.obs, self.actions);
        let avail_t = b.avail.narrow(0, 0, t);
        let mask = agent_mask(b, n);
        let count = mask.sum(Kind::Float);
        let mean = |x: &Tensor| (x * &mask).sum(Kind::Float) / &count;
        // The critic.
        let g = tch::no_grad(|| {
            let logits = self.target_actor.unroll(&b.x);
            let choice = masked(&logits, &b.avail).argmax(2, true); // [T + 1, B·N, 1]
            let tq = self.target_critic.at(&cin, At::Next).min_dim(0, false).0;
            let next = tq.gather(2, &choice, false);
            returns(b, r, &next, n, self.cfg.gamma, self.cfg.episodes.td_lambda)
        });
        let g = g.view([1, t, bn]);
        let q = self.critic.at(&cin, At::Steps); // [2, T, B·N, A]
        let acts = b.actions.unsqueeze(0).expand([2, t, bn, 1], false);
        let chosen = q.gather(3, &acts, false).squeeze_dim(3); // [2, T, B·N]
        let td = mean(
            &(&chosen - &g)
                .square()
                .sum_dim_intlist([0i64].as_slice(), false, Kind::Float),
        );
        let avail2 = avail_t.unsqueeze(0).expand([2, t, bn, self.actions as i64], false);
        let lse = masked(&q, &avail2).logsumexp([3], false);
        let cql = mean(&(lse - &chosen).sum_dim_intlist([0i64].as_slice(), false, Kind::Float));
        let critic_loss = &td + self.cfg.cql.alpha * &cql;
        step(
            &mut self.critic_adam,
            &critic_loss,
            &self.critic.vs.trainable_variables(),
            self.cfg.grad_clip,
        );
        // The actor, on the updated critic's values.
        let qmin = tch::no_grad(|| self.critic.at(&cin, At::Steps).min_dim(0, false).0); // [T, B·N, A]
        let (pi, log_pi_data) = policy(&self.actor, b, &mask);
        let q_data = qmin.gather(2, &b.actions, false).squeeze_dim(2);
        let baseline = (&pi * &qmin).sum_dim_intlist([2i64].as_slice(), false, Kind::Float);
        let advantage = (q_data - baseline).detach();
        let pg = mean(&(-log_pi_data * advantage));
        let best = masked(&qmin, &avail_t).argmax(2, true);
        let onehot = Tensor::zeros_like(&pi).scatter_value(2, &best, 1.0);
        let mimic = mean(&(&pi - onehot).square().mean_dim([2i64].as_slice(), false, Kind::Float));
        let c = self.cfg.omar.coe;
        let actor_loss = (1.0 - c) * &pg + c * &mimic;
        step(
            &mut self.actor_adam,
            &actor_loss,
            &self.actor.vs.trainable_variables(),
            self.cfg.grad_clip,
        );
        if self.updates.tick(self.cfg.episodes.target_every) {
            self.target_actor.copy_from(&self.actor);
            self.target_critic.copy_from(&self.critic);
        }
        let q_mean = tch::no_grad(|| mean(&chosen.min_dim(0, false).0));
        Terms {
            critic: scalar(&td),
            actor: scalar(&actor_loss),
            cql: Some(scalar(&cql)),
            mimic: Some(scalar(&mimic)),
            q_mean: scalar(&q_mean),
        }
    }

    fn state(&self) -> Vec<(String, Tensor)> {
        learner_state(
            &[
                ("actor", &self.actor.vs),
                ("target_actor", &self.target_actor.vs),
                ("critic", &self.critic.vs),
                ("target_critic", &self.target_critic.vs),
            ],
            &[("actor_adam", &self.actor_adam), ("critic_adam", &self.critic_adam)],
            &self.updates,
        )
    }

    fn save_policy(&self, path: &std::path::Path, meta: &PolicyMeta) -> Result<(), CheckpointError> {
        self.actor.save(path, meta)
    }
}
