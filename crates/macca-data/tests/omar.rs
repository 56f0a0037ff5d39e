//! OMAR layout: export, import, round trips, and bad OMAR directories.

mod common;

use common::*;
use macca_data::npy::read_npy_f32;
use macca_data::{export_omar, import_omar, Dataset, ImportOptions, Metric, Tier};

fn close(a: &[f32], b: &[f32]) -> bool {
    a.len() == b.len() && a.iter().zip(b).all(|(x, y)| (x - y).abs() <= 1e-5 * x.abs().max(1.0))
}

#[test]
fn export_writes_omar_files() {
    let ds = cn(4, 2, 3);
    let s = Scratch::new("omar-files");
    let out = s.path("omar");
    export_omar(&ds, &out, false).unwrap();
    let mut want: Vec<String> = (0..3)
        .flat_map(|i| ["obs", "acs", "rews", "next_obs", "dones"].map(|k| format!("{k}_{i}.npy")))
        .collect();
    want.push("macca_export.json".into());
    want.sort();
    assert_eq!(names(&out), want);
    let (info, obs1) = read_npy_f32(&out.join("obs_1.npy"), "obs_1.npy", "obs_1").unwrap();
    assert_eq!(info.shape, vec![100, 18]);
    assert_eq!(&obs1[18 * 7..18 * 8], ds.obs_at(7, 1));
    let (info, rews2) = read_npy_f32(&out.join("rews_2.npy"), "rews_2.npy", "rews_2").unwrap();
    assert_eq!(info.shape, vec![100]);
    let ind = ds.individual_rewards.as_ref().unwrap();
    assert_eq!(rews2, (0..100).map(|t| ind[t * 3 + 2]).collect::<Vec<_>>());
    let (_, dones) = read_npy_f32(&out.join("dones_0.npy"), "dones_0.npy", "dones_0").unwrap();
    assert!(
        dones.iter().all(|&d| d == 0.0),
        "time-limit truncations are not OMAR dones"
    );
    let note: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("macca_export.json")).unwrap()).unwrap();
    assert_eq!(note["rews"], "individual");
    assert_eq!(note["card"]["env"], "cn");
    // Refuses to overwrite, leaves nothing on refusal.
    let e = export_omar(&ds, &out, false).unwrap_err().to_string();
    assert!(e.contains("already exists"), "{e}");
    assert_eq!(s.names(), vec!["omar"]);
}

#[test]
fn export_then_import_round_trips() {
    let ds = cn(6, 3, 1);
    let s = Scratch::new("omar-rt");
    let out = s.path("omar");
    export_omar(&ds, &out, false).unwrap();
    let back = import_omar(&out, &ImportOptions::default()).unwrap();
    assert_eq!(back.obs, ds.obs);
    assert_eq!(back.next_obs, ds.next_obs);
    assert_eq!(back.actions, ds.actions);
    assert_eq!(back.individual_rewards, ds.individual_rewards);
    assert!(close(&back.team_reward, &ds.team_reward));
    assert_eq!(back.terminals, ds.terminals);
    assert_eq!(back.truncations, ds.truncations);
    assert_eq!(back.card.env, "cn");
    assert_eq!(back.card.tier, ds.card.tier);
    assert_eq!(back.card.seed, ds.card.seed);
    assert_eq!(back.card.obs_features, ds.card.obs_features);
    assert_eq!(back.card.behaviour_policy, ds.card.behaviour_policy);
    assert_eq!(back.card.episodes, ds.card.episodes);
    assert!((back.card.returns.metric.mean - ds.card.returns.metric.mean).abs() < 1e-3);
    assert!(back.card.team_reward.contains("sum over agents of rews_i"));
    assert_eq!(back.card.extra["imported_from"]["format"], "omar");
    // And the import saves as a valid dataset.
    back.save(&s.path("ds"), false).unwrap();
    Dataset::load(&s.path("ds")).unwrap();
}

#[test]
fn team_reward_only_and_state_round_trip_through_the_note() {
    let s = Scratch::new("omar-sparse");
    let mut env = macca_envs::BatchEnv::new(macca_envs::Scenario::from_id("cn-sparse").unwrap(), 2, 4).unwrap();
    let mut pol = macca_envs::ZeroPolicy;
    let sparse = macca_data::collect(&mut env, &mut pol, 4, &macca_data::CollectMeta::new(Tier::Medium, 4)).unwrap();
    export_omar(&sparse, &s.path("a"), false).unwrap();
    let (_, r0) = read_npy_f32(&s.path("a/rews_1.npy"), "r", "rews_1").unwrap();
    assert_eq!(
        r0, sparse.team_reward,
        "rews_i hold the team reward when there are no individual rewards"
    );
    let back = import_omar(&s.path("a"), &ImportOptions::default()).unwrap();
    assert_eq!(back.card.env, "cn-sparse");
    assert_eq!(back.card.metric, Metric::Team);
    assert!(back.individual_rewards.is_none());
    assert_eq!(back.team_reward, sparse.team_reward);

    let syn = synthetic();
    export_omar(&syn, &s.path("b"), false).unwrap();
    assert!(s.path("b/states_1.npy").is_file());
    let back = import_omar(&s.path("b"), &ImportOptions::default()).unwrap();
    assert_eq!(back.obs, syn.obs);
    assert_eq!(back.state, syn.state);
    assert_eq!(back.next_state, syn.next_state);
    assert_eq!(back.terminals, syn.terminals);
    assert_eq!(
        back.truncations, syn.truncations,
        "irregular truncations come back from the note"
    );
    assert_eq!(back.card.true_parents, syn.card.true_parents);
    assert_eq!(back.card.env, "toy-linear");
    assert_eq!(back.card.episode_length, 3);
}

/// Writes a bare OMAR directory (no note) like OMAR's own: float64 arrays.
fn bare_omar(dir: &std::path::Path, ds: &Dataset, dones_f32: bool) {
    std::fs::create_dir_all(dir).unwrap();
    let (t, n) = (ds.len(), ds.n_agents());
    let w = |name: String, shape: &[u64], v: Vec<f32>| {
        std::fs::write(dir.join(name), npy_bytes("<f8", shape, false, &f64_bytes(&v))).unwrap();
    };
    for i in 0..n {
        let d = ds.obs_dims()[i] as u64;
        w(
            format!("obs_{i}.npy"),
            &[t as u64, d],
            (0..t).flat_map(|r| ds.obs_at(r, i).to_vec()).collect(),
        );
        w(
            format!("next_obs_{i}.npy"),
            &[t as u64, d],
            (0..t).flat_map(|r| ds.next_obs_at(r, i).to_vec()).collect(),
        );
        w(
            format!("acs_{i}.npy"),
            &[t as u64, 2],
            (0..t).flat_map(|r| ds.action_at(r, i).to_vec()).collect(),
        );
        let ind = ds.individual_rewards.as_ref().unwrap();
        w(
            format!("rews_{i}.npy"),
            &[t as u64],
            (0..t).map(|r| ind[r * n + i]).collect(),
        );
        let dones = vec![0.0f32; t];
        if dones_f32 {
            std::fs::write(
                dir.join(format!("dones_{i}.npy")),
                npy_bytes("<f4", &[t as u64], false, &f32_bytes(&dones)),
            )
            .unwrap();
        } else {
            w(format!("dones_{i}.npy"), &[t as u64], dones);
        }
    }
}

#[test]
fn bare_float64_omar_directory_imports_with_inferred_env_tier_and_seed() {
    let ds = run_pp();
    let s = Scratch::new("omar-bare");
    let dir = s.path("datasets/simple_tag/medium-replay/seed_2_data");
    bare_omar(&dir, &ds, true);
    let back = import_omar(&dir, &ImportOptions::default()).unwrap();
    assert_eq!(back.card.env, "pp");
    assert_eq!(back.card.tier, Tier::MediumReplay);
    assert_eq!(back.card.seed, Some(2));
    assert_eq!(back.card.metric, Metric::Agent0Individual);
    assert_eq!(back.obs, ds.obs);
    assert_eq!(
        back.truncations, ds.truncations,
        "all-zero dones: truncations every 25 steps"
    );
    assert!(back.card.behaviour_policy.contains("unknown"));
    // Options override inference.
    let opts = ImportOptions {
        env: Some("pp".into()),
        tier: Some("expert".into()),
        seed: Some(9),
    };
    let back = import_omar(&dir, &opts).unwrap();
    assert_eq!((back.card.tier.as_str(), back.card.seed), ("expert", Some(9)));
}

fn run_pp() -> Dataset {
    let mut env = macca_envs::BatchEnv::new(macca_envs::Scenario::from_id("pp").unwrap(), 2, 2).unwrap();
    let mut pol = macca_envs::RandomPolicy::new(3);
    macca_data::collect(&mut env, &mut pol, 2, &macca_data::CollectMeta::new(Tier::Random, 2)).unwrap()
}

fn import_err(dir: &std::path::Path, opts: &ImportOptions, parts: &[&str]) {
    let e = import_omar(dir, opts)
        .expect_err("expected the import to fail")
        .to_string();
    assert!(!e.contains('\n'), "{e}");
    for p in parts {
        assert!(e.contains(p), "message lacks {p:?}: {e}");
    }
}

#[test]
fn bad_omar_directories() {
    let ds = run_pp();
    let s = Scratch::new("omar-bad");
    let base = s.path("x/seed_0_data");
    let fresh = |tag: &str| {
        let d = s.path(&format!("{tag}/medium/seed_0_data"));
        bare_omar(&d, &ds, false);
        d
    };
    let none = ImportOptions::default();
    import_err(&base, &none, &["seed_0_data: missing (not a directory"]);
    std::fs::create_dir_all(&base).unwrap();
    import_err(
        &base,
        &none,
        &["seed_0_data/obs_0.npy: missing (an OMAR dataset directory holds"],
    );

    let d = fresh("gap");
    std::fs::rename(d.join("obs_1.npy"), d.join("obs_5.npy")).unwrap();
    import_err(&d, &none, &["obs_1.npy: missing"]);

    let d = fresh("acs");
    std::fs::remove_file(d.join("acs_2.npy")).unwrap();
    import_err(&d, &none, &["acs_2.npy: missing"]);

    let d = fresh("shape");
    std::fs::write(
        d.join("rews_1.npy"),
        npy_bytes("<f8", &[49], false, &f64_bytes(&[0.0; 49])),
    )
    .unwrap();
    import_err(
        &d,
        &none,
        &[
            "rews_1.npy: array 'rews_1': expected shape [50] (1-d, as long as",
            "got [49]",
        ],
    );

    let d = fresh("dtype");
    std::fs::write(d.join("acs_0.npy"), npy_bytes("|u1", &[50, 2], false, &[0; 100])).unwrap();
    import_err(
        &d,
        &none,
        &["acs_0.npy: array 'acs_0': expected dtype float64 or float32, got uint8 ('|u1')"],
    );

    let d = fresh("nan");
    let mut v = vec![0.0f32; 50];
    v[17] = f32::NAN;
    std::fs::write(d.join("rews_2.npy"), npy_bytes("<f8", &[50], false, &f64_bytes(&v))).unwrap();
    import_err(&d, &none, &["rews_2.npy: array 'rews_2': value at [17] is NaN"]);

    let d = fresh("dones");
    let mut v = vec![0.0f32; 50];
    v[3] = 0.5;
    std::fs::write(d.join("dones_1.npy"), npy_bytes("<f8", &[50], false, &f64_bytes(&v))).unwrap();
    import_err(
        &d,
        &none,
        &["dones_1.npy: array 'dones_1': value at [3] is 0.5, expected 0 or 1"],
    );
    v[3] = 1.0;
    std::fs::write(d.join("dones_1.npy"), npy_bytes("<f8", &[50], false, &f64_bytes(&v))).unwrap();
    import_err(&d, &none, &["dones_1.npy: differs from", "dones_0.npy at index 3"]);

    let d = fresh("env");
    import_err(
        &d,
        &ImportOptions {
            env: Some("cn".into()),
            ..Default::default()
        },
        &["observation sizes [16, 16, 16] do not match environment 'cn'"],
    );
    let d = s.path("notier/seed_0_data");
    bare_omar(&d, &ds, false);
    import_err(&d, &none, &["cannot tell the tier", "--tier"]);
    import_err(
        &d,
        &ImportOptions {
            tier: Some("great".into()),
            ..Default::default()
        },
        &["unknown tier \"great\""],
    );

    // Sizes of no known environment, without --env.
    let d = fresh("foreign");
    for i in 0..3 {
        for k in ["obs", "next_obs"] {
            std::fs::write(
                d.join(format!("{k}_{i}.npy")),
                npy_bytes("<f8", &[50, 5], false, &f64_bytes(&[0.5; 250])),
            )
            .unwrap();
        }
    }
    import_err(
        &d,
        &none,
        &["cannot infer the environment from observation sizes [5, 5, 5]", "--env"],
    );
    let back = import_omar(
        &d,
        &ImportOptions {
            env: Some("mystery".into()),
            ..Default::default()
        },
    )
    .unwrap();
    assert_eq!(back.card.env, "mystery");
    assert_eq!(back.card.metric, Metric::MeanIndividual);
    assert_eq!(back.card.obs_features[0], vec!["obs0", "obs1", "obs2", "obs3", "obs4"]);
    assert_eq!(back.card.episodes, 2);
}
