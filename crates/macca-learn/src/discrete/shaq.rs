//! SHAQ (Shapley Q-learning) on the SMAC maps, and SHAQ-CQL, as their code
//! (`shapley-q-learning`'s `shaq_learner`, MACCA's `shaq_cql_learner`):
//! recurrent agents' `Q_i(τ_i, ·)` (one GRU network shared by the agents)
//! mixed by the Shapley weights of the agents' actions,
//!
//!   Q_tot(s, a) = Σ_i δ_i Q_i(τ_i, a_i),   δ_i = 1 where a_i = arg max_{available} Q_i(τ_i, ·),
//!                                          δ_i = α̂_i(s) otherwise,
//!
//! with `α̂_i(s) = 1 + (1/M) Σ_k |F_s(mean_{j ∈ C_k^i} Q_j, Q_i)|` over `M`
//! random orders of the agents (`macca_nn::shapley::ShapleyAlpha`). The target
//! is a plain sum at the greedy joint action (α = 1 there), double Q:
//!
//!   L = E_m[(Q_tot(s_t, a_t) − G_t)²],   G_t = r_t + γ (1 − d_t) Σ_i Q̄_i(τ_{t+1}, arg max_a Q_i(τ_{t+1}, a))
//!
//! (1-step: `episodes.td_lambda` 0; another λ gives TD(λ) of the same values).
//! SHAQ-CQL adds each agent's conservative term over `cql.samples` actions
//! `ã_k` drawn uniformly among the available ones, weight `cql.alpha`:
//!
//!   + α Σ_i E_m[log Σ_k exp Q_i(τ_i, ã_k) − Q_i(τ_i, a_i)]
//!
//! (`shapley.cql_draws = "available"`; their code draws among all actions and
//! multiplies every drawn value by the least availability among the draws,
//! which is `"macca-code"`). RMSprop for the agents (`lr`) and for the α network
//! (`shapley.mixer_lr`), each clipped on its own; the target agents are copied
//! every `episodes.target_every` rounds.

use macca_behaviour::discrete::{masked, EpisodeBatch};
use macca_nn::checkpoint::{CheckpointError, PolicyMeta};
use macca_nn::nets::clip_grad_norm_exact;
use macca_nn::optim::{Optimizer, RmsProp};
use macca_nn::qnets::RnnAgent;
use macca_nn::shapley::ShapleyAlpha;
use tch::{Kind, Tensor};

use super::{agent_mask, coalitions, learner_state, returns, DiscretePolicy, EpisodeData, Updates};
use crate::config::{Algo, CqlDraws, TrainConfig};
use crate::learner::OfflineLearner;
use crate::plumbing::{scalar, Terms};

pub struct DiscreteShaq {
    cfg: TrainConfig,
    agent: RnnAgent,
    target: RnnAgent,
    alpha: ShapleyAlpha,
    agent_opt: RmsProp,
    alpha_opt: RmsProp,
    n: usize,
    state: usize,
    updates: Updates,
}

/// SHAQ's mixed value `[R]`: `Σ_i δ_i Q_i` of the chosen values `q` `[R, N]`,
/// the weights `alpha` `[R, N]` and whether each action is its agent's greedy
/// one, `greedy` `[R, N]` (0/1).
pub fn q_tot(q: &Tensor, alpha: &Tensor, greedy: &Tensor) -> Tensor {
    let delta: Tensor = alpha * (1.0 - greedy) + greedy;
    (delta * q).sum_dim_intlist([1i64].as_slice(), false, Kind::Float)
}

impl DiscreteShaq {
    /// SHAQ, or SHAQ-CQL where `cfg.algo` is [`Algo::ShaqCql`].
    pub fn new(cfg: &TrainConfig, data: &EpisodeData) -> DiscreteShaq {
        let input = data.obs + data.actions + data.n;
        let agent = RnnAgent::new(input, cfg.hidden, data.actions);
        let mut target = RnnAgent::new(input, cfg.hidden, data.actions);
        target.copy_from(&agent);
        let alpha = ShapleyAlpha::new(data.state, 32, 64);
        DiscreteShaq {
            agent_opt: RmsProp::for_vars(agent.vs.trainable_variables(), cfg.lr),
            alpha_opt: RmsProp::for_vars(alpha.vs.trainable_variables(), cfg.shapley.mixer_lr),
            cfg: cfg.clone(),
            agent,
            target,
            alpha,
            n: data.n,
            state: data.state,
            updates: Updates::new(),
        }
    }

    /// SHAQ-CQL's term: `Σ_i E_m[log Σ_k exp Q_i(ã_k) − Q_i(a_i)]` of the
    /// values `qt` `[T, B·N, A]` at `cql.samples` available actions drawn
    /// uniformly per agent row.
    fn conservative(&self, b: &EpisodeBatch, qt: &Tensor, chosen: &Tensor) -> Tensor {
        let (t, na) = (b.t as i64, qt.size()[2]);
        let avail = b.avail.narrow(0, 0, t).reshape([-1, na]);
        let lse = sampled_logsumexp(qt, &avail, self.cfg.cql.samples, self.cfg.shapley.cql_draws);
        let mask = agent_mask(b, self.n);
        let steps = Tensor::from_slice(&b.mask).sum(Kind::Float);
        ((lse - chosen) * mask).sum(Kind::Float) / steps
    }
}

/// `log Σ_k exp Q(ã_k)` `[T, R]` of the values `q` `[T, R, A]` over `k`
/// actions drawn per row as `draws` says, with the rows' availability
/// `avail` `[T·R, A]` (0/1).
fn sampled_logsumexp(q: &Tensor, avail: &Tensor, k: usize, draws: CqlDraws) -> Tensor {
    let (t, na, k) = (q.size()[0], q.size()[2], k as i64);
    let avail = avail.to_kind(Kind::Float);
    match draws {
        CqlDraws::Available => {
            let drawn = avail.multinomial(k, true).view([t, -1, k]);
            q.gather(2, &drawn, false).logsumexp([2], false)
        }
        CqlDraws::MaccaCode => {
            let drawn = Tensor::randint(na, [avail.size()[0], k], (Kind::Int64, tch::Device::Cpu));
            let all_available = avail
                .gather(1, &drawn, false)
                .amin([1i64].as_slice(), true)
                .view([t, -1, 1]);
            (q.gather(2, &drawn.view([t, -1, k]), false) * all_available).logsumexp([2], false)
        }
    }
}

impl DiscretePolicy for DiscreteShaq {
    fn agent(&self) -> &RnnAgent {
        &self.agent
    }
}

impl OfflineLearner for DiscreteShaq {
    type Batch = EpisodeBatch;
    type Part = ();

    fn before_reward(&mut self, _b: &EpisodeBatch) {}

    /// One update on `b` with the team reward `r` `[T, B, N]` (every agent's column the same).
    fn after_reward(&mut self, _part: (), b: &EpisodeBatch, r: &Tensor) -> Terms {
        let (t, bsz, n) = (b.t as i64, b.b as i64, self.n as i64);
        let s = self.state as i64;
        let q = self.agent.unroll(&b.x); // [T + 1, B·N, A]
        let greedy = tch::no_grad(|| masked(&q.detach(), &b.avail).argmax(2, true));
        let g = tch::no_grad(|| {
            let next = self.target.unroll(&b.x).gather(2, &greedy, false);
            let sum = next
                .view([t + 1, bsz, n])
                .sum_dim_intlist([2i64].as_slice(), true, Kind::Float);
            returns(
                b,
                &r.narrow(2, 0, 1),
                &sum,
                1,
                self.cfg.gamma,
                self.cfg.episodes.td_lambda,
            )
        });
        let qt = q.narrow(0, 0, t);
        let chosen = qt.gather(2, &b.actions, false).squeeze_dim(2); // [T, B·N]
        let is_greedy = greedy
            .narrow(0, 0, t)
            .eq_tensor(&b.actions)
            .to_kind(Kind::Float)
            .view([t * bsz, n]);
        let states = b.state.narrow(0, 0, t).reshape([t * bsz, s]);
        let before = coalitions(t * bsz, self.cfg.shapley.samples, self.n);
        let values = chosen.view([t * bsz, n]);
        let alpha = self.alpha.alpha(&states, &values, &before);
        let tot = q_tot(&values, &alpha, &is_greedy);
        let mask = Tensor::from_slice(&b.mask);
        let count = mask.sum(Kind::Float);
        let td = ((&tot - g).square() * &mask).sum(Kind::Float) / &count;
        let cql = (self.cfg.algo == Algo::ShaqCql).then(|| self.conservative(b, &qt, &chosen));
        let loss = match &cql {
            Some(c) => &td + self.cfg.cql.alpha * c,
            None => td.shallow_clone(),
        };
        self.agent_opt.zero_grad();
        self.alpha_opt.zero_grad();
        loss.backward();
        let (agent_params, alpha_params) = (self.agent.vs.trainable_variables(), self.alpha.vs.trainable_variables());
        clip_grad_norm_exact(&agent_params.iter().collect::<Vec<_>>(), self.cfg.grad_clip);
        clip_grad_norm_exact(&alpha_params.iter().collect::<Vec<_>>(), self.cfg.grad_clip);
        self.agent_opt.step();
        self.alpha_opt.step();
        if self.updates.tick(self.cfg.episodes.target_every) {
            self.target.copy_from(&self.agent);
        }
        let q_mean = tch::no_grad(|| (&tot * &mask).sum(Kind::Float) / &count);
        Terms {
            critic: scalar(&td),
            actor: 0.0,
            cql: cql.as_ref().map(scalar),
            mimic: None,
            q_mean: scalar(&q_mean),
        }
    }

    fn state(&self) -> Vec<(String, Tensor)> {
        learner_state(
            &[
                ("agent", &self.agent.vs),
                ("target", &self.target.vs),
                ("alpha", &self.alpha.vs),
            ],
            &[("agent_rmsprop", &self.agent_opt), ("alpha_rmsprop", &self.alpha_opt)],
            &self.updates,
        )
    }

    fn save_policy(&self, path: &std::path::Path, meta: &PolicyMeta) -> Result<(), CheckpointError> {
        self.agent.save(path, meta)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Drawn among the available actions, the log-sum-exp lies between
    /// log k + the least available value and log k + the greatest; their
    /// code's form is log k exactly once a draw is unavailable, and the plain
    /// log-sum-exp of its draws where every action is available.
    #[test]
    fn the_two_draws_of_shaq_cqls_term() {
        tch::manual_seed(3);
        // Two rows of four actions: the first has actions 0 and 2 available, the second all.
        let q = Tensor::from_slice(&[1.0f32, 50.0, 2.0, 60.0, 0.5, 0.5, 0.5, 0.5]).view([1, 2, 4]);
        let avail = Tensor::from_slice(&[1i64, 0, 1, 0, 1, 1, 1, 1]).view([2, 4]);
        let k = 100;
        let lk = (k as f64).ln();
        let a = Vec::<f64>::try_from(sampled_logsumexp(&q, &avail, k, CqlDraws::Available).view([-1])).unwrap();
        assert!(a[0] > lk + 1.0 && a[0] < lk + 2.0, "{a:?}");
        assert!((a[1] - (lk + 0.5)).abs() < 1e-4, "{a:?}");
        let m = Vec::<f64>::try_from(sampled_logsumexp(&q, &avail, k, CqlDraws::MaccaCode).view([-1])).unwrap();
        assert!((m[0] - lk).abs() < 1e-4, "{m:?}");
        assert!((m[1] - (lk + 0.5)).abs() < 1e-4, "{m:?}");
    }
}
