//! Collecting a dataset by running a policy in the batched simulator.

use macca_envs::{AgentPolicy, BatchEnv, EPISODE_LENGTH};
use serde_json::{Map, Value};

use crate::card::{
    ActionSpace, Card, Identifiability, Metric, ReferenceScores, ReturnStats, Returns, Tier, TrueParents, FORMAT_NAME,
    FORMAT_VERSION,
};
use crate::dataset::{Arrays, Dataset};
use crate::error::DataError;

/// What the card records about a collection that the environment cannot tell.
#[derive(Clone, Debug, PartialEq)]
pub struct CollectMeta {
    pub tier: Tier,
    /// The environments are reset with this seed before collecting.
    pub seed: u64,
    /// The behaviour policy's description; `None` takes the policy's `describe()`.
    pub behaviour: Option<String>,
    pub reference_scores: ReferenceScores,
    pub extra: Map<String, Value>,
}

impl CollectMeta {
    pub fn new(tier: Tier, seed: u64) -> Self {
        CollectMeta {
            tier,
            seed,
            behaviour: None,
            reference_scores: ReferenceScores::default(),
            extra: Map::new(),
        }
    }
}

/// Runs `policy` for `episodes` episodes in `env` and returns the dataset.
///
/// The environments are reset with `meta.seed`, then stepped in lockstep, 25
/// steps per episode, round after round (the environment's auto-reset starts
/// each round's episodes). Transitions are laid out episode-contiguous: in
/// each round environment 0's episode, then environment 1's, and so on; when
/// `episodes` is not a multiple of the number of environments, the last round
/// keeps the first environments' episodes only. `policy` acts for the
/// controlled agents on the zero-padded observations `[n_envs, N, O]`
/// (exploration noise is its business). Episodes end by truncation at the time
/// limit (`truncations` 1 at every 25th transition; the particle worlds never
/// terminate). `individual_rewards` is omitted when the scenario has none.
/// No allocation happens per step.
pub fn collect(
    env: &mut BatchEnv,
    policy: &mut dyn AgentPolicy,
    episodes: usize,
    meta: &CollectMeta,
) -> Result<Dataset, DataError> {
    if episodes == 0 {
        return Err(DataError::Invalid("collect: expected at least 1 episode, got 0".into()));
    }
    let info = env.scenario().info();
    let has_ind = info.has_individual_rewards;
    let (b_all, n, o) = (env.n_envs(), env.n_controlled(), env.obs_dim());
    let a = info.action_dim;
    let len = EPISODE_LENGTH;
    let t_all = episodes
        .checked_mul(len)
        .filter(|t| t.checked_mul(n * o.max(a)).is_some())
        .ok_or_else(|| DataError::Invalid(format!("collect: {episodes} episodes is too many")))?;
    let (no, na) = (n * o, n * a);

    let mut obs = vec![0.0f32; t_all * no];
    let mut next_obs = vec![0.0f32; t_all * no];
    let mut actions = vec![0.0f32; t_all * na];
    let mut team = vec![0.0f32; t_all];
    let mut ind = if has_ind { vec![0.0f32; t_all * n] } else { Vec::new() };
    let mut truncations = vec![0u8; t_all];
    let mut act = vec![0.0f32; b_all * na];

    env.reset(meta.seed);
    let rounds = episodes.div_ceil(b_all);
    for round in 0..rounds {
        let first = round * b_all;
        let keep = b_all.min(episodes - first);
        if env.episode_steps().iter().any(|&s| s != 0) {
            return Err(DataError::Invalid(
                "collect: the environment must restart finished episodes itself (auto-reset on)".into(),
            ));
        }
        for s in 0..len {
            policy.act(env.obs(), b_all, n, o, &mut act);
            let src = env.obs();
            for b in 0..keep {
                let t = (first + b) * len + s;
                obs[t * no..(t + 1) * no].copy_from_slice(&src[b * no..(b + 1) * no]);
                actions[t * na..(t + 1) * na].copy_from_slice(&act[b * na..(b + 1) * na]);
            }
            env.step(&act)?;
            let (nx, rw, tm, dn) = (env.next_obs(), env.rewards(), env.team_rewards(), env.dones());
            let last = s + 1 == len;
            if let Some(b) = dn.iter().position(|&d| (d != 0) != last) {
                return Err(DataError::Invalid(format!(
                    "collect: environment {b} {} after step {} of {len}",
                    if last {
                        "did not end its episode"
                    } else {
                        "ended its episode"
                    },
                    s + 1
                )));
            }
            for b in 0..keep {
                let t = (first + b) * len + s;
                next_obs[t * no..(t + 1) * no].copy_from_slice(&nx[b * no..(b + 1) * no]);
                team[t] = tm[b];
                if has_ind {
                    ind[t * n..(t + 1) * n].copy_from_slice(&rw[b * n..(b + 1) * n]);
                }
                truncations[t] = last as u8;
            }
        }
    }

    let behaviour = meta.behaviour.clone().unwrap_or_else(|| policy.describe());
    let card = card_for(env, meta, behaviour, episodes);
    let mut arrays = Arrays::new(obs, next_obs, actions, team);
    (arrays.individual_rewards, arrays.truncations) = (has_ind.then_some(ind), truncations);
    Ok(Dataset::from_arrays(card, arrays))
}

/// The card of `episodes` whole episodes collected from `env` under `meta` by
/// `behaviour` (the environment's own agents, e.g. a frozen prey, are added to
/// the description). Return statistics are left for [`Dataset::refresh_card`].
pub fn card_for(env: &BatchEnv, meta: &CollectMeta, mut behaviour: String, episodes: usize) -> Card {
    let info = env.scenario().info();
    let n = env.n_controlled();
    if let Some(p) = env.policy_description().filter(|_| n < env.scenario().n_agents()) {
        behaviour.push_str(&format!("; the environment's own agents: {p}"));
    }
    let zero = ReturnStats::of(&[]);
    let mut card = Card {
        format: FORMAT_NAME.into(),
        version: FORMAT_VERSION,
        env: info.id.clone(),
        tier: meta.tier,
        seed: Some(meta.seed),
        n_agents: n,
        obs_dims: env.obs_dims().to_vec(),
        obs_features: info.feature_names[..n].to_vec(),
        action_space: ActionSpace {
            kind: "continuous".into(),
            dim: info.action_dim,
            low: info.action_low as f64,
            high: info.action_high as f64,
            n: None,
        },
        state_dim: None,
        episode_length: EPISODE_LENGTH,
        transitions: episodes * EPISODE_LENGTH,
        episodes,
        team_reward: info.team_reward.clone(),
        metric: Metric::for_env(env.scenario().env_id()),
        returns: Returns {
            metric: zero,
            team: zero,
        },
        reference_scores: meta.reference_scores,
        behaviour_policy: behaviour,
        macca_version: crate::MACCA_VERSION.into(),
        true_parents: env.scenario().reward_state_parents().map(|state| TrueParents {
            action: vec![Vec::new(); state.len()],
            state,
        }),
        extra: meta.extra.clone(),
    };
    if env.scenario().env_id().is_credit() {
        // Each predator's reward depends on its own offset to the prey alone,
        // so the additive split is identified (up to constants).
        card.set_identifiability(Identifiability::PerAgent);
    }
    card
}
