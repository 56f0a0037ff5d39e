//! Synthetic datasets with known causal parents (the ground-truth benchmark).
//!
//! Every task has `N = 3` agents, 6 observation dimensions per agent (`x0` ..
//! `x5`, so `D_s = 18`) and 2-d actions (`D_a = 6`); observations and actions
//! are i.i.d. uniform in [-1, 1] at every step (episodes of 25 steps, each
//! ending in a truncation; `next_obs` is the next step's draw). Each agent's
//! individual reward is a known function of a few parent dimensions plus
//! Gaussian noise; every other dimension is a distractor. With `S(i, k)` the
//! joint-state index `6 i + k` and `A(i, k)` the joint-action index `2 i + k`:
//!
//! | task | rewards (`x_p`, `x_q`: own observation parents; `u`: own action parent) |
//! |---|---|
//! | `linear` | `r_i = (x_p - 0.8 x_q + 1) u`: linear in every parent (bilinear) |
//! | `nonlinear` | `r_i = tanh(2 u) (sin(2.5 x_p) + exp(0.6 x_q)) + 0.5 (u^2 - 1/3)` |
//! | `interaction` | agent 0's reward depends on agent 1's `x5`, agent 1's on agent 2's `x5` (see [`SynthTask::formula`]) |
//! | `nonadditive` | team reward `max_i f_i + noise` with the `nonlinear` `f_i`; no individual rewards |
//!
//! For the additive tasks the team reward is the sum of the individual
//! rewards (noise included) and `individual_rewards` is written; the card's
//! `true_parents` lists each agent's parents and `extra` the formulas.
//!
//! What a team reward can identify, and why the tasks look like this: a
//! reward part can be moved from one agent to another that sees the same
//! dimensions without changing any team reward, and with masks over the joint
//! state every agent sees every dimension. Two things pin the split down:
//! sparsity (moving a part must cost causal edges) and the own-action prior
//! (`own_actions`, on by default: agent `i`'s action mask covers only its own
//! action). Every individual reward here is therefore *non-separable* in its
//! parents (no sum of functions of disjoint groups of them) and tied to the
//! agent's own action, with zero mean over it, so that no part of it depends on
//! the state alone; the sparsest decomposition that respects the own-action
//! prior is then the true one, up to constant offsets summing to zero (which
//! `eval` forgives, as it forgives relabelled agents). A part that depends on
//! the state alone can be credited to any agent that observes its dimensions
//! for one extra edge, which the L1 term penalises only weakly; on such data
//! per-agent errors are not a failure of structure recovery (the union F1
//! still measures that).

use macca_data::{
    ActionSpace, Arrays, Card, Dataset, Metric, Tier, TrueParents, FORMAT_NAME, FORMAT_VERSION, MACCA_VERSION,
};
use macca_envs::Rng;
use serde_json::{json, Map, Value};

use crate::CausalError;

/// Agents of every synthetic task.
pub(crate) const SYNTH_AGENTS: usize = 3;
/// Observation dimensions per agent.
pub(crate) const SYNTH_OBS: usize = 6;
/// Action dimensions per agent.
pub(crate) const SYNTH_ACT: usize = 2;
/// Steps per episode.
pub(crate) const SYNTH_EPISODE: usize = 25;
/// Default standard deviation of each individual reward's noise (of the team
/// reward's noise for `nonadditive`).
pub const SYNTH_NOISE: f64 = 0.1;

/// A synthetic task.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SynthTask {
    Linear,
    Nonlinear,
    Interaction,
    Nonadditive,
}

const fn s(i: usize, k: usize) -> usize {
    SYNTH_OBS * i + k
}

const fn a(i: usize, k: usize) -> usize {
    SYNTH_ACT * i + k
}

/// Own-observation parents `(p, q)` and action parent `u` of each agent (the
/// `linear` and `nonlinear` tasks).
const OWN: [(usize, usize, usize); 3] = [
    (s(0, 0), s(0, 1), a(0, 0)),
    (s(1, 2), s(1, 3), a(1, 1)),
    (s(2, 4), s(2, 0), a(2, 0)),
];

fn linear_f(x: &[f64], u: &[f64], i: usize) -> f64 {
    let (p, q, w) = OWN[i];
    (x[p] - 0.8 * x[q] + 1.0) * u[w]
}

fn nonlinear_f(x: &[f64], u: &[f64], i: usize) -> f64 {
    let (p, q, w) = OWN[i];
    (2.0 * u[w]).tanh() * ((2.5 * x[p]).sin() + (0.6 * x[q]).exp()) + 0.5 * (u[w] * u[w] - 1.0 / 3.0)
}

impl SynthTask {
    pub const ALL: [SynthTask; 4] = [
        SynthTask::Linear,
        SynthTask::Nonlinear,
        SynthTask::Interaction,
        SynthTask::Nonadditive,
    ];

    pub fn name(self) -> &'static str {
        match self {
            SynthTask::Linear => "linear",
            SynthTask::Nonlinear => "nonlinear",
            SynthTask::Interaction => "interaction",
            SynthTask::Nonadditive => "nonadditive",
        }
    }

    /// Parses a task name; the error lists the tasks.
    pub fn from_name(name: &str) -> Result<SynthTask, CausalError> {
        SynthTask::ALL.into_iter().find(|t| t.name() == name).ok_or_else(|| {
            CausalError::BadInput(format!(
                "--task: unknown synthetic task '{name}' (expected one of: {})",
                SynthTask::ALL.map(|t| t.name()).join(", ")
            ))
        })
    }

    /// Whether the team reward is the sum of written individual rewards.
    pub(crate) fn additive(self) -> bool {
        self != SynthTask::Nonadditive
    }

    /// The reward formulas, in words (recorded in the card's `extra`).
    pub(crate) fn formula(self) -> String {
        const PARENTS: &str =
            "(x_p, x_q, u) = agent0 (x0, x1, act.x), agent1 (x2, x3, act.y), agent2 (x4, x0, act.x) of the agent's own \
             observation and action";
        match self {
            SynthTask::Linear => {
                format!("r_i = (x_p - 0.8 x_q + 1) u + noise; {PARENTS}")
            }
            SynthTask::Nonlinear => {
                format!("r_i = tanh(2 u) (sin(2.5 x_p) + exp(0.6 x_q)) + 0.5 (u^2 - 1/3) + noise; {PARENTS}")
            }
            SynthTask::Interaction => "r_0 = (agent0.x0 - 0.8 agent0.x1 + 1.2 agent1.x5 + 1) agent0.act.x; \
                 r_1 = tanh(2 agent1.act.y) (sin(2.5 agent1.x2) + exp(0.6 agent1.x3) + 1.2 agent2.x5); \
                 r_2 = (agent2.x4 + 0.8 agent2.x1 + 1) agent2.act.x; each + noise"
                .into(),
            SynthTask::Nonadditive => {
                "R = max_i f_i + noise with f_i = tanh(2 u) (sin(2.5 x_p) + exp(0.6 x_q)) + 0.5 (u^2 - 1/3), \
                 (x_p, x_q, u) = \
                 agent0 (x0, x1, act.x), agent1 (x2, x3, act.y), agent2 (x4, x0, act.x); no individual rewards"
                    .into()
            }
        }
    }

    /// The parents of each agent's reward (of `f_i` for `nonadditive`).
    pub(crate) fn true_parents(self) -> TrueParents {
        match self {
            SynthTask::Linear | SynthTask::Nonlinear | SynthTask::Nonadditive => TrueParents {
                state: OWN.iter().map(|&(p, q, _)| vec![p, q]).collect(),
                action: OWN.iter().map(|&(_, _, u)| vec![u]).collect(),
            },
            SynthTask::Interaction => TrueParents {
                state: vec![
                    vec![s(0, 0), s(0, 1), s(1, 5)],
                    vec![s(1, 2), s(1, 3), s(2, 5)],
                    vec![s(2, 4), s(2, 1)],
                ],
                action: vec![vec![a(0, 0)], vec![a(1, 1)], vec![a(2, 0)]],
            },
        }
    }

    /// Noise-free rewards: `N` individual rewards, or for `nonadditive` the
    /// team reward in slot 0.
    fn rewards(self, x: &[f64], u: &[f64]) -> [f64; SYNTH_AGENTS] {
        match self {
            SynthTask::Linear => [linear_f(x, u, 0), linear_f(x, u, 1), linear_f(x, u, 2)],
            SynthTask::Nonlinear => [nonlinear_f(x, u, 0), nonlinear_f(x, u, 1), nonlinear_f(x, u, 2)],
            SynthTask::Interaction => [
                (x[s(0, 0)] - 0.8 * x[s(0, 1)] + 1.2 * x[s(1, 5)] + 1.0) * u[a(0, 0)],
                (2.0 * u[a(1, 1)]).tanh() * ((2.5 * x[s(1, 2)]).sin() + (0.6 * x[s(1, 3)]).exp() + 1.2 * x[s(2, 5)]),
                (x[s(2, 4)] + 0.8 * x[s(2, 1)] + 1.0) * u[a(2, 0)],
            ],
            SynthTask::Nonadditive => {
                let m = (0..SYNTH_AGENTS)
                    .map(|i| nonlinear_f(x, u, i))
                    .fold(f64::NEG_INFINITY, f64::max);
                [m, 0.0, 0.0]
            }
        }
    }
}

/// A dataset of `task` with at least `transitions` transitions (whole
/// episodes of 25 steps), reward noise of standard deviation `noise`, drawn
/// from `seed`. The dataset validates against macca's format.
pub fn synth(task: SynthTask, transitions: usize, seed: u64, noise: f64) -> Result<Dataset, CausalError> {
    if transitions == 0 {
        return Err(CausalError::BadInput("--transitions: expected at least 1".into()));
    }
    if !(noise.is_finite() && noise >= 0.0) {
        return Err(CausalError::BadInput(format!(
            "--noise: expected a finite number >= 0, got {noise}"
        )));
    }
    let (n, o, d) = (SYNTH_AGENTS, SYNTH_OBS, SYNTH_ACT);
    let episodes = transitions.div_ceil(SYNTH_EPISODE);
    let t = episodes * SYNTH_EPISODE;
    let ds = n * o;
    let mut rng = Rng::new(seed, 0x5ee0 + task as u64);
    let mut draw = |len: usize| -> Vec<f64> { (0..len).map(|_| rng.uniform(-1.0, 1.0)).collect() };
    let mut obs = Vec::with_capacity(t * ds);
    let mut next_obs = Vec::with_capacity(t * ds);
    let mut actions = Vec::with_capacity(t * n * d);
    let mut clean = Vec::with_capacity(t);
    for _ in 0..episodes {
        let states: Vec<Vec<f64>> = (0..=SYNTH_EPISODE).map(|_| draw(ds)).collect();
        for k in 0..SYNTH_EPISODE {
            let u = draw(n * d);
            clean.push(task.rewards(&states[k], &u));
            obs.extend(states[k].iter().map(|&v| v as f32));
            next_obs.extend(states[k + 1].iter().map(|&v| v as f32));
            actions.extend(u.iter().map(|&v| v as f32));
        }
    }
    let mut noise_rng = Rng::new(seed, 0x9015e + task as u64);
    let (team_reward, individual_rewards) = if task.additive() {
        let mut ind = Vec::with_capacity(t * n);
        let mut team = Vec::with_capacity(t);
        for r in &clean {
            let mut sum = 0f32;
            for &v in r {
                let v = (v + noise * noise_rng.normal()) as f32;
                ind.push(v);
                sum += v;
            }
            team.push(sum);
        }
        (team, Some(ind))
    } else {
        let team = clean
            .iter()
            .map(|r| (r[0] + noise * noise_rng.normal()) as f32)
            .collect();
        (team, None)
    };
    let mut truncations = vec![0u8; t];
    for e in 0..episodes {
        truncations[(e + 1) * SYNTH_EPISODE - 1] = 1;
    }
    let mut extra = Map::new();
    extra.insert("task".into(), Value::from(task.name()));
    extra.insert("reward".into(), Value::from(task.formula()));
    extra.insert("noise_std".into(), json!(noise));
    extra.insert(
        "distribution".into(),
        Value::from("observations and actions i.i.d. uniform in [-1, 1] at every step"),
    );
    let card = synthetic_card(
        &format!("synth-{}", task.name()),
        seed,
        (n, o, d),
        (t, episodes),
        if task.additive() {
            ("sum of the agents' individual rewards", true)
        } else {
            (
                "max over agents of f_i, plus noise (non-additive; no individual rewards)",
                false,
            )
        },
        task.true_parents(),
        extra,
    );
    let arrays = Arrays {
        individual_rewards,
        truncations,
        ..Arrays::new(obs, next_obs, actions, team_reward)
    };
    let dataset = Dataset::from_arrays(card, arrays);
    dataset.validate()?;
    Ok(dataset)
}

/// The card of a synthetic dataset `env` of `n` agents with `o` observation
/// features and `d` action dimensions each (uniform in [-1, 1]), `t`
/// transitions in `episodes` episodes of [`SYNTH_EPISODE`] i.i.d. steps, whose
/// team reward `team_reward` says how it is made (`additive`: the sum of the
/// individual rewards, which the dataset then holds) and whose rewards depend
/// on `true_parents`.
#[allow(clippy::too_many_arguments)]
pub(crate) fn synthetic_card(
    env: &str,
    seed: u64,
    (n, o, d): (usize, usize, usize),
    (t, episodes): (usize, usize),
    (team_reward, additive): (&str, bool),
    true_parents: macca_data::TrueParents,
    extra: Map<String, Value>,
) -> Card {
    let zero = macca_data::ReturnStats::of(&[]);
    Card {
        format: FORMAT_NAME.into(),
        version: FORMAT_VERSION,
        env: env.into(),
        tier: Tier::Synthetic,
        seed: Some(seed),
        n_agents: n,
        obs_dims: vec![o; n],
        obs_features: vec![(0..o).map(|k| format!("x{k}")).collect(); n],
        action_space: ActionSpace {
            kind: "continuous".into(),
            dim: d,
            low: -1.0,
            high: 1.0,
            n: None,
        },
        state_dim: None,
        episode_length: SYNTH_EPISODE,
        transitions: t,
        episodes,
        team_reward: team_reward.into(),
        metric: if additive { Metric::MeanIndividual } else { Metric::Team },
        returns: macca_data::Returns {
            metric: zero,
            team: zero,
        },
        reference_scores: Default::default(),
        behaviour_policy: "uniform random actions (synthetic, i.i.d. steps)".into(),
        macca_version: MACCA_VERSION.into(),
        true_parents: Some(true_parents),
        extra,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn datasets_validate_and_record_their_parents() {
        for task in SynthTask::ALL {
            let ds = synth(task, 60, 3, SYNTH_NOISE).unwrap();
            assert_eq!(ds.len(), 75);
            assert_eq!(ds.card.episodes, 3);
            assert_eq!(ds.card.joint_state_dim(), 18);
            assert_eq!(ds.individual_rewards.is_some(), task.additive());
            let tp = ds.card.true_parents.as_ref().unwrap();
            assert_eq!(tp.state.len(), 3);
            if let Some(ind) = &ds.individual_rewards {
                for t in 0..ds.len() {
                    let s: f32 = ind[t * 3..t * 3 + 3].iter().sum();
                    assert!((s - ds.team_reward[t]).abs() < 1e-5);
                }
            }
            // Same seed, same data; another seed, other data.
            assert_eq!(synth(task, 60, 3, SYNTH_NOISE).unwrap(), ds);
            assert_ne!(synth(task, 60, 4, SYNTH_NOISE).unwrap().obs, ds.obs);
        }
        assert!(SynthTask::from_name("quadratic")
            .unwrap_err()
            .to_string()
            .contains("linear, nonlinear"));
    }

    #[test]
    fn rewards_depend_only_on_the_parents() {
        let mut rng = Rng::new(1, 2);
        for task in SynthTask::ALL {
            let tp = task.true_parents();
            let x: Vec<f64> = (0..18).map(|_| rng.uniform(-1.0, 1.0)).collect();
            let u: Vec<f64> = (0..6).map(|_| rng.uniform(-1.0, 1.0)).collect();
            let base = task.rewards(&x, &u);
            for k in 0..18 {
                let mut x2 = x.clone();
                x2[k] += 0.37;
                let r = task.rewards(&x2, &u);
                for i in 0..3 {
                    let parent = if task.additive() {
                        tp.state[i].contains(&k)
                    } else {
                        tp.state.iter().any(|l| l.contains(&k))
                    };
                    let slot = if task.additive() { i } else { 0 };
                    if !parent && (task.additive() || i == 0) {
                        assert_eq!(r[slot], base[slot], "{task:?}: state {k} moved agent {i}");
                    }
                }
            }
            for k in 0..6 {
                let mut u2 = u.clone();
                u2[k] += 0.37;
                let r = task.rewards(&x, &u2);
                for i in 0..3 {
                    if task.additive() && !tp.action[i].contains(&k) {
                        assert_eq!(r[i], base[i], "{task:?}: action {k} moved agent {i}");
                    }
                }
            }
        }
    }
}
