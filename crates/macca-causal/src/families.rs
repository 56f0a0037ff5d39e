//! The ground-truth benchmark's task families: synthetic datasets whose
//! individual rewards have known parents, in shapes that real rewards take
//! (state-only parts, weak terms, products of state and own action, another
//! agent's action, more agents and wider observations, any reward scale, few
//! transitions), each with its identifiability class: what a team reward can
//! and cannot pin down about the per-agent split.
//!
//! Observations and actions are i.i.d. uniform in [-1, 1] at every step;
//! episodes last 25 steps. With agent `i`'s own observation dimensions
//! `p_i = x_{2i mod O}`, `q_i = x_{2i+1 mod O}`, `w_i = x_{2i+2 mod O}` and its
//! own actions `u_i = act.x`, `v_i = act.y`, the base reward is the bilinear
//! `b_i = (p_i - 0.8 q_i + 1) u_i`, and:
//!
//! | family | r_i (plus Gaussian noise σ, all times the scale) | class |
//! |---|---|---|
//! | `product` | `p_i u_i` | per-agent |
//! | `mixed` | `b_i + 0.8 sin(2 w_i)` (a state-only part) | union |
//! | `weak-S` | `b_i + c w_i v_i`, `c` such that the weak term's variance is S σ² | per-agent |
//! | `cross` | `b_i + 0.7 w_i v_{i+1}` (the next agent's action) | union |
//! | `wide` | `b_i` with N = 5 agents and O = 12 | per-agent |
//! | `scale-K` | `K b_i` (noise `K σ`) | per-agent |
//! | `small` | `b_i` on 10,000 transitions | per-agent |
//! | `cross-product` | `2 p_i u_(i+1)`: agent `i`'s state feature times the next agent's action, neither with any effect alone | union |
//! | `d-own` | `(p_i - 0.8 q_i + 1) s(a_i)` with discrete actions | per-agent |
//! | `d-cross-product` | `2 p_i s(a_(i+1))` with discrete actions | union |
//! | `offsets` | `-‖g_i‖ + 0.5 u_i`: the agent's own offset to a common target | per-agent (by symmetry) |
//! | `spikes` | `5 [‖g_i‖ < 0.2] - 0.1 ‖g_i‖`: a rare bonus near the target | per-agent (by symmetry) |
//! | `d-offsets` | `-‖g_i‖ + 0.5 s(a_i)` with discrete actions | per-agent (by symmetry) |
//! | `d-spikes` | `5 [‖g_i‖ < 0.2] [a_i = 1] - 0.1 ‖g_i‖` with discrete actions | per-agent (by symmetry) |
//!
//! **The symmetric families** (`offsets`, `spikes` and their `d-` forms) have
//! observations in each agent's own frame, as a particle world's are: every
//! step draws a target `c` and positions `y_j`, i.i.d. uniform in [-1, 1]²,
//! and agent i observes its own offset to the target `g_i = y_i - c`
//! (`target.dx`, `target.dy`), the two other agents' positions relative to
//! its own (`other0.*`, `other1.*`, in index order) and two uniform
//! distractors (`z0`, `z1`). Every agent's reward is the same function of its
//! own frame, and the features are tied: agent j's offset is agent i's plus
//! i's view of j, so a model that may credit any state feature to any agent
//! finds many splits that fit the team reward equally well. One function
//! shared by the agents, with sparsity, finds the one that uses the fewest
//! features; a state-only part (`spikes`) is otherwise unidentified. The
//! rewards are scored per agent.
//!
//! In the two discrete families (`d-`) each agent has 5 actions. Actions 0-3
//! are always available and drawn uniformly; action 4 never is, so it must
//! never be a parent. `s(a) = [a = 1] - [a = 2]` has zero mean over the
//! actions, as the continuous actions do. The actions enter the causal model
//! one-hot; the cards list the columns of actions 1 and 2 as the parents, and
//! the evaluation scores each agent's action as one variable (with a bias,
//! any 3 of the 4 available columns encode the same function of it).
//!
//! and the four tasks of [`crate::synth`] (`linear`, `nonlinear`,
//! `interaction`: per-agent; `nonadditive`: team only). N = 3 and O = 8 unless
//! said otherwise.
//!
//! **Identifiability.** A reward part can move from one agent to another that
//! sees the same dimensions without changing any team reward. Under the
//! own-action prior (agent `i`'s action mask covers its own action) a part
//! that involves agent `i`'s own action belongs to agent `i` alone, so when
//! every part of every reward does (class *per-agent*), the split is
//! identified up to constant offsets summing to zero: per-agent errors are
//! scored against the truth. A part that depends on the state alone can be
//! credited to any agent; a part that depends on agent `j`'s action is
//! credited to agent `j`, whatever agent earned it (class *union*): the split
//! is not identified, and only the union of the parents over agents is scored
//! (it is identified in every class). Without individual rewards (class
//! *team*) the team reward's fit is scored.

use macca_data::{Arrays, Dataset, TrueParents};
use macca_envs::Rng;
use serde_json::{json, Map, Value};

use crate::synth::{synth, SynthTask, SYNTH_EPISODE, SYNTH_NOISE};
use crate::CausalError;

pub use macca_data::Identifiability;

/// A family of the benchmark, with its parameter.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Family {
    /// One of [`SynthTask`]'s four tasks (N = 3, O = 6).
    Task(SynthTask),
    Product,
    Mixed,
    /// A weak term of this signal-to-noise ratio (its variance over the noise's).
    Weak(f64),
    Cross,
    Wide,
    /// Every reward times this scale.
    Scale(f64),
    Small,
    CrossProduct,
    /// Discrete actions: `b_i` with the own action's sign `s(a_i)`.
    DiscreteOwn,
    /// Discrete actions: the state feature times the next agent's action.
    DiscreteCross,
    /// The own offset to a common target, plus the own action.
    Offsets,
    /// A rare bonus near the common target.
    Spikes,
    /// [`Family::Offsets`] with discrete actions.
    DiscreteOffsets,
    /// [`Family::Spikes`] with discrete actions (the bonus needs action 1).
    DiscreteSpikes,
}

/// Actions per agent in the discrete families (the last never available).
pub const DISCRETE_ACTIONS: usize = 5;

/// The sign of a discrete action in the discrete families: +1 for action 1,
/// -1 for action 2, 0 otherwise (zero mean over the available 0-3).
fn action_sign(a: usize) -> f64 {
    match a {
        1 => 1.0,
        2 => -1.0,
        _ => 0.0,
    }
}

/// The symmetric families' bonus radius around the target.
const SPIKE_RADIUS: f64 = 0.2;

/// The symmetric families' observations, in words.
const FRAME: &str = "g_i = y_i - c, agent i's offset to a target c, with y_j, c i.i.d. uniform in [-1, 1]^2 at every \
                     step; agent i observes g_i, y_j - y_i of the other agents j in index order, and 2 uniform \
                     distractors; u_i = act.x of agent i";

/// Agent `i`'s observation in a symmetric family: its offset to the target,
/// the others' positions relative to its own, two distractors.
fn frame_observation(i: usize, target: [f64; 2], pos: &[[f64; 2]], distract: [f64; 2]) -> [f64; 8] {
    let mut x = [0.0; 8];
    x[0] = pos[i][0] - target[0];
    x[1] = pos[i][1] - target[1];
    for (k, j) in (0..pos.len()).filter(|&j| j != i).enumerate() {
        x[2 + 2 * k] = pos[j][0] - pos[i][0];
        x[3 + 2 * k] = pos[j][1] - pos[i][1];
    }
    x[6] = distract[0];
    x[7] = distract[1];
    x
}

/// The names of a symmetric family's observation features.
fn frame_features() -> Vec<String> {
    [
        "target.dx",
        "target.dy",
        "other0.dx",
        "other0.dy",
        "other1.dx",
        "other1.dy",
        "z0",
        "z1",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect()
}

/// The benchmark's default noise standard deviation (per agent).
pub const NOISE: f64 = SYNTH_NOISE;
/// The benchmark's default size (transitions).
pub const TRANSITIONS: usize = 50_000;

impl Family {
    /// The benchmark: every family at its settings.
    pub fn benchmark() -> Vec<Family> {
        vec![
            Family::Task(SynthTask::Linear),
            Family::Task(SynthTask::Nonlinear),
            Family::Task(SynthTask::Interaction),
            Family::Task(SynthTask::Nonadditive),
            Family::Product,
            Family::Mixed,
            Family::Weak(100.0),
            Family::Weak(10.0),
            Family::Weak(3.0),
            Family::Cross,
            Family::Wide,
            Family::Scale(0.01),
            Family::Scale(1000.0),
            Family::Small,
            Family::CrossProduct,
            Family::DiscreteOwn,
            Family::DiscreteCross,
            Family::Offsets,
            Family::Spikes,
            Family::DiscreteOffsets,
            Family::DiscreteSpikes,
        ]
    }

    /// Whether the family's actions are discrete.
    pub fn discrete(self) -> bool {
        matches!(
            self,
            Family::DiscreteOwn | Family::DiscreteCross | Family::DiscreteOffsets | Family::DiscreteSpikes
        )
    }

    /// Whether the observations are in each agent's frame around a common
    /// target (the symmetric families).
    fn symmetric(self) -> bool {
        matches!(
            self,
            Family::Offsets | Family::Spikes | Family::DiscreteOffsets | Family::DiscreteSpikes
        )
    }

    /// Its name: `linear`, `weak-3`, `scale-0.01`, ...
    pub fn name(self) -> String {
        match self {
            Family::Task(t) => t.name().to_string(),
            Family::Product => "product".into(),
            Family::Mixed => "mixed".into(),
            Family::Weak(s) => format!("weak-{s}"),
            Family::Cross => "cross".into(),
            Family::Wide => "wide".into(),
            Family::Scale(k) => format!("scale-{k}"),
            Family::Small => "small".into(),
            Family::CrossProduct => "cross-product".into(),
            Family::DiscreteOwn => "d-own".into(),
            Family::DiscreteCross => "d-cross-product".into(),
            Family::Offsets => "offsets".into(),
            Family::Spikes => "spikes".into(),
            Family::DiscreteOffsets => "d-offsets".into(),
            Family::DiscreteSpikes => "d-spikes".into(),
        }
    }

    /// Parses a name as [`Family::name`] writes it.
    pub fn parse(name: &str) -> Result<Family, CausalError> {
        let num = |s: &str| s.parse::<f64>().ok().filter(|v| v.is_finite() && *v > 0.0);
        let f = match name {
            "product" => Some(Family::Product),
            "mixed" => Some(Family::Mixed),
            "cross" => Some(Family::Cross),
            "wide" => Some(Family::Wide),
            "small" => Some(Family::Small),
            "cross-product" => Some(Family::CrossProduct),
            "d-own" => Some(Family::DiscreteOwn),
            "d-cross-product" => Some(Family::DiscreteCross),
            "offsets" => Some(Family::Offsets),
            "spikes" => Some(Family::Spikes),
            "d-offsets" => Some(Family::DiscreteOffsets),
            "d-spikes" => Some(Family::DiscreteSpikes),
            n => {
                if let Some(s) = n.strip_prefix("weak-") {
                    num(s).map(Family::Weak)
                } else if let Some(k) = n.strip_prefix("scale-") {
                    num(k).map(Family::Scale)
                } else {
                    SynthTask::from_name(n).ok().map(Family::Task)
                }
            }
        };
        f.ok_or_else(|| {
            CausalError::BadInput(format!(
                "unknown benchmark task '{name}' (expected one of: linear, nonlinear, interaction, nonadditive, \
                 product, mixed, weak-S, cross, wide, scale-K, small, cross-product, d-own, d-cross-product, \
                 offsets, spikes, d-offsets, d-spikes)"
            ))
        })
    }

    pub fn identifiability(self) -> Identifiability {
        match self {
            Family::Task(SynthTask::Nonadditive) => Identifiability::Team,
            Family::Mixed | Family::Cross | Family::CrossProduct | Family::DiscreteCross => Identifiability::Union,
            _ => Identifiability::PerAgent,
        }
    }

    /// Agents and observation dimensions per agent.
    fn shape(self) -> (usize, usize) {
        match self {
            Family::Task(_) => (3, 6),
            Family::Wide => (5, 12),
            _ => (3, 8),
        }
    }

    /// The default number of transitions.
    pub fn transitions(self) -> usize {
        match self {
            Family::Small => 10_000,
            _ => TRANSITIONS,
        }
    }

    fn scale(self) -> f64 {
        match self {
            Family::Scale(k) => k,
            _ => 1.0,
        }
    }

    /// The weak term's coefficient for signal-to-noise ratio `snr` (the term
    /// `w v` has variance 1/9 for i.i.d. uniform `w`, `v`).
    fn weak_coefficient(snr: f64, noise: f64) -> f64 {
        3.0 * noise * snr.sqrt()
    }

    /// The formula, in words (recorded in the card's `extra`).
    pub(crate) fn formula(self, noise: f64) -> String {
        let base = "b_i = (p_i - 0.8 q_i + 1) u_i with p_i = x[2i mod O], q_i = x[2i+1 mod O], w_i = x[2i+2 mod O] \
                    of agent i's own observation and u_i = act.x, v_i = act.y its own action";
        match self {
            Family::Task(t) => t.formula(),
            Family::Product => "r_i = p_i u_i + noise; p_i = x[2i mod O], u_i = act.x of agent i".into(),
            Family::Mixed => format!("r_i = b_i + 0.8 sin(2 w_i) + noise; {base}"),
            Family::Weak(s) => format!(
                "r_i = b_i + {:.4} w_i v_i + noise (the weak term's variance {s} times the noise's); {base}",
                Family::weak_coefficient(s, noise)
            ),
            Family::Cross => format!("r_i = b_i + 0.7 w_i v_(i+1 mod N) + noise (the next agent's action); {base}"),
            Family::Wide => format!("r_i = b_i + noise, N = 5, O = 12; {base}"),
            Family::Scale(k) => format!("r_i = {k} (b_i + noise); {base}"),
            Family::Small => format!("r_i = b_i + noise, 10,000 transitions; {base}"),
            Family::CrossProduct => {
                "r_i = 2 p_i u_(i+1 mod N) + noise; p_i = x[2i mod O] of agent i, u_j = act.x of agent j".into()
            }
            Family::DiscreteOwn => {
                "r_i = (p_i - 0.8 q_i + 1) s(a_i) + noise; s(a) = [a = 1] - [a = 2], 5 actions \
                                    (0-3 available, uniform; 4 never available); p_i = x[2i mod O], q_i = x[2i+1 mod O]"
                    .into()
            }
            Family::DiscreteCross => "r_i = 2 p_i s(a_(i+1 mod N)) + noise; s(a) = [a = 1] - [a = 2], 5 actions \
                                      (0-3 available, uniform; 4 never available); p_i = x[2i mod O]"
                .into(),
            Family::Offsets => format!("r_i = -|g_i| + 0.5 u_i + noise; {FRAME}"),
            Family::Spikes => format!("r_i = 5 [|g_i| < {SPIKE_RADIUS}] - 0.1 |g_i| + noise; {FRAME}"),
            Family::DiscreteOffsets => format!(
                "r_i = -|g_i| + 0.5 s(a_i) + noise; s(a) = [a = 1] - [a = 2], 5 actions (0-3 available, uniform; \
                 4 never available); {FRAME}"
            ),
            Family::DiscreteSpikes => format!(
                "r_i = 5 [|g_i| < {SPIKE_RADIUS}] [a_i = 1] - 0.1 |g_i| + noise; 5 actions (0-3 available, uniform; \
                 4 never available); {FRAME}"
            ),
        }
    }

    /// The parents of each agent's reward (joint-state and joint-action indices).
    pub(crate) fn true_parents(self) -> TrueParents {
        if let Family::Task(t) = self {
            return t.true_parents();
        }
        let (n, o) = self.shape();
        let own = |i: usize, k: usize| o * i + (2 * i + k) % o;
        let (mut state, mut action) = (Vec::new(), Vec::new());
        for i in 0..n {
            let (p, q, w) = (own(i, 0), own(i, 1), own(i, 2));
            let (u, v) = (2 * i, 2 * i + 1);
            let next = (i + 1) % n;
            let k = DISCRETE_ACTIONS;
            let offset = vec![o * i, o * i + 1];
            let (s, a) = match self {
                Family::Offsets => (offset, vec![u]),
                Family::Spikes => (offset, vec![]),
                Family::DiscreteOffsets => (offset, vec![k * i + 1, k * i + 2]),
                Family::DiscreteSpikes => (offset, vec![k * i + 1]),
                Family::CrossProduct => (vec![p], vec![2 * next]),
                Family::DiscreteOwn => (vec![p, q], vec![k * i + 1, k * i + 2]),
                Family::DiscreteCross => (vec![p], vec![k * next + 1, k * next + 2]),
                Family::Product => (vec![p], vec![u]),
                Family::Mixed => (vec![p, q, w], vec![u]),
                Family::Weak(_) => (vec![p, q, w], vec![u, v]),
                Family::Cross => (vec![p, q, w], vec![u, 2 * ((i + 1) % n) + 1]),
                _ => (vec![p, q], vec![u]),
            };
            state.push(s);
            action.push(a);
        }
        TrueParents { state, action }
    }

    /// Noise-free individual rewards of one step.
    fn rewards(self, x: &[f64], u: &[f64], noise: f64) -> Vec<f64> {
        let (n, o) = self.shape();
        let own = |i: usize, k: usize| x[o * i + (2 * i + k) % o];
        (0..n)
            .map(|i| {
                let (p, q, w) = (own(i, 0), own(i, 1), own(i, 2));
                // (Discrete families: `u` holds one action index per agent.)
                let (ui, vi) = if self.discrete() {
                    (0.0, 0.0)
                } else {
                    (u[2 * i], u[2 * i + 1])
                };
                let b = (p - 0.8 * q + 1.0) * ui;
                // The symmetric families: the own offset to the target, first in the frame.
                let g = x[o * i].hypot(x[o * i + 1]);
                let spike = if g < SPIKE_RADIUS { 5.0 } else { 0.0 };
                match self {
                    Family::Offsets => -g + 0.5 * ui,
                    Family::Spikes => spike - 0.1 * g,
                    Family::DiscreteOffsets => -g + 0.5 * action_sign(u[i] as usize),
                    Family::DiscreteSpikes => spike * f64::from(u[i] as usize == 1) - 0.1 * g,
                    Family::Product => p * ui,
                    Family::CrossProduct => 2.0 * p * u[2 * ((i + 1) % n)],
                    Family::DiscreteOwn => (p - 0.8 * q + 1.0) * action_sign(u[i] as usize),
                    Family::DiscreteCross => 2.0 * p * action_sign(u[(i + 1) % n] as usize),
                    Family::Mixed => b + 0.8 * (2.0 * w).sin(),
                    Family::Weak(s) => b + Family::weak_coefficient(s, noise) * w * vi,
                    Family::Cross => b + 0.7 * w * u[2 * ((i + 1) % n) + 1],
                    _ => b,
                }
            })
            .collect()
    }
}

/// The dataset of `family` with `transitions` transitions (whole episodes),
/// noise `noise` (per agent, before scaling), drawn from `seed`; it validates
/// against macca's format, with `true_parents` and the identifiability class
/// (`extra.identifiability`) on its card.
pub fn family_dataset(family: Family, transitions: usize, seed: u64, noise: f64) -> Result<Dataset, CausalError> {
    let mut ds = match family {
        Family::Task(t) => synth(t, transitions, seed, noise)?,
        _ => generate(family, transitions, seed, noise)?,
    };
    ds.card.env = format!("synth-{}", family.name());
    ds.card.extra.insert("family".into(), Value::from(family.name()));
    ds.card.set_identifiability(family.identifiability());
    Ok(ds)
}

fn generate(family: Family, transitions: usize, seed: u64, noise: f64) -> Result<Dataset, CausalError> {
    if transitions == 0 {
        return Err(CausalError::BadInput("--transitions: expected at least 1".into()));
    }
    if !(noise.is_finite() && noise >= 0.0) {
        return Err(CausalError::BadInput(format!(
            "--noise: expected a finite number >= 0, got {noise}"
        )));
    }
    let (n, o) = family.shape();
    let scale = family.scale();
    let episodes = transitions.div_ceil(SYNTH_EPISODE);
    let t = episodes * SYNTH_EPISODE;
    // Every scale draws the same inputs and noise: scale-K is scale-1 times K.
    let stream = match family {
        Family::Scale(_) => "scale".to_string(),
        _ => family.name(),
    };
    let tag = stream
        .bytes()
        .fold(0u64, |h, b| h.wrapping_mul(31).wrapping_add(b as u64));
    let mut rng = Rng::new(seed, 0xFA41 ^ tag);
    let mut noise_rng = Rng::new(seed, 0x9015 ^ tag);
    let discrete = family.discrete();
    let d = if discrete { 1 } else { 2 };
    let mut draw = |len: usize| -> Vec<f64> { (0..len).map(|_| rng.uniform(-1.0, 1.0)).collect() };
    let symmetric = family.symmetric();
    // One step's joint observation: i.i.d. uniform, or (the symmetric families)
    // the agents' frames of one draw of target, positions and distractors.
    let state = |draw: &mut dyn FnMut(usize) -> Vec<f64>| -> Vec<f64> {
        if !symmetric {
            return draw(n * o);
        }
        let v = draw(2 + 2 * n + 2 * n);
        let pos: Vec<[f64; 2]> = (0..n).map(|j| [v[2 + 2 * j], v[3 + 2 * j]]).collect();
        (0..n)
            .flat_map(|i| {
                let z = [v[2 + 2 * n + 2 * i], v[3 + 2 * n + 2 * i]];
                frame_observation(i, [v[0], v[1]], &pos, z)
            })
            .collect()
    };
    let (mut obs, mut next_obs, mut actions) = (
        Vec::with_capacity(t * n * o),
        Vec::with_capacity(t * n * o),
        Vec::with_capacity(t * n * d),
    );
    let (mut team, mut ind) = (Vec::with_capacity(t), Vec::with_capacity(t * n));
    for _ in 0..episodes {
        let states: Vec<Vec<f64>> = (0..=SYNTH_EPISODE).map(|_| state(&mut draw)).collect();
        for k in 0..SYNTH_EPISODE {
            // Discrete: an index in 0..4 from the same uniform draw.
            let u: Vec<f64> = if discrete {
                draw(n).iter().map(|&v| ((v + 1.0) * 2.0).floor().min(3.0)).collect()
            } else {
                draw(n * 2)
            };
            let mut sum = 0f32;
            for r in family.rewards(&states[k], &u, noise) {
                let v = (scale * (r + noise * noise_rng.normal())) as f32;
                ind.push(v);
                sum += v;
            }
            team.push(sum);
            obs.extend(states[k].iter().map(|&v| v as f32));
            next_obs.extend(states[k + 1].iter().map(|&v| v as f32));
            actions.extend(u.iter().map(|&v| v as f32));
        }
    }
    let mut extra = Map::new();
    extra.insert("reward".into(), Value::from(family.formula(noise)));
    extra.insert("noise_std".into(), json!(noise * scale));
    extra.insert(
        "distribution".into(),
        Value::from("observations and actions i.i.d. uniform in [-1, 1] at every step"),
    );
    let mut card = crate::synth::synthetic_card(
        &format!("synth-{}", family.name()),
        seed,
        (n, o, 2),
        (t, episodes),
        ("sum of the agents' individual rewards", true),
        family.true_parents(),
        extra,
    );
    let mut arrays = Arrays {
        individual_rewards: Some(ind),
        ..Arrays::new(obs, next_obs, actions, team)
    };
    if symmetric {
        card.obs_features = vec![frame_features(); n];
    }
    if discrete {
        let k = DISCRETE_ACTIONS;
        card.version = macca_data::FORMAT_VERSION_DISCRETE;
        card.action_space = macca_data::ActionSpace::discrete(k);
        // Every action available but the last.
        let avail: Vec<u8> = (0..t * n).flat_map(|_| (0..k).map(|a| u8::from(a + 1 < k))).collect();
        arrays.discrete = Some(macca_data::Discrete {
            next_avail_actions: avail.clone(),
            avail_actions: avail,
            battle_won: None,
        });
    }
    let ds = Dataset::from_arrays(card, arrays);
    ds.validate()?;
    Ok(ds)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_family_validates_names_round_trip_and_parents_fit_the_shapes() {
        for f in Family::benchmark() {
            assert_eq!(Family::parse(&f.name()).unwrap(), f, "{}", f.name());
            let ds = family_dataset(f, 100, 1, NOISE).unwrap();
            ds.validate().unwrap();
            let tp = ds.card.true_parents.as_ref().unwrap();
            assert_eq!(tp.state.len(), ds.n_agents());
            assert_eq!(ds.card.identifiability(), f.identifiability());
            if let Some(ind) = &ds.individual_rewards {
                let n = ds.n_agents();
                for t in 0..ds.len() {
                    let s: f32 = ind[t * n..t * n + n].iter().sum();
                    assert!((s - ds.team_reward[t]).abs() <= 1e-5 * s.abs().max(1.0));
                }
            }
        }
        let wide = family_dataset(Family::Wide, 50, 0, NOISE).unwrap();
        assert_eq!((wide.n_agents(), wide.card.joint_state_dim()), (5, 60));
        assert!(Family::parse("weak-0").is_err() && Family::parse("bogus").is_err());
    }

    /// The symmetric families: agent j's offset to the target is agent i's plus
    /// i's view of j, every reward is the formula of the agent's own offset
    /// (and action), and the bonus is rare.
    #[test]
    fn the_symmetric_families_tie_the_frames_and_their_bonus_is_rare() {
        for f in [
            Family::Offsets,
            Family::Spikes,
            Family::DiscreteOffsets,
            Family::DiscreteSpikes,
        ] {
            let d = family_dataset(f, 20_000, 2, 0.0).unwrap();
            let (n, o) = (3, 8);
            assert_eq!(d.card.obs_features[1][..2], ["target.dx", "target.dy"]);
            let ind = d.individual_rewards.as_ref().unwrap();
            let k = if f.discrete() { 1 } else { 2 };
            let mut spikes = 0;
            for t in 0..d.len() {
                let x = &d.obs[t * n * o..(t + 1) * n * o];
                for i in 0..n {
                    for (slot, j) in (0..n).filter(|&j| j != i).enumerate() {
                        for c in 0..2 {
                            let via_i = x[o * i + c] + x[o * i + 2 + 2 * slot + c];
                            assert!((via_i - x[o * j + c]).abs() < 1e-5, "{} row {t}", f.name());
                        }
                    }
                    let g = (x[o * i] as f64).hypot(x[o * i + 1] as f64);
                    let a = d.actions[t * n * k + k * i] as f64;
                    let bonus = if g < SPIKE_RADIUS { 5.0 } else { 0.0 };
                    let want = match f {
                        Family::Offsets => -g + 0.5 * a,
                        Family::Spikes => bonus - 0.1 * g,
                        Family::DiscreteOffsets => -g + 0.5 * action_sign(a as usize),
                        _ => bonus * f64::from(a == 1.0) - 0.1 * g,
                    };
                    let r = ind[t * n + i] as f64;
                    assert!((r - want).abs() < 1e-5, "{} row {t} agent {i}: {r} vs {want}", f.name());
                    spikes += usize::from(r > 2.0);
                }
            }
            let rate = spikes as f64 / (d.len() * n) as f64;
            match f {
                Family::Spikes => assert!((0.01..0.05).contains(&rate), "{rate}"),
                Family::DiscreteSpikes => assert!((0.002..0.015).contains(&rate), "{rate}"),
                _ => assert_eq!(rate, 0.0),
            }
        }
    }

    #[test]
    fn the_weak_term_has_its_signal_to_noise_ratio_and_scale_scales() {
        // Weak-S minus the base reward, over many rows: the weak term's variance
        // S σ² plus the noise's σ².
        let snr = 10.0;
        let d = family_dataset(Family::Weak(snr), 200_000, 3, NOISE).unwrap();
        let base = family_dataset(Family::Product, 25, 0, 0.0).unwrap();
        assert_eq!(base.n_agents(), 3);
        let (n, o) = (3, 8);
        let mut sum2 = 0.0;
        let ind = d.individual_rewards.as_ref().unwrap();
        for t in 0..d.len() {
            let x = &d.obs[t * n * o..(t + 1) * n * o];
            let u = &d.actions[t * n * 2..(t + 1) * n * 2];
            let (p, q) = (x[0] as f64, x[1] as f64);
            let b = (p - 0.8 * q + 1.0) * u[0] as f64;
            sum2 += (ind[t * n] as f64 - b).powi(2);
        }
        let var = sum2 / d.len() as f64;
        let want = (snr + 1.0) * NOISE * NOISE;
        assert!((var - want).abs() < 0.03 * want, "{var} vs {want}");
        let a = family_dataset(Family::Scale(1000.0), 50, 4, NOISE).unwrap();
        let b = family_dataset(Family::Scale(0.01), 50, 4, NOISE).unwrap();
        for (x, y) in a.team_reward.iter().zip(&b.team_reward) {
            assert!((x / 1000.0 - y / 0.01).abs() < 1e-3 * (x / 1000.0).abs().max(1.0));
        }
    }
}
