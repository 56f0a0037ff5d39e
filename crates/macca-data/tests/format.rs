//! The dataset format: save/load round trips, atomic saving, and every kind of
//! bad input giving its one-line error.

mod common;

use common::*;
use macca_data::{DataError, Dataset, Identifiability};
use serde_json::json;

/// Saves `ds` into a fresh scratch directory; returns it and the dataset path.
fn saved(ds: &Dataset) -> (Scratch, std::path::PathBuf) {
    let s = Scratch::new("fmt");
    let dir = s.path("ds");
    ds.save(&dir, false).unwrap();
    (s, dir)
}

/// Loads `dir`, expecting an error whose one-line message contains every part.
fn load_err(dir: &std::path::Path, parts: &[&str]) -> DataError {
    let e = Dataset::load(dir).expect_err("expected the load to fail");
    let msg = e.to_string();
    assert!(!msg.contains('\n'), "not one line: {msg}");
    for p in parts {
        assert!(msg.contains(p), "message lacks {p:?}: {msg}");
    }
    e
}

#[test]
fn collected_dataset_round_trips_exactly() {
    let ds = cn(12, 5, 3);
    let (_s, dir) = saved(&ds);
    assert_eq!(common::names(&dir), vec!["card.json", "data.npz"]);
    let back = Dataset::load(&dir).unwrap();
    assert_eq!(back, ds);
}

#[test]
fn synthetic_dataset_with_state_padding_and_parents_round_trips() {
    let ds = synthetic();
    ds.validate().unwrap();
    let (_s, dir) = saved(&ds);
    let back = Dataset::load(&dir).unwrap();
    assert_eq!(back, ds);
    assert_eq!(back.card.true_parents, ds.card.true_parents);
    assert_eq!(back.card.extra["generator"]["kind"], "linear");
    assert_eq!(back.obs_at(1, 1), ds.obs_at(1, 1));
    assert_eq!(back.obs_at(1, 1).len(), 2);
}

#[test]
fn card_json_carries_the_documented_fields() {
    let (_s, dir) = saved(&cn(4, 4, 0));
    let v: serde_json::Value = serde_json::from_slice(&std::fs::read(dir.join("card.json")).unwrap()).unwrap();
    assert_eq!(v["format"], "macca-dataset");
    assert_eq!(v["version"], 1);
    assert_eq!(v["env"], "cn");
    assert_eq!(v["tier"], "random");
    assert_eq!(v["n_agents"], 3);
    assert_eq!(v["obs_dims"], json!([18, 18, 18]));
    assert_eq!(v["obs_features"][0][0], "vel.x");
    assert_eq!(
        v["action_space"],
        json!({"kind": "continuous", "dim": 2, "low": -1.0, "high": 1.0})
    );
    assert_eq!(v["episode_length"], 25);
    assert_eq!(v["transitions"], 100);
    assert_eq!(v["episodes"], 4);
    assert_eq!(v["metric"], "mean_individual");
    for k in ["mean", "std", "min", "max"] {
        assert!(v["returns"]["metric"][k].is_f64() && v["returns"]["team"][k].is_f64());
    }
    assert_eq!(v["reference_scores"], json!({"random": null, "expert": null}));
    assert!(v["behaviour_policy"].as_str().unwrap().contains("random"));
    assert_eq!(v["macca_version"], macca_data::MACCA_VERSION);
    assert!(v["extra"].is_object());
}

#[test]
fn joint_state_is_the_concatenated_true_size_observations() {
    let ds = synthetic();
    let js = ds.joint_state_from_obs();
    assert_eq!(js.len(), ds.len() * 5);
    for t in 0..ds.len() {
        let want: Vec<f32> = [ds.obs_at(t, 0), ds.obs_at(t, 1)].concat();
        assert_eq!(&js[t * 5..(t + 1) * 5], &want[..]);
    }
    assert_eq!(&ds.joint_state()[..], &ds.state.as_ref().unwrap()[..]);
    let mut no_state = cn(2, 2, 1);
    no_state.state = None;
    assert_eq!(no_state.joint_state().len(), no_state.len() * 54);
}

#[test]
fn save_refuses_a_non_empty_directory_unless_overwriting() {
    let ds = cn(2, 2, 0);
    let (s, dir) = saved(&ds);
    let other = cn(3, 3, 9);
    let e = other.save(&dir, false).unwrap_err().to_string();
    assert!(
        e.contains("already exists and is not empty") && e.contains(&dir.display().to_string()),
        "{e}"
    );
    assert_eq!(Dataset::load(&dir).unwrap(), ds, "the existing dataset is untouched");
    other.save(&dir, true).unwrap();
    assert_eq!(Dataset::load(&dir).unwrap(), other);
    assert_eq!(s.names(), vec!["ds"], "no temporary directories left");
    // An existing empty directory is filled.
    let empty = s.path("empty");
    std::fs::create_dir(&empty).unwrap();
    ds.save(&empty, false).unwrap();
    // A file in the way is refused even with overwrite.
    let file = s.path("file");
    std::fs::write(&file, b"x").unwrap();
    let e = ds.save(&file, true).unwrap_err().to_string();
    assert!(e.contains("not a directory"), "{e}");
}

#[test]
fn saving_invalid_data_leaves_nothing() {
    let s = Scratch::new("invalid-save");
    let mut ds = cn(2, 2, 0);
    ds.obs[5] = f32::NAN;
    let dir = s.path("deep/ds");
    let e = ds.save(&dir, false).unwrap_err().to_string();
    assert!(
        e.contains("deep/ds/data.npz: array 'obs': value at [0, 0, 5] is NaN"),
        "{e}"
    );
    assert!(!dir.exists());
    assert!(s.names().is_empty(), "{:?}", s.names());
    // Saving over an existing dataset with invalid data keeps the old one.
    let good = cn(2, 2, 0);
    good.save(&dir, false).unwrap();
    assert!(ds.save(&dir, true).is_err());
    assert_eq!(Dataset::load(&dir).unwrap(), good);
    assert_eq!(common::names(&s.path("deep")), vec!["ds"]);
}

#[test]
fn missing_files_are_named() {
    let s = Scratch::new("missing");
    load_err(&s.path("nope"), &["nope: missing (not a directory"]);
    let (_s, dir) = saved(&cn(2, 2, 0));
    std::fs::remove_file(dir.join("data.npz")).unwrap();
    load_err(
        &dir,
        &["ds/data.npz: missing (a dataset directory holds card.json and data.npz)"],
    );
    std::fs::remove_file(dir.join("card.json")).unwrap();
    load_err(&dir, &["ds/card.json: missing"]);
}

#[test]
fn truncated_or_corrupt_npz_is_reported() {
    let (_s, dir) = saved(&cn(2, 2, 0));
    let p = dir.join("data.npz");
    let bytes = std::fs::read(&p).unwrap();
    std::fs::write(&p, &bytes[..bytes.len() / 2]).unwrap();
    let e = load_err(
        &dir,
        &["ds/data.npz: not a valid npz (zip) archive, truncated or corrupt"],
    );
    assert!(matches!(e, DataError::Archive { .. }));
    std::fs::write(&p, b"this is not a zip file at all").unwrap();
    load_err(&dir, &["ds/data.npz: not a valid npz (zip) archive"]);
    // A flipped data byte inside an entry: the CRC catches it.
    let mut bad = bytes.clone();
    let k = bytes.len() / 3;
    bad[k] ^= 0x40;
    std::fs::write(&p, &bad).unwrap();
    let e = Dataset::load(&dir).unwrap_err().to_string();
    assert!(e.starts_with(&format!("{}: ", p.display())) && !e.contains('\n'), "{e}");
}

#[test]
fn bad_npy_contents_are_reported() {
    let ds = cn(2, 2, 0);
    let (_s, dir) = saved(&ds);
    // A header that is not .npy.
    edit_npz(&dir, "team_reward", Some(b"garbage, not numpy".to_vec()));
    load_err(&dir, &["ds/data.npz: array 'team_reward': bad .npy header"]);
    // Data shorter than the header says.
    let mut short = npy_bytes("<f4", &[50], false, &f32_bytes(&ds.team_reward));
    short.truncate(short.len() - 8);
    edit_npz(&dir, "team_reward", Some(short));
    load_err(
        &dir,
        &["array 'team_reward': holds 192 data bytes, expected 200 for shape [50]"],
    );
    // Fortran order.
    edit_npz(
        &dir,
        "team_reward",
        Some(npy_bytes("<f4", &[50], true, &f32_bytes(&ds.team_reward))),
    );
    load_err(
        &dir,
        &["array 'team_reward': stored in Fortran order, expected C order"],
    );
}

#[test]
fn missing_and_unexpected_arrays() {
    let ds = cn(2, 2, 0);
    let (_s, dir) = saved(&ds);
    edit_npz(&dir, "actions", None);
    load_err(&dir, &["ds/data.npz: array 'actions' is missing (required)"]);
    let (_s2, dir) = saved(&ds);
    edit_npz(&dir, "individual_rewards", None);
    load_err(
        &dir,
        &[
            "array 'individual_rewards' is missing (required by",
            "card.json's metric \"mean_individual\")",
        ],
    );
    let (_s3, dir) = saved(&ds);
    edit_npz(
        &dir,
        "individual_reward",
        Some(npy_bytes("<f4", &[50, 3], false, &[0; 600])),
    );
    load_err(
        &dir,
        &["ds/data.npz: unexpected array 'individual_reward' (a dataset holds only: obs, next_obs"],
    );
    let (_s3b, dir) = saved(&ds);
    let p = dir.join("data.npz");
    let mut e = read_entries(&p);
    e.push(("notes.txt".into(), b"hello".to_vec()));
    write_entries(&p, &e, false);
    load_err(&dir, &["ds/data.npz: unexpected array 'notes.txt'"]);
    let (_s4, dir) = saved(&synthetic());
    edit_npz(&dir, "next_state", None);
    load_err(&dir, &["array 'next_state' is missing (required with 'state')"]);
    let (_s5, dir) = saved(&ds);
    edit_card(&dir, |v| v["state_dim"] = json!(4));
    load_err(&dir, &["array 'state' is missing (", "card.json gives state_dim)"]);
}

#[test]
fn wrong_dtypes() {
    let ds = cn(2, 2, 0);
    let (_s, dir) = saved(&ds);
    let flags: Vec<f32> = ds.truncations.iter().map(|&v| v as f32).collect();
    edit_npz(
        &dir,
        "truncations",
        Some(npy_bytes("<f4", &[50], false, &f32_bytes(&flags))),
    );
    load_err(
        &dir,
        &["ds/data.npz: array 'truncations': expected dtype uint8 ('|u1'), got float32 ('<f4')"],
    );
    let (_s2, dir) = saved(&ds);
    edit_npz(
        &dir,
        "obs",
        Some(npy_bytes("<f8", &[50, 3, 18], false, &f64_bytes(&ds.obs))),
    );
    load_err(
        &dir,
        &["array 'obs': expected dtype float32 ('<f4'), got float64 ('<f8')"],
    );
    let (_s3, dir) = saved(&ds);
    edit_npz(&dir, "team_reward", Some(npy_bytes("<i8", &[50], false, &[0; 400])));
    load_err(
        &dir,
        &["array 'team_reward': expected dtype float32 ('<f4'), got int64 ('<i8')"],
    );
    let (_s4, dir) = saved(&ds);
    edit_npz(&dir, "team_reward", Some(npy_bytes("<i2", &[50], false, &[0; 100])));
    load_err(
        &dir,
        &["array 'team_reward': expected dtype float32, float64, uint8, bool, int64 or int32, got '<i2'"],
    );
}

#[test]
fn shapes_must_match_the_card_and_each_other() {
    let ds = cn(2, 2, 0);
    let (_s, dir) = saved(&ds);
    let acts: Vec<f32> = vec![0.0; 50 * 3 * 3];
    edit_npz(
        &dir,
        "actions",
        Some(npy_bytes("<f4", &[50, 3, 3], false, &f32_bytes(&acts))),
    );
    let e = load_err(
        &dir,
        &["ds/data.npz: array 'actions': expected shape [50, 3, 2] (from card.json), got [50, 3, 3]"],
    );
    assert!(matches!(e, DataError::Shape { .. }));
    // One array shorter than the others.
    let (_s2, dir) = saved(&ds);
    edit_npz(
        &dir,
        "team_reward",
        Some(npy_bytes("<f4", &[49], false, &f32_bytes(&ds.team_reward[..49]))),
    );
    load_err(
        &dir,
        &["array 'team_reward': expected shape [50] (from card.json), got [49]"],
    );
    // Every array agrees, the card does not.
    let (_s3, dir) = saved(&ds);
    edit_card(&dir, |v| v["transitions"] = json!(75));
    load_err(
        &dir,
        &[
            "ds/card.json: field 'transitions': expected 50 (the length of every array in",
            "got 75",
        ],
    );
    // In memory: a vector of the wrong length.
    let mut m = ds.clone();
    m.actions.pop();
    let e = m.validate().unwrap_err().to_string();
    assert_eq!(
        e,
        "data.npz: array 'actions': expected 300 values (shape [50, 3, 2] from card.json), got 299"
    );
}

#[test]
fn non_finite_values_name_the_array_and_first_index() {
    let ds = cn(2, 2, 0);
    let mut m = ds.clone();
    m.obs[(7 * 3 + 2) * 18 + 4] = f32::NAN;
    m.obs[(9 * 3) * 18] = f32::INFINITY;
    let (_s, dir) = {
        // Write the bad array into a valid dataset's npz.
        let (s, dir) = saved(&ds);
        edit_npz(
            &dir,
            "obs",
            Some(npy_bytes("<f4", &[50, 3, 18], false, &f32_bytes(&m.obs))),
        );
        (s, dir)
    };
    let e = load_err(
        &dir,
        &["ds/data.npz: array 'obs': value at [7, 2, 4] is NaN (first non-finite value"],
    );
    assert!(matches!(e, DataError::NonFinite { .. }));
    let mut m = ds.clone();
    m.team_reward[13] = f32::NEG_INFINITY;
    assert_eq!(
        m.validate().unwrap_err().to_string(),
        "data.npz: array 'team_reward': value at [13] is -inf (first non-finite value; expected finite numbers)"
    );
    let mut m = ds.clone();
    m.individual_rewards.as_mut().unwrap()[3 * 3 + 1] = f32::NAN;
    assert!(m
        .validate()
        .unwrap_err()
        .to_string()
        .contains("array 'individual_rewards': value at [3, 1] is NaN"));
}

#[test]
fn flags_must_be_zero_or_one_and_episodes_consistent() {
    let ds = cn(2, 2, 0);
    let mut m = ds.clone();
    m.terminals[3] = 2;
    assert_eq!(
        m.validate().unwrap_err().to_string(),
        "data.npz: array 'terminals': value at [3] is 2, expected 0 or 1"
    );
    let (_s, dir) = saved(&ds);
    let mut tr = ds.truncations.clone();
    tr[10] = 1;
    edit_npz(&dir, "truncations", Some(npy_bytes("|u1", &[50], false, &tr)));
    load_err(
        &dir,
        &[
            "ds/card.json: field 'episodes': expected 3 (the episode ends in",
            "terminals | truncations), got 2",
        ],
    );
    let mut m = ds.clone();
    m.truncations[49] = 0;
    m.truncations[48] = 1;
    m.refresh_card();
    assert!(m
        .validate()
        .unwrap_err()
        .to_string()
        .contains("the last transition (index 49) does not end an episode"));
    let mut m = ds.clone();
    m.truncations[24] = 0;
    m.refresh_card();
    assert_eq!(
        m.validate().unwrap_err().to_string(),
        "data.npz: episode 0 (transitions 0..50) has 50 steps, expected at most 25 (card.json's episode_length)"
    );
}

#[test]
fn padding_must_be_zero() {
    let mut m = synthetic();
    m.obs[(4 * 2 + 1) * 3 + 2] = 0.5;
    assert_eq!(
        m.validate().unwrap_err().to_string(),
        "data.npz: array 'obs': value at [4, 1, 2] is 0.5, expected 0 (padding beyond agent 1's observation size 2)"
    );
}

#[test]
fn card_errors_name_the_field() {
    let ds = cn(2, 2, 0);
    let cases: Vec<(&str, serde_json::Value, &str)> = vec![
        (
            "tier",
            json!("mediocre"),
            "field 'tier': unknown tier \"mediocre\" (expected one of: random, medium-replay, medium, expert, synthetic)",
        ),
        ("format", json!("other"), "field 'format': expected \"macca-dataset\", got \"other\""),
        ("version", json!(2), "field 'version': expected 1 for a continuous action space, got 2"),
        (
            "version",
            json!(3),
            "field 'version': expected 1 (the versions this macca reads: 1 continuous, 2 discrete), got 3",
        ),
        ("n_agents", json!("three"), "field 'n_agents': invalid type: string \"three\", expected usize"),
        ("obs_dims", json!([18, 18]), "field 'obs_dims': expected 3 sizes (n_agents), got 2"),
        (
            "obs_dims",
            json!([18, 18, 20]),
            "field 'obs_features[2]': expected 20 names (obs_dims[2]), got 18",
        ),
        ("metric", json!("team"), "field 'metric': expected \"mean_individual\" (the evaluation metric of 'cn'), got \"team\""),
        ("metric", json!("best"), "field 'metric': unknown variant `best`"),
        ("episode_length", json!(30), "field 'episode_length': expected 25 (the time limit of 'cn'), got 30"),
        ("returns", json!({"metric": {"mean": 1.0}}), "field 'returns': missing field"),
        ("colour", json!("blue"), "field 'colour': unknown field (put free-form data under 'extra'"),
        ("extra", json!([1, 2]), "field 'extra': invalid type: sequence, expected a map"),
        (
            "extra",
            json!({"identifiability": "partial"}),
            "field 'extra.identifiability': expected \"per-agent\", \"union\" or \"team\", got \"partial\"",
        ),
        (
            "true_parents",
            json!({"state": [[0], [1], [99]], "action": [[0], [1], [2]]}),
            "field 'true_parents.state[2]': index 99 out of range (expected < 54, the joint-state dimensions)",
        ),
        (
            "reference_scores",
            json!({"random": 3.0, "expert": 3.0}),
            "field 'reference_scores': expected different random and expert scores, got 3 for both",
        ),
        ("action_space", json!({"kind": "discrete", "dim": 5, "low": 0, "high": 4}), "field 'version': expected 2 for a discrete action space, got 1"),
        ("action_space", json!({"kind": "box", "dim": 5, "low": 0, "high": 4}), "field 'action_space.kind': expected \"continuous\" or \"discrete\", got \"box\""),
        ("action_space", json!({"kind": "continuous", "dim": 2, "low": -1, "high": 1, "n": 3}), "field 'action_space.n': expected no 'n' for a continuous action space"),
        ("behaviour_policy", serde_json::Value::Null, "field 'behaviour_policy': invalid type: null, expected a string"),
        // Sizes whose products would overflow.
        (
            "action_space",
            json!({"kind": "continuous", "dim": 1u64 << 62, "low": -1, "high": 1}),
            "field 'action_space.dim': expected at most 1048576, got 4611686018427387904",
        ),
        ("n_agents", json!(5000), "field 'n_agents': expected at most 1024, got 5000"),
    ];
    for (field, value, want) in cases {
        let (_s, dir) = saved(&ds);
        edit_card(&dir, |v| {
            v[field] = value.clone();
            if field == "obs_dims" && value == json!([18, 18, 20]) {
                v["env"] = json!("foreign");
            }
        });
        load_err(&dir, &["ds/card.json: ", want]);
    }
    // A required field removed.
    let (_s, dir) = saved(&ds);
    edit_card(&dir, |v| {
        v.as_object_mut().unwrap().remove("episodes");
    });
    load_err(&dir, &["ds/card.json: field 'episodes': missing (required)"]);
    // Not JSON.
    std::fs::write(dir.join("card.json"), b"{\"format\": ").unwrap();
    load_err(&dir, &["ds/card.json: not a valid dataset card: EOF while parsing"]);
    // Built-in environment sizes.
    let (_s, dir) = saved(&ds);
    edit_card(&dir, |v| v["env"] = json!("pp"));
    load_err(
        &dir,
        &["field 'obs_dims': expected [16, 16, 16] (the observation sizes of 'pp'), got [18, 18, 18]"],
    );
}

#[test]
fn return_statistics_must_describe_the_arrays() {
    let (_s, dir) = saved(&cn(2, 2, 0));
    edit_card(&dir, |v| v["returns"]["team"]["max"] = json!(1e6));
    load_err(
        &dir,
        &[
            "ds/card.json: field 'returns.team.max': expected",
            "(computed from data.npz), got 1000000",
        ],
    );
}

#[test]
fn statistics_follow_the_metric() {
    let ds = cn(6, 3, 2);
    let r = ds.episode_returns();
    assert_eq!(r.lengths, vec![25; 6]);
    let ind = ds.individual_rewards.as_ref().unwrap();
    for (k, ep) in ds.episodes().iter().enumerate() {
        let mean_ind: f64 = ep
            .clone()
            .map(|t| ind[t * 3..t * 3 + 3].iter().map(|&v| v as f64).sum::<f64>() / 3.0)
            .sum();
        assert!((r.metric[k] - mean_ind).abs() < 1e-9);
        // cn: the team reward is the sum of the individual rewards, so the team return is 3x the metric.
        assert!((r.team[k] - 3.0 * mean_ind).abs() < 1e-3 * mean_ind.abs().max(1.0));
    }
    let st = ds.card.returns.metric;
    assert!(st.min <= st.mean && st.mean <= st.max && st.std >= 0.0);
    let mut c = ds.card.clone();
    c.reference_scores.random = Some(st.min);
    c.reference_scores.expert = Some(st.max);
    assert_eq!(c.normalise(st.max), Some(100.0));
    assert_eq!(c.normalise(st.min), Some(0.0));
}

#[test]
fn deflated_npz_entries_are_read() {
    let ds = synthetic();
    let (_s, dir) = saved(&ds);
    let p = dir.join("data.npz");
    let e = read_entries(&p);
    write_entries(&p, &e, true);
    assert_eq!(Dataset::load(&dir).unwrap(), ds);
}

#[test]
fn saving_is_deterministic() {
    let ds = synthetic();
    let (_a, d1) = saved(&ds);
    let (_b, d2) = saved(&ds);
    for f in ["card.json", "data.npz"] {
        assert_eq!(
            std::fs::read(d1.join(f)).unwrap(),
            std::fs::read(d2.join(f)).unwrap(),
            "{f}"
        );
    }
}

#[test]
fn identifiability_round_trips_and_defaults_to_per_agent() {
    let mut ds = cn(2, 2, 0);
    assert_eq!(ds.card.identifiability(), Identifiability::PerAgent);
    assert!(!ds.card.extra.contains_key(Identifiability::KEY));
    for i in [Identifiability::Union, Identifiability::Team, Identifiability::PerAgent] {
        ds.card.set_identifiability(i);
        let (_s, dir) = saved(&ds);
        let back = Dataset::load(&dir).unwrap();
        assert_eq!(back.card.identifiability(), i);
        assert_eq!(back.card.extra[Identifiability::KEY], i.name());
        assert_eq!(Identifiability::parse(i.name()), Some(i));
    }
}
