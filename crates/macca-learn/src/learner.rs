//! The learner a run trains: one algorithm's networks, dispatching an update
//! round to its file (`icql.rs`, `omar.rs`, `maicq.rs`).

use tch::Tensor;

use crate::config::{Algo, RewardMode, TrainConfig};
use crate::data::{Batch, OfflineData};
use crate::maicq::Mixer;
use crate::plumbing::{ActorCritic, Terms};
use crate::{icql, maicq, omar};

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

    /// One update round of every agent on rewards `r` `[N, B]`.
    pub fn update(&mut self, b: &Batch, r: &Tensor) -> Terms {
        match self.cfg.algo {
            Algo::Icql => icql::update(&mut self.ac, &self.cfg, b, r),
            Algo::Omar => omar::update(&mut self.ac, &self.cfg, b, r),
            Algo::Maicq => maicq::update(&mut self.ac, self.mixer.as_mut(), &self.cfg, b, r),
        }
    }

    pub fn state(&self) -> Vec<(String, Tensor)> {
        let mut v = self.ac.state();
        if let Some(m) = &self.mixer {
            v.extend(m.state());
        }
        v
    }
}
