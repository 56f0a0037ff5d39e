//! Format version 2 (discrete, episodic data of the SMAC maps): collection of
//! the Random tier, exact round trips, numpy's dtypes, and the one-line errors
//! of the rules the version adds.

mod common;

use common::*;
use macca_data::npy::{Elem, NpzReader};
use macca_data::smac::{collect_random, pool, run_round, RandomPolicy};
use macca_data::{Dataset, Metric};
use macca_envs::smac::SmacMap;

fn map(id: &str) -> SmacMap {
    SmacMap::parse(id).unwrap()
}

fn err_of(ds: &Dataset) -> String {
    let msg = ds.validate().expect_err("expected validation to fail").to_string();
    assert!(!msg.contains('\n'), "{msg}");
    msg
}

#[test]
fn random_tier_collects_valid_episodes_whatever_the_threads() {
    let a = collect_random(map("smac:3m"), 30, 4, 1).unwrap();
    let b = collect_random(map("smac:3m"), 30, 4, 2).unwrap();
    assert_eq!(a, b, "the thread count changes nothing");
    let c = &a.card;
    assert_eq!((c.env.as_str(), c.version, c.episodes), ("smac:3m", 2, 30));
    assert_eq!(c.metric, Metric::WinRate);
    assert_eq!(c.action_space.n_discrete(), Some(9));
    let d = a.discrete.as_ref().unwrap();
    let won = d.battle_won.as_ref().unwrap();
    assert_eq!(won.len(), 30);
    assert_eq!(d.avail_actions.len(), c.transitions * 3 * 9);
    let rate = won.iter().map(|&w| w as f64).sum::<f64>() / 30.0;
    assert!((c.returns.metric.mean - rate).abs() < 1e-12);
    // Every episode ends once, in a terminal or a truncation at the limit.
    for r in a.episodes() {
        assert!(r.len() <= c.episode_length);
    }
    // The next step's observations and availability are the following row's within an episode.
    let (n, o, k) = (3, c.obs_width(), 9);
    for t in 0..c.transitions - 1 {
        if !a.is_episode_end(t) {
            assert_eq!(
                a.next_obs[t * n * o..(t + 1) * n * o],
                a.obs[(t + 1) * n * o..(t + 2) * n * o]
            );
            assert_eq!(
                d.next_avail_actions[t * n * k..(t + 1) * n * k],
                d.avail_actions[(t + 1) * n * k..(t + 2) * n * k]
            );
        }
    }
    assert!(a.individual_rewards.is_some() && a.state.is_some());
    let other = collect_random(map("smac:3m"), 30, 5, 1).unwrap();
    assert_ne!(other.actions, a.actions, "another seed, other battles");
}

#[test]
fn played_episodes_hold_no_spare_capacity() {
    // A QMIX buffer keeps thousands of them: grown a step at a time, each
    // would hold up to twice its rows.
    let eps = run_round(map("smac:3m"), 7, 0, 12, &mut RandomPolicy, &pool(1).unwrap());
    assert_eq!(eps.len(), 12);
    for e in &eps {
        assert!(e.len() > 1 && e.is_compact(), "{} steps: spare capacity left", e.len());
    }
}

#[test]
fn version_2_round_trips_with_integer_actions() {
    let ds = collect_random(map("smac:2s3z"), 6, 1, 2).unwrap();
    let s = Scratch::new("v2");
    let dir = s.path("ds");
    ds.save(&dir, false).unwrap();
    let back = Dataset::load(&dir).unwrap();
    assert_eq!(back, ds);
    let mut z = NpzReader::open(&dir.join("data.npz"), "data.npz").unwrap();
    let t = ds.len() as u64;
    let info = z.info("actions").unwrap().unwrap();
    assert_eq!((info.elem, info.shape.clone()), (Elem::I64, vec![t, 5]));
    let info = z.info("avail_actions").unwrap().unwrap();
    assert_eq!(
        (info.elem, info.shape.clone()),
        (Elem::U8, vec![t, 5, ds.card.action_space.n.unwrap() as u64])
    );
    assert_eq!(z.info("battle_won").unwrap().unwrap().shape, vec![6]);
    let card: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("card.json")).unwrap()).unwrap();
    assert_eq!(card["version"], 2);
    assert_eq!(card["action_space"]["kind"], "discrete");
    assert_eq!(card["metric"], "win_rate");
}

#[test]
fn the_rules_of_version_2_name_the_array_and_the_value() {
    let ds = collect_random(map("smac:3m"), 8, 2, 1).unwrap();
    let k = 9;
    // An action that was not available in its step.
    let mut bad = ds.clone();
    let d = bad.discrete.as_ref().unwrap();
    let (row, a) = (0..bad.actions.len())
        .flat_map(|r| (0..k).map(move |a| (r, a)))
        .find(|&(r, a)| d.avail_actions[r * k + a] == 0)
        .expect("some action is unavailable");
    bad.actions[row] = a as f32;
    let msg = err_of(&bad);
    assert!(
        msg.contains(&format!(
            "array 'actions': [{}][{}] is {a}, which avail_actions",
            row / 3,
            row % 3
        )),
        "{msg}"
    );
    // An index out of range, and a fraction.
    let mut bad = ds.clone();
    bad.actions[4] = 9.0;
    assert!(err_of(&bad).contains("[1][1] is 9, expected an action index in 0..9"));
    bad.actions[4] = 0.5;
    assert!(err_of(&bad).contains("is 0.5, expected an action index"));
    // A row with no available action.
    let mut bad = ds.clone();
    bad.discrete.as_mut().unwrap().next_avail_actions[..k].fill(0);
    assert!(err_of(&bad).contains("next_avail_actions': [0][0] has no available action"));
    // A win recorded for an episode that did not end in a terminal.
    let mut bad = ds.clone();
    let eps = bad.episodes();
    let e = eps.len() - 1;
    let end = eps[e].end - 1;
    bad.terminals[end] = 0;
    bad.truncations[end] = 1;
    bad.discrete.as_mut().unwrap().battle_won.as_mut().unwrap()[e] = 1;
    bad.refresh_card();
    assert!(err_of(&bad).contains(&format!("array 'battle_won': [{e}] is 1, but episode {e}")));
    // Discrete arrays missing, or a card of another version.
    let mut bad = ds.clone();
    bad.discrete = None;
    assert!(err_of(&bad).contains("array 'avail_actions' is missing"));
    let mut bad = ds.clone();
    bad.card.version = 1;
    assert!(err_of(&bad).contains("field 'version': expected 2 for a discrete action space, got 1"));
    let mut bad = ds.clone();
    bad.card.metric = Metric::MeanIndividual;
    assert!(err_of(&bad).contains("field 'metric': expected \"win_rate\" for smac:3m"));
    let mut bad = ds.clone();
    bad.discrete.as_mut().unwrap().battle_won = None;
    assert!(err_of(&bad).contains("array 'battle_won' is missing (required by card.json's metric \"win_rate\")"));
    let mut bad = ds.clone();
    bad.card.state_dim = Some(3);
    assert!(err_of(&bad).contains("field 'state_dim'"));
    // The particle datasets keep version 1 and refuse the discrete arrays.
    let mut cont = cn(2, 2, 0);
    cont.discrete = ds.discrete.clone();
    assert!(err_of(&cont).contains("unexpected: avail_actions"));
    // Feature names that do not say what the columns are: two swapped, or
    // another map's; an extra.map naming another map.
    let mut bad = ds.clone();
    bad.card.obs_features[1].swap(4, 5);
    let msg = err_of(&bad);
    assert!(
        msg.contains("field 'obs_features': agent 1's feature 4 must be") && msg.contains("3m's observation layout"),
        "{msg}"
    );
    let mut bad = ds.clone();
    bad.card.obs_features[0].pop();
    assert!(err_of(&bad).contains("obs_features"));
    let mut bad = ds.clone();
    bad.card.extra.insert("map".into(), "8m".into());
    let msg = err_of(&bad);
    assert!(
        msg.contains("field 'extra.map': expected \"3m\" (the map of env smac:3m), got \"8m\""),
        "{msg}"
    );
}

#[test]
fn a_datasets_episodes_are_the_episodes_it_was_made_of() {
    let ds = collect_random(map("smac:3m"), 12, 4, 1).unwrap();
    let eps = macca_data::smac::dataset_episodes(&ds).unwrap();
    assert_eq!(eps.len(), 12);
    assert_eq!(eps.iter().map(|e| e.len()).sum::<usize>(), ds.len());
    let back =
        macca_data::smac::episodes_dataset(map("smac:3m"), ds.card.tier, 4, &ds.card.behaviour_policy, &eps).unwrap();
    assert_eq!(back.arrays, ds.arrays, "the episodes give back the dataset's arrays");
    // Each observation is held once: the episodes' rows are the dataset's
    // transitions plus one last observation per episode.
    let (n, o) = (3, ds.obs_width());
    assert_eq!(eps.iter().map(|e| e.obs.len()).sum::<usize>(), (ds.len() + 12) * n * o);
    let cont = cn(2, 2, 0);
    assert!(macca_data::smac::dataset_episodes(&cont).is_err());
}

#[test]
fn a_discrete_action_space_may_be_given_by_kind_and_n() {
    let ds = collect_random(map("smac:3m"), 2, 0, 1).unwrap();
    let mut v: serde_json::Value = serde_json::from_str(&ds.card.to_json()).unwrap();
    v["action_space"] = serde_json::json!({"kind": "discrete", "n": 9});
    let card = macca_data::Card::from_json(&v.to_string(), "card.json").unwrap();
    assert_eq!(card.action_space, ds.card.action_space);
    // A continuous space still names all of its fields.
    v["action_space"] = serde_json::json!({"kind": "continuous", "dim": 2});
    let e = macca_data::Card::from_json(&v.to_string(), "card.json")
        .unwrap_err()
        .to_string();
    assert!(e.contains("action_space") && e.contains("low"), "{e}");
}

#[test]
fn a_float_action_array_in_a_version_2_file_is_a_dtype_error() {
    let ds = collect_random(map("smac:3m"), 3, 0, 1).unwrap();
    let s = Scratch::new("v2dtype");
    let dir = s.path("ds");
    ds.save(&dir, false).unwrap();
    // Rewrite data.npz with float32 actions of the same shape.
    let mut z = NpzReader::open(&dir.join("data.npz"), "x").unwrap();
    let names = z.array_names();
    let mut w = macca_data::npy::NpzWriter::create(&s.path("data.npz"), "x").unwrap();
    for name in names {
        let info = z.info(&name).unwrap().unwrap();
        if info.elem == Elem::U8 {
            let (_, v) = z.read_u8(&name).unwrap().unwrap();
            w.add_u8(&name, &info.shape, &v).unwrap();
        } else {
            let (_, v) = z.read_f32(&name).unwrap().unwrap();
            w.add_f32(&name, &info.shape, &v).unwrap();
        }
    }
    w.finish().unwrap();
    std::fs::rename(s.path("data.npz"), dir.join("data.npz")).unwrap();
    let msg = Dataset::load(&dir).unwrap_err().to_string();
    assert!(
        msg.contains("array 'actions': expected dtype int64 ('<i8') action indices, got float32"),
        "{msg}"
    );
}

#[test]
fn the_cfcql_layout_round_trips_what_it_holds() {
    use macca_data::cfcql::{export_cfcql, import_cfcql, CfcqlImport};
    let ds = collect_random(map("smac:3m"), 12, 3, 2).unwrap();
    let s = Scratch::new("cfcql");
    let h5 = s.path("3m_random.h5");
    export_cfcql(&ds, &h5, false).unwrap();
    assert!(export_cfcql(&ds, &h5, false)
        .unwrap_err()
        .to_string()
        .contains("already exists"));
    let back = import_cfcql(&h5, &CfcqlImport::default()).unwrap();
    let c = &back.card;
    assert_eq!(
        (c.env.as_str(), c.tier, c.episodes, c.transitions),
        ("smac:3m", ds.card.tier, 12, ds.len())
    );
    assert_eq!(c.metric, Metric::Team, "the layout keeps no outcomes");
    // Everything the layout holds comes back exactly.
    assert_eq!(back.obs, ds.obs);
    assert_eq!(back.next_obs, ds.next_obs);
    assert_eq!(back.actions, ds.actions);
    assert_eq!(back.team_reward, ds.team_reward);
    assert_eq!(back.state, ds.state);
    assert_eq!(back.next_state, ds.next_state);
    let (d0, d1) = (ds.discrete.as_ref().unwrap(), back.discrete.as_ref().unwrap());
    assert_eq!(d1.avail_actions, d0.avail_actions);
    assert_eq!(d1.next_avail_actions, d0.next_avail_actions);
    assert!(d1.battle_won.is_none() && back.individual_rewards.is_none());
    // Episode ends: a timeout at the limit is a truncation, any other end a terminal.
    for r in ds.episodes() {
        let last = r.end - 1;
        assert_eq!(back.truncations[last], u8::from(r.len() == c.episode_length));
        assert_eq!(back.terminals[last] + back.truncations[last], 1);
    }
    // A continuous dataset is refused; so is a file that is not HDF5.
    let e = export_cfcql(&cn(2, 2, 0), &s.path("cn.h5"), false)
        .unwrap_err()
        .to_string();
    assert!(e.contains("the CFCQL layout holds discrete actions"), "{e}");
    std::fs::write(s.path("junk_expert.h5"), b"not hdf5").unwrap();
    let e = import_cfcql(&s.path("junk_expert.h5"), &CfcqlImport::default())
        .unwrap_err()
        .to_string();
    assert!(e.contains("not an HDF5 file") && !e.contains('\n'), "{e}");
    let e = import_cfcql(&s.path("nothing.h5"), &CfcqlImport::default())
        .unwrap_err()
        .to_string();
    assert!(e.contains("missing"), "{e}");
}

/// Rewrites `dir`'s data.npz with value `k` of float array `array` set to NaN.
fn poison(dir: &std::path::Path, array: &str, k: usize) {
    let tmp = dir.join("poisoned.npz");
    let mut z = NpzReader::open(&dir.join("data.npz"), "x").unwrap();
    let mut w = macca_data::npy::NpzWriter::create(&tmp, "x").unwrap();
    for name in z.array_names() {
        let info = z.info(&name).unwrap().unwrap();
        match info.elem {
            Elem::U8 => w
                .add_u8(&name, &info.shape, &z.read_u8(&name).unwrap().unwrap().1)
                .unwrap(),
            Elem::I64 => w
                .add_i64_from_f32(&name, &info.shape, &z.read_f32(&name).unwrap().unwrap().1)
                .unwrap(),
            _ => {
                let mut v = z.read_f32(&name).unwrap().unwrap().1;
                if name == array {
                    v[k] = f32::NAN;
                }
                w.add_f32(&name, &info.shape, &v).unwrap();
            }
        }
    }
    w.finish().unwrap();
    std::fs::rename(tmp, dir.join("data.npz")).unwrap();
}

#[test]
fn episodes_streamed_from_disk_are_the_loaded_datasets_and_a_bad_value_is_named_alike() {
    let ds = collect_random(map("smac:3m"), 12, 4, 1).unwrap();
    let s = Scratch::new("streamed");
    let dir = s.path("ds");
    ds.save(&dir, false).unwrap();
    let loaded = Dataset::load(&dir).unwrap();
    let (card, eps) = macca_data::smac::load_episodes(&dir).unwrap();
    assert_eq!(card.to_json(), loaded.card.to_json());
    assert!(
        eps == macca_data::smac::dataset_episodes(&loaded).unwrap(),
        "the streamed episodes are the loaded dataset's"
    );
    // A NaN in a streamed array: both readers stop with the same one-line error.
    let (n, o, st) = (3, ds.obs_width(), ds.card.state_dim.unwrap());
    for (array, k) in [
        ("obs", 5 * n * o + 7),
        ("next_obs", (ds.len() - 1) * n * o + 2),
        ("state", 3 * st + 1),
        ("next_state", 10 * st),
    ] {
        ds.save(&dir, true).unwrap();
        poison(&dir, array, k);
        let want = Dataset::load(&dir).unwrap_err().to_string();
        let got = macca_data::smac::load_episodes(&dir).unwrap_err().to_string();
        assert_eq!(got, want, "{array}");
        assert!(
            got.contains(&format!("array '{array}'")) && got.contains("NaN"),
            "{got}"
        );
    }
}

/// `load_episodes_obs_on_disk`: the observations read from the file are the
/// ones `load_episodes` holds (after `retain` too), the rest of each episode
/// is the same; a compressed archive's are held instead; and a value changed
/// in place after loading is refused when read, naming the file.
#[test]
fn episodes_left_on_disk_read_as_the_held_ones_and_a_value_changed_in_place_is_refused() {
    use macca_data::smac::{load_episodes, load_episodes_obs_on_disk};
    let ds = collect_random(map("smac:3m"), 12, 4, 1).unwrap();
    let s = Scratch::new("on-disk");
    let dir = s.path("ds");
    ds.save(&dir, false).unwrap();
    let (_, held) = load_episodes(&dir).unwrap();
    let (_, eps, obs) = load_episodes_obs_on_disk(&dir).unwrap();
    let mut obs = obs.expect("a stored entry stays on disk");
    let mut buf = Vec::new();
    for (e, h) in held.iter().enumerate() {
        assert!(eps[e].obs.is_empty());
        obs.read(e, &mut buf).unwrap();
        assert!(buf == h.obs, "episode {e}'s observations");
        let mut rest = h.clone();
        rest.obs.clear();
        assert!(rest == eps[e], "episode {e}'s other fields");
    }
    let keep: Vec<bool> = (0..held.len()).map(|e| e % 3 != 1).collect();
    obs.retain(&keep);
    for (j, e) in (0..held.len()).filter(|e| e % 3 != 1).enumerate() {
        obs.read(j, &mut buf).unwrap();
        assert!(buf == held[e].obs, "kept episode {e}");
    }
    // The same archive with deflated entries (numpy.savez_compressed).
    let path = dir.join("data.npz");
    let bytes = std::fs::read(&path).unwrap();
    let mut z = zip::ZipArchive::new(std::io::Cursor::new(bytes)).unwrap();
    let mut w = zip::ZipWriter::new(std::fs::File::create(&path).unwrap());
    let opts = zip::write::SimpleFileOptions::default().compression_method(zip::CompressionMethod::Deflated);
    for i in 0..z.len() {
        let mut f = z.by_index(i).unwrap();
        let mut data = Vec::new();
        std::io::Read::read_to_end(&mut f, &mut data).unwrap();
        w.start_file(f.name().to_string(), opts).unwrap();
        std::io::Write::write_all(&mut w, &data).unwrap();
    }
    w.finish().unwrap();
    let (_, eps, obs) = load_episodes_obs_on_disk(&dir).unwrap();
    assert!(
        obs.is_none() && eps == held,
        "a compressed archive's observations are held"
    );
    // A NaN written over episode 2's first observation after loading.
    ds.save(&dir, true).unwrap();
    let (_, _, obs) = load_episodes_obs_on_disk(&dir).unwrap();
    let obs = obs.unwrap();
    let f = std::fs::OpenOptions::new().write(true).open(&path).unwrap();
    std::os::unix::fs::FileExt::write_all_at(&f, &f32::NAN.to_le_bytes(), obs.offset_of(2)).unwrap();
    obs.read(1, &mut buf).unwrap();
    let err = obs.read(2, &mut buf).unwrap_err().to_string();
    assert!(
        err.contains("data.npz") && err.contains("array 'obs'") && err.contains("NaN") && !err.contains('\n'),
        "{err}"
    );
}
