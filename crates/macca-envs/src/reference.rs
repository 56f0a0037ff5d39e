//! Reference trajectories recorded from the Python fork: the file format,
//! replaying its actions through macca's simulator, and the conformance check.
//!
//! The format is documented in `shared/reference/mpe/README.md`: per episode the
//! scenario name, the initial positions and velocities, the initial observations,
//! and per step every agent's action (prey included) with the resulting
//! observations, individual rewards, agent positions and velocities.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::batch::SingleEnv;
use crate::scenarios::Scenario;
use crate::EnvError;

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct ReferenceFile {
    #[serde(default)]
    pub source: String,
    #[serde(default)]
    pub float: String,
    pub episodes: Vec<Episode>,
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Episode {
    pub scenario: String,
    #[serde(default)]
    pub seed: i64,
    #[serde(default)]
    pub actions_kind: String,
    pub initial_state: InitialState,
    pub initial_obs: Vec<Vec<f64>>,
    pub steps: Vec<Step>,
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct InitialState {
    pub agents: Vec<AgentInit>,
    pub landmarks: Vec<LandmarkInit>,
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct AgentInit {
    pub p_pos: Vec<f64>,
    pub p_vel: Vec<f64>,
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct LandmarkInit {
    pub p_pos: Vec<f64>,
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Step {
    pub actions: Vec<Vec<f64>>,
    pub obs: Vec<Vec<f64>>,
    pub rewards: Vec<f64>,
    pub agent_pos: Vec<Vec<f64>>,
    pub agent_vel: Vec<Vec<f64>>,
}

/// The outcome of checking one episode.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct EpisodeCheck {
    pub index: usize,
    pub scenario: String,
    pub seed: i64,
    pub actions_kind: String,
    /// Largest absolute difference over observations, rewards, positions and velocities.
    pub max_abs_error: f64,
    /// Where the largest difference is, e.g. `steps[12].obs[1][5]`.
    pub worst: String,
    pub passed: bool,
}

impl ReferenceFile {
    /// Reads and parses a reference file; the error names the file and the problem.
    pub fn load(path: &Path) -> Result<Self, EnvError> {
        let bytes = std::fs::read(path).map_err(|source| EnvError::Io {
            path: path.display().to_string(),
            source,
        })?;
        serde_json::from_slice(&bytes).map_err(|e| EnvError::Reference {
            path: path.display().to_string(),
            msg: format!("not a valid reference file: {e}"),
        })
    }

    /// The file's JSON text (written by the caller).
    pub fn to_json(&self) -> Vec<u8> {
        serde_json::to_vec(self).expect("a reference file serialises")
    }
}

fn bad(path: String, msg: String) -> EnvError {
    EnvError::Reference { path, msg }
}

fn expect_len<T>(v: &[T], n: usize, path: impl FnOnce() -> String, what: &str) -> Result<(), EnvError> {
    if v.len() != n {
        return Err(bad(path(), format!("expected {n} {what}, got {}", v.len())));
    }
    Ok(())
}

fn expect_vec2(v: &[f64], path: impl Fn() -> String) -> Result<[f64; 2], EnvError> {
    expect_len(v, 2, &path, "values")?;
    if !v.iter().all(|x| x.is_finite()) {
        return Err(bad(path(), "values must be finite".into()));
    }
    Ok([v[0], v[1]])
}

fn expect_matrix(m: &[Vec<f64>], dims: &[usize], path: &str, what: &str) -> Result<(), EnvError> {
    expect_len(m, dims.len(), || path.to_string(), "agents")?;
    for (i, (row, &d)) in m.iter().zip(dims).enumerate() {
        expect_len(row, d, || format!("{path}[{i}]"), what)?;
    }
    Ok(())
}

/// Validates an episode's shapes against its scenario, which it returns.
fn validate(k: usize, ep: &Episode) -> Result<Scenario, EnvError> {
    let at = format!("episodes[{k}]");
    let n = ep.initial_state.agents.len();
    let scenario =
        Scenario::from_reference_name(&ep.scenario, n).map_err(|e| bad(format!("{at}.scenario"), e.to_string()))?;
    let dims = scenario.obs_dims();
    expect_len(
        &ep.initial_state.landmarks,
        scenario.layout().n_landmarks(),
        || format!("{at}.initial_state.landmarks"),
        "landmarks",
    )?;
    for (i, a) in ep.initial_state.agents.iter().enumerate() {
        expect_vec2(&a.p_pos, || format!("{at}.initial_state.agents[{i}].p_pos"))?;
        expect_vec2(&a.p_vel, || format!("{at}.initial_state.agents[{i}].p_vel"))?;
    }
    for (i, l) in ep.initial_state.landmarks.iter().enumerate() {
        expect_vec2(&l.p_pos, || format!("{at}.initial_state.landmarks[{i}].p_pos"))?;
    }
    expect_matrix(
        &ep.initial_obs,
        &dims,
        &format!("{at}.initial_obs"),
        "observation values",
    )?;
    for (t, s) in ep.steps.iter().enumerate() {
        let st = format!("{at}.steps[{t}]");
        expect_len(&s.actions, n, || format!("{st}.actions"), "actions (one per agent)")?;
        for (i, a) in s.actions.iter().enumerate() {
            expect_vec2(a, || format!("{st}.actions[{i}]"))?;
        }
        expect_matrix(&s.obs, &dims, &format!("{st}.obs"), "observation values")?;
        expect_len(&s.rewards, n, || format!("{st}.rewards"), "rewards (one per agent)")?;
        expect_matrix(&s.agent_pos, &vec![2; n], &format!("{st}.agent_pos"), "values")?;
        expect_matrix(&s.agent_vel, &vec![2; n], &format!("{st}.agent_vel"), "values")?;
    }
    Ok(scenario)
}

/// Runs an episode's initial state and actions through macca's simulator and
/// returns the episode as macca produces it (same format).
fn simulate(scenario: Scenario, ep: &Episode) -> Result<Episode, EnvError> {
    let mut env = SingleEnv::new(scenario);
    let mut pos: Vec<[f64; 2]> = ep
        .initial_state
        .agents
        .iter()
        .map(|a| [a.p_pos[0], a.p_pos[1]])
        .collect();
    let mut vel: Vec<[f64; 2]> = ep
        .initial_state
        .agents
        .iter()
        .map(|a| [a.p_vel[0], a.p_vel[1]])
        .collect();
    for l in &ep.initial_state.landmarks {
        pos.push([l.p_pos[0], l.p_pos[1]]);
        vel.push([0.0, 0.0]);
    }
    env.set_state(&pos, &vel);
    let initial_obs = env.observations();
    let mut steps = Vec::with_capacity(ep.steps.len());
    let mut actions = Vec::new();
    for s in &ep.steps {
        actions.clear();
        actions.extend(s.actions.iter().flat_map(|a| [a[0] as f32, a[1] as f32]));
        env.step(&actions)?;
        let (rewards, _) = env.rewards();
        let (p, v) = env.agent_states();
        steps.push(Step {
            actions: s.actions.clone(),
            obs: env.observations(),
            rewards,
            agent_pos: p.iter().map(|x| x.to_vec()).collect(),
            agent_vel: v.iter().map(|x| x.to_vec()).collect(),
        });
    }
    Ok(Episode {
        scenario: ep.scenario.clone(),
        seed: ep.seed,
        actions_kind: ep.actions_kind.clone(),
        initial_state: ep.initial_state.clone(),
        initial_obs,
        steps,
    })
}

/// Largest absolute difference and where it is.
struct MaxErr {
    err: f64,
    at: String,
}

impl MaxErr {
    fn visit(&mut self, ours: &[f64], theirs: &[f64], at: impl Fn(usize) -> String) {
        for (i, (a, b)) in ours.iter().zip(theirs).enumerate() {
            let d = (a - b).abs();
            let d = if d.is_nan() { f64::INFINITY } else { d };
            if d > self.err || (self.at.is_empty() && d >= self.err) {
                self.err = d;
                self.at = at(i);
            }
        }
    }
    fn visit_rows(&mut self, ours: &[Vec<f64>], theirs: &[Vec<f64>], name: &str) {
        for (r, (a, b)) in ours.iter().zip(theirs).enumerate() {
            self.visit(a, b, |i| format!("{name}[{r}][{i}]"));
        }
    }
}

/// Replays every episode's actions through macca's simulator.
pub fn replay(file: &ReferenceFile) -> Result<ReferenceFile, EnvError> {
    replay_with(file, |s| s)
}

/// Replays every episode's actions through `variant` of its scenario (e.g. the
/// credit variant of `simple_tag`, whose physics and observations are the fork's
/// and whose rewards are not).
pub fn replay_with(file: &ReferenceFile, variant: impl Fn(Scenario) -> Scenario) -> Result<ReferenceFile, EnvError> {
    let episodes = file
        .episodes
        .iter()
        .enumerate()
        .map(|(k, ep)| simulate(variant(validate(k, ep)?), ep))
        .collect::<Result<Vec<_>, _>>()?;
    Ok(ReferenceFile {
        source: format!(
            "macca {} (Rust port of the OMAR fork's particle environments)",
            env!("CARGO_PKG_VERSION")
        ),
        float: file.float.clone(),
        episodes,
    })
}

/// Checks every episode against macca's simulator with absolute tolerance `tol`.
/// Shape errors in the file are returned as errors before anything is simulated.
pub fn check(file: &ReferenceFile, tol: f64) -> Result<Vec<EpisodeCheck>, EnvError> {
    let scenarios = file
        .episodes
        .iter()
        .enumerate()
        .map(|(k, ep)| validate(k, ep))
        .collect::<Result<Vec<_>, _>>()?;
    let mut out = Vec::with_capacity(scenarios.len());
    for (k, (scenario, ep)) in scenarios.into_iter().zip(&file.episodes).enumerate() {
        let ours = simulate(scenario, ep)?;
        let mut m = MaxErr {
            err: 0.0,
            at: String::new(),
        };
        m.visit_rows(&ours.initial_obs, &ep.initial_obs, "initial_obs");
        for (t, (a, b)) in ours.steps.iter().zip(&ep.steps).enumerate() {
            m.visit_rows(&a.obs, &b.obs, &format!("steps[{t}].obs"));
            m.visit(&a.rewards, &b.rewards, |i| format!("steps[{t}].rewards[{i}]"));
            m.visit_rows(&a.agent_pos, &b.agent_pos, &format!("steps[{t}].agent_pos"));
            m.visit_rows(&a.agent_vel, &b.agent_vel, &format!("steps[{t}].agent_vel"));
        }
        out.push(EpisodeCheck {
            index: k,
            scenario: ep.scenario.clone(),
            seed: ep.seed,
            actions_kind: ep.actions_kind.clone(),
            max_abs_error: m.err,
            worst: m.at,
            passed: m.err <= tol,
        });
    }
    Ok(out)
}
