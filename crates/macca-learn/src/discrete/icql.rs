//! I-CQL on the SMAC maps: independent recurrent Q-learners. One GRU agent
//! network, shared by the agents (its input: observation, last action one-hot,
//! agent id one-hot), gives `Q_i(τ_t, ·)`; each agent learns from its own
//! reward stream `r_i` (the team reward for every agent, the oracle's credit,
//! or MACCA's `r̂_i`), with no mixer:
//!
//!   L = E_m[(Q_i(τ_t, a_t) − G_{i,t})²] + α · E_m[log Σ_{a available} exp Q_i(τ_t, a) − Q_i(τ_t, a_t)]
//!
//! where `E_m` averages over the agents and the steps the episodes have (the
//! fill mask), and `G_{i,t}` is the TD(λ) return of `r_i` bootstrapped from the
//! target network at the online network's arg-max over the available actions
//! (double Q). The target network is copied every `episodes.target_every` rounds.

use macca_behaviour::discrete::{masked, EpisodeBatch};
use macca_nn::checkpoint::{CheckpointError, PolicyMeta};
use macca_nn::optim::Adam;
use macca_nn::qnets::RnnAgent;
use tch::{Kind, Tensor};

use super::{learner_state, DiscretePolicy, EpisodeData};
use crate::config::TrainConfig;
use crate::learner::OfflineLearner;
use crate::plumbing::{scalar, Terms};

pub struct DiscreteIcql {
    cfg: TrainConfig,
    agent: RnnAgent,
    target: RnnAgent,
    adam: Adam,
    n: usize,
    updates: super::Updates,
}

impl DiscreteIcql {
    pub fn new(cfg: &TrainConfig, data: &EpisodeData) -> DiscreteIcql {
        let input = data.obs + data.actions + data.n;
        let agent = RnnAgent::new(input, cfg.hidden, data.actions);
        let mut target = RnnAgent::new(input, cfg.hidden, data.actions);
        target.copy_from(&agent);
        let adam = Adam::for_vars(agent.vs.trainable_variables(), cfg.lr);
        DiscreteIcql {
            cfg: cfg.clone(),
            agent,
            target,
            adam,
            n: data.n,
            updates: super::Updates::new(),
        }
    }
}

impl DiscretePolicy for DiscreteIcql {
    fn agent(&self) -> &RnnAgent {
        &self.agent
    }
}

impl OfflineLearner for DiscreteIcql {
    type Batch = EpisodeBatch;
    type Part = ();

    fn before_reward(&mut self, _b: &EpisodeBatch) {}

    /// One update on `b` with rewards `r` `[T, B, N]`.
    fn after_reward(&mut self, _part: (), b: &EpisodeBatch, r: &Tensor) -> Terms {
        let (t, bn, n) = (b.t as i64, (b.b * self.n) as i64, self.n);
        let q = self.agent.unroll(&b.x); // [T + 1, B·N, A]
        let g = tch::no_grad(|| {
            let tq = self.target.unroll(&b.x);
            let choice = masked(&q.detach(), &b.avail).argmax(2, true);
            let next = tq.gather(2, &choice, false);
            super::returns(b, r, &next, n, self.cfg.gamma, self.cfg.episodes.td_lambda)
        });
        let qt = q.narrow(0, 0, t);
        let chosen = qt.gather(2, &b.actions, false).squeeze_dim(2); // [T, B·N]
        let mask = super::agent_mask(b, n);
        let count = mask.sum(Kind::Float);
        let td = (&chosen - g.view([t, bn])) * &mask;
        let td_loss = td.square().sum(Kind::Float) / &count;
        let lse = masked(&qt, &b.avail.narrow(0, 0, t)).logsumexp([2], false);
        let cql = ((lse - &chosen) * &mask).sum(Kind::Float) / &count;
        let loss = &td_loss + self.cfg.cql.alpha * &cql;
        super::step(
            &mut self.adam,
            &loss,
            &self.agent.vs.trainable_variables(),
            self.cfg.grad_clip,
        );
        if self.updates.tick(self.cfg.episodes.target_every) {
            self.target.copy_from(&self.agent);
        }
        let q_mean = tch::no_grad(|| (&chosen * &mask).sum(Kind::Float) / &count);
        Terms {
            critic: scalar(&td_loss),
            actor: 0.0,
            cql: Some(scalar(&cql)),
            mimic: None,
            q_mean: scalar(&q_mean),
        }
    }

    fn state(&self) -> Vec<(String, Tensor)> {
        learner_state(
            &[("agent", &self.agent.vs), ("target", &self.target.vs)],
            &[("adam", &self.adam)],
            &self.updates,
        )
    }

    fn save_policy(&self, path: &std::path::Path, meta: &PolicyMeta) -> Result<(), CheckpointError> {
        self.agent.save(path, meta)
    }
}
