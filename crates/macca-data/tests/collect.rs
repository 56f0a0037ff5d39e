//! Collection from the batched simulator: layout, rewards, episode ends, speed.

mod common;

use macca_data::{collect, CollectMeta, Metric, Tier};
use macca_envs::{AgentPolicy, BatchEnv, RandomPolicy, Scenario, EPISODE_LENGTH};

fn run(id: &str, episodes: usize, n_envs: usize, seed: u64) -> macca_data::Dataset {
    let mut env = BatchEnv::new(Scenario::from_id(id).unwrap(), n_envs, seed).unwrap();
    let mut pol = RandomPolicy::new(seed ^ 0xABCD);
    collect(&mut env, &mut pol, episodes, &CollectMeta::new(Tier::Random, seed)).unwrap()
}

#[test]
fn cn_layout_is_episode_contiguous() {
    let (episodes, n_envs) = (10, 4); // 3 rounds, the last one partial
    let ds = run("cn", episodes, n_envs, 7);
    ds.validate().unwrap();
    assert_eq!(ds.len(), episodes * EPISODE_LENGTH);
    assert_eq!(ds.obs_shape(), [250, 3, 18]);
    assert_eq!(ds.actions_shape(), [250, 3, 2]);
    assert_eq!(ds.card.episodes, episodes);
    assert_eq!(ds.card.transitions, 250);
    assert_eq!(ds.card.metric, Metric::MeanIndividual);
    assert_eq!(ds.card.seed, Some(7));
    assert_eq!(ds.card.behaviour_policy, "uniform random actions in [-1, 1]");
    for t in 0..ds.len() {
        let end = (t + 1) % EPISODE_LENGTH == 0;
        assert_eq!(ds.truncations[t] == 1, end, "t = {t}");
        assert_eq!(ds.terminals[t], 0);
        if !end {
            assert_eq!(
                ds.next_obs[t * 54..(t + 1) * 54],
                ds.obs[(t + 1) * 54..(t + 2) * 54],
                "t = {t}"
            );
        } else if t + 1 < ds.len() {
            assert_ne!(ds.next_obs[t * 54..(t + 1) * 54], ds.obs[(t + 1) * 54..(t + 2) * 54]);
        }
        let ind = &ds.individual_rewards.as_ref().unwrap()[t * 3..t * 3 + 3];
        let sum: f32 = ind.iter().sum();
        assert!((ds.team_reward[t] - sum).abs() <= 1e-4 * sum.abs().max(1.0), "t = {t}");
    }
    // Episodes are distinct (each environment's own stream, each round fresh).
    let firsts: Vec<&[f32]> = (0..episodes).map(|e| &ds.obs[e * 25 * 54..e * 25 * 54 + 54]).collect();
    for a in 0..episodes {
        for b in a + 1..episodes {
            assert_ne!(firsts[a], firsts[b], "episodes {a} and {b} start alike");
        }
    }
}

#[test]
fn collection_matches_stepping_one_environment_by_hand() {
    // Episode k of round 0 is environment k's first episode: replay env 1 alone.
    let ds = run("cn", 3, 3, 11);
    let mut env = BatchEnv::new(Scenario::from_id("cn").unwrap(), 3, 11).unwrap();
    for s in 0..EPISODE_LENGTH {
        let t = 25 + s;
        let mut act = vec![0.0f32; 3 * 6];
        act[6..12].copy_from_slice(&ds.actions[t * 6..(t + 1) * 6]);
        assert_eq!(&env.obs()[54..108], &ds.obs[t * 54..(t + 1) * 54], "obs at step {s}");
        env.step(&act).unwrap();
        assert_eq!(&env.next_obs()[54..108], &ds.next_obs[t * 54..(t + 1) * 54]);
        assert_eq!(env.team_rewards()[1], ds.team_reward[t]);
    }
}

#[test]
fn same_seed_same_dataset() {
    assert_eq!(run("pp", 6, 3, 5), run("pp", 6, 3, 5));
    assert_ne!(run("pp", 6, 3, 5).obs, run("pp", 6, 3, 6).obs);
}

#[test]
fn cn_sparse_has_no_individual_rewards() {
    let ds = run("cn-sparse", 4, 2, 1);
    ds.validate().unwrap();
    assert!(ds.individual_rewards.is_none());
    assert_eq!(ds.card.metric, Metric::Team);
    assert!(ds.team_reward.iter().all(|&r| r == 0.0 || r == 1.0));
    assert_eq!(ds.card.returns.metric, ds.card.returns.team);
}

#[test]
fn pp_and_world_score_predator_zero_and_describe_the_prey() {
    for (id, o) in [("pp", 16), ("world", 24)] {
        let ds = run(id, 4, 4, 2);
        ds.validate().unwrap();
        assert_eq!(ds.obs_shape(), [100, 3, o]);
        assert_eq!(ds.card.metric, Metric::Agent0Individual);
        assert!(
            ds.card.behaviour_policy.contains("environment's own agents"),
            "{}",
            ds.card.behaviour_policy
        );
        let r = ds.episode_returns();
        let ind = ds.individual_rewards.as_ref().unwrap();
        let first: f64 = (0..25).map(|t| ind[t * 3] as f64).sum();
        assert_eq!(r.metric[0], first);
    }
}

#[test]
fn bad_settings_are_errors() {
    let mut env = BatchEnv::new(Scenario::from_id("cn").unwrap(), 2, 0).unwrap();
    let mut pol = RandomPolicy::new(0);
    let e = collect(&mut env, &mut pol, 0, &CollectMeta::new(Tier::Random, 0)).unwrap_err();
    assert!(e.to_string().contains("at least 1 episode"));
    let e = Tier::parse("great").unwrap_err();
    assert!(e.contains("unknown tier \"great\""), "{e}");
    let mut env = BatchEnv::new(Scenario::from_id("cn").unwrap(), 2, 0)
        .unwrap()
        .with_auto_reset(false);
    let e = collect(&mut env, &mut pol, 4, &CollectMeta::new(Tier::Random, 0)).unwrap_err();
    assert!(e.to_string().contains("auto-reset"), "{e}");

    struct NanPolicy;
    impl AgentPolicy for NanPolicy {
        fn act(&mut self, _: &[f32], _: usize, _: usize, _: usize, out: &mut [f32]) {
            out.fill(f32::NAN);
        }
        fn describe(&self) -> String {
            "nan".into()
        }
    }
    let mut env = BatchEnv::new(Scenario::from_id("cn").unwrap(), 2, 0).unwrap();
    let e = collect(&mut env, &mut NanPolicy, 2, &CollectMeta::new(Tier::Random, 0)).unwrap_err();
    assert!(e.to_string().contains("not finite"), "{e}");
}

/// Prints the collection speed with the random policy (asserts a loose floor
/// in release builds only; the target is 500,000 transitions/s).
#[test]
fn collection_speed() {
    let episodes = 40_000; // 1,000,000 transitions
    let mut env = BatchEnv::new(Scenario::from_id("cn").unwrap(), 1000, 0).unwrap();
    let mut pol = RandomPolicy::new(1);
    let meta = CollectMeta::new(Tier::Random, 0);
    let _ = collect(&mut env, &mut pol, 1000, &meta).unwrap(); // warm-up
    let t0 = std::time::Instant::now();
    let ds = collect(&mut env, &mut pol, episodes, &meta).unwrap();
    let secs = t0.elapsed().as_secs_f64();
    let rate = ds.len() as f64 / secs;
    println!(
        "collect cn, random policy, 1000 envs, 1 thread: {} transitions in {secs:.3} s = {rate:.0} transitions/s",
        ds.len()
    );
    if !cfg!(debug_assertions) {
        assert!(rate > 100_000.0, "collection too slow: {rate:.0} transitions/s");
    }
}
