//! A dataset as the tensors the causal model trains on.

use macca_data::Dataset;
use tch::{Device, Kind, Tensor};

use crate::config::Supervision;
use crate::model::ModelDims;
use crate::CausalError;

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
    /// Builds the tensors; refuses a dataset without a usable team reward.
    pub fn new(ds: &Dataset) -> Result<Prepared, CausalError> {
        let t = ds.len() as i64;
        if t == 0 {
            return Err(CausalError::BadInput("the dataset has no transitions".into()));
        }
        let dims = ModelDims::of(&ds.card);
        let js = ds.joint_state();
        let state = Tensor::from_slice(&js).view([t, dims.state_dim as i64]);
        let action = Tensor::from_slice(&ds.actions).view([t, dims.action_dim as i64]);
        if ds.team_reward.len() != ds.len() {
            return Err(CausalError::BadInput(format!(
                "the dataset has no team reward (team_reward holds {} values for {} transitions)",
                ds.team_reward.len(),
                ds.len()
            )));
        }
        if let Some(k) = ds.team_reward.iter().position(|v| !v.is_finite()) {
            return Err(CausalError::BadInput(format!(
                "the dataset has no usable team reward (team_reward[{k}] is {})",
                ds.team_reward[k]
            )));
        }
        let first = ds.team_reward[0];
        if ds.team_reward.iter().all(|&v| v == first) {
            return Err(CausalError::BadInput(format!(
                "the dataset has no team reward to assign (team_reward is {first} in every transition)"
            )));
        }
        let team = Tensor::from_slice(&ds.team_reward);
        let individual = ds
            .individual_rewards
            .as_ref()
            .filter(|v| v.iter().all(|x| x.is_finite()))
            .map(|v| Tensor::from_slice(v).view([t, dims.n_agents as i64]));
        Ok(Prepared {
            dims,
            state,
            action,
            team,
            individual,
        })
    }

    /// At most `rows` rows, evenly spaced (all of them when there are fewer).
    pub fn sample(self, rows: usize) -> Prepared {
        let t = self.len() as i64;
        let k = rows.max(1) as i64;
        if t <= k {
            return self;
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
    pub fn target(&self, supervision: Supervision) -> Result<&Tensor, CausalError> {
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
    pub fn spaced_rows(&self, n: usize) -> Tensor {
        let t = self.len();
        let n = n.min(t).max(1);
        let idx: Vec<i64> = (0..n).map(|k| (k * t / n) as i64).collect();
        Tensor::from_slice(&idx).to_device(Device::Cpu).to_kind(Kind::Int64)
    }
}
