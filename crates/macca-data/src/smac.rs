//! SMAC-style datasets (format version 2): whole episodes of a map, collected
//! with a policy over the available actions, with the map's state, available
//! actions, team reward, each ally's hidden credit (`individual_rewards`) and
//! the battle outcomes.
//!
//! Episode `k` is battle `k` of the seed (its own simulator and policy
//! streams), so a dataset depends on the seed and the episode count only, not
//! on the thread count.

use macca_envs::smac::{Outcome, SmacEnv, SmacMap, SmacPolicy};
use macca_envs::Rng;
use rayon::prelude::*;

use crate::card::{ActionSpace, Card, Metric, ReferenceScores, ReturnStats, Returns, Tier};
use crate::dataset::{Arrays, Dataset, Discrete};
use crate::error::DataError;
use crate::{FORMAT_NAME, FORMAT_VERSION_DISCRETE, MACCA_VERSION};

/// One episode's rows, laid out as the dataset's arrays.
#[derive(Default)]
struct Episode {
    obs: Vec<f32>,
    next_obs: Vec<f32>,
    state: Vec<f32>,
    next_state: Vec<f32>,
    avail: Vec<u8>,
    next_avail: Vec<u8>,
    actions: Vec<f32>,
    team: Vec<f32>,
    credit: Vec<f32>,
    terminals: Vec<u8>,
    truncations: Vec<u8>,
    won: u8,
}

/// The simulator seed of episode `k`.
fn episode_seed(seed: u64, k: usize) -> u64 {
    let mut z = seed ^ (k as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ 0x5A4C_DA7A;
    macca_envs::rng::splitmix64(&mut z)
}

fn observe(env: &SmacEnv, obs: &mut Vec<f32>, state: &mut Vec<f32>, avail: &mut Vec<u8>) {
    let (n, o, s, a) = (env.n_agents(), env.obs_size(), env.state_size(), env.n_actions());
    let (lo, ls, la) = (obs.len(), state.len(), avail.len());
    obs.resize(lo + n * o, 0.0);
    state.resize(ls + s, 0.0);
    avail.resize(la + n * a, 0);
    for i in 0..n {
        env.obs_into(i, &mut obs[lo + i * o..lo + (i + 1) * o]);
        env.avail_into(i, &mut avail[la + i * a..la + (i + 1) * a]);
    }
    env.state_into(&mut state[ls..]);
}

fn run_episode(
    map: SmacMap,
    seed: u64,
    k: usize,
    policy: &(dyn Fn(&SmacEnv, &mut Rng, &mut [usize]) + Sync),
) -> Episode {
    let mut env = SmacEnv::new(map, episode_seed(seed, k));
    let mut rng = Rng::new(seed, 0x5A4C_0000 ^ k as u64);
    let n = env.n_agents();
    let mut acts = vec![0usize; n];
    let mut e = Episode::default();
    while !env.done() {
        observe(&env, &mut e.obs, &mut e.state, &mut e.avail);
        policy(&env, &mut rng, &mut acts);
        env.step(&acts).expect("the policy chooses available actions");
        e.actions.extend(acts.iter().map(|&a| a as f32));
        e.team.push(env.reward() as f32);
        e.credit.extend(env.credit().iter().map(|&c| c as f32));
        let outcome = env.outcome();
        e.terminals.push(u8::from(matches!(
            outcome,
            Outcome::Won | Outcome::Lost | Outcome::Draw
        )));
        e.truncations.push(u8::from(outcome == Outcome::Timeout));
        observe(&env, &mut e.next_obs, &mut e.next_state, &mut e.next_avail);
    }
    e.won = u8::from(env.outcome() == Outcome::Won);
    e
}

/// `episodes` episodes of `map` under `policy` (given the battle, its stream
/// and the actions to fill), on `threads` threads, as a dataset of `tier`.
pub fn collect_episodes(
    map: SmacMap,
    tier: Tier,
    episodes: usize,
    seed: u64,
    threads: usize,
    behaviour: &str,
    policy: &(dyn Fn(&SmacEnv, &mut Rng, &mut [usize]) + Sync),
) -> Result<Dataset, DataError> {
    if episodes == 0 {
        return Err(DataError::Invalid("--episodes: expected at least 1".into()));
    }
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads.max(1))
        .build()
        .map_err(|e| DataError::Invalid(format!("--threads: cannot start {threads} threads: {e}")))?;
    let eps: Vec<Episode> = pool.install(|| {
        (0..episodes)
            .into_par_iter()
            .map(|k| run_episode(map, seed, k, policy))
            .collect()
    });
    let mut a = Arrays {
        individual_rewards: Some(Vec::new()),
        state: Some(Vec::new()),
        next_state: Some(Vec::new()),
        ..Arrays::default()
    };
    let mut d = Discrete::default();
    let mut won = Vec::with_capacity(episodes);
    for e in eps {
        a.obs.extend(e.obs);
        a.next_obs.extend(e.next_obs);
        a.actions.extend(e.actions);
        a.team_reward.extend(e.team);
        a.individual_rewards.as_mut().expect("set").extend(e.credit);
        a.terminals.extend(e.terminals);
        a.truncations.extend(e.truncations);
        a.state.as_mut().expect("set").extend(e.state);
        a.next_state.as_mut().expect("set").extend(e.next_state);
        d.avail_actions.extend(e.avail);
        d.next_avail_actions.extend(e.next_avail);
        won.push(e.won);
    }
    d.battle_won = Some(won);
    a.discrete = Some(d);
    let ds = Dataset::from_arrays(card(map, tier, seed, behaviour), a);
    ds.validate()?;
    Ok(ds)
}

/// The Random tier: uniform over each agent's available actions.
pub fn collect_random(map: SmacMap, episodes: usize, seed: u64, threads: usize) -> Result<Dataset, DataError> {
    collect_episodes(
        map,
        Tier::Random,
        episodes,
        seed,
        threads,
        "uniform random over each agent's available actions",
        &|env, rng, out| SmacPolicy::Random.act(env, rng, out),
    )
}

/// The card of a dataset of `map` (statistics filled from the arrays later).
pub fn card(map: SmacMap, tier: Tier, seed: u64, behaviour: &str) -> Card {
    let info = map.info();
    let zero = ReturnStats::of(&[]);
    let mut extra = serde_json::Map::new();
    extra.insert("map".into(), info.map.clone().into());
    extra.insert("n_enemies".into(), info.n_enemies.into());
    Card {
        format: FORMAT_NAME.into(),
        version: FORMAT_VERSION_DISCRETE,
        env: info.id.clone(),
        tier,
        seed: Some(seed),
        n_agents: info.n_agents,
        obs_dims: vec![info.obs_size; info.n_agents],
        obs_features: info.obs_features,
        action_space: ActionSpace::discrete(info.n_actions),
        state_dim: Some(info.state_size),
        episode_length: info.episode_limit,
        transitions: 0,
        episodes: 0,
        team_reward: format!(
            "SMAC's shaped battle reward (damage dealt and kills, a win bonus), scaled so that a whole episode \
             earns at most 20 (divisor {})",
            info.reward_divisor
        ),
        metric: Metric::WinRate,
        returns: Returns {
            metric: zero,
            team: zero,
        },
        reference_scores: ReferenceScores::default(),
        behaviour_policy: behaviour.into(),
        macca_version: MACCA_VERSION.into(),
        true_parents: None,
        extra,
    }
}
