//! I-CQL: independent TD3-style learners with the conservative (CQL) regulariser.
//!
//! For every agent `i` at once (agents batched), on its own `(o_i, a_i)` and its
//! reward `r_i` (the team reward, the true or the MACCA-assigned one):
//!
//!   y_i   = r_i + γ (1 − d) min_k Q'_{i,k}(o'_i, π'_i(o'_i))
//!   L_Q   = Σ_k E[(Q_{i,k}(o_i, a_i) − y_i)²]
//!         + α Σ_k E[ log Σ_{j=1..M} exp(Q_{i,k}(o_i, ã_j) − log 0.5^A) − Q_{i,k}(o_i, a_i) ],
//!           ã_j ~ U[−1, 1]^A   (M = 10 uniform actions, one batched critic call)
//!   J_π   = −E[Q_{i,1}(o_i, π_i(o_i))] + 1e-3 E[π_i(o_i)²]
//!
//! then soft target updates (OMAR's offline MATD3 with `cql = True`: no target
//! smoothing, no policy delay).

use tch::{Kind, Tensor};

use crate::config::{Algo, TrainConfig};
use crate::data::Batch;
use crate::phases::{self, timed, Phase};
use crate::plumbing::{agent_mean_sum, scalar, ActorCritic, Terms};

/// The parts of the critics' loss that do not depend on the rewards: the
/// targets' values `q2` `[N, B]` (no gradient), the critics' values `q`
/// `[2, N, B]` and CQL's term ([`critic_before_reward`]); and the actors'
/// actions `π_i(o_i)` for the actors' loss (with their graph: the actors do
/// not change before their own step).
pub struct CriticPart {
    q2: Tensor,
    q: Tensor,
    /// `α · cql + lse_grad` (see [`critic_before_reward`]) and the CQL term's value.
    cql: Option<(Tensor, f64)>,
    pub pi: Tensor,
    /// OMAR: the standard normal noise of its search's iterations
    /// ([`crate::omar::search`]), drawn here, after CQL's sampled
    /// actions, in the order the search would draw it (nothing draws between).
    pub search_noise: Vec<Tensor>,
}

/// The critics' loss without its TD term: what [`critic_after_reward`]
/// needs besides the rewards, and the actors' actions. It draws CQL's sampled
/// actions. The critics' forward pass on the batch's actions, the targets'
/// values, the actors' forward pass and OMAR's search noise (serial runs of
/// small libtorch ops that read, and do not write, what CQL's fused head
/// reads) run beside that head as one of its tasks, so that on two threads
/// they take the place of the second thread's wait; the numbers are those of
/// one thread, bit for bit (the critic's BatchNorm moves its running
/// statistics for the forward pass first, as in a serial round).
pub(crate) fn critic_before_reward(ac: &mut ActorCritic, cfg: &TrainConfig, b: &Batch) -> CriticPart {
    // The task beside must be `Send` and a tensor is not `Sync`: it takes the
    // networks as mutable borrows and the batch's tensors as shallow clones.
    let ActorCritic {
        critic,
        target_critic,
        target_actors,
        actors,
        n,
        ..
    } = ac;
    let n = *n;
    let (obs, next_obs, act) = (b.obs.shallow_clone(), b.next_obs.shallow_clone(), b.act.shallow_clone());
    let noise_shape = [n, b.obs.size()[1], cfg.omar.samples as i64, b.act.size()[2]];
    let noise_draws = if cfg.algo == Algo::Omar { cfg.omar.iters } else { 0 };
    // The critic's own forward pass runs on a copy of it (the same variables),
    // and moves its BatchNorm's running statistics first: the head's moves wait
    // (deferred) until the side is done.
    let nets = critic.copy_of(false);
    // The critics' values, the targets' values and the actors' actions, timed
    // on whichever thread runs them.
    let beside = move || {
        phases::carried(|| {
            let q = timed(Phase::CriticForward, || tch::with_grad(|| nets.both(&obs, &act))); // [2, N, B]
            let q2 = timed(Phase::Target, || {
                tch::no_grad(|| {
                    let a2 = target_actors.forward(&next_obs);
                    target_critic.both(&next_obs, &a2).min_dim(0, false).0 // [N, B]
                })
            });
            let pi = timed(Phase::Actor, || tch::with_grad(|| actors.forward(&obs)));
            let noise = timed(Phase::Search, || {
                let opts = (Kind::Float, tch::Device::Cpu);
                (0..noise_draws).map(|_| Tensor::randn(noise_shape, opts)).collect()
            });
            (q, q2, pi, noise)
        })
    };
    let (cql, ((q, q2, pi, search_noise), split)) = timed(Phase::CqlSampled, || {
        if cfg.cql.alpha <= 0.0 {
            return (None, beside());
        }
        let bsz = b.obs.size()[1];
        let a_dim = b.act.size()[2];
        let m = cfg.cql.samples as i64;
        let rand_a = Tensor::empty([n, bsz, m, a_dim], (Kind::Float, tch::Device::Cpu)).uniform_(-1.0, 1.0);
        let log_pi = (0.5f64).powi(a_dim as i32).ln();
        critic.defer_running_stats();
        let ho = critic.obs_part(&b.obs, true);
        // The loss's gradient with respect to each logsumexp is α / B (the mean
        // over the B observations and the 2 heads, times 2); `lse_grad` carries it.
        let (lse, lse_grad, side) = critic.rep_logsumexp_beside(&ho, &rand_a, cfg.cql.alpha / bsz as f64, beside);
        critic.apply_deferred_running_stats();
        let q = &side.0 .0;
        let lse = lse.view([2, n, bsz]) - log_pi;
        let cql = agent_mean_sum(&(lse - q).transpose(0, 1).contiguous()) * 2.0;
        let cql_v = scalar(&cql) / (2.0 * n as f64);
        (Some((cql * cfg.cql.alpha + lse_grad, cql_v)), side)
    });
    // The side's seconds count in its own phases, and come off the wall time
    // of the CQL phase they ran inside (so that the phases add up to the wall time).
    phases::add(&split);
    phases::add_seconds(Phase::Overlap, -split.iter().sum::<f64>());
    CriticPart {
        q2,
        q,
        cql,
        pi,
        search_noise,
    }
}

/// The critics' step of I-CQL and OMAR on rewards `r` `[N, B]`, from the part
/// of their loss computed before: returns (TD loss, CQL term, mean Q) per agent.
pub(crate) fn critic_after_reward(
    ac: &mut ActorCritic,
    cfg: &TrainConfig,
    b: &Batch,
    part: CriticPart,
    r: &Tensor,
) -> (f64, f64, f64) {
    let CriticPart { q2, q, cql, .. } = part;
    let y = timed(Phase::Target, || {
        tch::no_grad(|| r + q2 * b.not_done.unsqueeze(0) * cfg.gamma)
    });
    let td = timed(Phase::CriticForward, || {
        agent_mean_sum(&(&q - y.unsqueeze(0)).square().transpose(0, 1).contiguous()) * 2.0
    });
    // The loss is a new tensor: an in-place `+=` on a shallow clone of `td` would change `td`.
    let (loss, cql_v) = match cql {
        Some((c, v)) => (&td + c, v),
        None => (td.shallow_clone(), 0.0),
    };
    timed(Phase::CriticStep, || ac.critic_step(&loss));
    let n = ac.n as f64;
    (scalar(&td) / (2.0 * n), cql_v, scalar(&q.mean(Kind::Float)))
}

/// One I-CQL update round of every agent on rewards `r` `[N, B]`, from the
/// critics' part ([`critic_before_reward`]).
pub(crate) fn update(ac: &mut ActorCritic, cfg: &TrainConfig, b: &Batch, part: CriticPart, r: &Tensor) -> Terms {
    let pi = part.pi.shallow_clone();
    let (critic, cql, q_mean) = critic_after_reward(ac, cfg, b, part, r);
    let loss = timed(Phase::Actor, || {
        let q1 = ac.critic.q1_for_actor(&b.obs, &pi);
        let loss = -agent_mean_sum(&q1) + agent_mean_sum(&pi.square()) * 1e-3;
        ac.actor_step(&loss);
        loss
    });
    timed(Phase::TargetUpdate, || ac.update_targets());
    Terms {
        critic,
        actor: scalar(&loss) / ac.n as f64,
        cql: Some(cql),
        mimic: None,
        q_mean,
    }
}
