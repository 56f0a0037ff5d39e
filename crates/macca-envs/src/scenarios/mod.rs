//! The scenarios of the OMAR fork, and the `Scenario` enum that names them.

mod spread;
mod tag;
mod world;

pub use spread::Spread;
pub use tag::Tag;
pub use world::WorldScn;

use crate::core::{Layout, State, StateMut};
use crate::rng::Rng;
use crate::{EnvError, EnvId};

/// Number type observations are written in (f64 for conformance, f32 for learners).
pub(crate) trait Real: Copy + Default + Send + Sync + 'static {
    fn from_f64(v: f64) -> Self;
}
impl Real for f64 {
    #[inline]
    fn from_f64(v: f64) -> Self {
        v
    }
}
impl Real for f32 {
    #[inline]
    fn from_f64(v: f64) -> Self {
        v as f32
    }
}

/// Writes values into an observation slice in order.
pub(crate) struct ObsWriter<'a, R> {
    out: &'a mut [R],
    k: usize,
}
impl<'a, R: Real> ObsWriter<'a, R> {
    #[inline]
    pub(crate) fn new(out: &'a mut [R]) -> Self {
        ObsWriter { out, k: 0 }
    }
    #[inline]
    pub(crate) fn push(&mut self, v: f64) {
        self.out[self.k] = R::from_f64(v);
        self.k += 1;
    }
    #[inline]
    pub(crate) fn push2(&mut self, a: f64, b: f64) {
        self.push(a);
        self.push(b);
    }
}

/// What every scenario provides on top of the shared physics.
pub(crate) trait Rules: Send + Sync {
    fn layout(&self) -> &Layout;
    /// Observation size of every agent (controlled agents first).
    fn obs_dims(&self) -> Vec<usize>;
    /// Feature names of agent `agent`'s observation.
    fn feature_names(&self, agent: usize) -> Vec<String>;
    /// Draws a fresh initial state.
    fn reset(&self, rng: &mut Rng, st: &mut StateMut<'_>);
    /// Writes agent `agent`'s observation (exactly `obs_dims()[agent]` values).
    fn observe<R: Real>(&self, st: State<'_>, agent: usize, out: &mut [R]);
    /// Individual reward of every agent (NaN where the scenario has none), and
    /// the team reward of the controlled agents.
    fn rewards(&self, st: State<'_>, out: &mut [f64]) -> f64;
}

/// Which environment, with its options.
#[derive(Clone, Debug, PartialEq)]
pub enum Scenario {
    Spread(Spread),
    Tag(Tag),
    World(WorldScn),
}

/// Static description of a scenario, for users and dataset cards.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct ScenarioInfo {
    pub id: String,
    pub reference_name: String,
    pub n_agents: usize,
    pub n_controlled: usize,
    pub obs_dims: Vec<usize>,
    pub action_dim: usize,
    pub action_low: f32,
    pub action_high: f32,
    pub episode_length: usize,
    pub has_individual_rewards: bool,
    pub team_reward: String,
    pub feature_names: Vec<Vec<String>>,
}

/// Every scenario's episodes last this many steps.
pub const EPISODE_LENGTH: usize = 25;

macro_rules! dispatch {
    ($self:expr, $s:ident => $body:expr) => {
        match $self {
            Scenario::Spread($s) => $body,
            Scenario::Tag($s) => $body,
            Scenario::World($s) => $body,
        }
    };
}
pub(crate) use dispatch;

impl Scenario {
    /// The built-in environment `id` with its defaults.
    pub fn new(id: EnvId) -> Self {
        match id {
            EnvId::Cn => Scenario::Spread(Spread::new(3, None).expect("3 agents")),
            EnvId::CnSparse => Scenario::Spread(Spread::new(3, Some(0.1)).expect("3 agents")),
            EnvId::Pp => Scenario::Tag(Tag::new()),
            EnvId::World => Scenario::World(WorldScn::new()),
            EnvId::PpCredit => Scenario::Tag(Tag::with_credit(true)),
            EnvId::WorldCredit => Scenario::World(WorldScn::with_credit(true)),
        }
    }

    /// Builds a scenario from its id (`cn`, `cn-sparse`, `pp`, `pp-credit`, `world`,
    /// `world-credit`) with defaults.
    pub fn from_id(id: &str) -> Result<Self, EnvError> {
        Ok(Scenario::new(EnvId::parse(id)?))
    }

    /// Builds the scenario a reference file names (`simple_spread`, `simple_tag`,
    /// `simple_world`), for `n_agents` agents in total (prey included).
    pub(crate) fn from_reference_name(name: &str, n_agents: usize) -> Result<Self, EnvError> {
        match name {
            "simple_spread" => Ok(Scenario::Spread(Spread::new(n_agents, None)?)),
            "simple_tag" | "simple_world" => {
                let s = if name == "simple_tag" {
                    Scenario::Tag(Tag::new())
                } else {
                    Scenario::World(WorldScn::new())
                };
                if n_agents != s.n_agents() {
                    return Err(EnvError::Invalid(format!(
                        "{name} has {} agents, got {n_agents}",
                        s.n_agents()
                    )));
                }
                Ok(s)
            }
            other => Err(EnvError::UnknownScenario(other.to_string())),
        }
    }

    pub fn env_id(&self) -> EnvId {
        match self {
            Scenario::Spread(s) if s.sparse_threshold().is_some() => EnvId::CnSparse,
            Scenario::Spread(_) => EnvId::Cn,
            Scenario::Tag(s) if s.credit() => EnvId::PpCredit,
            Scenario::Tag(_) => EnvId::Pp,
            Scenario::World(s) if s.credit() => EnvId::WorldCredit,
            Scenario::World(_) => EnvId::World,
        }
    }

    pub(crate) fn id(&self) -> &'static str {
        self.env_id().as_str()
    }

    /// The name of the fork's scenario file this one ports.
    pub(crate) fn reference_name(&self) -> &'static str {
        match self {
            Scenario::Spread(_) => "simple_spread",
            Scenario::Tag(_) => "simple_tag",
            Scenario::World(_) => "simple_world",
        }
    }

    pub fn layout(&self) -> &Layout {
        dispatch!(self, s => s.layout())
    }
    /// All agents, controlled first, then those driven by the environment's own policy.
    pub fn n_agents(&self) -> usize {
        self.layout().n_agents()
    }
    /// Agents controlled by the caller (predators in `pp` and `world`).
    pub fn n_controlled(&self) -> usize {
        match self {
            Scenario::Spread(s) => s.n_agents(),
            Scenario::Tag(_) | Scenario::World(_) => 3,
        }
    }
    pub fn obs_dims(&self) -> Vec<usize> {
        dispatch!(self, s => s.obs_dims())
    }
    pub(crate) fn feature_names(&self, agent: usize) -> Vec<String> {
        dispatch!(self, s => s.feature_names(agent))
    }
    pub fn has_individual_rewards(&self) -> bool {
        !matches!(self, Scenario::Spread(s) if s.sparse_threshold().is_some())
    }

    /// The per-step evaluation metric: `cn` the mean individual reward of the
    /// agents, `cn-sparse` the team reward, `pp`/`world` predator 0's reward, and
    /// `pp-credit`/`world-credit` the team reward (the same number as `pp`'s and
    /// `world`'s: their team reward is the fork's shared predator reward).
    pub fn metric_step(&self, individual: &[f64], team: f64) -> f64 {
        match self {
            Scenario::Spread(s) if s.sparse_threshold().is_some() => team,
            Scenario::Spread(s) => individual[..s.n_agents()].iter().sum::<f64>() / s.n_agents() as f64,
            Scenario::Tag(s) if s.credit() => team,
            Scenario::World(s) if s.credit() => team,
            Scenario::Tag(_) | Scenario::World(_) => individual[0],
        }
    }

    pub fn info(&self) -> ScenarioInfo {
        let team_reward = match self {
            Scenario::Spread(s) => match s.sparse_threshold() {
                Some(h) => {
                    format!("1 when the agents cover distinct landmarks one-to-one, each closer than {h}, else 0")
                }
                None => "sum of the agents' individual rewards".to_string(),
            },
            _ if self.env_id().is_credit() => {
                let catch = if matches!(self, Scenario::Tag(_)) { 10 } else { 5 };
                format!(
                    "sum of the predators' own rewards: predator i earns -0.1 x its own distance to the prey, \
                     plus {catch} when it touches the prey itself (the fork's shared predator reward, \
                     summed in the fork's order)"
                )
            }
            _ => "sum of the predators' individual rewards".to_string(),
        };
        ScenarioInfo {
            id: self.id().to_string(),
            reference_name: self.reference_name().to_string(),
            n_agents: self.n_agents(),
            n_controlled: self.n_controlled(),
            obs_dims: self.obs_dims(),
            action_dim: 2,
            action_low: -1.0,
            action_high: 1.0,
            episode_length: EPISODE_LENGTH,
            has_individual_rewards: self.has_individual_rewards(),
            team_reward,
            feature_names: (0..self.n_agents()).map(|i| self.feature_names(i)).collect(),
        }
    }

    /// Names of the joint-state dimensions of the controlled agents: the
    /// concatenation of their observations, each name prefixed `agent{i}.`.
    pub fn joint_state_features(&self) -> Vec<String> {
        (0..self.n_controlled())
            .flat_map(|i| self.feature_names(i).into_iter().map(move |f| format!("agent{i}.{f}")))
            .collect()
    }

    /// The joint-state dimensions each controlled agent's individual reward is a
    /// function of, where the scenario says: in `pp-credit` and `world-credit`,
    /// predator i's own offset to the prey (`agent{i}.other3.dx/dy`). The same
    /// offset can also be computed from other agents' features (predator j's
    /// offsets to the prey and to predator i), so these parents are one exact
    /// choice among several. None elsewhere.
    pub fn reward_state_parents(&self) -> Option<Vec<Vec<usize>>> {
        if !self.env_id().is_credit() {
            return None;
        }
        let names = self.joint_state_features();
        let at = |f: String| {
            names
                .iter()
                .position(|n| *n == f)
                .expect("the prey offset is a feature")
        };
        Some(
            (0..self.n_controlled())
                .map(|i| vec![at(format!("agent{i}.other3.dx")), at(format!("agent{i}.other3.dy"))])
                .collect(),
        )
    }

    /// Names of the joint-action dimensions of the controlled agents.
    pub fn joint_action_features(&self) -> Vec<String> {
        (0..self.n_controlled())
            .flat_map(|i| [format!("agent{i}.act.x"), format!("agent{i}.act.y")])
            .collect()
    }
}

/// numpy-style `dist < size_a + size_b` between entities.
#[inline]
pub(crate) fn is_collision(layout: &Layout, st: &State<'_>, i: usize, j: usize) -> bool {
    let e = layout.entities();
    st.dist(i, j) < e[i].size + e[j].size
}

/// The prey's boundary penalty of simple_tag and simple_world.
#[inline]
pub(crate) fn bound(x: f64) -> f64 {
    if x < 0.9 {
        0.0
    } else if x < 1.0 {
        (x - 0.9) * 10.0
    } else {
        (2.0 * x - 2.0).exp().min(10.0)
    }
}
