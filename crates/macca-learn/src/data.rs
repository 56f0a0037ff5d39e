//! A dataset as tensors laid out for agent-batched learners, and the minibatch
//! sampler (one index set per round, gathered into preallocated buffers).

use macca_data::Dataset;
use tch::{Device, Kind, Tensor};

use crate::LearnError;

/// Agent-major arrays: `obs`, `next_obs` `[N, T, O]`, `actions`, `next_actions`
/// `[N, T, A]`; joint `state`, `next_state` `[T, S]` and joint `action` `[T, N*A]`
/// (the causal model's and the mixer's inputs); `team` `[T]`, `individual`
/// `[T, N]` (present only when the dataset has finite individual rewards);
/// `not_done` `[T]` (1 − terminal: truncations do not cut the bootstrap) and
/// `has_next_action` `[T]` (0 at the last transition of an episode, where the
/// dataset has no next action).
pub struct OfflineData {
    pub n: i64,
    pub obs_dim: i64,
    pub act_dim: i64,
    pub state_dim: i64,
    pub len: i64,
    pub obs: Tensor,
    pub next_obs: Tensor,
    pub actions: Tensor,
    pub next_actions: Tensor,
    pub state: Tensor,
    pub next_state: Tensor,
    pub joint_action: Tensor,
    pub team: Tensor,
    pub individual: Option<Tensor>,
    pub not_done: Tensor,
    pub has_next_action: Tensor,
}

impl OfflineData {
    pub fn new(ds: &Dataset) -> Result<OfflineData, LearnError> {
        let t = ds.len();
        if t < 2 {
            return Err(LearnError::BadInput(format!(
                "the dataset has {t} transitions (need at least 2)"
            )));
        }
        if ds.team_reward.iter().any(|v| !v.is_finite()) {
            return Err(LearnError::BadInput(
                "the dataset's team_reward has non-finite values".into(),
            ));
        }
        let [_, n, o] = ds.obs_shape();
        let a = ds.action_dim();
        let (ti, ni, oi, ai) = (t as i64, n as i64, o as i64, a as i64);
        let agent_major = |v: &[f32], w: i64| Tensor::from_slice(v).view([ti, ni, w]).transpose(0, 1).contiguous();
        let obs = agent_major(&ds.obs, oi);
        let next_obs = agent_major(&ds.next_obs, oi);
        let actions = agent_major(&ds.actions, ai);
        // a'_t = a_{t+1} inside an episode; at an episode end there is none.
        let mut has_next = vec![1f32; t];
        let mut next_act = vec![0f32; t * n * a];
        let w = n * a;
        for k in 0..t {
            if ds.is_episode_end(k) || k + 1 == t {
                has_next[k] = 0.0;
            } else {
                next_act[k * w..(k + 1) * w].copy_from_slice(&ds.actions[(k + 1) * w..(k + 2) * w]);
            }
        }
        let next_actions = agent_major(&next_act, ai);
        let js = ds.joint_state();
        let s = (js.len() / t) as i64;
        let state = Tensor::from_slice(&js).view([ti, s]);
        let next_state = Tensor::from_slice(&ds.joint_next_state()).view([ti, s]);
        let joint_action = Tensor::from_slice(&ds.actions).view([ti, ni * ai]);
        let team = Tensor::from_slice(&ds.team_reward);
        let individual = ds
            .individual_rewards
            .as_ref()
            .filter(|v| v.iter().all(|x| x.is_finite()))
            .map(|v| Tensor::from_slice(v).view([ti, ni]));
        let nd: Vec<f32> = ds.terminals.iter().map(|&d| if d != 0 { 0.0 } else { 1.0 }).collect();
        Ok(OfflineData {
            n: ni,
            obs_dim: oi,
            act_dim: ai,
            state_dim: s,
            len: ti,
            obs,
            next_obs,
            actions,
            next_actions,
            state,
            next_state,
            joint_action,
            team,
            individual,
            not_done: Tensor::from_slice(&nd),
            has_next_action: Tensor::from_slice(&has_next),
        })
    }
}

/// One minibatch: `obs`, `next_obs` `[N, B, O]`, `act`, `next_act` `[N, B, A]`,
/// `state`, `next_state` `[B, S]`, `joint_action` `[B, N*A]`, `team`,
/// `not_done`, `has_next_action` `[B]`, `individual` `[B, N]`, and `rows` the
/// dataset rows drawn.
pub struct Batch {
    pub rows: Tensor,
    pub obs: Tensor,
    pub next_obs: Tensor,
    pub act: Tensor,
    pub next_act: Tensor,
    pub state: Tensor,
    pub next_state: Tensor,
    pub joint_action: Tensor,
    pub team: Tensor,
    pub individual: Option<Tensor>,
    pub not_done: Tensor,
    pub has_next_action: Tensor,
}

impl Batch {
    /// Buffers for batches of `b` rows of `data`.
    pub fn new(data: &OfflineData, b: usize) -> Batch {
        let b = b as i64;
        let f = (Kind::Float, Device::Cpu);
        Batch {
            rows: Tensor::zeros([b], (Kind::Int64, Device::Cpu)),
            obs: Tensor::zeros([data.n, b, data.obs_dim], f),
            next_obs: Tensor::zeros([data.n, b, data.obs_dim], f),
            act: Tensor::zeros([data.n, b, data.act_dim], f),
            next_act: Tensor::zeros([data.n, b, data.act_dim], f),
            state: Tensor::zeros([b, data.state_dim], f),
            next_state: Tensor::zeros([b, data.state_dim], f),
            joint_action: Tensor::zeros([b, data.n * data.act_dim], f),
            team: Tensor::zeros([b], f),
            individual: data.individual.as_ref().map(|_| Tensor::zeros([b, data.n], f)),
            not_done: Tensor::zeros([b], f),
            has_next_action: Tensor::zeros([b], f),
        }
    }

    /// Draws `B` rows uniformly with replacement (libtorch's generator) and gathers them in place.
    pub fn sample(&mut self, data: &OfflineData) {
        tch::no_grad(|| {
            let b = self.rows.size()[0];
            let _ = Tensor::randint_out(&self.rows, data.len, [b]);
            self.gather(data);
        })
    }

    /// Gathers the rows in `self.rows`.
    pub fn gather(&mut self, data: &OfflineData) {
        tch::no_grad(|| {
            let r = &self.rows;
            let _ = data.obs.index_select_out(&self.obs, 1, r);
            let _ = data.next_obs.index_select_out(&self.next_obs, 1, r);
            let _ = data.actions.index_select_out(&self.act, 1, r);
            let _ = data.next_actions.index_select_out(&self.next_act, 1, r);
            let _ = data.state.index_select_out(&self.state, 0, r);
            let _ = data.next_state.index_select_out(&self.next_state, 0, r);
            let _ = data.joint_action.index_select_out(&self.joint_action, 0, r);
            let _ = data.team.index_select_out(&self.team, 0, r);
            if let (Some(src), Some(dst)) = (&data.individual, &self.individual) {
                let _ = src.index_select_out(dst, 0, r);
            }
            let _ = data.not_done.index_select_out(&self.not_done, 0, r);
            let _ = data.has_next_action.index_select_out(&self.has_next_action, 0, r);
        })
    }
}
