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
//! (τ: `omar_coe`, OMAR's per-task table; the critics' step is I-CQL's).

use tch::{Kind, Tensor};

use crate::config::TrainConfig;
use crate::data::Batch;
use crate::icql::{critic_after_reward, CriticPart};
use crate::phases::{timed, Phase};
use crate::plumbing::{agent_mean_sum, scalar, ActorCritic, Terms};

/// The rectification target `a*` `[N, B, A]` for policy actions `pi` with values
/// `pi_q` `[N, B]`; `noise` holds each iteration's standard normal draws `[N, B, K, A]`.
pub fn zeroth_order_target(
    ac: &ActorCritic,
    cfg: &TrainConfig,
    obs: &Tensor,
    pi: &Tensor,
    pi_q: &Tensor,
    noise: &[Tensor],
) -> Tensor {
    tch::no_grad(|| {
        let s = pi.size();
        let (n, bsz, a) = (s[0], s[1], s[2]);
        assert_eq!(
            noise.len(),
            cfg.omar_iters,
            "the search's noise: one draw per iteration"
        );
        // The observations' half of the critic's first layer, once for every iteration.
        let ho = ac.critic.obs_part(obs, false);
        let opts = (Kind::Float, tch::Device::Cpu);
        let mut mu = Tensor::full([n, bsz, 1, a], cfg.omar_mu, opts);
        let mut sigma = Tensor::full([n, bsz, 1, a], cfg.omar_sigma, opts);
        let mut last = None;
        for eps in noise {
            let samples = (eps * &sigma + &mu).clamp(-1.0, 1.0);
            let q = ac.critic.rep_values(&ho, &samples);
            let w = q.softmax(2, Kind::Float).unsqueeze(3);
            mu = (&w * &samples).sum_dim_intlist(2, true, Kind::Float);
            sigma = (&samples - &mu).square().mean_dim(2, true, Kind::Float).sqrt();
            last = Some((samples, q));
        }
        let (samples, q) = last.expect("omar_iters >= 1 (checked with the config)");
        let (top_q, top_i) = q.max_dim(2, true); // [N, B, 1]
        let top_a = samples
            .gather(2, &top_i.unsqueeze(3).expand([n, bsz, 1, a], false), false)
            .squeeze_dim(2);
        let pol_better = pi_q.unsqueeze(2).ge_tensor(&top_q).squeeze_dim(2).unsqueeze(2); // [N, B, 1]
        pi.detach().where_self(&pol_better, &top_a)
    })
}

/// One OMAR update round of every agent on rewards `r` `[N, B]`, from the
/// critics' part ([`crate::icql::critic_before_reward`]).
pub fn update(ac: &mut ActorCritic, cfg: &TrainConfig, b: &Batch, mut part: CriticPart, r: &Tensor) -> Terms {
    let pi = part.pi.shallow_clone();
    let noise = std::mem::take(&mut part.search_noise);
    let (critic, cql, q_mean) = critic_after_reward(ac, cfg, b, part, r);
    let pi_q = timed(Phase::Actor, || ac.critic.q1_for_actor(&b.obs, &pi));
    let target = timed(Phase::Search, || {
        zeroth_order_target(ac, cfg, &b.obs, &pi, &pi_q.detach(), &noise)
    });
    let (loss, mimic) = timed(Phase::Actor, || {
        let mimic = agent_mean_sum(&(&pi - target).square());
        let loss =
            &mimic * cfg.omar_coe - agent_mean_sum(&pi_q) * (1.0 - cfg.omar_coe) + agent_mean_sum(&pi.square()) * 1e-3;
        ac.actor_step(&loss);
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
