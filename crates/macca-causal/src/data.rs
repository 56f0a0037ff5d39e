//! A dataset as the tensors the causal model trains on: its sizes
//! ([`ModelDims`]) and its joint states, joint actions and rewards
//! ([`Prepared`]), views of the [`DatasetTensors`] the learners share.

use macca_data::Card;
use serde::{Deserialize, Serialize};
use tch::{Device, Kind, Tensor};

use crate::config::Supervision;
use crate::tensors::{first_non_finite, is_constant, DatasetTensors};
use crate::CausalError;

/// The sizes the model is built for.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelDims {
    /// `N`.
    pub n_agents: usize,
    /// `D_s`, the joint-state width.
    pub state_dim: usize,
    /// `D_a = N * A`, the joint-action width.
    pub action_dim: usize,
    /// `A`, one agent's action size (a discrete space's number of actions).
    pub agent_action_dim: usize,
    /// Whether actions are discrete: each agent's enters as `A` one-hot
    /// entries, `-1` marking an action the agent could not take
    /// ([`crate::discrete_action_input`]).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub discrete: bool,
}

impl ModelDims {
    /// The dimensions of a dataset with this card.
    pub(crate) fn of(card: &Card) -> ModelDims {
        let discrete = card.action_space.n_discrete();
        let a = discrete.unwrap_or(card.action_space.dim);
        ModelDims {
            n_agents: card.n_agents,
            state_dim: card.joint_state_dim(),
            action_dim: card.n_agents * a,
            agent_action_dim: a,
            discrete: discrete.is_some(),
        }
    }

    /// `D_s + D_a`, the width of one agent's masks.
    pub(crate) fn mask_dim(&self) -> usize {
        self.state_dim + self.action_dim
    }

    pub(crate) fn describe(&self) -> String {
        format!(
            "{} agents, joint state {}, joint action {} ({} per agent{})",
            self.n_agents,
            self.state_dim,
            self.action_dim,
            self.agent_action_dim,
            if self.discrete { ", one-hot" } else { "" }
        )
    }
}

/// The joint states `[T, D_s]`, joint actions `[T, D_a]`, team rewards `[T]`
/// and (when present) individual rewards `[T, N]` of a dataset.
pub struct Prepared {
    pub dims: ModelDims,
    pub state: Tensor,
    pub action: Tensor,
    pub team: Tensor,
    pub individual: Option<Tensor>,
}

impl Prepared {
    /// The causal model's view of `data` (no copies); refuses a dataset without
    /// a usable team reward.
    pub fn new(data: &DatasetTensors) -> Result<Prepared, CausalError> {
        if data.is_empty() {
            return Err(CausalError::BadInput("the dataset has no transitions".into()));
        }
        Prepared::of_rows(
            &data.card,
            data.state.shallow_clone(),
            data.joint_action(),
            data.team.shallow_clone(),
            data.individual.as_ref().map(Tensor::shallow_clone),
        )
    }

    /// Rows of a dataset with `card` (the joint states `[T, D_s]`, the joint
    /// actions `[T, D_a]` in the model's input form, the team rewards `[T]`
    /// and the individual ones `[T, N]`), as a learner holding the data in
    /// another form builds them; refuses rows without a usable team reward.
    pub fn of_rows(
        card: &Card,
        state: Tensor,
        action: Tensor,
        team: Tensor,
        individual: Option<Tensor>,
    ) -> Result<Prepared, CausalError> {
        let dims = ModelDims::of(card);
        let t = team.size()[0];
        if t == 0 {
            return Err(CausalError::BadInput("the dataset has no transitions".into()));
        }
        let want = |x: &Tensor, w: usize| x.size() == [t, w as i64];
        if !want(&state, dims.state_dim)
            || !want(&action, dims.action_dim)
            || individual.as_ref().is_some_and(|x| !want(x, dims.n_agents))
        {
            return Err(CausalError::BadInput(format!(
                "causal model rows: expected {t} rows of state {}, action {} and individual rewards {} ({}), got \
                 {:?}, {:?} and {:?}",
                dims.state_dim,
                dims.action_dim,
                dims.n_agents,
                dims.describe(),
                state.size(),
                action.size(),
                individual.as_ref().map(Tensor::size)
            )));
        }
        if let Some((k, v)) = first_non_finite(&team) {
            return Err(CausalError::BadInput(format!(
                "the dataset has no usable team reward (team_reward[{k}] is {v})"
            )));
        }
        if is_constant(&team) {
            return Err(CausalError::BadInput(format!(
                "the dataset has no team reward to assign (team_reward is {} in every transition)",
                team.double_value(&[0]) as f32
            )));
        }
        Ok(Prepared {
            dims,
            state,
            action,
            team,
            individual,
        })
    }

    /// At most `rows` rows, evenly spaced (all of them when there are fewer).
    pub fn sample(&self, rows: usize) -> Prepared {
        let t = self.len() as i64;
        let k = rows.max(1) as i64;
        if t <= k {
            return Prepared {
                dims: self.dims,
                state: self.state.shallow_clone(),
                action: self.action.shallow_clone(),
                team: self.team.shallow_clone(),
                individual: self.individual.as_ref().map(Tensor::shallow_clone),
            };
        }
        let idx = Tensor::from_slice(&(0..k).map(|i| i * t / k).collect::<Vec<i64>>());
        let take = |x: &Tensor| x.index_select(0, &idx);
        Prepared {
            dims: self.dims,
            state: take(&self.state),
            action: take(&self.action),
            team: take(&self.team),
            individual: self.individual.as_ref().map(take),
        }
    }

    /// `T`.
    pub fn len(&self) -> usize {
        self.team.size()[0] as usize
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The target of `supervision`: `[T]` team rewards or `[T, N]` individual ones.
    pub(crate) fn target(&self, supervision: Supervision) -> Result<&Tensor, CausalError> {
        match supervision {
            Supervision::Team => Ok(&self.team),
            Supervision::Individual => self.individual.as_ref().ok_or_else(|| {
                CausalError::BadInput(
                    "supervision 'individual' needs the dataset's individual_rewards, which it does not have \
                     (use supervision = \"team\")"
                        .into(),
                )
            }),
        }
    }

    /// Evenly spaced rows (at most `n`), as an index tensor.
    pub(crate) fn spaced_rows(&self, n: usize) -> Tensor {
        let t = self.len();
        let n = n.min(t).max(1);
        let idx: Vec<i64> = (0..n).map(|k| (k * t / n) as i64).collect();
        Tensor::from_slice(&idx).to_device(Device::Cpu).to_kind(Kind::Int64)
    }
}
