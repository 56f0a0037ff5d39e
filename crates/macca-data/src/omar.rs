//! The OMAR repository's offline-data layout, written and read.
//!
//! OMAR (`utils/buffer.py`, `load_batch_data`) reads a directory holding, for
//! each agent `i`, `obs_i.npy` `[T, obs_dim_i]`, `acs_i.npy` `[T, A]`,
//! `rews_i.npy` `[T]`, `next_obs_i.npy` `[T, obs_dim_i]` and `dones_i.npy`
//! `[T]` (float64 by default, float32 accepted: it copies them into float64
//! buffers), plus `states_i.npy`/`next_states_i.npy` for MaMuJoCo.
//!
//! **Export** ([`export_omar`]) writes float32 arrays: each agent's true-size
//! observations; `rews_i` = agent `i`'s individual reward when the dataset has
//! individual rewards, otherwise the team reward for every agent; `dones_i` =
//! the terminals (time-limit truncations are not episode ends in OMAR's
//! bootstrapping, and its particle datasets have none); `states_i` /
//! `next_states_i` = the `state` arrays, the same for every agent, when the
//! dataset has them. `macca_export.json` beside them records these choices and
//! the source card, so that an import restores the dataset's description.
//!
//! **Import** ([`import_omar`]): the agent count is the number of `obs_i.npy`
//! files (numbered from 0 without gaps). `individual_rewards` = the `rews_i`,
//! team reward = their sum (or `rews_0` when `macca_export.json` says they
//! hold the team reward); terminals = `dones` (equal across agents);
//! truncations wherever an episode reaches the episode length (25 for the
//! particle worlds) without a done, and at the last transition if it ends no
//! episode, so all-zero dones give episodes of 25 steps. The environment is
//! the given id, else the source card's, else inferred from the observation
//! sizes (`cn` for three of 18, `pp` for three of 16, `world` for three of 24,
//! and the same with the prey's size appended for all four agents; `cn-sparse`
//! is never inferred). The tier is the given one, else the source card's, else
//! the name of the directory's parent when it is a tier (OMAR's
//! `datasets/ENV/TIER/seed_N_data`); the seed likewise, else `N` from
//! `seed_N_data`. For other environment ids the metric is `mean_individual`
//! (OMAR's evaluation outside `simple_tag`/`simple_world`), the action bounds
//! [-1, 1], the episode length 25 and the feature names `obs0`, `obs1`, ...

use std::collections::BTreeSet;
use std::path::Path;

use macca_envs::{EnvId, Scenario};
use serde_json::{json, Map, Value};

use crate::card::{
    ActionSpace, Card, Metric, ReferenceScores, ReturnStats, Returns, Tier, FORMAT_NAME, FORMAT_VERSION,
};
use crate::dataset::{Arrays, Dataset};
use crate::error::DataError;
use crate::npy::{npy_info, read_npy_f32, write_npy_f32, ArrayInfo, Elem};
use crate::store::{read_file, write_dir_atomically, write_file};

/// The name of the note written beside an export.
pub const EXPORT_NOTE: &str = "macca_export.json";
const PER_AGENT: [&str; 5] = ["obs", "acs", "rews", "next_obs", "dones"];
const LAYOUT: &str = "an OMAR dataset directory holds obs_i.npy, acs_i.npy, rews_i.npy, next_obs_i.npy and \
                      dones_i.npy for every agent i from 0";
/// Default episode length of imported data whose environment macca does not know.
const OMAR_EPISODE_LENGTH: usize = 25;

/// Truncations rebuilt from terminals: at every `len`-th step since the last
/// episode end, and at the last transition if it ends no episode.
fn rebuilt_truncations(terminals: &[u8], len: usize) -> Vec<u8> {
    let mut out = vec![0u8; terminals.len()];
    let mut steps = 0;
    for (t, &term) in terminals.iter().enumerate() {
        steps += 1;
        if term != 0 {
            steps = 0;
        } else if steps == len || t + 1 == terminals.len() {
            out[t] = 1;
            steps = 0;
        }
    }
    out
}

/// Writes `ds` to directory `out` in OMAR's layout (see the module
/// documentation), atomically: a temporary sibling directory renamed to
/// `out`. An existing non-empty `out` is an error unless `overwrite`.
pub fn export_omar(ds: &Dataset, out: &Path, overwrite: bool) -> Result<(), DataError> {
    ds.validate()?;
    if ds.discrete.is_some() {
        return Err(DataError::Invalid(format!(
            "--format omar: OMAR's layout holds continuous actions, and this {} dataset's are discrete",
            ds.card.env
        )));
    }
    let (t, n, o, a) = (ds.len(), ds.n_agents(), ds.obs_width(), ds.action_dim());
    let dims = ds.obs_dims().to_vec();
    let label = |f: &str| out.join(f).display().to_string();
    let rebuilt = rebuilt_truncations(&ds.terminals, ds.card.episode_length);
    let truncations_note = if rebuilt == ds.truncations {
        Value::Null
    } else {
        Value::from(
            ds.truncations
                .iter()
                .enumerate()
                .filter(|(_, &v)| v != 0)
                .map(|(k, _)| k)
                .collect::<Vec<_>>(),
        )
    };
    write_dir_atomically(out, overwrite, |tmp| {
        let mut buf = Vec::with_capacity(t * o.max(a));
        let t64 = t as u64;
        for i in 0..n {
            let d = dims[i];
            for (name, src) in [("obs", &ds.obs), ("next_obs", &ds.next_obs)] {
                buf.clear();
                for row in 0..t {
                    let k = (row * n + i) * o;
                    buf.extend_from_slice(&src[k..k + d]);
                }
                let f = format!("{name}_{i}.npy");
                write_npy_f32(&tmp.join(&f), &label(&f), &[t64, d as u64], &buf)?;
            }
            buf.clear();
            buf.extend((0..t).flat_map(|row| ds.action_at(row, i).iter().copied()));
            let f = format!("acs_{i}.npy");
            write_npy_f32(&tmp.join(&f), &label(&f), &[t64, a as u64], &buf)?;
            buf.clear();
            match &ds.individual_rewards {
                Some(r) => buf.extend((0..t).map(|row| r[row * n + i])),
                None => buf.extend_from_slice(&ds.team_reward),
            }
            let f = format!("rews_{i}.npy");
            write_npy_f32(&tmp.join(&f), &label(&f), &[t64], &buf)?;
            buf.clear();
            buf.extend(ds.terminals.iter().map(|&v| v as f32));
            let f = format!("dones_{i}.npy");
            write_npy_f32(&tmp.join(&f), &label(&f), &[t64], &buf)?;
            if let (Some(s), Some(ns), Some(sd)) = (&ds.state, &ds.next_state, ds.state_dim()) {
                for (name, src) in [("states", s), ("next_states", ns)] {
                    let f = format!("{name}_{i}.npy");
                    write_npy_f32(&tmp.join(&f), &label(&f), &[t64, sd as u64], src)?;
                }
            }
        }
        let individual = ds.individual_rewards.is_some();
        let note = json!({
            "format": "omar",
            "written_by": format!("macca {}", crate::MACCA_VERSION),
            "n_agents": n,
            "dtype": "float32",
            "rews": if individual { "individual" } else { "team" },
            "rews_description": if individual {
                "rews_i is agent i's individual reward"
            } else {
                "rews_i is the team reward, the same for every agent (the dataset has no individual rewards)"
            },
            "dones": "dones_i is the terminals; time-limit truncations are not written (OMAR bootstraps through \
                      them); an import restores them every episode_length steps, or from 'truncations'",
            "truncations": truncations_note,
            "states": ds.state.is_some(),
            "card": ds.card,
        });
        let text = serde_json::to_string_pretty(&note).expect("JSON") + "\n";
        write_file(&tmp.join(EXPORT_NOTE), &label(EXPORT_NOTE), text.as_bytes())
    })
}

/// What an OMAR directory cannot tell about itself.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ImportOptions {
    /// Environment id; `None`: from `macca_export.json`, else inferred from the observation sizes.
    pub env: Option<String>,
    /// Tier; `None`: from `macca_export.json`, else the parent directory's name.
    pub tier: Option<String>,
    /// Seed; `None`: from `macca_export.json`, else `seed_N_data`, else unknown.
    pub seed: Option<u64>,
}

/// What `macca_export.json` tells an import.
struct Note {
    team_rews: bool,
    truncations: Option<Vec<usize>>,
    card: Option<Card>,
}

fn read_note(dir: &Path) -> Result<Option<Note>, DataError> {
    let p = dir.join(EXPORT_NOTE);
    if !p.is_file() {
        return Ok(None);
    }
    let l = p.display().to_string();
    let bytes = read_file(&p, &l, "export note")?;
    let v: Value = serde_json::from_slice(&bytes).map_err(|e| DataError::CardParse {
        path: l.clone(),
        msg: e.to_string(),
    })?;
    let bad = |field: &str, msg: &str| DataError::field(&l, field, msg);
    let team_rews = match v.get("rews").and_then(Value::as_str) {
        Some("team") => true,
        Some("individual") | None => false,
        Some(_) => return Err(bad("rews", "expected \"individual\" or \"team\"")),
    };
    let truncations = match v.get("truncations") {
        None | Some(Value::Null) => None,
        Some(t) => Some(
            serde_json::from_value::<Vec<usize>>(t.clone())
                .map_err(|_| bad("truncations", "expected a list of transition indices or null"))?,
        ),
    };
    let card = match v.get("card") {
        None | Some(Value::Null) => None,
        Some(c) => Some(Card::from_json(&c.to_string(), &format!("{l} (field 'card')"))?),
    };
    Ok(Some(Note {
        team_rews,
        truncations,
        card,
    }))
}

/// Agent indices of the `obs_i.npy` files in `dir`, checked to run from 0 without gaps.
fn agent_count(dir: &Path) -> Result<usize, DataError> {
    let rd = std::fs::read_dir(dir).map_err(|e| DataError::io(dir.display(), e))?;
    let mut idx = BTreeSet::new();
    for e in rd.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        if let Some(k) = name.strip_prefix("obs_").and_then(|s| s.strip_suffix(".npy")) {
            if let Ok(k) = k.parse::<usize>() {
                idx.insert(k);
            }
        }
    }
    let n = idx.len();
    let missing = (0..=n).find(|k| !idx.contains(k)).unwrap_or(n);
    if n == 0 || missing < n {
        return Err(DataError::MissingFile {
            path: dir.join(format!("obs_{missing}.npy")).display().to_string(),
            what: LAYOUT.into(),
        });
    }
    Ok(n)
}

fn infer_env(dims: &[usize]) -> Option<&'static str> {
    [EnvId::Cn, EnvId::Pp, EnvId::World]
        .into_iter()
        .map(EnvId::as_str)
        .find(|id| {
            let s = Scenario::from_id(id).expect("a built-in id");
            let all = s.obs_dims();
            dims == &all[..s.n_controlled()] || dims == &all[..]
        })
}

fn seed_from_name(dir: &Path) -> Option<u64> {
    let name = dir.file_name()?.to_str()?;
    name.strip_prefix("seed_")?.strip_suffix("_data")?.parse().ok()
}

fn tier_from_parent(dir: &Path) -> Option<Tier> {
    let abs = std::fs::canonicalize(dir).ok()?;
    let p = abs.parent()?.file_name()?.to_str()?;
    Tier::BEHAVIOUR.into_iter().find(|t| t.as_str() == p)
}

/// Where an OMAR-layout directory's files are, and how errors name them.
struct Layout<'a> {
    dir: &'a Path,
}

impl Layout<'_> {
    fn file(&self, kind: &str, i: usize) -> std::path::PathBuf {
        self.dir.join(format!("{kind}_{i}.npy"))
    }
    fn label(&self, kind: &str, i: usize) -> String {
        self.file(kind, i).display().to_string()
    }
}

/// What the headers of an OMAR layout say: transitions `t`, action size `a`,
/// each agent's observation size, and the first agent's action shape.
struct Headers {
    t: usize,
    a: usize,
    dims: Vec<usize>,
    acs_shape: Vec<u64>,
}

/// Step 1 of [`import_omar`]: every file present, readable dtypes,
/// consistent shapes (nothing read but the headers).
fn read_headers(l: &Layout, n: usize) -> Result<Headers, DataError> {
    let (file, label) = (|k: &str, i| l.file(k, i), |k: &str, i| l.label(k, i));
    let mut infos: Vec<Vec<ArrayInfo>> = Vec::with_capacity(n);
    for i in 0..n {
        let mut row = Vec::with_capacity(5);
        for kind in PER_AGENT {
            let p = file(kind, i);
            if !p.is_file() {
                return Err(DataError::MissingFile {
                    path: label(kind, i),
                    what: LAYOUT.into(),
                });
            }
            let info = npy_info(&p, &label(kind, i), &format!("{kind}_{i}"))?;
            let ok = match kind {
                "dones" => matches!(info.elem, Elem::F32 | Elem::F64 | Elem::U8 | Elem::Bool),
                _ => matches!(info.elem, Elem::F32 | Elem::F64),
            };
            if !ok {
                return Err(DataError::Dtype {
                    path: label(kind, i),
                    array: format!("{kind}_{i}"),
                    expected: if kind == "dones" {
                        "float64, float32, uint8 or bool".into()
                    } else {
                        "float64 or float32".into()
                    },
                    got: info.dtype_name(),
                });
            }
            row.push(info);
        }
        infos.push(row);
    }
    let t = infos[0][0].shape.first().copied().unwrap_or(0);
    let a = infos[0][1].shape.get(1).copied().unwrap_or(0);
    let mut dims = Vec::with_capacity(n);
    for (i, row) in infos.iter().enumerate() {
        let d = row[0].shape.get(1).copied().unwrap_or(0);
        let want: [(&str, Vec<u64>, String); 5] = [
            ("obs", vec![t, d], format!("2-d, as long as {}", label("obs", 0))),
            ("acs", vec![t, a], format!("as {}", label("acs", 0))),
            ("rews", vec![t], format!("1-d, as long as {}", label("obs", 0))),
            ("next_obs", vec![t, d], format!("as {}", label("obs", i))),
            ("dones", vec![t], format!("1-d, as long as {}", label("obs", 0))),
        ];
        for (k, (kind, shape, origin)) in want.into_iter().enumerate() {
            if row[k].shape != shape || (kind == "obs" && d == 0) || (kind == "acs" && a == 0) {
                return Err(DataError::Shape {
                    path: label(kind, i),
                    array: format!("{kind}_{i}"),
                    expected: shape,
                    got: row[k].shape.clone(),
                    origin,
                });
            }
        }
        dims.push(d as usize);
    }
    if t == 0 {
        return Err(DataError::Shape {
            path: label("obs", 0),
            array: "obs_0".into(),
            expected: vec![1, dims[0] as u64],
            got: infos[0][0].shape.clone(),
            origin: "at least 1 transition".into(),
        });
    }
    Ok(Headers {
        t: t as usize,
        a: a as usize,
        dims,
        acs_shape: infos[0][1].shape.clone(),
    })
}

/// What an imported dataset is: its environment, the export note's card
/// where it is of this data, the simulator where the environment is built in,
/// its tier and seed.
struct Described {
    env: String,
    src: Option<Card>,
    scenario: Option<Scenario>,
    tier: Tier,
    seed: Option<u64>,
}

/// Step 2 of [`import_omar`]: the description, from the options, then the
/// export note's card, then inference from the sizes and the path.
fn describe(
    l: &Layout,
    opts: &ImportOptions,
    note: &Option<Note>,
    n: usize,
    h: &Headers,
) -> Result<Described, DataError> {
    let (dir, shown, label) = (l.dir, l.dir.display().to_string(), |k: &str, i| l.label(k, i));
    let (t, a, dims) = (h.t, h.a, &h.dims);
    let note_card = note.as_ref().and_then(|nt| nt.card.clone());
    let env = match (&opts.env, &note_card) {
        (Some(e), _) => e.clone(),
        (None, Some(c)) => c.env.clone(),
        (None, None) => infer_env(dims).map(str::to_string).ok_or_else(|| {
            DataError::Invalid(format!(
                "{shown}: cannot infer the environment from observation sizes {dims:?} (cn: [18, 18, 18], \
                 pp: [16, 16, 16], world: [24, 24, 24]); give the environment id (--env)"
            ))
        })?,
    };
    let src = note_card.filter(|c| c.env == env && c.n_agents == n && &c.obs_dims == dims);
    let scenario = Scenario::from_id(&env).ok();
    if let Some(s) = &scenario {
        let all = s.obs_dims();
        if dims[..] != all[..n.min(all.len())] || (n != s.n_controlled() && n != s.n_agents()) {
            return Err(DataError::Invalid(format!(
                "{shown}: observation sizes {dims:?} do not match environment '{env}' ({:?}, prey last)",
                all
            )));
        }
        if a != 2 {
            return Err(DataError::Shape {
                path: label("acs", 0),
                array: "acs_0".into(),
                expected: vec![t as u64, 2],
                got: h.acs_shape.clone(),
                origin: format!("the actions of '{env}'"),
            });
        }
    }
    let tier = match (&opts.tier, &src) {
        (Some(x), _) => Tier::parse(x).map_err(DataError::Invalid)?,
        (None, Some(c)) => c.tier,
        (None, None) => tier_from_parent(dir).ok_or_else(|| {
            DataError::Invalid(format!(
                "{shown}: cannot tell the tier (the parent directory is not named after one); give one of: {} \
                 (--tier)",
                Tier::list(&Tier::ALL)
            ))
        })?,
    };
    let seed = opts
        .seed
        .or(src.as_ref().and_then(|c| c.seed))
        .or_else(|| seed_from_name(dir));

    Ok(Described {
        env,
        src,
        scenario,
        tier,
        seed,
    })
}

/// Step 3 of [`import_omar`]: every agent's arrays into the dataset's layout
/// (each finite, `dones` 0/1 and one episode end for all agents), and the
/// states where the layout has them.
fn read_agents(l: &Layout, n: usize, h: &Headers) -> Result<(Arrays, Vec<f32>), DataError> {
    let (file, label) = (|k: &str, i| l.file(k, i), |k: &str, i| l.label(k, i));
    let (t, a, dims) = (h.t, h.a, &h.dims);
    let read = |kind: &str, i: usize| -> Result<Vec<f32>, DataError> {
        let (info, v) = read_npy_f32(&file(kind, i), &label(kind, i), &format!("{kind}_{i}"))?;
        if let Some(k) = v.iter().position(|x| !x.is_finite()) {
            let (c, r) = if info.shape.len() == 2 {
                (k % info.shape[1] as usize, k / info.shape[1] as usize)
            } else {
                (0, k)
            };
            let index = if info.shape.len() == 2 {
                vec![r as u64, c as u64]
            } else {
                vec![k as u64]
            };
            return Err(DataError::NonFinite {
                path: label(kind, i),
                array: format!("{kind}_{i}"),
                index,
                value: v[k] as f64,
            });
        }
        Ok(v)
    };
    let o = dims.iter().copied().max().unwrap_or(0);
    let mut obs = vec![0.0f32; t * n * o];
    let mut next_obs = vec![0.0f32; t * n * o];
    let mut actions = vec![0.0f32; t * n * a];
    let mut ind = vec![0.0f32; t * n];
    let mut terminals = vec![0u8; t];
    for i in 0..n {
        let d = dims[i];
        for (kind, dst) in [("obs", &mut obs), ("next_obs", &mut next_obs)] {
            let v = read(kind, i)?;
            for row in 0..t {
                let k = (row * n + i) * o;
                dst[k..k + d].copy_from_slice(&v[row * d..(row + 1) * d]);
            }
        }
        let v = read("acs", i)?;
        for row in 0..t {
            actions[(row * n + i) * a..(row * n + i + 1) * a].copy_from_slice(&v[row * a..(row + 1) * a]);
        }
        let v = read("rews", i)?;
        for row in 0..t {
            ind[row * n + i] = v[row];
        }
        let v = read("dones", i)?;
        if let Some(k) = v.iter().position(|&x| x != 0.0 && x != 1.0) {
            return Err(DataError::NotBinary {
                path: label("dones", i),
                array: format!("dones_{i}"),
                index: vec![k as u64],
                value: v[k] as f64,
            });
        }
        if i == 0 {
            for (dst, &x) in terminals.iter_mut().zip(&v) {
                *dst = (x != 0.0) as u8;
            }
        } else if let Some(k) = (0..t).find(|&k| terminals[k] != (v[k] != 0.0) as u8) {
            return Err(DataError::Invalid(format!(
                "{}: differs from {} at index {k} (a macca dataset has one episode end per transition)",
                label("dones", i),
                label("dones", 0)
            )));
        }
    }
    let mut state = None;
    let mut next_state = None;
    if file("states", 0).is_file() || file("next_states", 0).is_file() {
        let s = read_npy_f32(&file("states", 0), &label("states", 0), "states_0")?;
        let ns = read_npy_f32(&file("next_states", 0), &label("next_states", 0), "next_states_0")?;
        let w = s.0.shape.get(1).copied().unwrap_or(0);
        for (info, l, name) in [
            (&s.0, label("states", 0), "states_0"),
            (&ns.0, label("next_states", 0), "next_states_0"),
        ] {
            if info.shape != [t as u64, w] || w == 0 {
                return Err(DataError::Shape {
                    path: l,
                    array: name.into(),
                    expected: vec![t as u64, w.max(1)],
                    got: info.shape.clone(),
                    origin: format!("2-d, as long as {}", label("obs", 0)),
                });
            }
        }
        state = Some(s.1);
        next_state = Some(ns.1);
    }

    let mut arrays = Arrays::new(obs, next_obs, actions, Vec::new());
    (arrays.terminals, arrays.state, arrays.next_state) = (terminals, state, next_state);
    Ok((arrays, ind))
}

/// Reads the OMAR-layout directory `dir` as a dataset (see the module
/// documentation for how each field is formed): the headers, the
/// description, the arrays, then the card.
/// Step 4 of [`import_omar`]: the card of the imported arrays (`n` agents,
/// actions of `a`, observations of `dims`; `t` transitions, states of
/// `state_dim`, episodes of `episode_length`), from the simulator's
/// description where the environment is built in, else from the export
/// note's card, else from the sizes.
fn card_of(
    l: &Layout,
    d: Described,
    (n, a, dims): (usize, usize, Vec<usize>),
    (t, state_dim, episode_length): (usize, Option<usize>, usize),
    team_desc: String,
    has_individual: bool,
) -> Card {
    let shown = l.dir.display().to_string();
    let Described {
        env,
        src,
        scenario,
        tier,
        seed,
    } = d;
    let metric = match (EnvId::parse(&env).ok().map(Metric::for_env), &src) {
        (Some(m), _) => m,
        (None, Some(c)) => c.metric,
        (None, None) if has_individual => Metric::MeanIndividual,
        (None, None) => Metric::Team,
    };
    let (obs_features, action_space) = match (&scenario, &src) {
        (Some(s), _) => {
            let info = s.info();
            (
                info.feature_names[..n].to_vec(),
                ActionSpace {
                    kind: "continuous".into(),
                    dim: info.action_dim,
                    low: info.action_low as f64,
                    high: info.action_high as f64,
                    n: None,
                },
            )
        }
        (None, Some(c)) => (c.obs_features.clone(), c.action_space.clone()),
        (None, None) => (
            dims.iter()
                .map(|&d| (0..d).map(|k| format!("obs{k}")).collect())
                .collect(),
            ActionSpace {
                kind: "continuous".into(),
                dim: a,
                low: -1.0,
                high: 1.0,
                n: None,
            },
        ),
    };
    let mut extra = src.as_ref().map(|c| c.extra.clone()).unwrap_or_default();
    let mut imported = Map::new();
    imported.insert("format".into(), "omar".into());
    imported.insert("source".into(), shown.clone().into());
    extra.insert("imported_from".into(), Value::Object(imported));
    let zero = ReturnStats::of(&[]);
    Card {
        format: FORMAT_NAME.into(),
        version: FORMAT_VERSION,
        env,
        tier,
        seed,
        n_agents: n,
        obs_dims: dims,
        obs_features,
        action_space,
        state_dim,
        episode_length,
        transitions: t,
        episodes: 0,
        team_reward: team_desc,
        metric,
        returns: Returns {
            metric: zero,
            team: zero,
        },
        reference_scores: src
            .as_ref()
            .map(|c| c.reference_scores)
            .unwrap_or(ReferenceScores::default()),
        behaviour_policy: src
            .as_ref()
            .map(|c| c.behaviour_policy.clone())
            .unwrap_or_else(|| format!("unknown (imported from the OMAR layout at {shown})")),
        macca_version: crate::MACCA_VERSION.into(),
        true_parents: src.as_ref().and_then(|c| c.true_parents.clone()),
        extra,
    }
}

pub fn import_omar(dir: &Path, opts: &ImportOptions) -> Result<Dataset, DataError> {
    let shown = dir.display().to_string();
    if !dir.is_dir() {
        return Err(DataError::MissingFile {
            path: shown,
            what: format!("not a directory; {LAYOUT}"),
        });
    }
    let n = agent_count(dir)?;
    let note = read_note(dir)?;
    let l = Layout { dir };
    let h = read_headers(&l, n)?;
    let Described {
        env,
        src,
        scenario,
        tier,
        seed,
    } = describe(&l, opts, &note, n, &h)?;
    let (mut arrays, ind) = read_agents(&l, n, &h)?;
    let (t, a, dims) = (h.t, h.a, h.dims);
    let state_dim = arrays.state.as_ref().map(|s| s.len() / t);
    let terminals = std::mem::take(&mut arrays.terminals);
    let team_rews = note.as_ref().is_some_and(|nt| nt.team_rews);
    let (team_reward, individual_rewards, team_desc) = if team_rews {
        let team: Vec<f32> = (0..t).map(|row| ind[row * n]).collect();
        let desc = src.as_ref().map(|c| c.team_reward.clone()).unwrap_or_else(|| {
            "rews_0 of the OMAR layout (its export held the team reward for every agent)".to_string()
        });
        (team, None, desc)
    } else {
        let team: Vec<f32> = ind
            .chunks_exact(n)
            .map(|r| r.iter().map(|&v| v as f64).sum::<f64>() as f32)
            .collect();
        let desc = "sum over agents of rews_i (imported from the OMAR layout; individual_rewards = rews_i)".to_string();
        (team, Some(ind), desc)
    };
    let episode_length = match (&scenario, &src) {
        (Some(s), _) => s.info().episode_length,
        (None, Some(c)) => c.episode_length,
        (None, None) => OMAR_EPISODE_LENGTH,
    };
    let truncations = match note.as_ref().and_then(|nt| nt.truncations.as_ref()) {
        Some(list) => {
            let mut v = vec![0u8; t];
            for &k in list {
                if k >= t {
                    return Err(DataError::field(
                        &dir.join(EXPORT_NOTE).display().to_string(),
                        "truncations",
                        format!("index {k} out of range (expected < {t})"),
                    ));
                }
                v[k] = 1;
            }
            v
        }
        None => rebuilt_truncations(&terminals, episode_length),
    };
    let d = Described {
        env,
        src,
        scenario,
        tier,
        seed,
    };
    let card = card_of(
        &l,
        d,
        (n, a, dims),
        (t, state_dim, episode_length),
        team_desc,
        individual_rewards.is_some(),
    );
    arrays.team_reward = team_reward;
    (arrays.terminals, arrays.truncations, arrays.individual_rewards) = (terminals, truncations, individual_rewards);
    let ds = Dataset::from_arrays(card, arrays);
    ds.validate()?;
    Ok(ds)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn truncations_every_episode_length_after_the_last_end() {
        assert_eq!(rebuilt_truncations(&[0, 0, 0, 0, 0, 0], 3), vec![0, 0, 1, 0, 0, 1]);
        assert_eq!(
            rebuilt_truncations(&[0, 1, 0, 0, 0, 0, 0], 3),
            vec![0, 0, 0, 0, 1, 0, 1]
        );
        assert_eq!(rebuilt_truncations(&[0, 0, 1], 3), vec![0, 0, 0]);
    }

    #[test]
    fn environments_are_inferred_from_observation_sizes() {
        assert_eq!(infer_env(&[18, 18, 18]), Some("cn"));
        assert_eq!(infer_env(&[16, 16, 16]), Some("pp"));
        assert_eq!(infer_env(&[16, 16, 16, 14]), Some("pp"));
        assert_eq!(infer_env(&[24, 24, 24]), Some("world"));
        assert_eq!(infer_env(&[18, 18]), None);
        assert_eq!(seed_from_name(Path::new("x/expert/seed_3_data")), Some(3));
    }
}
