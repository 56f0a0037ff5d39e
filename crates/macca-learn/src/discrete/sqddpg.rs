//! SQDDPG (Shapley Q-value deep deterministic policy gradient) on the SMAC
//! maps, as its code (`shapley-q-learning`'s `sqddpg_learner`, `ff`
//! marginal contributions): recurrent softmax policies `π_i(· | τ_i)` over
//! the available actions (one GRU network shared by the agents) and a
//! critic of marginal contributions, read as each agent's Shapley Q over `M`
//! random orders (`macca_nn::shapley::MarginalCritic`):
//!
//!   Q^Φ_i(s, u) = (1/M) Σ_k Φ(s, u ⊙ 1[C_k^i ∪ {i}])
//!
//! Critic, on the policies' probabilities `π_t` (not the data's actions):
//!
//!   L_Φ = ½ E_m[(Σ_i Q^Φ_i(s_t, π_t) − G_t)²],   G_t = r_t + γ (1 − d_t) Σ_i Q̄^Φ_i(s_{t+1}, π̄_{t+1})
//!
//! with the target critic `Q̄^Φ` and the target policies `π̄` (1-step:
//! `episodes.td_lambda` 0). Actor, on the updated critic, each agent's own
//! probabilities carrying the gradient (the coalition's do not), with `H` the
//! policies' entropy summed over the agents:
//!
//!   L_π = −E_m[Σ_i Q^Φ_i(s_t, π_t)] − `shapley.entropy` · E_m[H(π_t)]
//!
//! `E_m` averages over the steps the episodes have. RMSprop for the policies
//! (`lr`) and the critic (`shapley.mixer_lr`); every `episodes.target_every`
//! rounds both targets move `shapley.target_tau` of the way to the online
//! networks. Offline this means the critic is never fitted at the logged
//! actions: it learns the value of the policies' own mixtures from the data's
//! states and rewards, whatever actions earned them (docs/learners.md).

use macca_behaviour::discrete::{masked, EpisodeBatch};
use macca_nn::checkpoint::{CheckpointError, PolicyMeta};
use macca_nn::optim::RmsProp;
use macca_nn::qnets::RnnAgent;
use macca_nn::shapley::{soft_update, MarginalCritic};
use tch::{Kind, Tensor};

use super::{coalitions, learner_state, returns, step, DiscretePolicy, EpisodeData, Updates};
use crate::config::TrainConfig;
use crate::learner::OfflineLearner;
use crate::plumbing::{scalar, Terms};

/// The marginal contributions' hidden width (their `central_mixing_embed_dim`).
const EMBED: usize = 64;

pub struct DiscreteSqddpg {
    cfg: TrainConfig,
    actor: RnnAgent,
    target_actor: RnnAgent,
    critic: MarginalCritic,
    target_critic: MarginalCritic,
    actor_opt: RmsProp,
    critic_opt: RmsProp,
    n: usize,
    state: usize,
    updates: Updates,
}

impl DiscreteSqddpg {
    pub fn new(cfg: &TrainConfig, data: &EpisodeData) -> DiscreteSqddpg {
        let input = data.obs + data.actions + data.n;
        let actor = RnnAgent::new(input, cfg.hidden, data.actions);
        let mut target_actor = RnnAgent::new(input, cfg.hidden, data.actions);
        target_actor.copy_from(&actor);
        let critic = MarginalCritic::new(data.state, data.n, data.actions, EMBED);
        let mut target_critic = MarginalCritic::new(data.state, data.n, data.actions, EMBED);
        target_critic.copy_from(&critic);
        DiscreteSqddpg {
            actor_opt: RmsProp::for_vars(actor.vs.trainable_variables(), cfg.lr),
            critic_opt: RmsProp::for_vars(critic.vs.trainable_variables(), cfg.shapley.mixer_lr),
            cfg: cfg.clone(),
            actor,
            target_actor,
            critic,
            target_critic,
            n: data.n,
            state: data.state,
            updates: Updates::new(),
        }
    }
}

impl DiscreteSqddpg {
    /// The critic's value of the current policies at every step of `b`,
    /// `Σ_i Q^Φ_i(s_t, π_t)` `[T·B]` (0 is not forced on padding), over fresh coalitions.
    pub fn team_value(&self, b: &EpisodeBatch) -> Tensor {
        let (t, bsz, n, na) = (b.t as i64, b.b as i64, self.n as i64, b.avail.size()[2]);
        tch::no_grad(|| {
            let pi = policies(&self.actor, b).narrow(0, 0, t).reshape([t * bsz, n, na]);
            let states = b.state.narrow(0, 0, t).reshape([t * bsz, self.state as i64]);
            let before = coalitions(t * bsz, self.cfg.shapley.samples, self.n);
            self.critic
                .shapley(&states, &pi, &before)
                .sum_dim_intlist([1i64].as_slice(), false, Kind::Float)
        })
    }
}

/// The softmax policies `[T + 1, B·N, A]` of `agent`'s logits over the available actions of `b`.
fn policies(agent: &RnnAgent, b: &EpisodeBatch) -> Tensor {
    masked(&agent.unroll(&b.x), &b.avail).softmax(2, Kind::Float)
}

impl DiscretePolicy for DiscreteSqddpg {
    fn agent(&self) -> &RnnAgent {
        &self.actor
    }
}

impl OfflineLearner for DiscreteSqddpg {
    type Batch = EpisodeBatch;
    type Part = ();

    fn before_reward(&mut self, _b: &EpisodeBatch) {}

    /// One update of the critic, then the policies, on `b` with the team reward `r` `[T, B, N]`.
    fn after_reward(&mut self, _part: (), b: &EpisodeBatch, r: &Tensor) -> Terms {
        let (t, t1, bsz, n) = (b.t as i64, b.t as i64 + 1, b.b as i64, self.n as i64);
        let (s, na, m) = (self.state as i64, b.avail.size()[2], self.cfg.shapley.samples);
        let states = b.state.narrow(0, 0, t).reshape([t * bsz, s]);
        let mask = Tensor::from_slice(&b.mask);
        let count = mask.sum(Kind::Float);
        // The critic, on the policies' probabilities before this round's step.
        let pi = policies(&self.actor, b).narrow(0, 0, t).reshape([t * bsz, n, na]);
        let before = coalitions(t * bsz, m, self.n);
        let g = tch::no_grad(|| {
            let pi_bar = policies(&self.target_actor, b).reshape([t1 * bsz, n, na]);
            let next = self
                .target_critic
                .shapley(
                    &b.state.reshape([t1 * bsz, s]),
                    &pi_bar,
                    &coalitions(t1 * bsz, m, self.n),
                )
                .sum_dim_intlist([1i64].as_slice(), true, Kind::Float);
            returns(
                b,
                &r.narrow(2, 0, 1),
                &next.view([t1, bsz, 1]),
                1,
                self.cfg.gamma,
                self.cfg.episodes.td_lambda,
            )
        });
        let sum =
            self.critic
                .shapley(&states, &pi.detach(), &before)
                .sum_dim_intlist([1i64].as_slice(), false, Kind::Float);
        let critic_loss = ((&sum - g).square() * &mask).sum(Kind::Float) * 0.5 / &count;
        let critic_params = self.critic.vs.trainable_variables();
        step(&mut self.critic_opt, &critic_loss, &critic_params, self.cfg.grad_clip);
        // The policies, on the updated critic (its own gradient is cleared at its next step).
        let q = self
            .critic
            .shapley(&states, &pi, &before)
            .sum_dim_intlist([1i64].as_slice(), false, Kind::Float);
        let avail = b.avail.narrow(0, 0, t).reshape([t * bsz, n, na]);
        let log_pi = pi.clamp_min(1e-38).log().masked_fill(&avail.eq(0), 0.0);
        let entropy = -(&pi * log_pi).sum_dim_intlist([1i64, 2].as_slice(), false, Kind::Float);
        let value = (&q * &mask).sum(Kind::Float) / &count;
        let h = (&entropy * &mask).sum(Kind::Float) / &count;
        let actor_loss = -&value - self.cfg.shapley.entropy * &h;
        let actor_params = self.actor.vs.trainable_variables();
        step(&mut self.actor_opt, &actor_loss, &actor_params, self.cfg.grad_clip);
        if self.updates.tick(self.cfg.episodes.target_every) {
            let tau = self.cfg.shapley.target_tau;
            self.target_critic.soft_update(&self.critic, tau);
            soft_update(&self.target_actor.vs, &self.actor.vs, tau);
        }
        Terms {
            critic: scalar(&critic_loss),
            actor: scalar(&actor_loss),
            cql: None,
            mimic: None,
            q_mean: scalar(&value),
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
            &[("actor_rmsprop", &self.actor_opt), ("critic_rmsprop", &self.critic_opt)],
            &self.updates,
        )
    }

    fn save_policy(&self, path: &std::path::Path, meta: &PolicyMeta) -> Result<(), CheckpointError> {
        self.actor.save(path, meta)
    }
}
