//! The simulator against trajectories recorded from the Python fork.

mod common;

use macca_envs::reference::{self, ReferenceFile};

fn load() -> ReferenceFile {
    ReferenceFile::load(&common::reference_path()).expect("reference file parses")
}

#[test]
fn every_reference_episode_matches_to_1e_6() {
    let file = load();
    assert!(!file.episodes.is_empty());
    let results = reference::check(&file, 1e-6).unwrap();
    for r in &results {
        assert!(
            r.passed,
            "episode {} {} {}: {} at {}",
            r.index, r.scenario, r.actions_kind, r.max_abs_error, r.worst
        );
    }
    // All three scenarios are covered.
    for name in ["simple_spread", "simple_tag", "simple_world"] {
        assert!(results.iter().any(|r| r.scenario == name), "{name} missing");
    }
    // The port is exact up to last-bit differences of libm's exp.
    let worst = results.iter().map(|r| r.max_abs_error).fold(0.0, f64::max);
    assert!(worst < 1e-12, "worst error {worst}");
}

#[test]
fn a_perturbed_reference_fails_where_it_was_changed() {
    let mut file = load();
    file.episodes[4].steps[7].rewards[1] += 1e-4;
    file.episodes[12].steps[3].obs[2][5] -= 2e-6;
    let results = reference::check(&file, 1e-6).unwrap();
    let failed: Vec<_> = results.iter().filter(|r| !r.passed).collect();
    assert_eq!(failed.len(), 2);
    assert_eq!(failed[0].index, 4);
    assert_eq!(failed[0].worst, "steps[7].rewards[1]");
    assert!((failed[0].max_abs_error - 1e-4).abs() < 1e-9);
    assert_eq!(failed[1].worst, "steps[3].obs[2][5]");
}

#[test]
fn f64_actions_would_not_conform() {
    // The float32 rounding of the action force is part of the specification:
    // changing an action by less than float32 resolution changes nothing, while
    // changing it by more shows up.
    let mut file = load();
    let a = file.episodes[1].steps[0].actions[0][0];
    file.episodes[1].steps[0].actions[0][0] = a + 1e-12;
    assert!(reference::check(&file, 1e-6).unwrap()[1].max_abs_error < 1e-12);
    file.episodes[1].steps[0].actions[0][0] = a + 1e-3;
    assert!(!reference::check(&file, 1e-6).unwrap()[1].passed);
}

#[test]
fn replay_reproduces_the_reference_and_checks_against_itself() {
    let file = load();
    let ours = reference::replay(&file).unwrap();
    assert_eq!(ours.episodes.len(), file.episodes.len());
    let again = reference::check(&ours, 0.0).unwrap();
    assert!(again.iter().all(|r| r.passed && r.max_abs_error == 0.0));
    for (a, b) in ours.episodes.iter().zip(&file.episodes) {
        assert_eq!(a.steps.len(), b.steps.len());
        assert_eq!(a.initial_state, b.initial_state);
        for (x, y) in a.steps.iter().zip(&b.steps) {
            assert_eq!(x.actions, y.actions);
        }
    }
}

#[test]
fn malformed_files_give_errors_naming_the_place() {
    let file = load();
    let mut f = file.clone();
    f.episodes[2].steps[3].actions[1].push(0.5);
    let e = reference::check(&f, 1e-6).unwrap_err().to_string();
    assert_eq!(e, "episodes[2].steps[3].actions[1]: expected 2 values, got 3");

    let mut f = file.clone();
    f.episodes[10].steps[0].actions.pop();
    let e = reference::check(&f, 1e-6).unwrap_err().to_string();
    assert!(
        e.starts_with("episodes[10].steps[0].actions: expected 4 actions"),
        "{e}"
    );

    let mut f = file.clone();
    f.episodes[0].scenario = "simple_crypto".into();
    let e = reference::replay(&f).unwrap_err().to_string();
    assert!(e.contains("episodes[0].scenario") && e.contains("simple_crypto"), "{e}");

    let mut f = file.clone();
    f.episodes[20].initial_obs[3].pop();
    let e = reference::check(&f, 1e-6).unwrap_err().to_string();
    assert!(e.starts_with("episodes[20].initial_obs[3]: expected 22"), "{e}");

    let mut f = file;
    f.episodes[0].initial_state.landmarks.pop();
    let e = reference::check(&f, 1e-6).unwrap_err().to_string();
    assert!(e.contains("initial_state.landmarks: expected 3 landmarks"), "{e}");
}

#[test]
fn truncated_and_invalid_json_are_errors() {
    let p = common::reference_path();
    let bytes = std::fs::read(&p).unwrap();
    let dir = std::env::temp_dir().join(format!("macca-ref-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let t = dir.join("truncated.json");
    std::fs::write(&t, &bytes[..bytes.len() / 2]).unwrap();
    let e = ReferenceFile::load(&t).unwrap_err().to_string();
    assert!(e.contains("truncated.json") && e.contains("EOF"), "{e}");
    let g = dir.join("garbage.json");
    std::fs::write(&g, b"{\"episodes\": [{\"scenario\": \"simple_spread\"}]}").unwrap();
    let e = ReferenceFile::load(&g).unwrap_err().to_string();
    assert!(e.contains("missing field"), "{e}");
    let e = ReferenceFile::load(&dir.join("absent.json")).unwrap_err().to_string();
    assert!(e.contains("absent.json"), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// `pp-credit` and `world-credit` on the fork's recorded episodes: the physics,
/// observations and prey reward are the fork's; each predator's reward is its
/// own distance term and catches, computed here from the recorded positions,
/// and the predators' rewards sum to the fork's shared predator reward.
#[test]
fn credit_variants_keep_the_forks_world_and_split_its_predator_reward() {
    use macca_envs::{EnvId, Scenario};
    let file = load();
    let ours = reference::replay_with(&file, |s| match s.env_id() {
        EnvId::Pp => Scenario::new(EnvId::PpCredit),
        EnvId::World => Scenario::new(EnvId::WorldCredit),
        _ => s,
    })
    .unwrap();
    let (mut steps, mut catches, mut unequal) = (0, 0, 0);
    let close = |a: &[Vec<f64>], b: &[Vec<f64>]| {
        a.iter()
            .flatten()
            .zip(b.iter().flatten())
            .all(|(x, y)| (x - y).abs() < 1e-12)
    };
    for (a, b) in ours.episodes.iter().zip(&file.episodes) {
        let (catch, prey_size) = match b.scenario.as_str() {
            "simple_tag" => (10.0, 0.05),
            "simple_world" => (5.0, 0.045),
            _ => continue,
        };
        for (x, y) in a.steps.iter().zip(&b.steps) {
            assert!(close(&x.obs, &y.obs) && close(&x.agent_pos, &y.agent_pos) && close(&x.agent_vel, &y.agent_vel));
            assert!(
                (x.rewards[3] - y.rewards[3]).abs() < 1e-12,
                "the prey's reward is the fork's"
            );
            for i in 0..3 {
                let d = ((y.agent_pos[i][0] - y.agent_pos[3][0]).powi(2)
                    + (y.agent_pos[i][1] - y.agent_pos[3][1]).powi(2))
                .sqrt();
                let caught = d < 0.075 + prey_size;
                catches += caught as usize;
                let want = -0.1 * d + if caught { catch } else { 0.0 };
                assert!((x.rewards[i] - want).abs() < 1e-9, "{} vs {want}", x.rewards[i]);
            }
            let sum: f64 = x.rewards[..3].iter().sum();
            assert!(
                (sum - y.rewards[0]).abs() < 1e-9,
                "{sum} vs the fork's {}",
                y.rewards[0]
            );
            unequal += (x.rewards[0] != x.rewards[1]) as usize;
            steps += 1;
        }
    }
    assert!(
        steps > 0 && unequal == steps,
        "{unequal} of {steps} steps give predators unequal rewards"
    );
    eprintln!("{steps} predator steps checked, {catches} catches");
}
