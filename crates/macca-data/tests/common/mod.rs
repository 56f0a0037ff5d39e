//! Helpers shared by the integration tests: scratch directories, small
//! datasets, and hand-made `.npy`/`.npz` files (to build broken inputs).
#![allow(dead_code)]

use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use macca_data::{ActionSpace, Arrays, Card, Dataset, Metric, ReferenceScores, ReturnStats, Returns, TrueParents};
use macca_envs::{BatchEnv, RandomPolicy, Scenario};

static N: AtomicU64 = AtomicU64::new(0);

/// A fresh, empty directory under the system's temporary directory, removed on drop.
pub struct Scratch(pub PathBuf);

impl Scratch {
    pub fn new(tag: &str) -> Scratch {
        let k = N.fetch_add(1, Ordering::Relaxed);
        let d = std::env::temp_dir().join(format!("macca-data-test-{tag}-{}-{k}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        Scratch(d)
    }
    pub fn path(&self, p: &str) -> PathBuf {
        self.0.join(p)
    }
    /// Names in the directory, sorted.
    pub fn names(&self) -> Vec<String> {
        names(&self.0)
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

pub fn names(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}

/// A collected `cn` dataset of `episodes` random-policy episodes.
pub fn cn(episodes: usize, n_envs: usize, seed: u64) -> Dataset {
    let mut env = BatchEnv::new(Scenario::from_id("cn").unwrap(), n_envs, seed).unwrap();
    let mut pol = RandomPolicy::new(seed + 1);
    macca_data::collect(
        &mut env,
        &mut pol,
        episodes,
        &macca_data::CollectMeta::new(macca_data::Tier::Random, seed),
    )
    .unwrap()
}

/// A small synthetic dataset with unequal observation sizes (padding), a
/// state, individual rewards, true parents and extra data: T = 7 in episodes
/// of 3, 2 and 2 steps (one terminal), N = 2, sizes [3, 2], A = 2, S = 4.
pub fn synthetic() -> Dataset {
    let (t, n, o, a, s) = (7usize, 2usize, 3usize, 2usize, 4usize);
    let dims = [3usize, 2];
    let mut obs = vec![0.0f32; t * n * o];
    let mut next_obs = vec![0.0f32; t * n * o];
    for row in 0..t {
        for i in 0..n {
            for d in 0..dims[i] {
                obs[(row * n + i) * o + d] = (row * 100 + i * 10 + d) as f32 * 0.25 - 3.0;
                next_obs[(row * n + i) * o + d] = (row * 100 + i * 10 + d) as f32 * -0.5 + 1.0;
            }
        }
    }
    let actions: Vec<f32> = (0..t * n * a).map(|k| ((k as f32) * 0.37).sin()).collect();
    let ind: Vec<f32> = (0..t * n).map(|k| (k as f32) * 0.5 - 1.0).collect();
    let team: Vec<f32> = ind.chunks(n).map(|r| r.iter().sum()).collect();
    let state: Vec<f32> = (0..t * s).map(|k| k as f32 * 0.125).collect();
    let next_state: Vec<f32> = (0..t * s).map(|k| -(k as f32) * 0.125).collect();
    let zero = ReturnStats::of(&[]);
    let mut extra = serde_json::Map::new();
    extra.insert("generator".into(), serde_json::json!({"kind": "linear", "noise": 0.1}));
    let card = Card {
        format: "macca-dataset".into(),
        version: 1,
        env: "toy-linear".into(),
        tier: macca_data::Tier::Synthetic,
        seed: Some(42),
        n_agents: n,
        obs_dims: dims.to_vec(),
        obs_features: vec![vec!["a".into(), "b".into(), "c".into()], vec!["d".into(), "e".into()]],
        action_space: ActionSpace {
            kind: "continuous".into(),
            dim: a,
            low: -1.0,
            high: 1.0,
            n: None,
        },
        state_dim: Some(s),
        episode_length: 3,
        transitions: 0,
        episodes: 0,
        team_reward: "sum of the individual rewards".into(),
        metric: Metric::MeanIndividual,
        returns: Returns {
            metric: zero,
            team: zero,
        },
        reference_scores: ReferenceScores {
            random: Some(-10.0),
            expert: Some(5.0),
        },
        behaviour_policy: "hand-made".into(),
        macca_version: macca_data::MACCA_VERSION.into(),
        true_parents: Some(TrueParents {
            state: vec![vec![0, 2], vec![3]],
            action: vec![vec![0], vec![2, 3]],
        }),
        extra,
    };
    Dataset::from_arrays(
        card,
        Arrays {
            obs,
            next_obs,
            actions,
            team_reward: team,
            individual_rewards: Some(ind),
            terminals: vec![0, 0, 0, 0, 1, 0, 0],
            truncations: vec![0, 0, 1, 0, 0, 0, 1],
            state: Some(state),
            next_state: Some(next_state),
            discrete: None,
        },
    )
}

/// The bytes of a version-1.0 `.npy` file.
pub fn npy_bytes(descr: &str, shape: &[u64], fortran: bool, data: &[u8]) -> Vec<u8> {
    let dims: Vec<String> = shape.iter().map(|d| d.to_string()).collect();
    let shape_s = if shape.len() == 1 {
        format!("({},)", dims[0])
    } else {
        format!("({})", dims.join(", "))
    };
    let mut dict = format!(
        "{{'descr': '{descr}', 'fortran_order': {}, 'shape': {shape_s}, }}",
        if fortran { "True" } else { "False" }
    );
    while (10 + dict.len() + 1) % 64 != 0 {
        dict.push(' ');
    }
    dict.push('\n');
    let mut out = vec![0x93];
    out.extend_from_slice(b"NUMPY");
    out.extend_from_slice(&[1, 0]);
    out.extend_from_slice(&(dict.len() as u16).to_le_bytes());
    out.extend_from_slice(dict.as_bytes());
    out.extend_from_slice(data);
    out
}

pub fn f32_bytes(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

pub fn f64_bytes(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| (*x as f64).to_le_bytes()).collect()
}

/// The entries of an `.npz` file, raw.
pub fn read_entries(path: &Path) -> Vec<(String, Vec<u8>)> {
    let mut z = zip::ZipArchive::new(std::fs::File::open(path).unwrap()).unwrap();
    (0..z.len())
        .map(|k| {
            let mut f = z.by_index(k).unwrap();
            let mut b = Vec::new();
            f.read_to_end(&mut b).unwrap();
            (f.name().to_string(), b)
        })
        .collect()
}

/// Writes raw entries as an `.npz` file (deflated when `deflate`).
pub fn write_entries(path: &Path, entries: &[(String, Vec<u8>)], deflate: bool) {
    let mut z = zip::ZipWriter::new(std::fs::File::create(path).unwrap());
    let method = if deflate {
        zip::CompressionMethod::Deflated
    } else {
        zip::CompressionMethod::Stored
    };
    for (name, bytes) in entries {
        z.start_file(
            name.as_str(),
            zip::write::SimpleFileOptions::default().compression_method(method),
        )
        .unwrap();
        z.write_all(bytes).unwrap();
    }
    z.finish().unwrap();
}

/// Reads `card.json` of `dir` as JSON, lets `f` change it, and writes it back.
pub fn edit_card(dir: &Path, f: impl FnOnce(&mut serde_json::Value)) {
    let p = dir.join("card.json");
    let mut v: serde_json::Value = serde_json::from_slice(&std::fs::read(&p).unwrap()).unwrap();
    f(&mut v);
    std::fs::write(&p, serde_json::to_string_pretty(&v).unwrap()).unwrap();
}

/// Replaces (or with `None` removes) entry `name` of `dir/data.npz`.
pub fn edit_npz(dir: &Path, name: &str, with: Option<Vec<u8>>) {
    let p = dir.join("data.npz");
    let mut e = read_entries(&p);
    let file = format!("{name}.npy");
    let pos = e.iter().position(|(n, _)| *n == file);
    match (pos, with) {
        (Some(k), Some(b)) => e[k].1 = b,
        (Some(k), None) => {
            e.remove(k);
        }
        (None, Some(b)) => e.push((file, b)),
        (None, None) => {}
    }
    write_entries(&p, &e, false);
}
