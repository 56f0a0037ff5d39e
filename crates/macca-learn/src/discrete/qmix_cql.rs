//! QMIX-CQL on the SMAC maps, as CFCQL's `cql_qmix` (`cq_learner` with
//! `raw_cql False` and no behaviour model): recurrent agents' `Q_i(τ_i, ·)`
//! (one GRU network shared by the agents), QMIX's monotonic mixer over them,
//! and a conservative term on the mixed value, counterfactual per agent:
//!
//!   L = ½ E_m[(Q_tot(s_t, a_t) − G_t)²]
//!     + α · E_m[Σ_i λ_i log Σ_{a available to i} exp Q_tot(s_t, (a, a_t^{−i})) − Q_tot(s_t, a_t)]
//!
//! where `(a, a_t^{−i})` is the data's joint action with agent `i`'s replaced
//! by `a` (the others' values stay the data's), `λ_i = 1/N` (uniform: CFCQL's
//! form without the behaviour model), and `G_t` the TD(λ) return of the team
//! reward bootstrapped from the target mixer over the target network at the
//! online network's arg-max over the available actions (double Q). `E_m`
//! averages over the steps the episodes have. One Adam over the agents and the
//! mixer; both targets are copied every `episodes.target_every` rounds.

use macca_behaviour::discrete::{masked, EpisodeBatch};
use macca_nn::checkpoint::{CheckpointError, PolicyMeta};
use macca_nn::optim::Adam;
use macca_nn::qnets::{QMixer, RnnAgent};
use tch::{Device, Kind, Tensor};

use super::{learner_state, returns, step, DiscretePolicy, EpisodeData, Updates};
use crate::config::TrainConfig;
use crate::learner::OfflineLearner;
use crate::plumbing::{scalar, Terms};

pub struct DiscreteQmixCql {
    cfg: TrainConfig,
    agent: RnnAgent,
    target: RnnAgent,
    mixer: QMixer,
    target_mixer: QMixer,
    adam: Adam,
    n: usize,
    state: usize,
    updates: Updates,
}

impl DiscreteQmixCql {
    pub fn new(cfg: &TrainConfig, data: &EpisodeData) -> DiscreteQmixCql {
        let input = data.obs + data.actions + data.n;
        let agent = RnnAgent::new(input, cfg.hidden, data.actions);
        let mut target = RnnAgent::new(input, cfg.hidden, data.actions);
        target.copy_from(&agent);
        let mixer = QMixer::new(data.n, data.state, 32, 64);
        let mut target_mixer = QMixer::new(data.n, data.state, 32, 64);
        target_mixer.copy_from(&mixer);
        DiscreteQmixCql {
            adam: Adam::for_vars(Self::params(&agent, &mixer), cfg.lr),
            cfg: cfg.clone(),
            agent,
            target,
            mixer,
            target_mixer,
            n: data.n,
            state: data.state,
            updates: Updates::new(),
        }
    }

    fn params(agent: &RnnAgent, mixer: &QMixer) -> Vec<Tensor> {
        let mut v = agent.vs.trainable_variables();
        v.extend(mixer.vs.trainable_variables());
        v
    }
}

/// Every agent's counterfactual joint values `[R, N, A, N]`: row `(i, a)` is
/// the data's values `chosen` `[R, N]` with agent `i`'s replaced by its
/// `Q_i(a)` of `q` `[R, N, A]`.
pub fn counterfactual(chosen: &Tensor, q: &Tensor) -> Tensor {
    let (r, n, a) = (q.size()[0], q.size()[1], q.size()[2]);
    let own = Tensor::eye(n, (Kind::Float, Device::Cpu)).view([1, n, 1, n]);
    chosen.view([r, 1, 1, n]) * (1.0 - &own) + q.view([r, n, a, 1]) * own
}

impl DiscretePolicy for DiscreteQmixCql {
    fn agent(&self) -> &RnnAgent {
        &self.agent
    }
}

impl OfflineLearner for DiscreteQmixCql {
    type Batch = EpisodeBatch;
    type Part = ();

    fn before_reward(&mut self, _b: &EpisodeBatch) {}

    /// One update on `b` with the team reward `r` `[T, B, N]` (every agent's column the same).
    fn after_reward(&mut self, _part: (), b: &EpisodeBatch, r: &Tensor) -> Terms {
        let (t, bsz, n) = (b.t as i64, b.b as i64, self.n as i64);
        let (s, na) = (self.state as i64, b.avail.size()[2]);
        let q = self.agent.unroll(&b.x); // [T + 1, B·N, A]
        let g = tch::no_grad(|| {
            let choice = masked(&q.detach(), &b.avail).argmax(2, true);
            let next = self.target.unroll(&b.x).gather(2, &choice, false);
            let tot = self
                .target_mixer
                .forward(&next.view([(t + 1) * bsz, n]), &b.state.view([(t + 1) * bsz, s]));
            returns(
                b,
                &r.narrow(2, 0, 1),
                &tot.view([t + 1, bsz, 1]),
                1,
                self.cfg.gamma,
                self.cfg.episodes.td_lambda,
            )
        });
        let qt = q.narrow(0, 0, t);
        let chosen = qt.gather(2, &b.actions, false).view([t * bsz, n]);
        let states = b.state.narrow(0, 0, t).reshape([t * bsz, s]);
        let tot = self.mixer.forward(&chosen, &states);
        let mask = Tensor::from_slice(&b.mask);
        let count = mask.sum(Kind::Float);
        let td = ((&tot - g).square() * &mask).sum(Kind::Float) * 0.5 / &count;
        // The counterfactual term: every agent's every action through the mixer.
        let cf = counterfactual(&chosen, &qt.reshape([t * bsz, n, na]));
        let cf_tot = self
            .mixer
            .forward_many(&cf.view([t * bsz, n * na, n]), &states)
            .view([t * bsz, n, na]);
        let avail = b.avail.narrow(0, 0, t).reshape([t * bsz, n, na]);
        let lse = masked(&cf_tot, &avail).logsumexp([2], false); // [T·B, N]
        let negative = lse.mean_dim([1i64].as_slice(), false, Kind::Float);
        let cql = ((negative - &tot) * &mask).sum(Kind::Float) / &count;
        let loss = &td + self.cfg.cql.alpha * &cql;
        let params = Self::params(&self.agent, &self.mixer);
        step(&mut self.adam, &loss, &params, self.cfg.grad_clip);
        if self.updates.tick(self.cfg.episodes.target_every) {
            self.target.copy_from(&self.agent);
            self.target_mixer.copy_from(&self.mixer);
        }
        let q_mean = tch::no_grad(|| (&tot * &mask).sum(Kind::Float) / &count);
        Terms {
            critic: scalar(&td),
            actor: 0.0,
            cql: Some(scalar(&cql)),
            mimic: None,
            q_mean: scalar(&q_mean),
        }
    }

    fn state(&self) -> Vec<(String, Tensor)> {
        learner_state(
            &[
                ("agent", &self.agent.vs),
                ("target", &self.target.vs),
                ("mixer", &self.mixer.vs),
                ("target_mixer", &self.target_mixer.vs),
            ],
            &[("adam", &self.adam)],
            &self.updates,
        )
    }

    fn save_policy(&self, path: &std::path::Path, meta: &PolicyMeta) -> Result<(), CheckpointError> {
        self.agent.save(path, meta)
    }
}
