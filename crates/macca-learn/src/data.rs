//! A dataset as the learners read it, and the minibatch sampler (one index set
//! per round, gathered into preallocated buffers: no allocation per batch).

use macca_causal::DatasetTensors;
use tch::{Device, Kind, Tensor};

use crate::LearnError;

/// The dataset's tensors ([`DatasetTensors`], shared with the causal model)
/// and what the learners add to them: `next_actions` `[T, N, A]` (`a'_t =
/// a_{t+1}` inside an episode, 0 at its last transition, where the dataset has
/// no next action), `not_done` `[T]` (1 − terminal: truncations do not cut the
/// bootstrap) and `has_next_action` `[T]` (0 at the last transition of an episode).
pub struct OfflineData {
    pub n: i64,
    pub obs_dim: i64,
    pub act_dim: i64,
    pub state_dim: i64,
    pub len: i64,
    pub tensors: DatasetTensors,
    pub next_actions: Tensor,
    pub not_done: Tensor,
    pub has_next_action: Tensor,
}

impl OfflineData {
    pub fn new(tensors: DatasetTensors) -> Result<OfflineData, LearnError> {
        let t = tensors.len;
        if tensors.card.action_space.n_discrete().is_some() {
            return Err(LearnError::BadInput(format!(
                "the dataset ({} {}) has discrete actions: the continuous learners' transitions cannot hold it \
                 (the discrete learners read its episodes: discrete::EpisodeData)",
                tensors.card.env, tensors.card.tier
            )));
        }
        if t < 2 {
            return Err(LearnError::BadInput(format!(
                "the dataset has {t} transitions (need at least 2)"
            )));
        }
        if tensors.non_finite_team().is_some() {
            return Err(LearnError::BadInput(
                "the dataset's team_reward has non-finite values".into(),
            ));
        }
        let has_next_action = tensors.episode_end.ones_like() - &tensors.episode_end;
        let next_actions = tch::no_grad(|| {
            let a = &tensors.actions;
            let shifted = Tensor::cat(&[a.narrow(0, 1, t - 1), a.narrow(0, 0, 1).zeros_like()], 0);
            let keep = has_next_action.gt(0.5).view([t, 1, 1]);
            shifted.where_self(&keep, &shifted.zeros_like())
        });
        Ok(OfflineData {
            n: tensors.n,
            obs_dim: tensors.obs_dim,
            act_dim: tensors.act_dim,
            state_dim: tensors.state_dim,
            len: t,
            next_actions,
            not_done: tensors.terminals.ones_like() - &tensors.terminals,
            has_next_action,
            tensors,
        })
    }

    /// The dataset's true individual rewards `[T, N]`, when it has finite ones.
    pub(crate) fn individual(&self) -> Option<&Tensor> {
        self.tensors.individual.as_ref()
    }
}

/// One minibatch: `obs`, `next_obs` `[N, B, O]`, `act`, `next_act` `[N, B, A]`,
/// `state`, `next_state` `[B, S]`, `joint_action` `[B, N*A]`, `team`,
/// `not_done`, `has_next_action` `[B]`, `individual` `[B, N]`, and `rows` the
/// dataset rows drawn.
pub struct Batch {
    pub rows: Tensor,
    /// Time-major staging buffers of the agent-major `obs`, `next_obs`, `act`, `next_act`.
    staging: [Tensor; 4],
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
        let (n, o, a) = (data.n, data.obs_dim, data.act_dim);
        Batch {
            rows: Tensor::zeros([b], (Kind::Int64, Device::Cpu)),
            staging: [
                Tensor::zeros([b, n, o], f),
                Tensor::zeros([b, n, o], f),
                Tensor::zeros([b, n, a], f),
                Tensor::zeros([b, n, a], f),
            ],
            obs: Tensor::zeros([data.n, b, data.obs_dim], f),
            next_obs: Tensor::zeros([data.n, b, data.obs_dim], f),
            act: Tensor::zeros([data.n, b, data.act_dim], f),
            next_act: Tensor::zeros([data.n, b, data.act_dim], f),
            state: Tensor::zeros([b, data.state_dim], f),
            next_state: Tensor::zeros([b, data.state_dim], f),
            joint_action: Tensor::zeros([b, data.n * data.act_dim], f),
            team: Tensor::zeros([b], f),
            individual: data.individual().map(|_| Tensor::zeros([b, data.n], f)),
            not_done: Tensor::zeros([b], f),
            has_next_action: Tensor::zeros([b], f),
        }
    }

    /// The same batch, in new handles to the same tensors (to hand to another thread).
    pub(crate) fn shallow(&self) -> Batch {
        Batch {
            rows: self.rows.shallow_clone(),
            staging: self.staging.each_ref().map(Tensor::shallow_clone),
            obs: self.obs.shallow_clone(),
            next_obs: self.next_obs.shallow_clone(),
            act: self.act.shallow_clone(),
            next_act: self.next_act.shallow_clone(),
            state: self.state.shallow_clone(),
            next_state: self.next_state.shallow_clone(),
            joint_action: self.joint_action.shallow_clone(),
            team: self.team.shallow_clone(),
            individual: self.individual.as_ref().map(Tensor::shallow_clone),
            not_done: self.not_done.shallow_clone(),
            has_next_action: self.has_next_action.shallow_clone(),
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
    pub(crate) fn gather(&mut self, data: &OfflineData) {
        tch::no_grad(|| {
            let r = &self.rows;
            let d = &data.tensors;
            let agent_major = [
                (&d.obs, &self.obs),
                (&d.next_obs, &self.next_obs),
                (&d.actions, &self.act),
                (&data.next_actions, &self.next_act),
            ];
            for ((src, dst), stage) in agent_major.into_iter().zip(&self.staging) {
                let _ = src.index_select_out(stage, 0, r);
                dst.shallow_clone().copy_(&stage.transpose(0, 1));
            }
            let _ = d.state.index_select_out(&self.state, 0, r);
            let _ = d.next_state.index_select_out(&self.next_state, 0, r);
            let _ = d.joint_action().index_select_out(&self.joint_action, 0, r);
            let _ = d.team.index_select_out(&self.team, 0, r);
            if let (Some(src), Some(dst)) = (data.individual(), &self.individual) {
                let _ = src.index_select_out(dst, 0, r);
            }
            let _ = data.not_done.index_select_out(&self.not_done, 0, r);
            let _ = data.has_next_action.index_select_out(&self.has_next_action, 0, r);
        })
    }
}
