//! The HDF5 layout of the CFCQL and MACCA SMAC datasets (`<map>_<quality>.h5`):
//! import into a discrete dataset (format version 2) and export from one.
//!
//! The file holds pymarl's episode batch with `E` episodes padded to
//! `L + 1` steps (`L` the episode limit), zeros after each episode's end:
//!
//! | key | shape | dtype |
//! |---|---|---|
//! | `state` | `[E, L+1, S]` | float32 |
//! | `obs` | `[E, L+1, N, O]` | float32 |
//! | `actions` | `[E, L+1, N, 1]` | int64 |
//! | `avail_actions` | `[E, L+1, N, n_actions]` | int32 |
//! | `probs` | `[E, L+1, N, n_actions]` | float32 |
//! | `reward` | `[E, L+1, 1]` | float32 |
//! | `terminated` | `[E, L+1, 1]` | uint8 |
//! | `filled` | `[E, L+1, 1]` | int64 |
//!
//! An episode of `T` steps fills indices `0..=T`: index `t < T` holds the
//! observation, state and available actions before step `t`, its actions and
//! the reward of the step; index `T` holds the observation after the last
//! step (its reward 0). `terminated` is 1 at index `T - 1` for every episode
//! end, timeouts included (SMAC's `continuing_episode = False`). No battle
//! outcome is stored, and `probs` is all zeros in the published files.
//!
//! Import: an episode that ends at the limit (`T = L`) is a truncation, any
//! other a terminal; the outcomes are unknown (no `battle_won`, metric
//! `team`); there are no individual rewards. Export writes the same layout
//! (timeouts as terminated, `probs` zero, the actions at index `T` 0), so a
//! macca dataset runs in CFCQL's and MACCA's code.

use std::path::Path;

use hdf5_metno as hdf5;

use crate::card::{ActionSpace, Card, Metric, ReferenceScores, ReturnStats, Returns, Tier};
use crate::dataset::{Arrays, Dataset, Discrete};
use crate::error::DataError;
use crate::store::write_atomic_with;
use crate::{FORMAT_NAME, FORMAT_VERSION_DISCRETE, MACCA_VERSION};

/// The keys of the layout, in the order they are written.
pub(crate) const KEYS: [&str; 8] = [
    "state",
    "obs",
    "actions",
    "avail_actions",
    "probs",
    "reward",
    "terminated",
    "filled",
];

/// What `macca dataset import --format cfcql` may be told; the rest comes from
/// the file name `<map>_<quality>.h5`.
#[derive(Clone, Debug, Default)]
pub struct CfcqlImport {
    pub map: Option<String>,
    pub tier: Option<String>,
    pub seed: Option<u64>,
}

fn h5err(path: &str, key: &str, e: hdf5::Error) -> DataError {
    DataError::CorruptArray {
        path: path.to_string(),
        array: key.to_string(),
        msg: e.to_string().replace('\n', " "),
    }
}

/// Reads `key` of `file` as `T`, with its shape.
fn read<T: hdf5::H5Type + Clone>(file: &hdf5::File, path: &str, key: &str) -> Result<(Vec<usize>, Vec<T>), DataError> {
    let ds = file.dataset(key).map_err(|_| DataError::MissingArray {
        path: path.to_string(),
        array: key.to_string(),
        why: format!("the CFCQL layout holds {}", KEYS.join(", ")),
    })?;
    let shape = ds.shape();
    check_stored(&ds, &shape, path, key)?;
    let v: Vec<T> = ds.read_raw().map_err(|e| h5err(path, key, e))?;
    Ok((shape, v))
}

/// Deflate's largest ratio of data to its compressed form (258 bytes per
/// 2-bit code, rounded up).
const MAX_FILTER_RATIO: u64 = 1032;

/// Refuses a dataset whose shape claims more data than the file holds for it
/// (before anything is allocated for it): without filters it stores every
/// element, with them at most [`MAX_FILTER_RATIO`] times what it stores.
fn check_stored(ds: &hdf5::Dataset, shape: &[usize], path: &str, key: &str) -> Result<(), DataError> {
    let elem = ds.dtype().map_err(|e| h5err(path, key, e))?.size() as u64;
    let declared = shape
        .iter()
        .try_fold(elem, |acc, &d| acc.checked_mul(d as u64))
        .unwrap_or(u64::MAX);
    let stored = ds.storage_size();
    let ratio = if ds.filters().is_empty() { 1 } else { MAX_FILTER_RATIO };
    if declared <= stored.saturating_mul(ratio) {
        return Ok(());
    }
    Err(DataError::CorruptArray {
        path: path.to_string(),
        array: key.to_string(),
        msg: format!(
            "shape {shape:?} holds {declared} bytes but the file stores {stored} bytes of it{} (truncated or corrupt)",
            if ratio > 1 { " compressed" } else { "" }
        ),
    })
}

fn shape_err(path: &str, key: &str, want: &[usize], got: &[usize]) -> DataError {
    DataError::Shape {
        path: path.to_string(),
        array: key.to_string(),
        expected: want.iter().map(|&v| v as u64).collect(),
        got: got.iter().map(|&v| v as u64).collect(),
        origin: "from 'obs' and 'avail_actions'".into(),
    }
}

/// The map and tier a file name `<map>_<quality>.h5` gives.
fn from_name(file: &Path) -> (Option<String>, Option<String>) {
    let stem = file
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    for q in ["medium_replay", "expert", "medium", "random", "mixed"] {
        if let Some(m) = stem.strip_suffix(&format!("_{q}")) {
            return (Some(m.to_string()), Some(q.replace('_', "-")));
        }
    }
    (None, None)
}

/// Reads a CFCQL/MACCA h5 file (see the module documentation).
/// The arrays of a CFCQL/MACCA `.h5` file, as it holds them (`[episodes,
/// episode_limit + 1, ...]`), checked for shape.
struct H5Arrays {
    /// Episodes, steps per episode (the limit + 1), agents, observation size,
    /// actions, state size.
    dims: (usize, usize, usize, usize, usize, usize),
    obs: Vec<f32>,
    avail: Vec<i32>,
    state: Vec<f32>,
    actions: Vec<i64>,
    reward: Vec<f64>,
    terminated: Vec<f64>,
    filled: Vec<f64>,
}

/// Step 1 of [`import_cfcql`]: every array of the file `f` (named `path`).
fn read_h5(f: &hdf5::File, path: &str) -> Result<H5Arrays, DataError> {
    let path = path.to_string();
    let (so, obs) = read::<f32>(f, &path, "obs")?;
    if so.len() != 4 || so[1] < 2 {
        return Err(DataError::Shape {
            path,
            array: "obs".into(),
            expected: vec![],
            got: so.iter().map(|&v| v as u64).collect(),
            origin: "expected [episodes, episode_limit + 1, n_agents, obs_dim]".into(),
        });
    }
    let (e, l1, n, o) = (so[0], so[1], so[2], so[3]);
    let (sa, avail) = read::<i32>(f, &path, "avail_actions")?;
    if sa.len() != 4 || sa[..3] != so[..3] {
        return Err(shape_err(
            &path,
            "avail_actions",
            &[e, l1, n, sa.last().copied().unwrap_or(0)],
            &sa,
        ));
    }
    let k = sa[3];
    let (ss, state) = read::<f32>(f, &path, "state")?;
    if ss.len() != 3 || ss[..2] != so[..2] {
        return Err(shape_err(
            &path,
            "state",
            &[e, l1, ss.last().copied().unwrap_or(0)],
            &ss,
        ));
    }
    let sd = ss[2];
    let (sh, actions) = read::<i64>(f, &path, "actions")?;
    if sh != [e, l1, n, 1] {
        return Err(shape_err(&path, "actions", &[e, l1, n, 1], &sh));
    }
    let mut steps = Vec::new();
    for (key, want) in [
        ("reward", [e, l1, 1]),
        ("terminated", [e, l1, 1]),
        ("filled", [e, l1, 1]),
    ] {
        let (sh, v) = read::<f64>(f, &path, key)?;
        if sh != want {
            return Err(shape_err(&path, key, &want, &sh));
        }
        steps.push(v);
    }
    let filled = steps.pop().expect("three");
    let terminated = steps.pop().expect("three");
    let reward = steps.pop().expect("three");
    Ok(H5Arrays {
        dims: (e, l1, n, o, k, sd),
        obs,
        avail,
        state,
        actions,
        reward,
        terminated,
        filled,
    })
}

/// Step 2 of [`import_cfcql`]: the file's episodes as a dataset's rows
/// (format version 2): transitions up to each episode's end, its last step
/// a terminal, or a truncation at the limit or where the file's episode
/// stops without one.
fn episodes_of(h: &H5Arrays, path: &str) -> Result<Arrays, DataError> {
    let path = path.to_string();
    let (e, l1, n, o, k, sd) = h.dims;
    let limit = l1 - 1;
    let (obs, avail, state, actions) = (&h.obs, &h.avail, &h.state, &h.actions);
    let (reward, terminated, filled) = (&h.reward, &h.terminated, &h.filled);
    let mut a = Arrays {
        state: Some(Vec::new()),
        next_state: Some(Vec::new()),
        ..Arrays::default()
    };
    let mut d = Discrete::default();
    for ep in 0..e {
        let row = |t: usize| ep * l1 + t;
        let fl: Vec<bool> = (0..l1).map(|t| filled[row(t)] != 0.0).collect();
        let len = fl.iter().take_while(|&&x| x).count();
        if len < 2 || fl[len..].iter().any(|&x| x) {
            return Err(DataError::ArrayValue {
                path,
                array: "filled".into(),
                msg: format!(
                    "episode {ep}: expected ones for steps 0..=T (T >= 1 steps, then the final observation) and zeros \
                     after, got {} ones{}",
                    fl.iter().filter(|&&x| x).count(),
                    if len >= 2 { " with a gap" } else { "" }
                ),
            });
        }
        let t_len = len - 1;
        for t in 0..t_len {
            let (r0, r1) = (row(t), row(t + 1));
            a.obs.extend_from_slice(&obs[r0 * n * o..(r0 + 1) * n * o]);
            a.next_obs.extend_from_slice(&obs[r1 * n * o..(r1 + 1) * n * o]);
            a.state
                .as_mut()
                .expect("set")
                .extend_from_slice(&state[r0 * sd..(r0 + 1) * sd]);
            a.next_state
                .as_mut()
                .expect("set")
                .extend_from_slice(&state[r1 * sd..(r1 + 1) * sd]);
            let av = |r: usize| avail[r * n * k..(r + 1) * n * k].iter().map(|&x| x.clamp(0, 255) as u8);
            d.avail_actions.extend(av(r0));
            d.next_avail_actions.extend(av(r1));
            a.actions
                .extend(actions[r0 * n..(r0 + 1) * n].iter().map(|&x| x as f32));
            a.team_reward.push(reward[r0] as f32);
            let last = t + 1 == t_len;
            let timeout = last && t_len == limit;
            a.terminals.push(u8::from(last && !timeout && terminated[r0] != 0.0));
            a.truncations.push(u8::from(timeout || (last && terminated[r0] == 0.0)));
        }
    }
    a.discrete = Some(d);
    Ok(a)
}

pub fn import_cfcql(file: &Path, opts: &CfcqlImport) -> Result<Dataset, DataError> {
    let path = file.display().to_string();
    if !file.is_file() {
        return Err(DataError::MissingFile {
            path,
            what: "expected a CFCQL/MACCA .h5 file".into(),
        });
    }
    let f = hdf5::File::open(file).map_err(|e| {
        DataError::Invalid(format!(
            "{path}: not an HDF5 file, truncated or corrupt (expected a CFCQL/MACCA .h5 file): {}",
            e.to_string().replace('\n', " ")
        ))
    })?;
    let h = read_h5(&f, &path)?;
    let (_, l1, n, o, k, sd) = h.dims;
    let limit = l1 - 1;
    let (map_name, name_tier) = from_name(file);
    let map = opts.map.clone().or(map_name).ok_or_else(|| {
        DataError::Invalid(format!(
            "{path}: the map is not in the file name (<map>_<quality>.h5); pass --map"
        ))
    })?;
    let tier_s = opts.tier.clone().or(name_tier).ok_or_else(|| {
        DataError::Invalid(format!(
            "{path}: the tier is not in the file name (<map>_<quality>.h5); pass --tier"
        ))
    })?;
    let tier = Tier::parse(&tier_s).map_err(|e| DataError::Invalid(format!("--tier: {e}")))?;
    // Our map of that name, if its sizes are the file's.
    let ours = macca_envs::smac::SmacMap::parse(&format!("smac:{}", map.trim_start_matches("smac:")))
        .ok()
        .map(|m| m.info());
    if let Some(i) = &ours {
        let got = (n, o, sd, k, limit);
        let want = (i.n_agents, i.obs_size, i.state_size, i.n_actions, i.episode_limit);
        if got != want {
            return Err(DataError::Invalid(format!(
                "{path}: map {}: the file's (agents, obs, state, actions, episode limit) {got:?} differ from macca's {want:?}",
                i.id
            )));
        }
    }
    let a = episodes_of(&h, &path)?;
    let obs_features = match &ours {
        Some(i) => i.obs_features.clone(),
        None => vec![(0..o).map(|j| format!("obs{j}")).collect(); n],
    };
    let env = match &ours {
        Some(i) => i.id.clone(),
        None => map.clone(),
    };
    let zero = ReturnStats::of(&[]);
    let mut extra = serde_json::Map::new();
    let mut imported = serde_json::Map::new();
    imported.insert("format".into(), "cfcql".into());
    imported.insert("source".into(), path.clone().into());
    imported.insert("map".into(), map.into());
    extra.insert("imported_from".into(), serde_json::Value::Object(imported));
    let card = Card {
        format: FORMAT_NAME.into(),
        version: FORMAT_VERSION_DISCRETE,
        env,
        tier,
        seed: opts.seed,
        n_agents: n,
        obs_dims: vec![o; n],
        obs_features,
        action_space: ActionSpace::discrete(k),
        state_dim: Some(sd),
        episode_length: limit,
        transitions: 0,
        episodes: 0,
        team_reward: "SMAC's shaped battle reward, as stored in the CFCQL/MACCA file".into(),
        metric: Metric::Team,
        returns: Returns {
            metric: zero,
            team: zero,
        },
        reference_scores: ReferenceScores::default(),
        behaviour_policy: format!("unknown (imported from the CFCQL layout at {path})"),
        macca_version: MACCA_VERSION.into(),
        true_parents: None,
        extra,
    };
    let ds = Dataset::from_arrays(card, a);
    ds.validate()
        .map_err(|e| DataError::Invalid(format!("{path}: the file's data breaks macca's format: {e}")))?;
    Ok(ds)
}

/// Writes a discrete dataset in the CFCQL layout to `file` (atomically; an
/// existing file only with `overwrite`).
pub fn export_cfcql(ds: &Dataset, file: &Path, overwrite: bool) -> Result<(), DataError> {
    ds.validate()?;
    let (Some(d), Some(k)) = (&ds.discrete, ds.card.action_space.n_discrete()) else {
        return Err(DataError::Invalid(format!(
            "--format cfcql: the CFCQL layout holds discrete actions, and this {} dataset's are continuous",
            ds.card.env
        )));
    };
    if file.exists() && !overwrite {
        return Err(DataError::Exists {
            path: file.display().to_string(),
        });
    }
    let (n, o, l1) = (ds.n_agents(), ds.obs_width(), ds.card.episode_length + 1);
    let sd = ds.card.joint_state_dim();
    let js = ds.joint_state();
    let jn = ds.joint_next_state();
    let eps = ds.episodes();
    let e = eps.len();
    let mut state = vec![0f32; e * l1 * sd];
    let mut obs = vec![0f32; e * l1 * n * o];
    let mut actions = vec![0i64; e * l1 * n];
    let mut avail = vec![0i32; e * l1 * n * k];
    let probs = vec![0f32; e * l1 * n * k];
    let mut reward = vec![0f32; e * l1];
    let mut terminated = vec![0u8; e * l1];
    let mut filled = vec![0i64; e * l1];
    for (ep, r) in eps.iter().enumerate() {
        for (t, src) in r.clone().enumerate() {
            let dst = ep * l1 + t;
            state[dst * sd..(dst + 1) * sd].copy_from_slice(&js[src * sd..(src + 1) * sd]);
            obs[dst * n * o..(dst + 1) * n * o].copy_from_slice(&ds.obs[src * n * o..(src + 1) * n * o]);
            for (x, &v) in avail[dst * n * k..(dst + 1) * n * k]
                .iter_mut()
                .zip(&d.avail_actions[src * n * k..])
            {
                *x = v as i32;
            }
            for (x, &v) in actions[dst * n..(dst + 1) * n].iter_mut().zip(&ds.actions[src * n..]) {
                *x = v as i64;
            }
            reward[dst] = ds.team_reward[src];
            filled[dst] = 1;
        }
        // The final observation at index T; every episode end is `terminated`.
        let (last, t_len) = (r.end - 1, r.len());
        let dst = ep * l1 + t_len;
        state[dst * sd..(dst + 1) * sd].copy_from_slice(&jn[last * sd..(last + 1) * sd]);
        obs[dst * n * o..(dst + 1) * n * o].copy_from_slice(&ds.next_obs[last * n * o..(last + 1) * n * o]);
        for (x, &v) in avail[dst * n * k..(dst + 1) * n * k]
            .iter_mut()
            .zip(&d.next_avail_actions[last * n * k..])
        {
            *x = v as i32;
        }
        filled[dst] = 1;
        terminated[ep * l1 + t_len - 1] = 1;
    }
    let label = file.display().to_string();
    write_atomic_with(file, |tmp| -> Result<(), hdf5::Error> {
        let f = hdf5::File::create(tmp)?;
        f.new_dataset::<f32>()
            .shape([e, l1, sd])
            .create("state")?
            .write_raw(&state)?;
        f.new_dataset::<f32>()
            .shape([e, l1, n, o])
            .create("obs")?
            .write_raw(&obs)?;
        f.new_dataset::<i64>()
            .shape([e, l1, n, 1])
            .create("actions")?
            .write_raw(&actions)?;
        f.new_dataset::<i32>()
            .shape([e, l1, n, k])
            .create("avail_actions")?
            .write_raw(&avail)?;
        f.new_dataset::<f32>()
            .shape([e, l1, n, k])
            .create("probs")?
            .write_raw(&probs)?;
        f.new_dataset::<f32>()
            .shape([e, l1, 1])
            .create("reward")?
            .write_raw(&reward)?;
        f.new_dataset::<u8>()
            .shape([e, l1, 1])
            .create("terminated")?
            .write_raw(&terminated)?;
        f.new_dataset::<i64>()
            .shape([e, l1, 1])
            .create("filled")?
            .write_raw(&filled)?;
        f.close()?;
        Ok(())
    })
    .map_err(|e| match e {
        DataError::Write { source, .. } => DataError::write(&label, source),
        other => other,
    })
}
