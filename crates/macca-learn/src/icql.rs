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

use crate::common::{agent_mean_sum, scalar, ActorCritic, Terms};
use crate::config::TrainConfig;
use crate::data::Batch;

/// The critics' step of I-CQL and OMAR: returns (TD loss, CQL term, mean Q) per agent.
pub fn cql_critic_update(ac: &mut ActorCritic, cfg: &TrainConfig, b: &Batch, r: &Tensor) -> (f64, f64, f64) {
    let y = tch::no_grad(|| {
        let a2 = ac.target_actors.forward(&b.next_obs);
        let q2 = ac.target_critic.both(&b.next_obs, &a2).min_dim(0, false).0; // [N, B]
        r + q2 * b.not_done.unsqueeze(0) * cfg.gamma
    });
    if cfg.split_threads {
        return cql_critic_update_split(ac, cfg, b, &y);
    }
    let q = ac.critic.both(&b.obs, &b.act); // [2, N, B]
    let td = agent_mean_sum(&(&q - y.unsqueeze(0)).square().transpose(0, 1).contiguous()) * 2.0;
    // The loss is a new tensor: an in-place `+=` on a shallow clone of `td` would change `td`.
    let (loss, cql_v) = if cfg.cql_alpha > 0.0 {
        let (n, bsz) = (ac.n, b.obs.size()[1]);
        let a_dim = b.act.size()[2];
        let m = cfg.cql_samples as i64;
        let rand_a = Tensor::empty([n, bsz, m, a_dim], (Kind::Float, tch::Device::Cpu)).uniform_(-1.0, 1.0);
        let log_pi = (0.5f64).powi(a_dim as i32).ln();
        let ho = ac.critic.obs_part(&b.obs, true);
        let rq = ac.critic.rep_forward(&ho, &rand_a).view([2, n, bsz, m]);
        let lse = (rq - log_pi).logsumexp([3], false); // [2, N, B]
        let cql = agent_mean_sum(&(lse - &q).transpose(0, 1).contiguous()) * 2.0;
        let cql_v = scalar(&cql) / (2.0 * n as f64);
        (&td + cql * cfg.cql_alpha, cql_v)
    } else {
        (td.shallow_clone(), 0.0)
    };
    ac.critic_step(&loss);
    let n = ac.n as f64;
    (scalar(&td) / (2.0 * n), cql_v, scalar(&q.mean(Kind::Float)))
}

/// The same step with each twin critic on its own thread: for twin `k`,
/// `Σ_i E[(Q_{i,k}(o_i, a_i) − y_i)²] + α Σ_i E[logsumexp_j(Q_{i,k}(o_i, ã_j) − log 0.5^A) − Q_{i,k}(o_i, a_i)]`.
fn cql_critic_update_split(ac: &mut ActorCritic, cfg: &TrainConfig, b: &Batch, y: &Tensor) -> (f64, f64, f64) {
    let (n, bsz, a_dim) = (ac.n, b.obs.size()[1], b.act.size()[2]);
    let rand_a = (cfg.cql_alpha > 0.0).then(|| {
        Tensor::empty([n, bsz, cfg.cql_samples as i64, a_dim], (Kind::Float, tch::Device::Cpu)).uniform_(-1.0, 1.0)
    });
    let log_pi = (0.5f64).powi(a_dim as i32).ln();
    let alpha = cfg.cql_alpha;
    let twin = move |q: &Tensor, rq: Option<&Tensor>, y: &Tensor| {
        let td = agent_mean_sum(&(q - y).square());
        let q_mean = scalar(&q.mean(Kind::Float));
        match rq {
            Some(rq) => {
                let cql = agent_mean_sum(&((rq - log_pi).logsumexp([2], false) - q));
                let figures = vec![scalar(&td), scalar(&cql), q_mean];
                (&td + cql * alpha, figures)
            }
            None => {
                let figures = vec![scalar(&td), 0.0, q_mean];
                (td, figures)
            }
        }
    };
    let mut f = [vec![], vec![]];
    ac.critic_step_with(|c| f = c.backward_twins_split(&b.obs, &b.act, rand_a.as_ref(), y, &twin));
    let n = n as f64;
    (
        (f[0][0] + f[1][0]) / (2.0 * n),
        (f[0][1] + f[1][1]) / (2.0 * n),
        (f[0][2] + f[1][2]) / 2.0,
    )
}

/// One I-CQL update round of every agent on rewards `r` `[N, B]`.
pub fn update(ac: &mut ActorCritic, cfg: &TrainConfig, b: &Batch, r: &Tensor) -> Terms {
    let (critic, cql, q_mean) = cql_critic_update(ac, cfg, b, r);
    let pi = ac.actors.forward(&b.obs);
    let q1 = ac.critic.q1(&b.obs, &pi);
    let loss = -agent_mean_sum(&q1) + agent_mean_sum(&pi.square()) * 1e-3;
    ac.actor_step(&loss);
    ac.update_targets();
    Terms {
        critic,
        actor: scalar(&loss) / ac.n as f64,
        cql: Some(cql),
        mimic: None,
        q_mean,
    }
}
