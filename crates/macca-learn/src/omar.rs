//! OMAR: I-CQL critics with the actor rectified towards a better action found by
//! zeroth-order search on the agent's own critic (Pan et al. 2022).
//!
//! For every agent `i` (agents batched) and observation `o_i`, starting from
//! μ = μ0, σ = σ0 per action dimension, `iters` times:
//!   â_j ~ clip(N(μ, σ²), ±1), j = 1..K           (K samples, one critic call)
//!   w_j = softmax_j Q_{i,1}(o_i, â_j)
//!   μ ← Σ_j w_j â_j,   σ ← sqrt(mean_j (â_j − μ)²)
//! then a* = the best of the last samples, or π_i(o_i) if its Q is higher, and
//!   J_π = τ E[‖π_i(o_i) − a*‖²] − (1 − τ) E[Q_{i,1}(o_i, π_i(o_i))] + 1e-3 E[π_i(o_i)²]
//! (τ: `omar.coe`, OMAR's per-task table; the critics' step is I-CQL's).
//!
//! The search of critics with the fused head runs in one parallel pass per
//! iteration ([`macca_kernels::fused_search`]); the actors' value term and its
//! gradient run beside it.

use tch::{Kind, Tensor};

use crate::config::TrainConfig;
use crate::data::Batch;
use crate::icql::{critic_after_reward, CriticPart};
use crate::phases::{self, timed, Phase};
use crate::plumbing::{agent_mean_sum, scalar, ActorCritic, Terms};

/// The search's last samples `â` `[N, B, K, A]` and their values
/// `Q_{i,1}(o_i, â_j)` `[N, B, K]`; `noise` holds each iteration's standard
/// normal draws `[N, B, K, A]`. Critics with the fused head run it fused
/// ([`macca_nn::critic::CriticNets::search_first_heads`]: one parallel pass
/// per iteration), others in libtorch ops ([`search_in_tensors`]). `side`
/// runs beside the first iteration, and may move the critic's running
/// statistics: the search's own moves are made after it, in their order.
pub fn search<S: Send>(
    ac: &ActorCritic,
    cfg: &TrainConfig,
    obs: &Tensor,
    noise: &[Tensor],
    side: impl FnOnce() -> S + Send,
) -> (Tensor, Tensor, S) {
    assert!(
        !noise.is_empty() && noise.len() == cfg.omar.iters,
        "the search's noise: one draw per iteration"
    );
    let critic = &ac.critic;
    critic.defer_running_stats();
    let out = if critic.has_fused_head() {
        critic.search_first_heads(obs, noise, cfg.omar.mu, cfg.omar.sigma, side)
    } else {
        search_in_tensors(ac, cfg, obs, noise, side)
    };
    critic.apply_deferred_running_stats();
    out
}

/// [`search`] in libtorch ops, the fused hidden layers aside (the path of
/// critics without the fused head, and the reference the fused search is
/// tested against): one batched op per step, on the agents at once.
pub fn search_in_tensors<S: Send>(
    ac: &ActorCritic,
    cfg: &TrainConfig,
    obs: &Tensor,
    noise: &[Tensor],
    side: impl FnOnce() -> S + Send,
) -> (Tensor, Tensor, S) {
    let critic = &ac.critic;
    tch::no_grad(|| {
        let s = noise[0].size();
        let (n, bsz, a) = (s[0], s[1], s[3]);
        // The observations' half of the critic's first layer, once for every iteration.
        let ho = critic.obs_part(obs, false);
        let opts = (Kind::Float, tch::Device::Cpu);
        let mut mu = Tensor::full([n, bsz, 1, a], cfg.omar.mu, opts);
        let mut sigma = Tensor::full([n, bsz, 1, a], cfg.omar.sigma, opts);
        let mut side = Some(side);
        let mut side_out = None;
        let mut last = None;
        for eps in noise {
            let samples = (eps * &sigma + &mu).clamp(-1.0, 1.0);
            let q = match side.take() {
                Some(f) => {
                    let (q, s) = critic.rep_values_beside(&ho, &samples, f);
                    side_out = Some(s);
                    q
                }
                None => critic.rep_values(&ho, &samples),
            };
            let w = q.softmax(2, Kind::Float).unsqueeze(3);
            mu = (&w * &samples).sum_dim_intlist(2, true, Kind::Float);
            sigma = (&samples - &mu).square().mean_dim(2, true, Kind::Float).sqrt();
            last = Some((samples, q));
        }
        let (samples, q) = last.expect("one iteration at least");
        (samples, q, side_out.expect("the first iteration ran the side"))
    })
}

/// The rectification target `a*` `[N, B, A]`: the best of the search's last
/// `samples` by their values `q`, or the policy's action `pi` where its value
/// `pi_q` `[N, B]` is at least as high.
pub fn best_action(pi: &Tensor, pi_q: &Tensor, samples: &Tensor, q: &Tensor) -> Tensor {
    tch::no_grad(|| {
        let s = samples.size();
        let (n, bsz, a) = (s[0], s[1], s[3]);
        let (top_q, top_i) = q.max_dim(2, true); // [N, B, 1]
        let top_a = samples
            .gather(2, &top_i.unsqueeze(3).expand([n, bsz, 1, a], false), false)
            .squeeze_dim(2);
        let pol_better = pi_q.unsqueeze(2).ge_tensor(&top_q).squeeze_dim(2).unsqueeze(2); // [N, B, 1]
        pi.detach().where_self(&pol_better, &top_a)
    })
}

/// One OMAR update round of every agent on rewards `r` `[N, B]`, from the
/// critics' part ([`crate::icql::critic_before_reward`]). The actors' value
/// term `−(1 − τ) Q_{i,1}(o_i, π_i(o_i))` and its gradient with respect to
/// the actions (the critic held constant) need only the stepped critic, which
/// the search reads and does not write: they run beside the search, and the
/// actors' backward pass takes that gradient through `⟨π, ∂⟩`.
pub(crate) fn update(ac: &mut ActorCritic, cfg: &TrainConfig, b: &Batch, mut part: CriticPart, r: &Tensor) -> Terms {
    let pi = part.pi.shallow_clone();
    let noise = std::mem::take(&mut part.search_noise);
    let (critic, cql, q_mean) = critic_after_reward(ac, cfg, b, part, r);
    let coe = cfg.omar.coe;
    let held = ac.critic.copy_of(true);
    let (obs, act) = (b.obs.shallow_clone(), pi.detach().set_requires_grad(true));
    let value_term = move || {
        phases::carried(|| {
            timed(Phase::Actor, || {
                tch::with_grad(|| {
                    let pi_q = held.q1(&obs, &act);
                    (-(agent_mean_sum(&pi_q) * (1.0 - coe))).backward();
                    (pi_q.detach(), act.grad())
                })
            })
        })
    };
    let (samples, q, ((pi_q, dq), split)) = timed(Phase::Search, || search(ac, cfg, &b.obs, &noise, value_term));
    // The side's seconds count in its own phase and come off the search's.
    phases::add(&split);
    phases::add_seconds(Phase::Overlap, -split.iter().sum::<f64>());
    let target = timed(Phase::Search, || best_action(&pi, &pi_q, &samples, &q));
    let (loss, mimic) = timed(Phase::Actor, || {
        let mimic = agent_mean_sum(&(&pi - target).square());
        let reg = agent_mean_sum(&pi.square()) * 1e-3;
        let loss = tch::no_grad(|| &mimic * coe - agent_mean_sum(&pi_q) * (1.0 - coe) + &reg);
        ac.actor_step(&(&mimic * coe + (&pi * &dq).sum(Kind::Float) + reg));
        (loss, mimic)
    });
    timed(Phase::TargetUpdate, || ac.update_targets());
    let n = ac.n as f64;
    Terms {
        critic,
        actor: scalar(&loss) / n,
        cql: Some(cql),
        mimic: Some(scalar(&mimic) / n),
        q_mean,
    }
}
