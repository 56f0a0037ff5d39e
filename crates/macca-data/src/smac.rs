//! SMAC-style datasets (format version 2): whole episodes of a map, collected
//! with a policy over the available actions, with the map's state, available
//! actions, team reward, each ally's hidden credit (`individual_rewards`) and
//! the battle outcomes.
//!
//! Episodes run in lock-step rounds ([`run_round`]): one battle per episode, a
//! [`BatchPolicy`] choosing every live battle's actions at once (a network's
//! forward pass over the round), the battles stepped on a thread pool. Episode
//! `k` is battle `k` of the seed with its own simulator and policy streams, so
//! a dataset depends on the seed, the episode count and the policy only, not on
//! the thread count. The online QMIX trainer fills its replay buffer with the
//! same rounds and the same [`Episode`] records.

use std::io::{Read, Write};

use macca_envs::smac::{Outcome, SmacEnv, SmacMap, SmacPolicy};
use macca_envs::Rng;
use rayon::prelude::*;

use crate::card::{ActionSpace, Card, Metric, ReferenceScores, ReturnStats, Returns, Tier};
use crate::dataset::{Arrays, Dataset, Discrete};
use crate::error::DataError;
use crate::{FORMAT_NAME, FORMAT_VERSION_DISCRETE, MACCA_VERSION};

/// One episode as the battle produced it: `len + 1` rows of what the agents
/// saw (the last one after the final step) and `len` rows of what they did
/// and earned (the CFCQL layout, one episode).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Episode {
    /// `[len + 1, N, obs_size]`.
    pub obs: Vec<f32>,
    /// `[len + 1, state_size]`.
    pub state: Vec<f32>,
    /// `[len + 1, N, n_actions]`, 0/1.
    pub avail: Vec<u8>,
    /// `[len, N]` action indices.
    pub actions: Vec<u16>,
    /// `[len]`.
    pub team: Vec<f32>,
    /// `[len, N]`: each ally's own credit.
    pub credit: Vec<f32>,
    /// How it ended (won, lost, drawn: terminal; timeout: truncated).
    pub outcome: Outcome,
}

impl Episode {
    /// Steps taken.
    pub fn len(&self) -> usize {
        self.team.len()
    }
    pub fn is_empty(&self) -> bool {
        self.team.is_empty()
    }
    /// Whether it ended in a terminal state (a win, a loss or a draw), not at the limit.
    pub fn terminal(&self) -> bool {
        matches!(self.outcome, Outcome::Won | Outcome::Lost | Outcome::Draw)
    }
    pub fn won(&self) -> bool {
        self.outcome == Outcome::Won
    }
    /// The sum of the team reward.
    pub fn team_return(&self) -> f64 {
        self.team.iter().map(|&r| r as f64).sum()
    }

    /// Appends what the agents see in `env` now.
    pub(crate) fn observe(&mut self, env: &SmacEnv) {
        let (n, o, s, a) = (env.n_agents(), env.obs_size(), env.state_size(), env.n_actions());
        let (lo, ls, la) = (self.obs.len(), self.state.len(), self.avail.len());
        self.obs.resize(lo + n * o, 0.0);
        self.state.resize(ls + s, 0.0);
        self.avail.resize(la + n * a, 0);
        for i in 0..n {
            env.obs_into(i, &mut self.obs[lo + i * o..lo + (i + 1) * o]);
            env.avail_into(i, &mut self.avail[la + i * a..la + (i + 1) * a]);
        }
        env.state_into(&mut self.state[ls..]);
    }

    /// Steps `env` with `actions` (each available) and records the step and what follows it.
    pub(crate) fn step(&mut self, env: &mut SmacEnv, actions: &[usize]) {
        env.step(actions).expect("the policy chooses available actions");
        self.actions.extend(actions.iter().map(|&a| a as u16));
        self.team.push(env.reward() as f32);
        self.credit.extend(env.credit().iter().map(|&c| c as f32));
        self.outcome = env.outcome();
        self.observe(env);
    }

    /// Gives back the spare capacity of its rows: grown a step at a time, an
    /// episode's arrays hold up to twice its length, and a QMIX buffer keeps
    /// 5,000 episodes.
    pub(crate) fn shrink_to_fit(&mut self) {
        self.obs.shrink_to_fit();
        self.state.shrink_to_fit();
        self.avail.shrink_to_fit();
        self.actions.shrink_to_fit();
        self.team.shrink_to_fit();
        self.credit.shrink_to_fit();
    }

    /// Whether its rows hold no spare capacity ([`Episode::shrink_to_fit`]).
    pub fn is_compact(&self) -> bool {
        self.obs.capacity() == self.obs.len()
            && self.state.capacity() == self.state.len()
            && self.avail.capacity() == self.avail.len()
            && self.actions.capacity() == self.actions.len()
            && self.team.capacity() == self.team.len()
            && self.credit.capacity() == self.credit.len()
    }

    /// Writes the episode (little-endian, lengths first) for a checkpoint.
    pub fn write_to(&self, w: &mut impl Write) -> std::io::Result<()> {
        let code: u8 = match self.outcome {
            Outcome::Running => 0,
            Outcome::Won => 1,
            Outcome::Lost => 2,
            Outcome::Draw => 3,
            Outcome::Timeout => 4,
        };
        w.write_all(&[code])?;
        for n in [
            self.obs.len(),
            self.state.len(),
            self.avail.len(),
            self.actions.len(),
            self.team.len(),
            self.credit.len(),
        ] {
            w.write_all(&(n as u64).to_le_bytes())?;
        }
        let f32s = |w: &mut dyn Write, v: &[f32]| -> std::io::Result<()> {
            let bytes: Vec<u8> = v.iter().flat_map(|x| x.to_le_bytes()).collect();
            w.write_all(&bytes)
        };
        f32s(w, &self.obs)?;
        f32s(w, &self.state)?;
        w.write_all(&self.avail)?;
        let acts: Vec<u8> = self.actions.iter().flat_map(|x| x.to_le_bytes()).collect();
        w.write_all(&acts)?;
        f32s(w, &self.team)?;
        f32s(w, &self.credit)
    }

    /// Skips one record of what [`Episode::write_to`] wrote (its header read,
    /// its arrays passed over).
    pub fn skip_from<R: Read + std::io::Seek>(r: &mut std::io::BufReader<R>) -> std::io::Result<()> {
        let (_, lens) = Self::read_header(r)?;
        // Bytes per element of obs, state, avail, actions, team and credit.
        let widths = [4, 4, 1, 2, 4, 4];
        let payload: usize = lens.iter().zip(widths).map(|(n, w)| n * w).sum();
        r.seek_relative(payload as i64)
    }

    /// A record's outcome and the lengths of its six arrays.
    fn read_header(r: &mut impl Read) -> std::io::Result<(Outcome, [usize; 6])> {
        let mut code = [0u8; 1];
        r.read_exact(&mut code)?;
        let outcome = match code[0] {
            0 => Outcome::Running,
            1 => Outcome::Won,
            2 => Outcome::Lost,
            3 => Outcome::Draw,
            4 => Outcome::Timeout,
            c => {
                return Err(std::io::Error::new(
                    std::io::ErrorKind::InvalidData,
                    format!("outcome code {c}"),
                ))
            }
        };
        let mut lens = [0usize; 6];
        for l in &mut lens {
            let mut b = [0u8; 8];
            r.read_exact(&mut b)?;
            *l = u64::from_le_bytes(b) as usize;
            if *l > 1 << 32 {
                return Err(std::io::Error::new(std::io::ErrorKind::InvalidData, "array length"));
            }
        }
        Ok((outcome, lens))
    }

    /// Reads what [`Episode::write_to`] wrote.
    pub fn read_from(r: &mut impl Read) -> std::io::Result<Episode> {
        let (outcome, lens) = Self::read_header(r)?;
        // Read as the bytes come, never a buffer of the length the header
        // claims before they are there (a damaged header may claim 16 GB).
        let bytes = |r: &mut dyn Read, n: usize| -> std::io::Result<Vec<u8>> {
            let mut v = Vec::new();
            r.take(n as u64).read_to_end(&mut v)?;
            if v.len() != n {
                return Err(std::io::Error::new(
                    std::io::ErrorKind::UnexpectedEof,
                    format!("a record cut short: {} of {n} bytes", v.len()),
                ));
            }
            Ok(v)
        };
        let f32s = |r: &mut dyn Read, n: usize| -> std::io::Result<Vec<f32>> {
            Ok(bytes(r, 4 * n)?
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect())
        };
        Ok(Episode {
            obs: f32s(r, lens[0])?,
            state: f32s(r, lens[1])?,
            avail: bytes(r, lens[2])?,
            actions: bytes(r, 2 * lens[3])?
                .chunks_exact(2)
                .map(|c| u16::from_le_bytes([c[0], c[1]]))
                .collect(),
            team: f32s(r, lens[4])?,
            credit: f32s(r, lens[5])?,
            outcome,
        })
    }
}

/// Chooses the actions of a round of battles at once.
pub trait BatchPolicy {
    /// A round of `n` battles starts (recurrent policies clear their memory).
    fn begin(&mut self, n: usize);
    /// Fills `out` (`[n, N]`) with every battle's actions, each available;
    /// `live[b]` says whether battle `b` is still running (the actions of the
    /// others are ignored). `rngs[b]` is battle `b`'s own stream.
    fn act(&mut self, envs: &[SmacEnv], live: &[bool], rngs: &mut [Rng], out: &mut [usize]);
}

/// Uniform over each agent's available actions.
pub struct RandomPolicy;

impl BatchPolicy for RandomPolicy {
    fn begin(&mut self, _n: usize) {}
    fn act(&mut self, envs: &[SmacEnv], live: &[bool], rngs: &mut [Rng], out: &mut [usize]) {
        let n = envs.first().map_or(0, SmacEnv::n_agents);
        for (b, env) in envs.iter().enumerate() {
            if live[b] {
                SmacPolicy::Random.act(env, &mut rngs[b], &mut out[b * n..(b + 1) * n]);
            }
        }
    }
}

/// The simulator seed of episode `k` of a job seeded `seed`.
pub(crate) fn episode_seed(seed: u64, k: usize) -> u64 {
    let mut z = seed ^ (k as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ 0x5A4C_DA7A;
    macca_envs::rng::splitmix64(&mut z)
}

/// The policy stream of episode `k` of a job seeded `seed`.
pub(crate) fn episode_rng(seed: u64, k: usize) -> Rng {
    Rng::new(seed, 0x5A4C_0000 ^ k as u64)
}

/// A thread pool of `threads` threads for stepping battles.
pub fn pool(threads: usize) -> Result<rayon::ThreadPool, DataError> {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads.max(1))
        .build()
        .map_err(|e| DataError::Invalid(format!("--threads: cannot start {threads} threads: {e}")))
}

/// Runs episodes `first .. first + count` of the job seeded `seed` on `map` to
/// their ends in lock-step under `policy`, stepping the battles on `pool`.
pub fn run_round(
    map: SmacMap,
    seed: u64,
    first: usize,
    count: usize,
    policy: &mut dyn BatchPolicy,
    pool: &rayon::ThreadPool,
) -> Vec<Episode> {
    let mut envs: Vec<SmacEnv> = (first..first + count)
        .map(|k| SmacEnv::new(map, episode_seed(seed, k)))
        .collect();
    let mut rngs: Vec<Rng> = (first..first + count).map(|k| episode_rng(seed, k)).collect();
    let mut eps: Vec<Episode> = envs
        .iter()
        .map(|env| {
            let mut e = Episode::default();
            e.observe(env);
            e
        })
        .collect();
    let n = map.agents().len();
    let mut acts = vec![0usize; count * n];
    let mut live = vec![true; count];
    policy.begin(count);
    while live.iter().any(|&l| l) {
        policy.act(&envs, &live, &mut rngs, &mut acts);
        pool.install(|| {
            envs.par_iter_mut()
                .zip(eps.par_iter_mut())
                .zip(acts.par_chunks(n))
                .filter(|((env, _), _)| !env.done())
                .for_each(|((env, e), a)| e.step(env, a))
        });
        for (l, env) in live.iter_mut().zip(&envs) {
            *l = !env.done();
        }
    }
    for e in &mut eps {
        e.shrink_to_fit();
    }
    eps
}

/// Battles per round when many episodes are played.
const ROUND: usize = 256;

/// Episodes `0 .. episodes` of the job seeded `seed`, in rounds of at most 256
/// battles ([`run_round`]).
pub fn run_rounds(
    map: SmacMap,
    seed: u64,
    episodes: usize,
    policy: &mut dyn BatchPolicy,
    pool: &rayon::ThreadPool,
) -> Vec<Episode> {
    let mut eps = Vec::with_capacity(episodes);
    for_each_round(map, seed, episodes, policy, pool, &mut |round| eps.extend(round));
    eps
}

/// Plays episodes `0 .. episodes` as [`run_rounds`] does, handing each round
/// to `each` before the next is played.
fn for_each_round(
    map: SmacMap,
    seed: u64,
    episodes: usize,
    policy: &mut dyn BatchPolicy,
    pool: &rayon::ThreadPool,
    each: &mut dyn FnMut(Vec<Episode>),
) {
    for first in (0..episodes).step_by(ROUND) {
        each(run_round(map, seed, first, ROUND.min(episodes - first), policy, pool));
    }
}

/// The refusal of an empty collection or rollout (`--episodes 0`), before any work.
pub fn check_episodes(map: SmacMap, episodes: usize) -> Result<(), DataError> {
    if episodes == 0 {
        return Err(DataError::Invalid("--episodes: expected at least 1".into()));
    }
    // The arrays of episodes that each run to the limit.
    let info = map.info();
    let (n, o, s, a) = (info.n_agents, info.obs_size, info.state_size, info.n_actions);
    let per_step = 2 * n * o * 4 + 2 * s * 4 + 2 * n * a + 2 * n * 4 + 16;
    macca_envs::limits::check_memory(
        "--episodes",
        episodes,
        &format!("episodes of {} (up to {} steps each)", info.id, info.episode_limit),
        (per_step * info.episode_limit) as u64,
    )
    .map_err(|e| DataError::Invalid(e.to_string()))
}

/// `episodes` episodes of `map` under `policy` on `threads` threads, in rounds
/// of 256 battles, as a dataset of `tier`. Each round goes into the arrays
/// before the next is played, so at most a round of episodes is held beside
/// them (the peak is about the arrays' size, not theirs plus the episodes').
pub fn collect_episodes(
    map: SmacMap,
    tier: Tier,
    episodes: usize,
    seed: u64,
    threads: usize,
    behaviour: &str,
    policy: &mut dyn BatchPolicy,
) -> Result<Dataset, DataError> {
    check_episodes(map, episodes)?;
    let pool = pool(threads)?;
    let mut b = ArraysBuilder::new(map, 0, episodes);
    for_each_round(map, seed, episodes, policy, &pool, &mut |round| {
        for e in &round {
            b.push(e);
        }
    });
    b.finish(card(map, tier, seed, behaviour))
}

/// The dataset of `eps` (episodes of `map`), as `tier`.
pub fn episodes_dataset(
    map: SmacMap,
    tier: Tier,
    seed: u64,
    behaviour: &str,
    eps: &[Episode],
) -> Result<Dataset, DataError> {
    let rows: usize = eps.iter().map(Episode::len).sum();
    let mut b = ArraysBuilder::new(map, rows, eps.len());
    for e in eps {
        b.push(e);
    }
    b.finish(card(map, tier, seed, behaviour))
}

/// The episodes of a discrete dataset (format version 2), as they were played:
/// the inverse of [`episodes_dataset`]. Each holds its observations, states
/// and available actions once (the dataset holds each observation twice, as
/// `obs` and as the step before's `next_obs`), so a learner that samples whole
/// episodes keeps about half the dataset's memory. An episode won is
/// [`Outcome::Won`], another that ended in a terminal [`Outcome::Lost`] (a
/// dataset does not tell a loss from a draw), one cut at the limit
/// [`Outcome::Timeout`]; without individual rewards, `credit` is empty.
pub fn dataset_episodes(ds: &Dataset) -> Result<Vec<Episode>, DataError> {
    let (n, o, s) = episode_dims(ds)?;
    let (state, next_state) = (
        ds.state.as_deref().unwrap_or(&[]),
        ds.next_state.as_deref().unwrap_or(&[]),
    );
    let ranges = ds.episodes();
    let mut out = Vec::with_capacity(ranges.len());
    for (e, r) in ranges.iter().enumerate() {
        let (a, b) = (r.start, r.end);
        let rows = |v: &[f32], w: usize, next: &[f32]| -> Vec<f32> {
            let mut x = v[a * w..b * w].to_vec();
            x.extend_from_slice(&next[(b - 1) * w..b * w]);
            x
        };
        out.push(episode_of(
            ds,
            e,
            r.clone(),
            rows(&ds.obs, n * o, &ds.next_obs),
            rows(state, s, next_state),
        ));
    }
    Ok(out)
}

/// The episodes of the discrete dataset in directory `dir`, as
/// [`dataset_episodes`] gives them, read without holding its observations
/// and states whole ([`Dataset::load_streamed`]): each transition's `obs` and
/// `state` go straight into its episode, and of `next_obs` and `next_state`
/// only each episode's last row is kept. What is held at the peak is about
/// the episodes themselves, half the arrays on disk (MMM2 Expert: the
/// observations are 3.4 GB as episodes, 6.8 GB in the file).
pub fn load_episodes(dir: &std::path::Path) -> Result<(Card, Vec<Episode>), DataError> {
    let (card, eps, _) = load_episodes_with(dir, false)?;
    Ok((card, eps))
}

/// [`load_episodes`] with the observations left in the dataset's file where
/// its `obs` entry is stored uncompressed (as macca writes it): the episodes
/// come back with `obs` empty, and [`EpisodeObs`] reads an episode's when it
/// is asked for (MMM2 Expert: 3.4 GB not held). Every observation is still
/// read once here, and checked as [`Dataset::load`] checks it. A compressed
/// entry gives the episodes with their observations, and `None`.
pub fn load_episodes_obs_on_disk(dir: &std::path::Path) -> Result<(Card, Vec<Episode>, Option<EpisodeObs>), DataError> {
    load_episodes_with(dir, true)
}

/// The observations of a dataset's episodes left in its file
/// ([`load_episodes_obs_on_disk`]): each episode's transitions' `obs` rows
/// are read from the file when asked for, and its last observation (its last
/// transition's `next_obs`) is held.
pub struct EpisodeObs {
    array: crate::npy::ArrayOnDisk,
    /// Each episode's first transition and steps.
    first: Vec<usize>,
    len: Vec<usize>,
    /// `[E, N·O]`: each episode's last observation.
    last: Vec<f32>,
    /// `N·O`.
    row: usize,
}

impl EpisodeObs {
    /// Episode `e`'s observations `[len + 1, N, O]` into `out` (replacing what
    /// it held), as [`Episode::obs`] would hold them.
    pub fn read(&self, e: usize, out: &mut Vec<f32>) -> Result<(), DataError> {
        out.clear();
        self.array.read_rows(self.first[e], self.len[e], out)?;
        out.extend_from_slice(&self.last[e * self.row..(e + 1) * self.row]);
        Ok(())
    }

    /// The file offset of episode `e`'s first observation value.
    pub fn offset_of(&self, e: usize) -> u64 {
        self.array.offset_of(self.first[e] * self.row)
    }

    /// Keeps the episodes whose `keep` is true, in order (as `Vec::retain`
    /// does to the episodes themselves).
    pub fn retain(&mut self, keep: &[bool]) {
        let row = self.row;
        let mut last = Vec::with_capacity(self.last.len());
        for (e, _) in keep.iter().enumerate().filter(|(_, &k)| k) {
            last.extend_from_slice(&self.last[e * row..(e + 1) * row]);
        }
        let pick = |v: &[usize]| v.iter().zip(keep).filter(|(_, &k)| k).map(|(&x, _)| x).collect();
        self.first = pick(&self.first);
        self.len = pick(&self.len);
        self.last = last;
    }
}

fn load_episodes_with(
    dir: &std::path::Path,
    obs_on_disk: bool,
) -> Result<(Card, Vec<Episode>, Option<EpisodeObs>), DataError> {
    let mut st = Dataset::load_streamed(dir, &crate::dataset::STREAMABLE)?;
    let array = if obs_on_disk { st.on_disk("obs")? } else { None };
    let ds = &st.dataset;
    let (n, o, s) = episode_dims(ds)?;
    let ranges = ds.episodes();
    let held = if array.is_some() { 0 } else { n * o };
    let mut eps: Vec<Episode> = ranges
        .iter()
        .enumerate()
        .map(|(e, r)| {
            let l = r.len() + 1;
            episode_of(
                ds,
                e,
                r.clone(),
                Vec::with_capacity(l * held),
                Vec::with_capacity(l * s),
            )
        })
        .collect();
    // The episode of each transition, and whether it is the episode's last.
    let mut owner = Vec::with_capacity(ds.len());
    for (e, r) in ranges.iter().enumerate() {
        owner.extend(r.clone().map(|t| (e as u32, t + 1 == r.end)));
    }
    let card = ds.card.clone();
    let mut last = Vec::with_capacity(if array.is_some() { ranges.len() * n * o } else { 0 });
    for (name, last_only, obs) in [
        ("obs", false, true),
        ("next_obs", true, true),
        ("state", false, false),
        ("next_state", true, false),
    ] {
        let on_disk = obs && array.is_some();
        st.rows(name, &mut |t, row| {
            let (e, is_last) = owner[t];
            if last_only && !is_last {
                return Ok(());
            }
            match (on_disk, last_only) {
                // Checked, and left in the file.
                (true, false) => {}
                (true, true) => last.extend_from_slice(row),
                (false, _) => {
                    let ep = &mut eps[e as usize];
                    if obs { &mut ep.obs } else { &mut ep.state }.extend_from_slice(row);
                }
            }
            Ok(())
        })?;
    }
    let obs = array.map(|array| EpisodeObs {
        array,
        first: ranges.iter().map(|r| r.start).collect(),
        len: ranges.iter().map(|r| r.len()).collect(),
        last,
        row: n * o,
    });
    Ok((card, eps, obs))
}

/// Agents, observation width and state width of a discrete dataset with
/// states, or the error saying what it is not.
fn episode_dims(ds: &Dataset) -> Result<(usize, usize, usize), DataError> {
    let bad = |what: &str| DataError::Invalid(format!("{} {}: {what}", ds.card.env, ds.card.tier));
    // (Streamed, the state arrays are present but empty.)
    if ds.discrete.is_none() || ds.state.is_none() || ds.next_state.is_none() {
        return Err(bad("not a discrete dataset with states (format version 2)"));
    }
    if ds.card.action_space.n_discrete().is_none() {
        return Err(bad("its action space is not discrete"));
    }
    Ok((ds.n_agents(), ds.obs_width(), ds.card.state_dim.unwrap_or(0)))
}

/// Episode `e` of `ds` (transitions `r`) with its observations and states
/// `[len + 1, ...]` (or room for them) and the rest from `ds`'s arrays.
fn episode_of(ds: &Dataset, e: usize, r: std::ops::Range<usize>, obs: Vec<f32>, state: Vec<f32>) -> Episode {
    let (n, k) = (ds.n_agents(), ds.card.action_space.n_discrete().unwrap_or(0));
    let d = ds.discrete.as_ref().expect("checked by episode_dims");
    let (a, b) = (r.start, r.end);
    let mut avail = d.avail_actions[a * n * k..b * n * k].to_vec();
    avail.extend_from_slice(&d.next_avail_actions[(b - 1) * n * k..b * n * k]);
    let terminal = ds.terminals[b - 1] != 0;
    Episode {
        obs,
        state,
        avail,
        actions: ds.actions[a * n..b * n].iter().map(|&x| x as u16).collect(),
        team: ds.team_reward[a..b].to_vec(),
        credit: ds
            .individual_rewards
            .as_ref()
            .map_or_else(Vec::new, |v| v[a * n..b * n].to_vec()),
        outcome: match (d.battle_won.as_deref().and_then(|w| w.get(e)), terminal) {
            (Some(1), _) => Outcome::Won,
            (_, true) => Outcome::Lost,
            (_, false) => Outcome::Timeout,
        },
    }
}

/// A dataset's arrays, built episode by episode (format v2's discrete layout),
/// so that a caller reading or playing episodes one at a time holds one.
pub struct ArraysBuilder {
    /// Agents, observation size, state size, actions.
    dims: (usize, usize, usize, usize),
    a: Arrays,
    d: Discrete,
    won: Vec<u8>,
}

impl ArraysBuilder {
    /// Room for `rows` transitions and `episodes` episodes (0: grown as pushed).
    pub fn new(map: SmacMap, rows: usize, episodes: usize) -> ArraysBuilder {
        let info = map.info();
        let (n, o, s, na) = (info.n_agents, info.obs_size, info.state_size, info.n_actions);
        let mut a = Arrays {
            individual_rewards: Some(Vec::with_capacity(rows * n)),
            state: Some(Vec::with_capacity(rows * s)),
            next_state: Some(Vec::with_capacity(rows * s)),
            ..Arrays::default()
        };
        a.obs.reserve(rows * n * o);
        a.next_obs.reserve(rows * n * o);
        ArraysBuilder {
            dims: (n, o, s, na),
            a,
            d: Discrete::default(),
            won: Vec::with_capacity(episodes),
        }
    }

    /// Appends episode `e`'s transitions.
    pub fn push(&mut self, e: &Episode) {
        let (n, o, s, na) = self.dims;
        let (a, d) = (&mut self.a, &mut self.d);
        let l = e.len();
        a.obs.extend_from_slice(&e.obs[..l * n * o]);
        a.next_obs.extend_from_slice(&e.obs[n * o..]);
        a.actions.extend(e.actions.iter().map(|&x| x as f32));
        a.team_reward.extend_from_slice(&e.team);
        a.individual_rewards.as_mut().expect("set").extend_from_slice(&e.credit);
        a.terminals.extend((0..l).map(|t| u8::from(t + 1 == l && e.terminal())));
        a.truncations
            .extend((0..l).map(|t| u8::from(t + 1 == l && e.outcome == Outcome::Timeout)));
        a.state.as_mut().expect("set").extend_from_slice(&e.state[..l * s]);
        a.next_state.as_mut().expect("set").extend_from_slice(&e.state[s..]);
        d.avail_actions.extend_from_slice(&e.avail[..l * n * na]);
        d.next_avail_actions.extend_from_slice(&e.avail[n * na..]);
        self.won.push(u8::from(e.won()));
    }

    /// The validated dataset of `card` and the episodes pushed.
    pub fn finish(self, card: Card) -> Result<Dataset, DataError> {
        let ArraysBuilder { mut a, mut d, won, .. } = self;
        d.battle_won = Some(won);
        a.discrete = Some(d);
        let ds = Dataset::from_arrays(card, a);
        ds.validate()?;
        Ok(ds)
    }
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
        &mut RandomPolicy,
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
