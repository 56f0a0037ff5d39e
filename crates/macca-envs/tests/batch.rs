//! The batched simulator: equivalence with the float64 single environment,
//! determinism, episode handling, and the scenarios' reward invariants.

use macca_envs::{AgentPolicy, BatchEnv, RandomPolicy, Rng, Scenario, SingleEnv, ZeroPolicy, EPISODE_LENGTH};

fn random_actions(rng: &mut Rng, n: usize) -> Vec<f32> {
    (0..n).map(|_| rng.uniform_f32(-1.0, 1.0)).collect()
}

fn rollout(id: &str, n_envs: usize, threads: usize, seed: u64, steps: usize) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    let mut env = BatchEnv::new(Scenario::from_id(id).unwrap(), n_envs, seed)
        .unwrap()
        .with_threads(threads)
        .unwrap();
    let mut rng = Rng::new(99, 0);
    let (mut obs, mut rew, mut team) = (Vec::new(), Vec::new(), Vec::new());
    for _ in 0..steps {
        let a = random_actions(&mut rng, n_envs * env.n_controlled() * 2);
        env.step(&a).unwrap();
        obs.extend_from_slice(env.next_obs());
        rew.extend(env.rewards().iter().map(|r| r.to_bits() as f32)); // NaN-safe equality
        team.extend_from_slice(env.team_rewards());
    }
    (obs, rew, team)
}

#[test]
fn same_seed_same_numbers_for_any_thread_count() {
    for id in macca_envs::EnvId::names() {
        let a = rollout(id, 700, 1, 5, 60);
        let b = rollout(id, 700, 2, 5, 60);
        let c = rollout(id, 700, 3, 5, 60);
        assert!(a == b && b == c, "{id}: thread count changed results");
        let d = rollout(id, 700, 1, 6, 60);
        assert_ne!(a.0, d.0, "{id}: seed had no effect");
    }
}

#[test]
fn batch_matches_single_env_in_f64() {
    for id in ["cn", "pp", "world"] {
        let scn = Scenario::from_id(id).unwrap();
        let n_envs = 5;
        let mut env = BatchEnv::new(scn.clone(), n_envs, 11)
            .unwrap()
            .control_all()
            .with_auto_reset(false);
        let n = scn.n_agents();
        let ne = scn.layout().n_entities();
        let mut singles: Vec<SingleEnv> = (0..n_envs)
            .map(|b| {
                let (px, py) = env.positions();
                let (vx, vy) = env.velocities();
                let pos: Vec<[f64; 2]> = (0..ne).map(|k| [px[b * ne + k], py[b * ne + k]]).collect();
                let vel: Vec<[f64; 2]> = (0..ne).map(|k| [vx[b * ne + k], vy[b * ne + k]]).collect();
                let mut s = SingleEnv::new(scn.clone());
                s.set_state(&pos, &vel);
                s
            })
            .collect();
        let mut rng = Rng::new(3, 3);
        let od = env.obs_dim();
        for _ in 0..EPISODE_LENGTH {
            let a = random_actions(&mut rng, n_envs * n * 2);
            env.step(&a).unwrap();
            for (b, s) in singles.iter_mut().enumerate() {
                s.step(&a[b * n * 2..(b + 1) * n * 2]).unwrap();
                let (r, team) = s.rewards();
                assert_eq!(env.team_rewards()[b], team as f32);
                for (i, o) in s.observations().iter().enumerate() {
                    assert_eq!(env.rewards()[b * n + i], r[i] as f32);
                    let row = &env.next_obs()[(b * n + i) * od..(b * n + i + 1) * od];
                    let want: Vec<f32> = o.iter().map(|&v| v as f32).collect();
                    assert_eq!(&row[..o.len()], &want[..]);
                    assert!(row[o.len()..].iter().all(|&v| v == 0.0), "padding must stay zero");
                }
            }
        }
        assert!(env.dones().iter().all(|&d| d == 1));
    }
}

#[test]
fn episodes_end_after_25_steps_and_restart() {
    let mut env = BatchEnv::new(Scenario::from_id("cn").unwrap(), 3, 1).unwrap();
    let a = vec![0.3f32; 3 * 3 * 2];
    for t in 1..=EPISODE_LENGTH {
        env.step(&a).unwrap();
        let done = t == EPISODE_LENGTH;
        assert!(env.dones().iter().all(|&d| d == done as u8), "step {t}");
        if done {
            // The terminal observation is kept; the next one is a fresh episode's.
            assert_ne!(env.obs(), env.next_obs());
            assert!(env.episode_steps().iter().all(|&s| s == 0));
            // A fresh episode starts at rest.
            for b in 0..3 {
                assert_eq!(&env.obs()[b * 54..b * 54 + 2], &[0.0, 0.0]);
            }
        } else {
            assert_eq!(env.obs(), env.next_obs());
        }
    }
}

#[test]
fn cn_team_reward_is_the_sum_and_collisions_cost_five() {
    let scn = Scenario::from_id("cn").unwrap();
    let mut s = SingleEnv::new(scn);
    // Agents 0 and 1 overlap (distance 0.2 < 0.3); agent 2 sits on landmark 2.
    let pos = [[0.0, 0.0], [0.2, 0.0], [0.8, 0.8], [0.0, 0.5], [0.5, -0.5], [0.8, 0.8]];
    s.set_state(&pos, &[[0.0; 2]; 6]);
    let (r, team) = s.rewards();
    assert_eq!(team, r[0] + r[1] + r[2]);
    assert_eq!(r[0], r[1]);
    assert_eq!(r[2] - r[0], 5.0);
    // Landmark 2 is covered exactly: its term is capped at 10.
    let d0 = (0.25f64 + 0.0).sqrt().min((0.04f64 + 0.25).sqrt());
    let d1 = ((0.3f64 * 0.3) + 0.25).sqrt();
    assert!((r[2] - ((1.0 / d0).min(10.0) + (1.0 / d1).min(10.0) + 10.0)).abs() < 1e-12);
}

#[test]
fn cn_sparse_rewards_one_to_one_coverage_only() {
    let scn = Scenario::from_id("cn-sparse").unwrap();
    assert!(!scn.has_individual_rewards());
    let mut s = SingleEnv::new(scn);
    let lm = [[0.5, 0.5], [-0.5, 0.2], [0.1, -0.7]];
    let cases: [([[f64; 2]; 3], f64); 4] = [
        ([lm[0], lm[1], lm[2]], 1.0),
        ([[0.13, -0.65], [0.52, 0.47], [-0.45, 0.2]], 1.0), // permuted, within 0.1
        ([lm[0], [0.55, 0.5], lm[2]], 0.0),                 // two on one landmark
        ([lm[0], [-0.5, 0.31], lm[2]], 0.0),                // one just outside 0.1
    ];
    for (agents, want) in cases {
        let mut pos = agents.to_vec();
        pos.extend_from_slice(&lm);
        s.set_state(&pos, &[[0.0; 2]; 6]);
        let (r, team) = s.rewards();
        assert_eq!(team, want, "{agents:?}");
        assert!(r.iter().all(|v| v.is_nan()));
    }
}

#[test]
fn pp_predators_share_a_reward_and_catching_pays() {
    let scn = Scenario::from_id("pp").unwrap();
    let mut s = SingleEnv::new(scn);
    let far = [
        [-0.8, -0.8],
        [0.8, -0.8],
        [-0.8, 0.8],
        [0.0, 0.0],
        [0.6, 0.6],
        [-0.6, 0.1],
    ];
    s.set_state(&far, &[[0.0; 2]; 6]);
    let (r0, t0) = s.rewards();
    assert!(r0[0] == r0[1] && r0[1] == r0[2] && r0[0] < 0.0);
    assert_eq!(t0, (r0[0] + r0[1]) + r0[2]);
    let mut near = far;
    near[0] = [0.1, 0.0]; // touching the prey (0.1 < 0.075 + 0.05)
    s.set_state(&near, &[[0.0; 2]; 6]);
    let (r1, _) = s.rewards();
    assert!(r1[0] > r0[0] + 9.0);
    assert!(r1[3] < r0[3] - 9.0, "the prey is penalised");
}

#[test]
fn the_environment_policy_drives_the_prey() {
    struct Recorder(Vec<usize>);
    impl AgentPolicy for Recorder {
        fn act(&mut self, obs: &[f32], n: usize, a: usize, d: usize, out: &mut [f32]) {
            assert_eq!(obs.len(), n * a * d);
            self.0.push(d);
            out.fill(1.0);
        }
        fn describe(&self) -> String {
            "recorder".into()
        }
    }
    let scn = Scenario::from_id("pp").unwrap();
    let mut env = BatchEnv::new(scn.clone(), 4, 0)
        .unwrap()
        .with_policy(Box::new(ZeroPolicy));
    assert_eq!(env.n_controlled(), 3);
    assert_eq!(env.obs_dim(), 16);
    let ne = scn.layout().n_entities();
    let apart = [
        [-0.8, -0.8],
        [0.8, -0.8],
        [-0.8, 0.8],
        [0.0, 0.0],
        [0.6, 0.6],
        [-0.6, 0.1],
    ];
    for b in 0..4 {
        env.set_state(b, &apart, &[[0.0; 2]; 6]).unwrap();
    }
    let before: Vec<f64> = (0..4).map(|b| env.positions().0[b * ne + 3]).collect();
    env.step(&[0.0; 4 * 3 * 2]).unwrap();
    // With zero actions everywhere, a prey not touching anything stays put.
    let after: Vec<f64> = (0..4).map(|b| env.positions().0[b * ne + 3]).collect();
    for (x, y) in before.iter().zip(&after) {
        assert!((x - y).abs() < 1e-12);
    }
    let mut env = BatchEnv::new(scn, 4, 0)
        .unwrap()
        .with_policy(Box::new(Recorder(vec![])));
    env.step(&[0.0; 4 * 3 * 2]).unwrap();
    let (vx, _) = env.velocities();
    assert!((0..4).all(|b| vx[b * ne + 3] > 0.0), "prey pushed by its policy");
    assert_eq!(env.policy_description().as_deref(), Some("recorder"));
}

#[test]
fn bad_actions_are_errors_not_panics() {
    let mut env = BatchEnv::new(Scenario::from_id("world").unwrap(), 2, 0).unwrap();
    let e = env.step(&[0.0; 5]).unwrap_err().to_string();
    assert_eq!(e, "actions: expected 12 values ([2 envs, 3 agents, 2]), got 5");
    let mut a = vec![0.0; 12];
    a[7] = f32::NAN;
    assert!(env.step(&a).unwrap_err().to_string().contains("index 7"));
    assert!(Scenario::from_id("spread")
        .unwrap_err()
        .to_string()
        .contains("unknown scenario 'spread'"));
    assert!(BatchEnv::new(Scenario::from_id("cn").unwrap(), 0, 0).is_err());
}

#[test]
fn feature_names_cover_every_dimension() {
    for id in macca_envs::EnvId::names() {
        let scn = Scenario::from_id(id).unwrap();
        let info = scn.info();
        for (names, &d) in info.feature_names.iter().zip(&info.obs_dims) {
            assert_eq!(names.len(), d, "{id}");
        }
        let joint = scn.joint_state_features();
        let total: usize = info.obs_dims[..info.n_controlled].iter().sum();
        assert_eq!(joint.len(), total);
        let mut uniq = joint.clone();
        uniq.sort();
        uniq.dedup();
        assert_eq!(uniq.len(), joint.len(), "{id}: duplicate feature names");
        assert_eq!(scn.joint_action_features().len(), 2 * info.n_controlled);
    }
    let cn = Scenario::from_id("cn").unwrap().joint_state_features();
    assert_eq!(cn.len(), 54);
    assert_eq!(cn[0], "agent0.vel.x");
    assert_eq!(cn[6], "agent0.landmark1.dx");
    assert_eq!(Scenario::from_id("pp").unwrap().info().obs_dims, vec![16, 16, 16, 14]);
    assert_eq!(
        Scenario::from_id("world").unwrap().info().obs_dims,
        vec![24, 24, 24, 22]
    );
}

#[test]
fn random_policy_returns_are_in_the_papers_range() {
    // OMAR's CN random data averages about 160 on the evaluation metric; a
    // uniform-random policy is in that neighbourhood.
    let scn = Scenario::from_id("cn").unwrap();
    let n_envs = 2000;
    let mut env = BatchEnv::new(scn.clone(), n_envs, 4).unwrap();
    let mut p = RandomPolicy::new(1);
    let mut a = vec![0.0; n_envs * 6];
    let mut total = 0.0f64;
    for _ in 0..EPISODE_LENGTH {
        p.act(env.obs(), n_envs, 3, 18, &mut a);
        env.step(&a).unwrap();
        for b in 0..n_envs {
            let r: Vec<f64> = env.rewards()[b * 3..b * 3 + 3].iter().map(|&v| v as f64).collect();
            total += scn.metric_step(&r, 0.0);
        }
    }
    let mean = total / n_envs as f64;
    assert!((80.0..260.0).contains(&mean), "random CN return {mean}");
}
