//! The discrete half: learners on the SMAC maps' datasets, over padded
//! episode batches (`macca_behaviour::discrete::EpisodeBatch`) with their
//! available-action masks. [`EpisodeData`] is the dataset as episodes and the
//! batch kind the driver samples; each algorithm is one file ([`icql`], [`omar`]).

pub mod icql;
pub mod omar;

use macca_behaviour::discrete::{sample_without_replacement, EpisodeBatch};
use macca_data::smac::{dataset_episodes, Episode};
use macca_data::{Card, Dataset};
use macca_envs::smac::SmacMap;
use macca_envs::Rng;
use macca_nn::qnets::RnnAgent;

use crate::LearnError;

/// The stream salt of round `k`'s episode draw.
const BATCH_SALT: u64 = 0xEB47_C400;

/// A SMAC dataset as the episodes a discrete learner samples.
pub struct EpisodeData {
    pub card: Card,
    pub map: SmacMap,
    pub episodes: Vec<Episode>,
    /// Agents, observation width, actions and state width.
    pub n: usize,
    pub obs: usize,
    pub actions: usize,
    pub state: usize,
    /// Whether the episodes hold each agent's own reward (the simulator's credit).
    pub has_individual: bool,
}

impl EpisodeData {
    /// The episodes of `ds`, a discrete dataset of one of the SMAC maps.
    pub fn new(ds: &Dataset) -> Result<EpisodeData, LearnError> {
        let card = ds.card.clone();
        let map = SmacMap::parse(&card.env).map_err(|e| {
            LearnError::BadInput(format!(
                "dataset card: env '{}': {e} (the discrete learners evaluate on a SMAC map)",
                card.env
            ))
        })?;
        let info = map.info();
        let actions = card.action_space.n_discrete().unwrap_or(0);
        if (ds.n_agents(), ds.obs_width(), actions) != (info.n_agents, info.obs_size, info.n_actions) {
            return Err(LearnError::BadInput(format!(
                "dataset card: {} agents, observations of {} and {actions} actions, but {} has {}, {} and {}",
                ds.n_agents(),
                ds.obs_width(),
                card.env,
                info.n_agents,
                info.obs_size,
                info.n_actions
            )));
        }
        let episodes = dataset_episodes(ds)?;
        let has_individual = episodes.iter().all(|e| !e.credit.is_empty());
        Ok(EpisodeData {
            map,
            n: info.n_agents,
            obs: info.obs_size,
            actions: info.n_actions,
            state: info.state_size,
            has_individual,
            episodes,
            card,
        })
    }

    /// Round `k`'s batch of `size` episodes, drawn without replacement from
    /// the stream of `seed` and `k` (so a resumed run draws what it would have).
    pub fn sample(&self, size: usize, seed: u64, k: usize) -> EpisodeBatch {
        let mut rng = Rng::new(seed, BATCH_SALT ^ k as u64);
        let size = size.min(self.episodes.len());
        let idx = sample_without_replacement(self.episodes.len(), size, &mut rng);
        let eps: Vec<&Episode> = idx.iter().map(|&i| &self.episodes[i]).collect();
        EpisodeBatch::of(&eps, self.n, self.obs, self.actions, self.state)
    }
}

/// What the driver asks of a discrete learner beyond `OfflineLearner`: the
/// recurrent network it plays with (greedy over the available actions of its
/// outputs: Q values, or a policy's logits).
pub trait DiscretePolicy {
    fn agent(&self) -> &RnnAgent;
}
