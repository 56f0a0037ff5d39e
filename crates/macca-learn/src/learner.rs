//! The learner a run trains: one algorithm's networks, dispatching an update
//! round to its file (`icql.rs`, `omar.rs`, `maicq.rs`).

use std::path::Path;

use macca_nn::checkpoint::{CheckpointError, PolicyMeta};
use tch::Tensor;

use crate::config::{Algo, RewardMode, TrainConfig};
use crate::data::{Batch, OfflineData};
use crate::maicq::Mixer;
use crate::plumbing::{ActorCritic, Terms};
use crate::{icql, maicq, omar};

/// What the training driver asks of an offline learner, whatever its action
/// space: an update round on a batch of its kind with the batch's rewards
/// (split in two, so that the reward source's work may run beside the part
/// that does not need it), its tensors for a checkpoint, and its policy to
/// save. How a learner is played in evaluation belongs to the batch kind
/// (`run::BatchKind`): the continuous actors, or a recurrent agent network
/// greedy over the available actions ([`crate::discrete::DiscretePolicy`]).
///
/// The continuous learners ([`Learner`]: I-CQL, OMAR, MA-ICQ on the particle
/// scenarios) learn from transitions `[N, B, ...]` ([`Batch`]) with rewards
/// `[N, B]`; the discrete ones of the SMAC maps learn from padded episodes
/// `[T, B, N, ...]` with a fill mask ([`macca_behaviour::discrete::EpisodeBatch`])
/// with rewards `[T, B, N]` ([`crate::rewards::RewardSource::episode_rewards`]).
pub trait OfflineLearner {
    /// The batch it learns from.
    type Batch;
    /// What the first part of an update round computed.
    type Part;
    /// The part of an update round on `b` that does not need its rewards; it
    /// changes no parameter.
    fn before_reward(&mut self, b: &Self::Batch) -> Self::Part;
    /// The rest of the round, on `b` and its rewards.
    fn after_reward(&mut self, part: Self::Part, b: &Self::Batch, rewards: &Tensor) -> Terms;
    /// One whole update round.
    fn update(&mut self, b: &Self::Batch, rewards: &Tensor) -> Terms {
        let part = self.before_reward(b);
        self.after_reward(part, b, rewards)
    }
    /// Every tensor a checkpoint keeps, by name.
    fn state(&self) -> Vec<(String, Tensor)>;
    /// Writes the policy it is evaluated with (the run's final `actors.safetensors`).
    fn save_policy(&self, path: &Path, meta: &PolicyMeta) -> Result<(), CheckpointError>;
}

/// What [`Learner::before_reward`] computed.
pub struct BeforeReward(Option<icql::CriticPart>);

/// An algorithm's networks.
pub struct Learner {
    pub cfg: TrainConfig,
    pub ac: ActorCritic,
    /// MA-ICQ on the team reward.
    pub mixer: Option<Mixer>,
}

impl Learner {
    pub fn new(cfg: &TrainConfig, data: &OfflineData) -> Learner {
        let ac = ActorCritic::new(cfg, data.n, data.obs_dim, data.act_dim);
        let mixer = (cfg.algo == Algo::Maicq && cfg.reward == RewardMode::Team)
            .then(|| Mixer::new(cfg, data.n, data.state_dim));
        Learner {
            cfg: cfg.clone(),
            ac,
            mixer,
        }
    }
}

impl OfflineLearner for Learner {
    type Batch = Batch;
    type Part = BeforeReward;

    /// The part of an update round on batch `b` that does not need its
    /// rewards (I-CQL and OMAR: the critics' loss without its TD term; MA-ICQ:
    /// none); it changes no parameter, so the rewards may be computed beside it.
    fn before_reward(&mut self, b: &Batch) -> BeforeReward {
        BeforeReward(match self.cfg.algo {
            Algo::Icql | Algo::Omar => Some(icql::critic_before_reward(&mut self.ac, &self.cfg, b)),
            // (The credit baselines are discrete only: `TrainConfig::validate` refuses them here.)
            _ => None,
        })
    }

    /// The rest of the update round on batch `b` and its rewards `r` `[N, B]`.
    fn after_reward(&mut self, part: BeforeReward, b: &Batch, r: &Tensor) -> Terms {
        match (self.cfg.algo, part.0) {
            (Algo::Icql, Some(p)) => icql::update(&mut self.ac, &self.cfg, b, p, r),
            (Algo::Omar, Some(p)) => omar::update(&mut self.ac, &self.cfg, b, p, r),
            (Algo::Maicq, None) => maicq::update(&mut self.ac, self.mixer.as_mut(), &self.cfg, b, r),
            _ => unreachable!("before_reward made the part of this learner"),
        }
    }

    fn state(&self) -> Vec<(String, Tensor)> {
        let mut v = self.ac.state();
        if let Some(m) = &self.mixer {
            v.extend(m.state());
        }
        v
    }
    fn save_policy(&self, path: &Path, meta: &PolicyMeta) -> Result<(), CheckpointError> {
        self.ac.actors.save(path, meta)
    }
}
