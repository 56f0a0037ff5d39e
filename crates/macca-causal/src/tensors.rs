//! A dataset as tensors, built once and shared by the causal model and the
//! offline learners: every array is copied into a tensor and freed at once, so
//! a dataset is in memory once, and the joint state of a dataset without a
//! `state` array whose observations are not padded is a view of `obs`.

use macca_data::{joint_state, Card, Dataset};
use tch::Tensor;

/// With `T` transitions, `N` agents, `O` the observation width, `A` the action
/// size and `S` the joint-state width: `obs`, `next_obs` `[T, N, O]`, `actions`
/// `[T, N, A]`, `state`, `next_state` `[T, S]`, `team` `[T]`, `individual`
/// `[T, N]` (when the dataset has finite individual rewards), `terminals` and
/// `episode_end` `[T]` (float 0/1: an episode ends where a transition is
/// terminal or truncated, and at the last transition). A discrete dataset's
/// `actions` are `[T, N, 1]` action indices (as floats) and `avail` `[T, N,
/// n_actions]` (uint8 0/1) the actions each agent could take.
pub struct DatasetTensors {
    pub card: Card,
    pub n: i64,
    pub obs_dim: i64,
    pub act_dim: i64,
    pub state_dim: i64,
    pub len: i64,
    pub obs: Tensor,
    pub next_obs: Tensor,
    pub actions: Tensor,
    pub state: Tensor,
    pub next_state: Tensor,
    pub team: Tensor,
    pub individual: Option<Tensor>,
    pub terminals: Tensor,
    pub episode_end: Tensor,
    pub avail: Option<Tensor>,
}

/// The causal model's input for discrete actions `[B, N * A]`, agent-major:
/// each agent's action one-hot over its `A` actions, with `-1` where an
/// action was not available (the model masks those entries: an action the
/// agent could not take is never a cause). `actions` `[B, N]` are indices
/// (any numeric kind), `avail` `[B, N, A]` 0/1.
pub fn discrete_action_input(actions: &Tensor, avail: &Tensor) -> Tensor {
    let (b, n, a) = {
        let s = avail.size();
        (s[0], s[1], s[2])
    };
    let one_hot = actions
        .to_kind(tch::Kind::Int64)
        .view([b, n])
        .one_hot(a)
        .to_kind(tch::Kind::Float);
    let ok = avail.to_kind(tch::Kind::Bool);
    one_hot.where_self(&ok, &one_hot.full_like(-1.0)).view([b, n * a])
}

/// The first index of a non-finite value of `x` `[T]`, and the value.
pub(crate) fn first_non_finite(x: &Tensor) -> Option<(usize, f64)> {
    let bad = x.isfinite().logical_not().nonzero();
    (bad.size()[0] > 0).then(|| {
        let k = bad.int64_value(&[0, 0]);
        (k as usize, x.double_value(&[k]))
    })
}

/// Whether every value of `x` (not empty) is the same.
pub(crate) fn is_constant(x: &Tensor) -> bool {
    x.max().double_value(&[]) == x.min().double_value(&[])
}

/// A tensor of `v`'s values; `v` is freed on return.
fn take(v: Vec<f32>) -> Tensor {
    Tensor::from_slice(&v)
}

impl DatasetTensors {
    /// The tensors of `ds`, which is consumed array by array (at most one array
    /// is in memory twice at any time).
    pub fn new(ds: Dataset) -> DatasetTensors {
        let [t, n, o] = ds.obs_shape();
        let a = ds.action_dim();
        let dims = ds.card.obs_dims.clone();
        let padded = dims.iter().any(|&d| d != o);
        let mut end: Vec<f32> = (0..t).map(|k| ds.is_episode_end(k) as u8 as f32).collect();
        if let Some(last) = end.last_mut() {
            *last = 1.0;
        }
        let Dataset { card, arrays: x } = ds;
        let n_discrete = card.action_space.n_discrete();
        let avail = x.discrete.map(|d| d.avail_actions);
        let (obs, next_obs, actions, team_reward) = (x.obs, x.next_obs, x.actions, x.team_reward);
        let (individual_rewards, terminals, state, next_state) =
            (x.individual_rewards, x.terminals, x.state, x.next_state);
        let (ti, ni, oi, ai) = (t as i64, n as i64, o as i64, a as i64);
        // The joint state: the state array, a view of the observations, or (padded
        // observations) their true-size concatenation.
        let (state, next_state) = match (state, next_state) {
            (Some(s), Some(ns)) => (Some(take(s)), Some(take(ns))),
            _ if padded => (
                Some(take(joint_state(&obs, n, o, &dims))),
                Some(take(joint_state(&next_obs, n, o, &dims))),
            ),
            _ => (None, None),
        };
        let obs = take(obs).view([ti, ni, oi]);
        let next_obs = take(next_obs).view([ti, ni, oi]);
        let s = card.joint_state_dim() as i64;
        let state = state.map_or_else(|| obs.view([ti, ni * oi]), |x| x.view([ti, s]));
        let next_state = next_state.map_or_else(|| next_obs.view([ti, ni * oi]), |x| x.view([ti, s]));
        let individual = individual_rewards
            .filter(|v| v.iter().all(|x| x.is_finite()))
            .map(|v| take(v).view([ti, ni]));
        let terminals: Vec<f32> = terminals.iter().map(|&d| (d != 0) as u8 as f32).collect();
        DatasetTensors {
            card,
            n: ni,
            obs_dim: oi,
            act_dim: ai,
            state_dim: s,
            len: ti,
            obs,
            next_obs,
            actions: take(actions).view([ti, ni, ai]),
            state,
            next_state,
            team: take(team_reward),
            individual,
            terminals: take(terminals),
            episode_end: take(end),
            avail: n_discrete
                .zip(avail)
                .map(|(k, v)| Tensor::from_slice(&v).view([ti, ni, k as i64])),
        }
    }

    /// The tensors of a borrowed dataset (its arrays are copied).
    pub fn of(ds: &Dataset) -> DatasetTensors {
        DatasetTensors::new(ds.clone())
    }

    /// `T`.
    pub(crate) fn len(&self) -> usize {
        self.len as usize
    }

    pub(crate) fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// The joint action `[T, N * A]` (agent-major): a view of `actions`, or
    /// for discrete actions the causal model's one-hot input
    /// ([`discrete_action_input`]).
    pub fn joint_action(&self) -> Tensor {
        match &self.avail {
            Some(avail) => discrete_action_input(&self.actions, avail),
            None => self.actions.view([self.len, self.n * self.act_dim]),
        }
    }

    /// Bytes the tensors hold (a view counts once).
    #[cfg(test)]
    pub(crate) fn bytes(&self) -> usize {
        let mut v = vec![
            &self.obs,
            &self.next_obs,
            &self.actions,
            &self.team,
            &self.terminals,
            &self.episode_end,
        ];
        if let Some(i) = &self.individual {
            v.push(i);
        }
        let own = |t: &Tensor, base: &Tensor| t.data_ptr() != base.data_ptr();
        let mut total: usize = v.iter().map(|t| t.numel() * 4).sum();
        if own(&self.state, &self.obs) {
            total += self.state.numel() * 4 + self.next_state.numel() * 4;
        }
        total
    }

    /// The first index of a non-finite team reward, and its value.
    pub fn non_finite_team(&self) -> Option<(usize, f64)> {
        first_non_finite(&self.team)
    }

    /// Whether the team reward is the same in every transition.
    #[cfg(test)]
    pub(crate) fn team_is_constant(&self) -> bool {
        self.len > 0 && is_constant(&self.team)
    }

    /// Rows `idx` (an index tensor) of the joint state and action.
    pub fn rows(&self, idx: &Tensor) -> (Tensor, Tensor) {
        let action = match &self.avail {
            Some(avail) => discrete_action_input(&self.actions.index_select(0, idx), &avail.index_select(0, idx)),
            None => self.joint_action().index_select(0, idx),
        };
        (self.state.index_select(0, idx), action)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use macca_data::{ActionSpace, Arrays, Metric, ReferenceScores, ReturnStats, Returns, Tier};

    fn card(dims: Vec<usize>, state_dim: Option<usize>) -> Card {
        let n = dims.len();
        let zero = ReturnStats::of(&[]);
        Card {
            format: macca_data::FORMAT_NAME.into(),
            version: macca_data::FORMAT_VERSION,
            env: "test".into(),
            tier: Tier::Synthetic,
            seed: None,
            n_agents: n,
            obs_features: dims
                .iter()
                .map(|&d| (0..d).map(|k| format!("x{k}")).collect())
                .collect(),
            obs_dims: dims,
            action_space: ActionSpace {
                kind: "continuous".into(),
                dim: 1,
                low: -1.0,
                high: 1.0,
                n: None,
            },
            state_dim,
            episode_length: 2,
            transitions: 0,
            episodes: 0,
            team_reward: "test".into(),
            metric: Metric::Team,
            returns: Returns {
                metric: zero,
                team: zero,
            },
            reference_scores: ReferenceScores::default(),
            behaviour_policy: "test".into(),
            macca_version: "0".into(),
            true_parents: None,
            extra: Default::default(),
        }
    }

    fn values(t: &Tensor) -> Vec<f32> {
        Vec::<f32>::try_from(t.contiguous().view([-1])).unwrap()
    }

    #[test]
    fn the_joint_state_is_a_view_unless_padded() {
        // 3 transitions, 2 agents of 2 observation dimensions.
        let obs: Vec<f32> = (0..12).map(|v| v as f32).collect();
        let arrays = |obs: Vec<f32>| Arrays {
            next_obs: obs.iter().map(|v| v + 100.0).collect(),
            obs,
            actions: vec![0.5; 6],
            team_reward: vec![1.0, 2.0, 3.0],
            truncations: vec![0, 1, 1],
            ..Arrays::default()
        };
        let d = DatasetTensors::new(Dataset::from_arrays(card(vec![2, 2], None), arrays(obs.clone())));
        assert_eq!(d.state.data_ptr(), d.obs.data_ptr(), "a view of the observations");
        assert_eq!(values(&d.state), obs);
        assert_eq!(d.state.size(), vec![3, 4]);
        assert_eq!(values(&d.episode_end), vec![0.0, 1.0, 1.0]);
        assert_eq!(d.bytes(), (12 + 12 + 6 + 3 + 3 + 3) * 4);
        // Agent 1 sees one dimension: its second is padding, left out of the state.
        let mut padded = obs.clone();
        for t in 0..3 {
            padded[t * 4 + 3] = 0.0;
        }
        let d = DatasetTensors::new(Dataset::from_arrays(card(vec![2, 1], None), arrays(padded)));
        assert_ne!(d.state.data_ptr(), d.obs.data_ptr());
        assert_eq!(values(&d.state), vec![0.0, 1.0, 2.0, 4.0, 5.0, 6.0, 8.0, 9.0, 10.0]);
        assert_eq!(values(&d.next_state)[..3], [100.0, 101.0, 102.0]);
        assert_eq!(d.joint_action().size(), vec![3, 2]);
        assert!(!d.team_is_constant() && d.non_finite_team().is_none());
    }
}
