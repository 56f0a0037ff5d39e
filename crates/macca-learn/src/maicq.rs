//! MA-ICQ: implicit constraint Q-learning (Yang et al. 2021), for continuous
//! actions, in the form the paper writes it (J_ICQ): critics regress in-sample
//! targets, built only from actions in the dataset, with the expectile loss
//! L2^τ(u) = |τ − 1(u < 0)| u², and the policy is extracted by
//! advantage-weighted regression onto the dataset's actions (the implicit
//! constraint: π stays on the data's support).
//!
//! Per-agent rewards (`individual`, `macca`): per-agent twin critics,
//!   y_i = r_i + γ (1 − d) min_k Q'_{i,k}(o'_i, a'_i)
//! with `a'_i` the dataset's next action (π'_i(o'_i) at an episode's last step).
//! Team reward (`team`): CTDE, a state-conditioned monotonic mixer per twin,
//!   Q^k_tot(s, a) = Σ_i |w^k_i(s)| Q_{i,k}(o_i, a_i) + b^k(s),
//!   y = R + γ (1 − d) min_k Q'^k_tot(s', a'),
//! and agent i's advantage is scaled by its mixing weight.
//! Policy extraction (both): A_i = min_k Q_{i,k}(o_i, a_i) − Q_{i,1}(o_i, π_i(o_i)),
//!   w_i = min(B softmax_batch(c_i A_i / β), w_max),
//!   J_π = E[w_i ‖π_i(o_i) − a_i‖²] + 1e-3 E[π_i(o_i)²],
//! with c_i = |w_i(s)| under the mixer and 1 otherwise.

use macca_nn::nets::{clip_grad_norm_per_group, soft_update, GroupMlp};
use macca_nn::optim::Adam;
use tch::{nn, Device, Kind, Tensor};

use crate::config::TrainConfig;
use crate::data::Batch;
use crate::plumbing::{agent_mean_sum, scalar, ActorCritic, Terms};

/// Twin QMIX-style mixers: `w(s)` `[2, B, N]` through a linear hypernetwork and
/// `|·|`, `b(s)` through a 64-unit hypernetwork.
pub struct Mixer {
    pub vs: nn::VarStore,
    hyper_w: GroupMlp,
    hyper_b: GroupMlp,
    pub target_vs: nn::VarStore,
    target_w: GroupMlp,
    target_b: GroupMlp,
    pub opt: Adam,
}

impl Mixer {
    pub(crate) fn new(cfg: &TrainConfig, n: i64, state_dim: i64) -> Mixer {
        let vs = nn::VarStore::new(Device::Cpu);
        let hyper_w = GroupMlp::new(&vs.root().sub("w"), 2, &[state_dim, n]);
        let hyper_b = GroupMlp::new(&vs.root().sub("b"), 2, &[state_dim, 64, 1]);
        let target_vs = nn::VarStore::new(Device::Cpu);
        let target_w = GroupMlp::new(&target_vs.root().sub("w"), 2, &[state_dim, n]);
        let target_b = GroupMlp::new(&target_vs.root().sub("b"), 2, &[state_dim, 64, 1]);
        macca_nn::nets::hard_update(&target_w, &hyper_w);
        macca_nn::nets::hard_update(&target_b, &hyper_b);
        let opt = Adam::for_vars(vs.trainable_variables(), cfg.lr);
        Mixer {
            vs,
            hyper_w,
            hyper_b,
            target_vs,
            target_w,
            target_b,
            opt,
        }
    }

    /// `(|w(s)|` `[2, N, B]`, `b(s)` `[2, B]`).
    fn weights(w: &GroupMlp, b: &GroupMlp, s: &Tensor) -> (Tensor, Tensor) {
        let s2 = s.unsqueeze(0).expand([2, -1, -1], false);
        (w.forward(&s2).abs().transpose(1, 2), b.forward(&s2).squeeze_dim(2))
    }

    /// `Q_tot` `[2, B]` for per-agent twin values `q` `[2, N, B]`.
    pub(crate) fn mix(&self, q: &Tensor, s: &Tensor) -> (Tensor, Tensor) {
        let (w, b) = Self::weights(&self.hyper_w, &self.hyper_b, s);
        ((q * &w).sum_dim_intlist(1, false, Kind::Float) + b, w)
    }

    pub(crate) fn mix_target(&self, q: &Tensor, s: &Tensor) -> Tensor {
        let (w, b) = Self::weights(&self.target_w, &self.target_b, s);
        (q * w).sum_dim_intlist(1, false, Kind::Float) + b
    }

    pub(crate) fn state(&self) -> Vec<(String, Tensor)> {
        let mut v = Vec::new();
        for (k, t) in self
            .hyper_w
            .params()
            .into_iter()
            .chain(self.hyper_b.params())
            .chain(self.target_w.params())
            .chain(self.target_b.params())
            .enumerate()
        {
            v.push((format!("mixer.{k}"), t.shallow_clone()));
        }
        v.extend(self.opt.state("mixer_adam"));
        v
    }
}

fn expectile(u: &Tensor, tau: f64) -> Tensor {
    let w = u.lt(0.0).to_kind(Kind::Float) * (1.0 - 2.0 * tau) + tau; // tau where u >= 0, 1 - tau where u < 0
    w * u.square()
}

/// One MA-ICQ update round on per-agent rewards `r` `[N, B]` (`mixer` None) or
/// on the team reward through `mixer`.
pub(crate) fn update(
    ac: &mut ActorCritic,
    mixer: Option<&mut Mixer>,
    cfg: &TrainConfig,
    b: &Batch,
    r: &Tensor,
) -> Terms {
    let n = ac.n;
    let next_a = tch::no_grad(|| {
        let pi2 = ac.target_actors.forward(&b.next_obs);
        let has = b.has_next_action.view([1, -1, 1]).gt(0.5);
        b.next_act.where_self(&has, &pi2)
    });
    let q = ac.critic.both(&b.obs, &b.act); // [2, N, B]
    let (critic_v, scale) = match mixer {
        None => {
            let y = tch::no_grad(|| {
                let q2 = ac.target_critic.both(&b.next_obs, &next_a).min_dim(0, false).0;
                r + q2 * b.not_done.unsqueeze(0) * cfg.gamma
            });
            let loss = agent_mean_sum(
                &expectile(&(y.unsqueeze(0) - &q), cfg.icq.expectile)
                    .transpose(0, 1)
                    .contiguous(),
            ) * 2.0;
            ac.critic_step(&loss);
            (scalar(&loss) / (2.0 * n as f64), None)
        }
        Some(mx) => {
            let y = tch::no_grad(|| {
                let q2 = ac.target_critic.both(&b.next_obs, &next_a);
                let tot2 = mx.mix_target(&q2, &b.next_state).min_dim(0, false).0; // [B]
                &b.team + tot2 * &b.not_done * cfg.gamma
            });
            let (tot, w) = mx.mix(&q, &b.state);
            let loss = expectile(&(y.unsqueeze(0) - tot), cfg.icq.expectile)
                .mean_dim(1, false, Kind::Float)
                .sum(Kind::Float);
            ac.critic_opt.zero_grad();
            mx.opt.zero_grad();
            loss.backward();
            clip_grad_norm_per_group(&ac.critic.params(), n, cfg.grad_clip);
            clip_grad_norm_per_group(
                &mx.hyper_w
                    .params()
                    .into_iter()
                    .chain(mx.hyper_b.params())
                    .collect::<Vec<_>>(),
                1,
                cfg.grad_clip,
            );
            ac.critic_opt.step();
            mx.opt.step();
            soft_update(&mx.target_w, &mx.hyper_w, cfg.target_tau);
            soft_update(&mx.target_b, &mx.hyper_b, cfg.target_tau);
            (scalar(&loss) / 2.0, Some(w.get(0).detach()))
        }
    };
    // Policy extraction.
    let pi = ac.actors.forward(&b.obs);
    let weights = tch::no_grad(|| {
        let q_data = ac.critic.both(&b.obs, &b.act).min_dim(0, false).0; // [N, B]
        let q_pi = ac.critic.q1(&b.obs, &pi);
        let mut adv = q_data - q_pi;
        if let Some(c) = &scale {
            adv *= c;
        }
        let bsz = adv.size()[1] as f64;
        ((adv / cfg.icq.beta).softmax(1, Kind::Float) * bsz).clamp_max(cfg.icq.max_weight)
    });
    let bc = (&pi - &b.act).square().sum_dim_intlist(2, false, Kind::Float); // [N, B]
    let loss = agent_mean_sum(&(bc * weights)) + agent_mean_sum(&pi.square()) * 1e-3;
    ac.actor_step(&loss);
    ac.update_targets();
    Terms {
        critic: critic_v,
        actor: scalar(&loss) / n as f64,
        cql: None,
        mimic: None,
        q_mean: scalar(&q.mean(Kind::Float)),
    }
}
