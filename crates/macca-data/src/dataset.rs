//! The dataset: arrays in memory, validation, saving and loading.

use std::borrow::Cow;
use std::ops::Range;
use std::path::Path;

use crate::card::{Card, Metric};
use crate::error::DataError;
use crate::npy::{ArrayInfo, Elem, NpzReader, NpzWriter};
use crate::stats::{episode_ranges, EpisodeReturns};
use crate::store::{read_file, write_dir_atomically, write_file};

/// The arrays a `data.npz` may hold, in the order they are written (the last
/// three in discrete datasets only, format version 2).
pub const ARRAYS: [&str; 12] = [
    "obs",
    "next_obs",
    "actions",
    "team_reward",
    "individual_rewards",
    "terminals",
    "truncations",
    "state",
    "next_state",
    "avail_actions",
    "next_avail_actions",
    "battle_won",
];

/// The arrays of discrete datasets only (format version 2; `battle_won` is
/// required by the win-rate metric, and absent where the outcomes are unknown,
/// as in imported CFCQL files).
pub const DISCRETE_ARRAYS: [&str; 3] = ["avail_actions", "next_avail_actions", "battle_won"];

const U8_ARRAYS: [&str; 5] = [
    "terminals",
    "truncations",
    "avail_actions",
    "next_avail_actions",
    "battle_won",
];
const CARD_FILE: &str = "card.json";
const DATA_FILE: &str = "data.npz";
const LAYOUT: &str = "a dataset directory holds card.json and data.npz";

/// A dataset in memory: its card and its arrays ([`Arrays`], which it derefs
/// to, so that `ds.obs` reads the arrays' field).
#[derive(Clone, Debug, PartialEq)]
pub struct Dataset {
    pub card: Card,
    pub arrays: Arrays,
}

impl std::ops::Deref for Dataset {
    type Target = Arrays;
    fn deref(&self) -> &Arrays {
        &self.arrays
    }
}

impl std::ops::DerefMut for Dataset {
    fn deref_mut(&mut self) -> &mut Arrays {
        &mut self.arrays
    }
}

/// What a discrete, episodic dataset (format version 2, the SMAC maps) holds
/// beyond the common arrays; `actions` are then `[T, N]` action indices
/// (int64 in `data.npz`; whole numbers in [`Dataset::actions`], `[T, N, 1]`).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Discrete {
    /// `[T, N, n_actions]` 0/1: the actions each agent could take at `obs`.
    pub avail_actions: Vec<u8>,
    /// `[T, N, n_actions]` 0/1: at `next_obs`.
    pub next_avail_actions: Vec<u8>,
    /// `[episodes]` 0/1: whether each episode was won (only an episode that
    /// ends in a terminal can be); `None` where unknown (metric `team`).
    pub battle_won: Option<Vec<u8>>,
}

/// A dataset's arrays, flat and row-major. With `T` transitions, `N` agents,
/// `O` the largest observation size, `A` the action size and `S` the state
/// size: `obs` and `next_obs` are `[T, N, O]` (zero-padded beyond each agent's
/// size), `actions` `[T, N, A]`, `team_reward`, `terminals` and `truncations`
/// `[T]`, `individual_rewards` `[T, N]`, `state` and `next_state` `[T, S]`.
/// `Arrays::default()` fills the optional ones with none and the episode
/// flags with nothing (see [`Dataset::from_arrays`]).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Arrays {
    pub obs: Vec<f32>,
    pub next_obs: Vec<f32>,
    pub actions: Vec<f32>,
    pub team_reward: Vec<f32>,
    /// Ground truth for evaluation only; absent when the environment has none.
    pub individual_rewards: Option<Vec<f32>>,
    /// Empty: no terminal anywhere.
    pub terminals: Vec<u8>,
    /// Empty: a truncation every `card.episode_length` transitions.
    pub truncations: Vec<u8>,
    pub state: Option<Vec<f32>>,
    pub next_state: Option<Vec<f32>>,
    pub discrete: Option<Discrete>,
}

impl Arrays {
    /// The four arrays every dataset has; the others empty (see [`Arrays`]).
    pub fn new(obs: Vec<f32>, next_obs: Vec<f32>, actions: Vec<f32>, team_reward: Vec<f32>) -> Arrays {
        Arrays {
            obs,
            next_obs,
            actions,
            team_reward,
            ..Arrays::default()
        }
    }
}

/// The joint state `[T, sum(dims)]`: each transition's agents' true-size
/// observations, concatenated in agent order, from `obs` `[T, n, o]`.
pub fn joint_state(obs: &[f32], n: usize, o: usize, dims: &[usize]) -> Vec<f32> {
    let mut out = Vec::new();
    joint_state_into(obs, n, o, dims, &mut out);
    out
}

/// [`joint_state`] into `out` (cleared first; no allocation once it is large enough).
pub fn joint_state_into(obs: &[f32], n: usize, o: usize, dims: &[usize], out: &mut Vec<f32>) {
    out.clear();
    if n * o == 0 {
        return;
    }
    let width: usize = dims.iter().sum();
    out.reserve(obs.len() / (n * o) * width);
    for row in obs.chunks_exact(n * o) {
        for (i, &d) in dims.iter().enumerate().take(n) {
            out.extend_from_slice(&row[i * o..i * o + d]);
        }
    }
}

/// Row-major index of flat position `k` in `shape`.
pub(crate) fn unravel(mut k: usize, shape: &[u64]) -> Vec<u64> {
    let mut idx = vec![0u64; shape.len()];
    for d in (0..shape.len()).rev() {
        let s = shape[d].max(1) as usize;
        idx[d] = (k % s) as u64;
        k /= s;
    }
    idx
}

fn u(v: usize) -> u64 {
    v as u64
}

impl Dataset {
    /// The dataset of `card` and `arrays`, with the card's transitions, episodes
    /// and return statistics computed from the arrays ([`Dataset::refresh_card`]).
    /// Empty `terminals` mean none; empty `truncations` mean one at the end of
    /// every `card.episode_length` transitions. Nothing else is checked here:
    /// [`Dataset::validate`] checks the whole.
    pub fn from_arrays(card: Card, mut arrays: Arrays) -> Dataset {
        let t = arrays.team_reward.len();
        let len = card.episode_length.max(1);
        if arrays.terminals.is_empty() {
            arrays.terminals = vec![0; t];
        }
        if arrays.truncations.is_empty() {
            arrays.truncations = (0..t).map(|k| ((k + 1) % len == 0) as u8).collect();
        }
        let mut ds = Dataset { card, arrays };
        ds.refresh_card();
        ds
    }

    /// `T`, the number of transitions.
    pub fn len(&self) -> usize {
        self.team_reward.len()
    }

    pub fn is_empty(&self) -> bool {
        self.team_reward.is_empty()
    }

    /// `N`.
    pub fn n_agents(&self) -> usize {
        self.card.n_agents
    }

    /// `O`, the width of the observation arrays.
    pub fn obs_width(&self) -> usize {
        self.card.obs_width()
    }

    /// True observation size of each agent.
    pub fn obs_dims(&self) -> &[usize] {
        &self.card.obs_dims
    }

    /// `A`.
    pub fn action_dim(&self) -> usize {
        self.card.action_space.dim
    }

    /// `S`, when the dataset has `state` arrays.
    pub fn state_dim(&self) -> Option<usize> {
        self.card.state_dim
    }

    /// `[T, N, O]`.
    pub fn obs_shape(&self) -> [usize; 3] {
        [self.len(), self.n_agents(), self.obs_width()]
    }

    /// `[T, N, A]`.
    pub fn actions_shape(&self) -> [usize; 3] {
        [self.len(), self.n_agents(), self.action_dim()]
    }

    /// Agent `i`'s observation at transition `t` (true size, no padding).
    pub fn obs_at(&self, t: usize, i: usize) -> &[f32] {
        let o = self.obs_width();
        let k = (t * self.n_agents() + i) * o;
        &self.obs[k..k + self.card.obs_dims[i]]
    }

    /// Agent `i`'s next observation at transition `t` (true size).
    pub fn next_obs_at(&self, t: usize, i: usize) -> &[f32] {
        let o = self.obs_width();
        let k = (t * self.n_agents() + i) * o;
        &self.next_obs[k..k + self.card.obs_dims[i]]
    }

    /// Agent `i`'s action at transition `t`.
    pub fn action_at(&self, t: usize, i: usize) -> &[f32] {
        let a = self.action_dim();
        let k = (t * self.n_agents() + i) * a;
        &self.actions[k..k + a]
    }

    /// Whether transition `t` ends an episode.
    pub fn is_episode_end(&self, t: usize) -> bool {
        self.terminals[t] != 0 || self.truncations[t] != 0
    }

    /// The transitions of each episode (boundaries from `terminals | truncations`).
    pub fn episodes(&self) -> Vec<Range<usize>> {
        episode_ranges(&self.terminals, &self.truncations)
    }

    /// Per-episode returns on the card's metric and on the team reward (the
    /// win rate's metric: 1 for a won episode, else 0).
    pub fn episode_returns(&self) -> EpisodeReturns {
        let mut r = EpisodeReturns::compute(
            &self.episodes(),
            self.card.metric,
            &self.team_reward,
            self.individual_rewards.as_deref(),
            self.n_agents(),
        );
        if self.card.metric == Metric::WinRate {
            let won = self
                .discrete
                .as_ref()
                .and_then(|d| d.battle_won.as_deref())
                .unwrap_or(&[]);
            for (k, m) in r.metric.iter_mut().enumerate() {
                *m = won.get(k).map_or(0.0, |&w| w as f64);
            }
        }
        r
    }

    /// Sets the card's `transitions`, `episodes` and `returns` from the arrays.
    pub fn refresh_card(&mut self) {
        let r = self.episode_returns();
        self.card.transitions = self.len();
        self.card.episodes = self
            .terminals
            .iter()
            .zip(&self.truncations)
            .filter(|(a, b)| **a != 0 || **b != 0)
            .count();
        self.card.returns = r.stats();
    }

    /// The joint state `[T, sum(obs_dims)]` built from `obs`.
    pub fn joint_state_from_obs(&self) -> Vec<f32> {
        joint_state(&self.obs, self.n_agents(), self.obs_width(), &self.card.obs_dims)
    }

    /// The joint next state `[T, sum(obs_dims)]` built from `next_obs`.
    pub(crate) fn joint_next_state_from_obs(&self) -> Vec<f32> {
        joint_state(&self.next_obs, self.n_agents(), self.obs_width(), &self.card.obs_dims)
    }

    /// The joint state `[T, card.joint_state_dim()]`: `state` when present,
    /// else the concatenated observations.
    pub fn joint_state(&self) -> Cow<'_, [f32]> {
        match &self.state {
            Some(s) => Cow::Borrowed(s),
            None => Cow::Owned(self.joint_state_from_obs()),
        }
    }

    /// The joint next state, like [`Dataset::joint_state`].
    pub(crate) fn joint_next_state(&self) -> Cow<'_, [f32]> {
        match &self.next_state {
            Some(s) => Cow::Borrowed(s),
            None => Cow::Owned(self.joint_next_state_from_obs()),
        }
    }

    /// The shape each array must have according to the card.
    fn expected_shape(&self, name: &str) -> Vec<u64> {
        expected_shape(&self.card, name)
    }

    /// Checks everything the format requires (see the crate documentation);
    /// errors name `card.json` and `data.npz` without a directory.
    pub fn validate(&self) -> Result<(), DataError> {
        self.validate_in(Path::new(""))
    }

    /// [`Dataset::validate`], with errors naming the files inside `dir`.
    pub(crate) fn validate_in(&self, dir: &Path) -> Result<(), DataError> {
        self.validate_except(dir, &[])
    }

    /// [`Dataset::validate_in`] with the float arrays `streamed` left
    /// unchecked (they are empty; [`Streamed::rows`] checks their values).
    fn validate_except(&self, dir: &Path, streamed: &[&str]) -> Result<(), DataError> {
        let card_l = dir.join(CARD_FILE).display().to_string();
        let npz_l = dir.join(DATA_FILE).display().to_string();
        let c = &self.card;
        c.check(&card_l)?;
        presence_rules(
            c,
            &npz_l,
            &card_l,
            self.individual_rewards.is_some(),
            self.state.is_some(),
            self.next_state.is_some(),
            self.discrete.is_some(),
            self.discrete.as_ref().is_some_and(|d| d.battle_won.is_some()),
        )?;
        let (mut floats, flags) = (self.float_arrays(), self.flag_arrays());
        for (name, v) in floats.iter_mut() {
            if streamed.contains(name) {
                *v = None;
            }
        }
        for (name, len) in floats
            .iter()
            .filter_map(|(n, v)| v.map(|v| (*n, v.len())))
            .chain(flags.iter().map(|(n, v)| (*n, v.len())))
        {
            let shape = self.expected_shape(name);
            let want: u64 = shape
                .iter()
                .try_fold(1u64, |acc, &d| acc.checked_mul(d))
                .unwrap_or(u64::MAX);
            if want != len as u64 {
                return Err(DataError::Length {
                    path: npz_l.clone(),
                    array: name.to_string(),
                    expected: shape,
                    expected_len: want,
                    got_len: len as u64,
                });
            }
        }
        for (name, v) in floats.iter().filter_map(|(n, v)| v.map(|v| (*n, v))) {
            check_finite(name, v, 0, &self.expected_shape(name), &npz_l)?;
        }
        for (name, v) in [("obs", &self.obs), ("next_obs", &self.next_obs)] {
            if !streamed.contains(&name) {
                self.check_padding(name, v, 0, &npz_l)?;
            }
        }
        for (name, v) in &flags {
            if let Some(k) = v.iter().position(|&x| x > 1) {
                return Err(DataError::NotBinary {
                    path: npz_l.clone(),
                    array: name.to_string(),
                    index: unravel(k, &self.expected_shape(name)),
                    value: v[k] as f64,
                });
            }
        }
        self.check_episodes(&npz_l, &card_l)?;
        if let Some(d) = &self.discrete {
            self.check_discrete(d, &npz_l)?;
        }
        c.check_returns(&self.episode_returns().stats(), &card_l)
    }

    /// Actions are available indices; every agent has an available action at
    /// every step; only an episode that ends in a terminal is won.
    fn check_discrete(&self, d: &Discrete, npz_l: &str) -> Result<(), DataError> {
        let bad = |array: &str, msg: String| DataError::ArrayValue {
            path: npz_l.to_string(),
            array: array.to_string(),
            msg,
        };
        let k = self.card.action_space.n_discrete().unwrap_or(0);
        let n = self.n_agents();
        for (row, &a) in self.actions.iter().enumerate() {
            let (t, i) = (row / n, row % n);
            if !(a >= 0.0 && a.fract() == 0.0 && (a as usize) < k) {
                return Err(bad(
                    "actions",
                    format!("[{t}][{i}] is {a}, expected an action index in 0..{k}"),
                ));
            }
            if d.avail_actions[row * k + a as usize] == 0 {
                return Err(bad(
                    "actions",
                    format!("[{t}][{i}] is {a}, which avail_actions[{t}][{i}] marks unavailable"),
                ));
            }
        }
        for (name, v) in [
            ("avail_actions", &d.avail_actions),
            ("next_avail_actions", &d.next_avail_actions),
        ] {
            if let Some(row) = v.chunks_exact(k.max(1)).position(|r| r.iter().all(|&x| x == 0)) {
                return Err(bad(
                    name,
                    format!(
                        "[{}][{}] has no available action, expected at least one (the no-op of a dead unit)",
                        row / n,
                        row % n
                    ),
                ));
            }
        }
        let won = d.battle_won.as_deref().unwrap_or(&[]);
        for (e, r) in self.episodes().iter().enumerate().take(won.len()) {
            if won[e] != 0 && self.terminals[r.end - 1] == 0 {
                return Err(bad(
                    "battle_won",
                    format!(
                        "[{e}] is 1, but episode {e} (transitions {}..{}) ends in a truncation, not a terminal",
                        r.start, r.end
                    ),
                ));
            }
        }
        Ok(())
    }

    /// Each agent's observation padding in `v` is 0 (rows from index `first`).
    fn check_padding(&self, name: &str, v: &[f32], first: usize, label: &str) -> Result<(), DataError> {
        let (n, o) = (self.n_agents(), self.obs_width());
        let dims = &self.card.obs_dims;
        if dims.iter().all(|&d| d == o) {
            return Ok(());
        }
        for (t, row) in v.chunks_exact(n * o).enumerate() {
            for (i, &d) in dims.iter().enumerate() {
                let pad = &row[i * o + d..(i + 1) * o];
                if let Some(j) = pad.iter().position(|&x| x != 0.0) {
                    return Err(DataError::Padding {
                        path: label.to_string(),
                        array: name.to_string(),
                        index: vec![u(first + t), u(i), u(d + j)],
                        value: pad[j],
                        agent: i,
                        size: d,
                    });
                }
            }
        }
        Ok(())
    }

    fn check_episodes(&self, npz_l: &str, card_l: &str) -> Result<(), DataError> {
        let t = self.len();
        if !self.is_episode_end(t - 1) {
            return Err(DataError::Episodes {
                path: npz_l.to_string(),
                msg: format!(
                    "arrays 'terminals'/'truncations': the last transition (index {}) does not end an episode \
                     (expected 1 in either)",
                    t - 1
                ),
            });
        }
        let eps = self.episodes();
        if eps.len() != self.card.episodes {
            return Err(DataError::field(
                card_l,
                "episodes",
                format!(
                    "expected {} (the episode ends in {npz_l}'s terminals | truncations), got {}",
                    eps.len(),
                    self.card.episodes
                ),
            ));
        }
        let limit = self.card.episode_length;
        if let Some((k, r)) = eps.iter().enumerate().find(|(_, r)| r.len() > limit) {
            return Err(DataError::Episodes {
                path: npz_l.to_string(),
                msg: format!(
                    "episode {k} (transitions {}..{}) has {} steps, expected at most {limit} \
                     (card.json's episode_length)",
                    r.start,
                    r.end,
                    r.len()
                ),
            });
        }
        Ok(())
    }

    /// The float arrays by file name (`None`: an optional array this dataset lacks).
    fn float_arrays(&self) -> [(&'static str, Option<&[f32]>); 7] {
        [
            ("obs", Some(&self.obs)),
            ("next_obs", Some(&self.next_obs)),
            ("actions", Some(&self.actions)),
            ("team_reward", Some(&self.team_reward)),
            ("individual_rewards", self.individual_rewards.as_deref()),
            ("state", self.state.as_deref()),
            ("next_state", self.next_state.as_deref()),
        ]
    }

    /// The 0/1 arrays this dataset has, by file name.
    fn flag_arrays(&self) -> Vec<(&'static str, &[u8])> {
        let d = self.discrete.as_ref();
        [
            ("terminals", &self.terminals[..]),
            ("truncations", &self.truncations[..]),
        ]
        .into_iter()
        .chain(d.into_iter().flat_map(|d| {
            [
                ("avail_actions", &d.avail_actions[..]),
                ("next_avail_actions", &d.next_avail_actions[..]),
            ]
        }))
        .chain(d.and_then(|d| d.battle_won.as_deref()).map(|w| ("battle_won", w)))
        .collect()
    }

    /// Writes the dataset to directory `dir` (`card.json` and `data.npz`)
    /// after validating it. The files are built in a temporary sibling
    /// directory that is then renamed to `dir`, so `dir` is never partial. An
    /// existing non-empty `dir` is an error unless `overwrite`.
    pub fn save(&self, dir: &Path, overwrite: bool) -> Result<(), DataError> {
        self.validate_in(dir)?;
        let card_l = dir.join(CARD_FILE).display().to_string();
        let npz_l = dir.join(DATA_FILE).display().to_string();
        write_dir_atomically(dir, overwrite, |tmp| {
            write_file(&tmp.join(CARD_FILE), &card_l, self.card.to_json().as_bytes())?;
            let mut w = NpzWriter::create(&tmp.join(DATA_FILE), &npz_l)?;
            let (floats, flags) = (self.float_arrays(), self.flag_arrays());
            for name in ARRAYS {
                let shape = self.expected_shape(name);
                let float = floats.iter().find(|(n, _)| *n == name).and_then(|(_, v)| *v);
                let flag = flags.iter().find(|(n, _)| *n == name).map(|(_, v)| *v);
                match (float, flag) {
                    // Discrete actions are held as f32 and stored as indices.
                    (Some(v), _) if name == "actions" && self.discrete.is_some() => {
                        w.add_i64_from_f32(name, &shape, v)?
                    }
                    (Some(v), _) => w.add_f32(name, &shape, v)?,
                    (None, Some(v)) => w.add_u8(name, &shape, v)?,
                    (None, None) => {}
                }
            }
            w.finish()
        })
    }

    /// Reads and checks the card of the dataset in directory `dir` without its
    /// arrays (what a run needs to resolve its configuration).
    pub fn load_card(dir: &Path) -> Result<Card, DataError> {
        let card_p = dir.join(CARD_FILE);
        let card_l = card_p.display().to_string();
        if !dir.is_dir() {
            return Err(DataError::MissingFile {
                path: dir.display().to_string(),
                what: format!("not a directory; {LAYOUT}"),
            });
        }
        let bytes = read_file(&card_p, &card_l, LAYOUT)?;
        let text = String::from_utf8(bytes).map_err(|e| DataError::CardParse {
            path: card_l.clone(),
            msg: format!("not UTF-8 text ({e})"),
        })?;
        let card = Card::from_json(&text, &card_l)?;
        card.check(&card_l)?;
        Ok(card)
    }

    /// Reads and validates the dataset in directory `dir`: its card, then
    /// the arrays' headers against it, then the arrays.
    pub fn load(dir: &Path) -> Result<Dataset, DataError> {
        Ok(Dataset::load_streamed(dir, &[])?.dataset)
    }

    /// [`Dataset::load`] without holding the float arrays `streamed` (of
    /// [`STREAMABLE`]): the dataset comes back with them empty, checked from
    /// their headers, and [`Streamed::rows`] reads each a transition at a time
    /// with the checks `load` makes of its values. A learner that copies the
    /// observations into episodes thus never holds `obs` and `next_obs` whole.
    pub fn load_streamed(dir: &Path, streamed: &[&'static str]) -> Result<Streamed, DataError> {
        if let Some(bad) = streamed.iter().find(|n| !STREAMABLE.contains(n)) {
            return Err(DataError::Invalid(format!(
                "array '{bad}' cannot be streamed, expected one of {}",
                STREAMABLE.join(", ")
            )));
        }
        let card = Dataset::load_card(dir)?;
        let card_l = dir.join(CARD_FILE).display().to_string();
        let npz_p = dir.join(DATA_FILE);
        let npz_l = npz_p.display().to_string();
        if !npz_p.is_file() {
            return Err(DataError::MissingFile {
                path: npz_l,
                what: LAYOUT.into(),
            });
        }
        let mut z = NpzReader::open(&npz_p, &npz_l)?;
        let known = |n: &str| n.strip_suffix(".npy").is_some_and(|s| ARRAYS.contains(&s));
        if let Some(bad) = z.entry_names().into_iter().find(|n| !known(n)) {
            return Err(DataError::UnexpectedArray {
                path: npz_l,
                array: bad.strip_suffix(".npy").unwrap_or(&bad).to_string(),
                expected: ARRAYS.join(", "),
            });
        }
        Dataset::check_headers(&card, &mut z, &card_l, &npz_l)?;
        let arrays = Dataset::read_arrays(&mut z, card.action_space.n_discrete().is_some(), streamed)?;
        let dataset = Dataset { card, arrays };
        dataset.validate_except(dir, streamed)?;
        Ok(Streamed {
            dataset,
            z,
            npz_l,
            streamed: streamed.to_vec(),
        })
    }

    /// Every array's dtype and shape against `card` (`card_l` and `npz_l`
    /// name the files), from the headers alone.
    fn check_headers(card: &Card, z: &mut NpzReader, card_l: &str, npz_l: &str) -> Result<(), DataError> {
        let mut infos: Vec<(&str, ArrayInfo)> = Vec::new();
        let discrete = card.action_space.n_discrete().is_some();
        for name in ARRAYS {
            if let Some(info) = z.info(name)? {
                let (want, label) = if U8_ARRAYS.contains(&name) {
                    (Elem::U8, "uint8 ('|u1')")
                } else if name == "actions" && discrete {
                    // int32 is read too (a user's arrays); macca writes int64.
                    (
                        if info.elem == Elem::I32 { Elem::I32 } else { Elem::I64 },
                        "int64 ('<i8') action indices",
                    )
                } else {
                    (Elem::F32, "float32 ('<f4')")
                };
                if info.elem != want {
                    return Err(DataError::Dtype {
                        path: npz_l.to_string(),
                        array: name.to_string(),
                        expected: label.to_string(),
                        got: info.dtype_name(),
                    });
                }
                infos.push((name, info));
            }
        }
        let has = |n: &str| infos.iter().any(|(k, _)| *k == n);
        for name in ["obs", "next_obs", "actions", "team_reward", "terminals", "truncations"] {
            if !has(name) {
                return Err(DataError::MissingArray {
                    path: npz_l.to_string(),
                    array: name.to_string(),
                    why: "required".into(),
                });
            }
        }
        presence_rules(
            card,
            npz_l,
            card_l,
            has("individual_rewards"),
            has("state"),
            has("next_state"),
            DISCRETE_ARRAYS.iter().any(|n| has(n)),
            has("battle_won"),
        )?;
        if discrete {
            if let Some(m) = DISCRETE_ARRAYS[..2].iter().find(|n| !has(n)) {
                return Err(DataError::MissingArray {
                    path: npz_l.to_string(),
                    array: m.to_string(),
                    why: format!("required by {card_l}'s discrete action space"),
                });
            }
        }
        // Every array agrees on T but the card does not: the card is wrong.
        let firsts: Vec<u64> = infos
            .iter()
            .filter(|(n, _)| *n != "battle_won")
            .filter_map(|(_, i)| i.shape.first().copied())
            .collect();
        if !firsts.is_empty() && firsts.windows(2).all(|w| w[0] == w[1]) && firsts[0] != u(card.transitions) {
            return Err(DataError::field(
                card_l,
                "transitions",
                format!(
                    "expected {} (the length of every array in {npz_l}), got {}",
                    firsts[0], card.transitions
                ),
            ));
        }
        for (name, info) in &infos {
            let want = expected_shape(card, name);
            if info.shape != want {
                return Err(DataError::Shape {
                    path: npz_l.to_string(),
                    array: name.to_string(),
                    expected: want,
                    got: info.shape.clone(),
                    origin: "from card.json".into(),
                });
            }
        }
        Ok(())
    }

    /// The arrays of `z` (its headers checked), the discrete ones where
    /// `discrete`; those in `skip` are left empty.
    fn read_arrays(z: &mut NpzReader, discrete: bool, skip: &[&str]) -> Result<Arrays, DataError> {
        let mut f32s = |name: &str| -> Result<Option<Vec<f32>>, DataError> {
            if skip.contains(&name) {
                // Streamed: present (the headers say so) but not held.
                return Ok(z.info(name)?.map(|_| Vec::new()));
            }
            Ok(z.read_f32(name)?.map(|(_, v)| v))
        };
        let mut arrays = Arrays {
            obs: f32s("obs")?.unwrap_or_default(),
            next_obs: f32s("next_obs")?.unwrap_or_default(),
            actions: f32s("actions")?.unwrap_or_default(),
            team_reward: f32s("team_reward")?.unwrap_or_default(),
            individual_rewards: f32s("individual_rewards")?,
            state: f32s("state")?,
            next_state: f32s("next_state")?,
            ..Arrays::default()
        };
        arrays.terminals = z.read_u8("terminals")?.map(|(_, v)| v).unwrap_or_default();
        arrays.truncations = z.read_u8("truncations")?.map(|(_, v)| v).unwrap_or_default();
        if discrete {
            let mut u8s =
                |name: &str| -> Result<Vec<u8>, DataError> { Ok(z.read_u8(name)?.map(|(_, v)| v).unwrap_or_default()) };
            arrays.discrete = Some(Discrete {
                avail_actions: u8s("avail_actions")?,
                next_avail_actions: u8s("next_avail_actions")?,
                battle_won: z.read_u8("battle_won")?.map(|(_, v)| v),
            });
        }
        Ok(arrays)
    }
}

/// The float arrays [`Dataset::load_streamed`] can leave on disk.
pub const STREAMABLE: [&str; 4] = ["obs", "next_obs", "state", "next_state"];

/// A dataset read by [`Dataset::load_streamed`]: what it holds, and the
/// archive its streamed arrays are read from.
pub struct Streamed {
    pub dataset: Dataset,
    z: NpzReader,
    npz_l: String,
    streamed: Vec<&'static str>,
}

impl Streamed {
    /// The streamed array `name` left in the dataset's file, read a
    /// transition's rows at a time ([`crate::npy::ArrayOnDisk`]); `None` where
    /// its entry is compressed (it must then be read into memory).
    pub fn on_disk(&mut self, name: &str) -> Result<Option<crate::npy::ArrayOnDisk>, DataError> {
        let (_, width) = self.streamed_shape(name)?;
        self.z.locate_f32(name, width)
    }

    /// The shape streamed array `name` has and the values of one of its rows;
    /// an error for an array that was not streamed.
    fn streamed_shape(&self, name: &str) -> Result<(Vec<u64>, usize), DataError> {
        if !self.streamed.contains(&name) {
            return Err(DataError::Invalid(format!("array '{name}' was not streamed")));
        }
        let shape = self.dataset.expected_shape(name);
        let width = shape.iter().skip(1).product::<u64>() as usize;
        Ok((shape, width))
    }

    /// The streamed array `name`, one transition's values at a time (`[N, O]`
    /// of `obs`, `[S]` of `state`), passed to `sink` with the transition's
    /// index after the checks [`Dataset::load`] makes: every value finite,
    /// each agent's observation padding 0. An array the dataset lacks gives
    /// no rows.
    pub fn rows(
        &mut self,
        name: &str,
        sink: &mut dyn FnMut(usize, &[f32]) -> Result<(), DataError>,
    ) -> Result<(), DataError> {
        let (shape, width) = self.streamed_shape(name)?;
        let ds = &self.dataset;
        let padded = name == "obs" || name == "next_obs";
        let npz_l = self.npz_l.clone();
        self.z.read_f32_rows(name, width, &mut |t, row| {
            check_finite(name, row, t * width, &shape, &npz_l)?;
            if padded {
                ds.check_padding(name, row, t, &npz_l)?;
            }
            sink(t, row)
        })?;
        Ok(())
    }
}

/// Every value of `v` is finite; `v` starts at flat index `first` of array
/// `name` of `shape` (the error names the whole index).
fn check_finite(name: &str, v: &[f32], first: usize, shape: &[u64], label: &str) -> Result<(), DataError> {
    match v.iter().position(|x| !x.is_finite()) {
        Some(k) => Err(DataError::NonFinite {
            path: label.to_string(),
            array: name.to_string(),
            index: unravel(first + k, shape),
            value: v[k] as f64,
        }),
        None => Ok(()),
    }
}

/// The shape array `name` must have according to `card`.
fn expected_shape(card: &Card, name: &str) -> Vec<u64> {
    let (t, n, o, a) = (
        u(card.transitions),
        u(card.n_agents),
        u(card.obs_width()),
        u(card.action_space.dim),
    );
    match name {
        "obs" | "next_obs" => vec![t, n, o],
        "actions" if card.action_space.n_discrete().is_some() => vec![t, n],
        "actions" => vec![t, n, a],
        "avail_actions" | "next_avail_actions" => vec![t, n, u(card.action_space.n_discrete().unwrap_or(0))],
        "battle_won" => vec![u(card.episodes)],
        "individual_rewards" => vec![t, n],
        "state" | "next_state" => vec![t, u(card.state_dim.unwrap_or(0))],
        _ => vec![t],
    }
}

/// Which optional arrays must be present, given the card.
fn presence_rules(
    card: &Card,
    npz_l: &str,
    card_l: &str,
    individual: bool,
    state: bool,
    next_state: bool,
    discrete: bool,
    battle_won: bool,
) -> Result<(), DataError> {
    let missing = |array: &str, why: String| DataError::MissingArray {
        path: npz_l.to_string(),
        array: array.to_string(),
        why,
    };
    let is_discrete = card.action_space.n_discrete().is_some();
    if is_discrete && !discrete {
        return Err(missing(
            "avail_actions",
            format!("required (with next_avail_actions) by {card_l}'s discrete action space"),
        ));
    }
    if discrete && !is_discrete {
        return Err(DataError::ArrayValue {
            path: npz_l.to_string(),
            array: "avail_actions".into(),
            msg: format!(
                "unexpected: avail_actions, next_avail_actions and battle_won belong to discrete datasets, and \
                 {card_l}'s action space is continuous"
            ),
        });
    }
    if !battle_won && card.metric == Metric::WinRate {
        return Err(missing(
            "battle_won",
            format!("required by {card_l}'s metric \"win_rate\""),
        ));
    }
    if !individual && card.metric.needs_individual() {
        return Err(missing(
            "individual_rewards",
            format!("required by {card_l}'s metric \"{}\"", card.metric.name()),
        ));
    }
    if state && !next_state {
        return Err(missing("next_state", "required with 'state'".into()));
    }
    if next_state && !state {
        return Err(missing("state", "required with 'next_state'".into()));
    }
    if state && card.state_dim.is_none() {
        return Err(DataError::field(
            card_l,
            "state_dim",
            format!("expected the width of {npz_l}'s 'state' array, got null"),
        ));
    }
    if !state && card.state_dim.is_some() {
        return Err(missing("state", format!("{card_l} gives state_dim")));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn joint_state_concatenates_true_sizes() {
        // T = 2, N = 2, O = 3, sizes [3, 1].
        let obs = [1.0, 2.0, 3.0, 4.0, 0.0, 0.0, 5.0, 6.0, 7.0, 8.0, 0.0, 0.0];
        assert_eq!(
            joint_state(&obs, 2, 3, &[3, 1]),
            vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0]
        );
    }

    #[test]
    fn unravel_is_row_major() {
        assert_eq!(unravel(0, &[4, 3, 2]), vec![0, 0, 0]);
        assert_eq!(unravel(7, &[4, 3, 2]), vec![1, 0, 1]);
        assert_eq!(unravel(23, &[4, 3, 2]), vec![3, 2, 1]);
    }
}
