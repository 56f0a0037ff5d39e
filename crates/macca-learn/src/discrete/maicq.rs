//! MA-ICQ on the SMAC maps (ICQ's in-sample learning, as MACCA's and CFCQL's
//! discrete code): a critic per agent on `(s, o_i, i)` (one network shared by
//! the agents, two layers of 256) and a recurrent softmax actor over the
//! available actions. Values are only ever taken at the data's actions.
//!
//! Critic. With the team reward, a QMIX mixer gives `Q_tot(s_t, a_t)` of the
//! agents' `Q_i(a_t)`; its TD(λ) target bootstraps from the target networks at
//! the data's next actions, weighted over the batch by ICQ's importance
//! weights `B · softmax_b(Q'_tot / 1000)`:
//!
//!   L_Q = E_m[(Q_tot(s_t, a_t) − G_t)²]
//!
//! With each agent's own rewards (the oracle, MACCA's r̂_i) there is no mixer,
//! as their MACCA form: each `Q_i(a_t)` is regressed onto its own TD(λ)
//! return, with the same weights per agent.
//!
//! Actor, with `A_i = Q_i(a_t) − Σ_a π_i(a) Q_i(a)` (times the mixer's
//! `∂Q_tot/∂Q_i` with the team reward) and ICQ's batch-softmax weights, a
//! softmax over the batch's episodes at each step and for each agent:
//!
//!   L_π = −E_m[B · softmax_b(A_i / β) · log π_i(a_t)]
//!
//! The target critic (and mixer) are copied every `episodes.target_every`
//! rounds; the critic has its own learning rate (`episodes.critic_lr`). Unlike
//! their code, both optimisers are Adam (their MA-ICQ uses RMSprop).

use macca_behaviour::discrete::EpisodeBatch;
use macca_nn::checkpoint::{CheckpointError, PolicyMeta};
use macca_nn::optim::Adam;
use macca_nn::qnets::{QMixer, RnnAgent};
use tch::{Kind, Tensor};

use super::{
    agent_mask, learner_state, policy, returns, step, At, CriticInputs, DiscretePolicy, EpisodeData, StateCritic,
    Updates,
};
use crate::config::{RewardMode, TrainConfig};
use crate::learner::OfflineLearner;
use crate::plumbing::{scalar, Terms};

/// ICQ's temperature of the critic's importance weights.
const CRITIC_TAU: f64 = 1000.0;

/// The mixer of the team-reward form and its target.
struct Mixers {
    online: QMixer,
    target: QMixer,
}

pub struct DiscreteMaicq {
    cfg: TrainConfig,
    actor: RnnAgent,
    critic: StateCritic,
    target_critic: StateCritic,
    mixers: Option<Mixers>,
    actor_adam: Adam,
    critic_adam: Adam,
    n: usize,
    obs: usize,
    actions: usize,
    state: usize,
    updates: Updates,
}

/// `B_t · softmax(v / τ)` over the episodes a step has (dimension 1 of `v`
/// `[T + 1, B, K]`; `valid` `[T + 1, B]`, `B_t` of them at step `t`), each
/// step and stream on its own; 0 where a step is padding.
fn batch_weights(v: &Tensor, valid: &Tensor, tau: f64) -> Tensor {
    let valid = valid.unsqueeze(2);
    let w = (v / tau)
        .masked_fill(&valid.eq(0.0), f64::NEG_INFINITY)
        .softmax(1, Kind::Float);
    let per_step = valid.sum_dim_intlist([1i64].as_slice(), true, Kind::Float);
    (w * per_step).nan_to_num(0.0, None, None)
}

/// Which steps `[T + 1, B]` hold a value to bootstrap from: an episode's
/// steps and the observation after its last.
fn bootstrap_steps(b: &EpisodeBatch) -> Tensor {
    let m = Tensor::from_slice(&b.mask).view([b.t as i64, b.b as i64]);
    Tensor::cat(&[m.ones_like().narrow(0, 0, 1), m], 0)
}

impl DiscreteMaicq {
    pub fn new(cfg: &TrainConfig, data: &EpisodeData) -> DiscreteMaicq {
        let input = data.obs + data.actions + data.n;
        let actor = RnnAgent::new(input, cfg.hidden, data.actions);
        let critic_in = (data.state + data.obs + data.n) as i64;
        let critic = StateCritic::new(critic_in, data.actions as i64, 1);
        let mut target_critic = StateCritic::new(critic_in, data.actions as i64, 1);
        target_critic.copy_from(&critic);
        let mixers = (cfg.reward == RewardMode::Team).then(|| {
            let online = QMixer::new(data.n, data.state, 32, 64);
            let mut target = QMixer::new(data.n, data.state, 32, 64);
            target.copy_from(&online);
            Mixers { online, target }
        });
        let mut critic_vars = critic.vs.trainable_variables();
        if let Some(m) = &mixers {
            critic_vars.extend(m.online.vs.trainable_variables());
        }
        DiscreteMaicq {
            actor_adam: Adam::for_vars(actor.vs.trainable_variables(), cfg.lr),
            critic_adam: Adam::for_vars(critic_vars, cfg.episodes.critic_lr),
            cfg: cfg.clone(),
            actor,
            critic,
            target_critic,
            mixers,
            n: data.n,
            obs: data.obs,
            actions: data.actions,
            state: data.state,
            updates: Updates::new(),
        }
    }

    /// The data's actions at every step `[T + 1, B·N, 1]` (the step after the
    /// last has none: 0, its value is never used unbootstrapped by a terminal).
    fn actions_to_end(b: &EpisodeBatch) -> Tensor {
        let bn = b.actions.size()[1];
        Tensor::cat(
            &[
                b.actions.shallow_clone(),
                b.actions.zeros_like().narrow(0, 0, 1).view([1, bn, 1]),
            ],
            0,
        )
    }

    /// The critic's step: its TD loss.
    fn critic_step(&mut self, b: &EpisodeBatch, cin: &CriticInputs, r: &Tensor, mask: &Tensor) -> Tensor {
        let (t, t1, bsz, n) = (b.t as i64, b.t as i64 + 1, b.b as i64, self.n as i64);
        let s = self.state as i64;
        let acts = Self::actions_to_end(b);
        let valid = bootstrap_steps(b);
        let (gamma, lambda) = (self.cfg.gamma, self.cfg.episodes.td_lambda);
        let q = self.critic.at(cin, At::Steps).squeeze_dim(0); // [T, B·N, A]
        let chosen = q.gather(2, &b.actions, false).squeeze_dim(2); // [T, B·N]
                                                                    // The target critic at the data's actions `[T + 1, B·N, 1]`.
        let tq = tch::no_grad(|| {
            self.target_critic
                .at(cin, At::Next)
                .squeeze_dim(0)
                .gather(2, &acts, false)
        });
        match &self.mixers {
            Some(m) => {
                let g = tch::no_grad(|| {
                    let tot = m.target.forward(&tq.view([t1 * bsz, n]), &b.state.view([t1 * bsz, s]));
                    let tot = tot.view([t1, bsz, 1]);
                    let next = batch_weights(&tot, &valid, CRITIC_TAU) * &tot;
                    returns(b, &r.narrow(2, 0, 1), &next, 1, gamma, lambda)
                });
                let tot = m
                    .online
                    .forward(&chosen.view([t * bsz, n]), &b.state.narrow(0, 0, t).view([t * bsz, s]));
                let step_mask = Tensor::from_slice(&b.mask);
                let td = (tot - g) * &step_mask;
                td.square().sum(Kind::Float) / step_mask.sum(Kind::Float)
            }
            None => {
                let g = tch::no_grad(|| {
                    let tq = tq.view([t1, bsz, n]);
                    let next = batch_weights(&tq, &valid, CRITIC_TAU) * &tq;
                    returns(b, r, &next, self.n, gamma, lambda)
                });
                let td = (&chosen - g.view([t, bsz * n])) * mask;
                td.square().sum(Kind::Float) / mask.sum(Kind::Float)
            }
        }
    }
}

impl DiscretePolicy for DiscreteMaicq {
    fn agent(&self) -> &RnnAgent {
        &self.actor
    }
}

impl OfflineLearner for DiscreteMaicq {
    type Batch = EpisodeBatch;
    type Part = ();

    fn before_reward(&mut self, _b: &EpisodeBatch) {}

    /// One update of the critic, then the actor, on `b` with rewards `r` `[T, B, N]`.
    fn after_reward(&mut self, _part: (), b: &EpisodeBatch, r: &Tensor) -> Terms {
        let (t, bsz, n) = (b.t as i64, b.b as i64, self.n as i64);
        let cin = CriticInputs::of(b, self.n, self.obs, self.actions);
        let mask = agent_mask(b, self.n);
        let count = mask.sum(Kind::Float);
        // The critic.
        let td = self.critic_step(b, &cin, r, &mask);
        let mut params = self.critic.vs.trainable_variables();
        if let Some(m) = &self.mixers {
            params.extend(m.online.vs.trainable_variables());
        }
        step(&mut self.critic_adam, &td, &params, self.cfg.grad_clip);
        // The actor, on the updated critic's values at the data's actions.
        let (pi, log_pi_data) = policy(&self.actor, b, &mask);
        // (The actor's step changes no critic value: `q_data` is also what is reported.)
        let (q, q_data) = tch::no_grad(|| {
            let q = self.critic.at(&cin, At::Steps).squeeze_dim(0);
            let q_data = q.gather(2, &b.actions, false).squeeze_dim(2);
            (q, q_data)
        });
        let advantage = tch::no_grad(|| {
            let adv = &q_data - (&pi * &q).sum_dim_intlist([2i64].as_slice(), false, Kind::Float);
            match &self.mixers {
                // The mixer's slope in each agent's value: ∂Q_tot/∂Q_i.
                Some(m) => {
                    let s = b.state.narrow(0, 0, t).view([t * bsz, self.state as i64]);
                    let qi = q_data.view([t * bsz, n]).detach().set_requires_grad(true);
                    let k = tch::with_grad(|| {
                        let tot = m.online.forward(&qi, &s).sum(Kind::Float);
                        Tensor::run_backward(&[tot], &[&qi], false, false).remove(0)
                    });
                    adv * k.view([t, bsz * n])
                }
                None => adv,
            }
        });
        // ICQ's weights: a softmax over the batch's episodes, at each step and
        // for each agent on its own.
        let weights = tch::no_grad(|| {
            let steps = Tensor::from_slice(&b.mask).view([t, bsz]);
            batch_weights(&(advantage / self.cfg.icq.beta).view([t, bsz, n]), &steps, 1.0).view([t, bsz * n])
        });
        let actor_loss = -(weights * log_pi_data).sum(Kind::Float) / &count;
        step(
            &mut self.actor_adam,
            &actor_loss,
            &self.actor.vs.trainable_variables(),
            self.cfg.grad_clip,
        );
        if self.updates.tick(self.cfg.episodes.target_every) {
            self.target_critic.copy_from(&self.critic);
            if let Some(m) = self.mixers.as_mut() {
                m.target.copy_from(&m.online);
            }
        }
        let q_mean = tch::no_grad(|| (&q_data * &mask).sum(Kind::Float) / &count);
        Terms {
            critic: scalar(&td),
            actor: scalar(&actor_loss),
            cql: None,
            mimic: None,
            q_mean: scalar(&q_mean),
        }
    }

    fn state(&self) -> Vec<(String, Tensor)> {
        let mut nets = vec![
            ("actor", &self.actor.vs),
            ("critic", &self.critic.vs),
            ("target_critic", &self.target_critic.vs),
        ];
        if let Some(m) = &self.mixers {
            nets.push(("mixer", &m.online.vs));
            nets.push(("target_mixer", &m.target.vs));
        }
        learner_state(
            &nets,
            &[("actor_adam", &self.actor_adam), ("critic_adam", &self.critic_adam)],
            &self.updates,
        )
    }

    fn save_policy(&self, path: &std::path::Path, meta: &PolicyMeta) -> Result<(), CheckpointError> {
        self.actor.save(path, meta)
    }
}
