//! The discrete half through the one training driver: I-CQL, OMAR and MA-ICQ
//! on a SMAC-style map's episodes learn to win 3m from expert battles, on the team reward
//! and on the oracle's per-agent credit; a run stopped at a checkpoint and
//! resumed ends where an uninterrupted one does; the options of the other
//! action space are refused by name.

use std::path::PathBuf;
use std::sync::Mutex;

use macca_data::Dataset;
use macca_learn::discrete::EpisodeData;
use macca_learn::records::{read_curve, ACTORS_FILE, CHECKPOINT_FILE};
use macca_learn::run::{train_episodes, Quiet};
use macca_learn::{Algo, Flags, LearnError, RewardMode, RunOptions, TrainConfig};

/// libtorch's generator is global to the process: runs go one at a time.
static SERIAL: Mutex<()> = Mutex::new(());

fn tmpdir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("macca-discrete-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// 200 battles of 3m by the shipped expert (it wins about nine in ten).
fn expert_3m() -> Dataset {
    macca_behaviour::tiers::collect_smac(
        "smac:3m",
        "expert",
        200,
        1,
        1,
        None,
        None,
        &mut macca_behaviour::qmix::Silent,
    )
    .unwrap()
}

fn config(ds: &Dataset, reward: RewardMode, sets: &[&str]) -> Result<TrainConfig, LearnError> {
    config_of(ds, Algo::Icql, reward, sets)
}

fn config_of(ds: &Dataset, algo: Algo, reward: RewardMode, sets: &[&str]) -> Result<TrainConfig, LearnError> {
    // (3m's expert battles last about 26 steps: a round of 32 consumes about 830 transitions.)
    let mut all: Vec<String> = [
        "episodes.transitions=160000",
        "batch=32",
        "episodes.eval_transitions=80000",
        "eval_episodes=32",
        "checkpoint_every=100",
        "episodes.final_battles=0",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    all.extend(sets.iter().map(|s| s.to_string()));
    TrainConfig::resolve(Flags::all(algo, reward, 0), &ds.card, None, &all)
}

fn options(out: Option<&std::path::Path>, stop_after: Option<usize>) -> RunOptions<'_> {
    RunOptions {
        out,
        dataset_label: "3m-expert".into(),
        fresh: false,
        stop_after,
        causal_init: None,
    }
}

#[test]
fn the_three_learners_win_3m_after_learning_from_expert_battles_on_team_and_oracle_rewards() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    macca_nn::set_threads(1);
    let ds = expert_3m();
    let data = EpisodeData::new(&ds).unwrap();
    assert!(data.has_individual, "the simulator's credit is recorded");
    for (algo, reward) in [
        (Algo::Icql, RewardMode::Team),
        (Algo::Icql, RewardMode::Individual),
        (Algo::Omar, RewardMode::Team),
        (Algo::Omar, RewardMode::Individual),
        (Algo::Maicq, RewardMode::Team),
        (Algo::Maicq, RewardMode::Individual),
        (Algo::Icql, RewardMode::Macca),
        (Algo::Omar, RewardMode::Macca),
        (Algo::Maicq, RewardMode::Macca),
    ] {
        let sets = [
            "episodes.transitions=250000",
            "episodes.eval_transitions=40000",
            "episodes.final_battles=64",
        ];
        let cfg = config_of(&ds, algo, reward, &sets).unwrap();
        let lambda = if algo == Algo::Maicq { 0.8 } else { 0.6 };
        assert!(cfg.discrete && cfg.gamma == 0.99 && cfg.episodes.td_lambda == lambda);
        let dir = tmpdir(&format!("learns-{}-{}", algo.name(), reward.name()));
        let s = train_episodes(&data, &cfg, &options(Some(&dir), None), &mut Quiet).unwrap();
        let curve = read_curve(&dir).unwrap();
        let rates: Vec<f64> = curve.iter().map(|r| r.win_rate.unwrap()).collect();
        // The untrained network wins no battle; within 300 rounds on expert
        // battles it wins many (offline learning on 200 episodes is noisy from
        // one evaluation to the next: the best of seven is asserted; measured
        // 0.41 to 0.97 over the six methods, seed 0).
        assert!(rates[0] <= 0.1, "{algo:?} {reward:?}: {rates:?}");
        assert!(s.best_win_rate.unwrap() >= 0.3, "{algo:?} {reward:?}: {rates:?}");
        assert_eq!(s.final_win_rate, rates.last().copied());
        assert!(curve
            .windows(2)
            .all(|w| w[1].transitions > w[0].transitions && w[1].round > w[0].round));
        assert!(curve.last().unwrap().transitions.unwrap() >= 250_000 && curve.len() >= 7);
        let test = s.final_test.as_ref().expect("a final test");
        assert!(test.battles == 64 && (0.0..=1.0).contains(&test.win_rate));
        if reward == RewardMode::Macca {
            // The causal model's report, its masks over SMAC's named features.
            let c = s.causal.as_ref().expect("a causal report");
            assert!(c.team_mse.is_finite() && c.individual_mse.as_ref().is_some_and(|v| v.len() == 3));
            let masks = std::fs::read_to_string(dir.join("causal/masks.json")).unwrap();
            assert!(masks.contains("ally0.health") && masks.contains("agent2.attack.enemy1"));
            assert!(
                curve.iter().all(|r| r.rho_sr.is_some()),
                "densities at every evaluation"
            );
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }
}

#[test]
fn a_resumed_run_ends_where_an_uninterrupted_one_does() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    macca_nn::set_threads(1);
    let ds = expert_3m();
    let data = EpisodeData::new(&ds).unwrap();
    for (algo, reward, schedule) in [
        (Algo::Icql, RewardMode::Team, "tcpa"),
        (Algo::Omar, RewardMode::Team, "tcpa"),
        (Algo::Maicq, RewardMode::Team, "tcpa"),
        (Algo::Icql, RewardMode::Macca, "tcpa"),
        (Algo::Omar, RewardMode::Macca, "tcpa"),
        (Algo::Maicq, RewardMode::Macca, "tcpa"),
        (Algo::Omar, RewardMode::Macca, "tcb"),
        (Algo::QmixCql, RewardMode::Team, "tcpa"),
        (Algo::Shaq, RewardMode::Team, "tcpa"),
        (Algo::ShaqCql, RewardMode::Team, "tcpa"),
        (Algo::Sqddpg, RewardMode::Team, "tcpa"),
    ] {
        let mut sets = vec![
            "episodes.transitions=50000",
            "episodes.eval_transitions=16000",
            "checkpoint_every=20",
        ];
        let schedule_set = format!("schedule={schedule}");
        if reward == RewardMode::Macca {
            sets.push(&schedule_set);
        }
        let cfg = config_of(&ds, algo, reward, &sets).unwrap();
        let name = format!("{}-{}-{schedule}", algo.name(), reward.name());
        let (a, b) = (tmpdir(&format!("whole-{name}")), tmpdir(&format!("resumed-{name}")));
        let whole = train_episodes(&data, &cfg, &options(Some(&a), None), &mut Quiet).unwrap();
        let e = train_episodes(&data, &cfg, &options(Some(&b), Some(30)), &mut Quiet).unwrap_err();
        assert!(matches!(e, LearnError::Interrupted(_)), "{e}");
        assert!(b.join(CHECKPOINT_FILE).is_file());
        let resumed = train_episodes(&data, &cfg, &options(Some(&b), None), &mut Quiet).unwrap();
        assert_eq!(whole.final_return, resumed.final_return);
        assert_eq!(whole.final_win_rate, resumed.final_win_rate);
        let strip = |d: &PathBuf| {
            read_curve(d)
                .unwrap()
                .into_iter()
                .map(|mut r| {
                    r.seconds = 0.0;
                    r
                })
                .collect::<Vec<_>>()
        };
        assert_eq!(strip(&a), strip(&b));
        assert!(
            strip(&a).len() >= 4,
            "every 16,000 of 50,000 transitions, and after the last round"
        );
        let tensors = |d: &PathBuf| {
            let mut v = tch::Tensor::read_safetensors(d.join(ACTORS_FILE)).unwrap();
            v.sort_by(|a, b| a.0.cmp(&b.0));
            v
        };
        let (x, y) = (tensors(&a), tensors(&b));
        assert_eq!(x.len(), y.len());
        for ((k, u), (l, v)) in x.iter().zip(&y) {
            assert_eq!(k, l);
            assert!(u.equal(v), "{name}: {k} differs after resuming");
        }
        if reward == RewardMode::Macca {
            // The causal models too (TCPA: trained on to the end; TCB: the fit
            // the first process kept, taken by the second).
            let model = |d: &PathBuf| {
                let mut v = tch::Tensor::read_safetensors(d.join("causal/model.safetensors")).unwrap();
                v.sort_by(|a, b| a.0.cmp(&b.0));
                v
            };
            for ((k, u), (_, v)) in model(&a).iter().zip(&model(&b)) {
                assert!(u.equal(v), "{name}: causal {k} differs after resuming");
            }
        }
        // Asked again, the finished run is returned as it is.
        let again = train_episodes(&data, &cfg, &options(Some(&a), None), &mut Quiet).unwrap();
        assert_eq!(again, whole);
        for d in [a, b] {
            std::fs::remove_dir_all(d).unwrap();
        }
    }
}

#[test]
fn options_of_the_other_action_space_and_macca_rewards_are_refused() {
    let ds = expert_3m();
    for (set, what) in [
        ("target_tau=0.1", "target_tau: only for the continuous learners"),
        ("input_norm=false", "input_norm: only for the continuous learners"),
        (
            "cql.samples=20",
            "cql.samples: only for --algo shaq-cql on a discrete dataset (this run's is icql",
        ),
        ("omar.samples=5", "omar.samples: only for the continuous learners"),
        ("discrete=false", "discrete: set by the dataset's action space"),
        ("icq.expectile=0.5", "icq.expectile: only for the continuous learners"),
        ("episodes.critic_lr=0.001", "episodes.critic_lr: only for --algo maicq"),
        (
            "rounds=100",
            "rounds: the recurrent learners' budget and evaluations are counted in transitions",
        ),
        ("eval_every=10", "eval_every: the recurrent learners' budget"),
    ] {
        let flags = Flags::all(Algo::Icql, RewardMode::Team, 0);
        let e = TrainConfig::resolve(flags, &ds.card, None, &[set.to_string()])
            .unwrap_err()
            .to_string();
        assert!(e.contains(what) && !e.contains('\n'), "{set}: {e}");
    }
    // MACCA on the episodes: MACCA-OMAR's imitation weight is their 0.2; the
    // causal model takes a step per round of the default budget.
    for algo in [Algo::Icql, Algo::Omar, Algo::Maicq] {
        let cfg = TrainConfig::resolve(Flags::all(algo, RewardMode::Macca, 0), &ds.card, None, &[]).unwrap();
        let team = TrainConfig::resolve(Flags::all(algo, RewardMode::Team, 0), &ds.card, None, &[]).unwrap();
        let mean_len = ds.card.transitions as f64 / ds.card.episodes as f64;
        let rounds = (2_000_000.0 / (128.0 * mean_len).round()).ceil() as usize;
        assert_eq!(cfg.causal.steps, rounds, "{algo:?}");
        assert_eq!(cfg.causal.batch_size, (128.0 * mean_len).round() as usize);
        let coe = if algo == Algo::Omar { 0.2 } else { team.omar.coe };
        assert_eq!(cfg.omar.coe, coe, "{algo:?}");
    }
    // The paper's SMAC settings on an Expert dataset.
    let flags = Flags::all(Algo::Omar, RewardMode::Macca, 0);
    let paper = TrainConfig::resolve(flags, &ds.card, None, &["causal.preset=paper".to_string()]).unwrap();
    let c = &paper.causal;
    assert_eq!(
        (c.lambda1, c.lambda2, c.lr_mask, c.lr_reward, c.threshold),
        (7e-3, 7e-3, 5e-2, 5e-2, 0.1)
    );
    let e = config(&ds, RewardMode::Team, &["episodes.td_lambda=1.5"])
        .unwrap_err()
        .to_string();
    assert!(e.contains("episodes.td_lambda must be in [0, 1]"), "{e}");
    // The credit baselines: their settings are checked, they learn from the
    // team reward only, and only on discrete data.
    for (algo, reward, set, what) in [
        (
            Algo::Shaq,
            RewardMode::Team,
            "shapley.samples=0",
            "config: shapley.samples must be >= 1, got 0",
        ),
        (
            Algo::Sqddpg,
            RewardMode::Team,
            "shapley.mixer_lr=-1",
            "config: shapley.mixer_lr must be a positive number",
        ),
        (
            Algo::Sqddpg,
            RewardMode::Team,
            "shapley.entropy=-0.1",
            "config: shapley.entropy must be >= 0, got -0.1",
        ),
        (
            Algo::ShaqCql,
            RewardMode::Team,
            "cql.alpha=-0.05",
            "config: cql.alpha must be >= 0, got -0.05",
        ),
        (
            Algo::QmixCql,
            RewardMode::Team,
            "cql.alpha=-50",
            "config: cql.alpha must be >= 0, got -50",
        ),
        (
            Algo::Shaq,
            RewardMode::Team,
            "shapley.entropy=0.1",
            "shapley.entropy: only for --algo sqddpg",
        ),
        (
            Algo::QmixCql,
            RewardMode::Team,
            "shapley.samples=5",
            "shapley.samples: only for --algo shaq or shaq-cql or sqddpg",
        ),
        (
            Algo::Shaq,
            RewardMode::Team,
            "cql.alpha=1",
            "cql.alpha: only for --algo icql or omar or qmix-cql or shaq-cql",
        ),
        (
            Algo::QmixCql,
            RewardMode::Team,
            "cql.samples=10",
            "cql.samples: only for --algo shaq-cql",
        ),
        (
            Algo::Shaq,
            RewardMode::Team,
            "shapley.cql_draws=macca-code",
            "shapley.cql_draws: only for --algo shaq-cql",
        ),
        (
            Algo::ShaqCql,
            RewardMode::Team,
            "shapley.cql_draws=all",
            "shapley.cql_draws",
        ),
        (
            Algo::Shaq,
            RewardMode::Individual,
            "seed=0",
            "config: reward must be team for --algo shaq",
        ),
        (
            Algo::Sqddpg,
            RewardMode::Macca,
            "seed=0",
            "config: reward must be team for --algo sqddpg",
        ),
    ] {
        let e = TrainConfig::resolve(Flags::all(algo, reward, 0), &ds.card, None, &[set.to_string()])
            .unwrap_err()
            .to_string();
        assert!(e.contains(what) && !e.contains('\n'), "{algo:?} {set}: {e}");
    }
    let shaq = TrainConfig::resolve(Flags::all(Algo::ShaqCql, RewardMode::Team, 0), &ds.card, None, &[]).unwrap();
    assert_eq!(
        (shaq.lr, shaq.cql.alpha, shaq.cql.samples, shaq.episodes.td_lambda),
        (1e-3, 0.05, 100, 0.0)
    );
    let sq = TrainConfig::resolve(Flags::all(Algo::Sqddpg, RewardMode::Team, 0), &ds.card, None, &[]).unwrap();
    assert_eq!(
        (sq.lr, sq.shapley.mixer_lr, sq.shapley.samples, sq.shapley.entropy),
        (5e-4, 5e-4, 10, 0.005)
    );
    // And on a continuous dataset, the recurrent learners' section.
    let cn = macca_causal::synth(macca_causal::SynthTask::Linear, 100, 1, 0.0).unwrap();
    let e = TrainConfig::resolve(
        Flags::all(Algo::Icql, RewardMode::Team, 0),
        &cn.card,
        None,
        &["episodes.target_every=5".to_string()],
    )
    .unwrap_err()
    .to_string();
    assert!(
        e.contains("episodes.target_every: only for the recurrent learners"),
        "{e}"
    );
    let e = TrainConfig::resolve(Flags::all(Algo::Shaq, RewardMode::Team, 0), &cn.card, None, &[])
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("config: algo must be icql, omar or maicq on a dataset of continuous actions"),
        "{e}"
    );
}

/// A one-step game of two agents with three actions each, agent 1's third
/// never available. Team reward by joint action (rows: agent 0's action):
///
/// ```text
///        0   1   (2: masked)
///   0    0   2   10
///   1    1   8   10
///   2    3   0   10
/// ```
///
/// From uniform play over the available actions, the best available joint
/// action is (1, 1); the masked column would pay more, were it ever taken.
fn matrix_game(ds: &Dataset, episodes: usize) -> EpisodeData {
    const PAY: [[f32; 3]; 3] = [[0.0, 2.0, 10.0], [1.0, 8.0, 10.0], [3.0, 0.0, 10.0]];
    let mut rng = macca_envs::Rng::new(5, 0x6A3E);
    let avail = vec![1u8, 1, 1, 1, 1, 0];
    let eps = (0..episodes)
        .map(|_| {
            let (a0, a1) = ((rng.next_u64() % 3) as usize, (rng.next_u64() % 2) as usize);
            let r = PAY[a0][a1];
            macca_data::smac::Episode {
                obs: vec![1.0; 2 * 2],
                state: vec![1.0; 2],
                avail: [avail.clone(), avail.clone()].concat(),
                actions: vec![a0 as u16, a1 as u16],
                team: vec![r],
                credit: vec![r / 2.0, r / 2.0],
                outcome: macca_envs::smac::Outcome::Won,
            }
        })
        .collect();
    EpisodeData {
        card: ds.card.clone(),
        map: macca_envs::smac::SmacMap::parse("smac:3m").unwrap(),
        episodes: eps,
        n: 2,
        obs: 1,
        actions: 3,
        state: 1,
        has_individual: true,
        obs_on_disk: None,
    }
}

/// Each learner, updated on the matrix game's episodes, plays the best
/// available joint action greedily (the untrained networks do not), and no
/// policy it has gives the masked action any probability.
#[test]
fn each_learner_finds_the_best_available_joint_action_of_a_matrix_game() {
    use macca_learn::discrete::{icql::DiscreteIcql, maicq::DiscreteMaicq, omar::DiscreteOmar, DiscretePolicy};
    use macca_learn::discrete::{qmix_cql::DiscreteQmixCql, shaq::DiscreteShaq, sqddpg::DiscreteSqddpg};
    use macca_learn::learner::OfflineLearner;
    use macca_learn::rewards::RewardSource;
    use tch::{Kind, Tensor};
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    macca_nn::set_threads(1);
    let ds = expert_3m();
    let game = matrix_game(&ds, 600);
    // The agents' input rows at the one step: observation 1, no last action, the id.
    let x = Tensor::from_slice(&[1.0f32, 0.0, 0.0, 0.0, 1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0]).view([1, 2, 6]);
    let avail = Tensor::from_slice(&[1u8, 1, 1, 1, 1, 0]).view([2, 3]);
    fn train<L: OfflineLearner<Batch = macca_behaviour::discrete::EpisodeBatch> + DiscretePolicy>(
        mut learner: L,
        game: &EpisodeData,
        rounds: usize,
        src: &mut RewardSource,
    ) -> L {
        for k in 0..rounds {
            let b = game.sample(64, 0, k).unwrap();
            let r = src.episode_rewards(&b, 2).unwrap();
            let terms = learner.update(&b, &r);
            assert!(
                terms.critic.is_finite() && terms.actor.is_finite(),
                "round {k}: {terms:?}"
            );
        }
        learner
    }
    let runs = [Algo::Icql, Algo::Omar, Algo::Maicq]
        .into_iter()
        .flat_map(|a| [(a, RewardMode::Team), (a, RewardMode::Individual)])
        .chain([Algo::QmixCql, Algo::Shaq, Algo::ShaqCql, Algo::Sqddpg].map(|a| (a, RewardMode::Team)));
    for (algo, reward) in runs {
        let mut src = match reward {
            RewardMode::Team => RewardSource::Team,
            _ => RewardSource::Individual,
        };
        let cfg = config_of(&ds, algo, reward, &[]).unwrap();
        let mut sqddpg_value = None;
        let mut greedy_of = |rounds_scale: usize| {
            tch::manual_seed(3);
            let out_of = |agent: &macca_nn::qnets::RnnAgent| tch::no_grad(|| agent.unroll(&x).view([2, 3]));
            let out = match algo {
                Algo::Icql => {
                    out_of(train(DiscreteIcql::new(&cfg, &game), &game, 300 * rounds_scale, &mut src).agent())
                }
                Algo::Omar => {
                    out_of(train(DiscreteOmar::new(&cfg, &game), &game, 300 * rounds_scale, &mut src).agent())
                }
                Algo::Maicq => {
                    out_of(train(DiscreteMaicq::new(&cfg, &game), &game, 1500 * rounds_scale, &mut src).agent())
                }
                Algo::QmixCql => {
                    out_of(train(DiscreteQmixCql::new(&cfg, &game), &game, 300 * rounds_scale, &mut src).agent())
                }
                Algo::Shaq | Algo::ShaqCql => {
                    out_of(train(DiscreteShaq::new(&cfg, &game), &game, 600 * rounds_scale, &mut src).agent())
                }
                Algo::Sqddpg => {
                    let l = train(DiscreteSqddpg::new(&cfg, &game), &game, 600 * rounds_scale, &mut src);
                    sqddpg_value =
                        Some(f64::try_from(l.team_value(&game.sample(64, 0, 0).unwrap()).mean(Kind::Float)).unwrap());
                    out_of(l.agent())
                }
            };
            let masked = macca_behaviour::discrete::masked(&out, &avail);
            let p = Vec::<f32>::try_from(masked.softmax(1, Kind::Float).view([-1])).unwrap();
            assert_eq!(
                p[5], 0.0,
                "{algo:?} {reward:?}: the masked action has probability {}",
                p[5]
            );
            (Vec::<i64>::try_from(masked.argmax(1, false)).unwrap(), out)
        };
        let (untrained, _) = greedy_of(0);
        let (greedy, out) = greedy_of(1);
        if algo == Algo::Sqddpg {
            // SQDDPG's critic reads the policies' probabilities, never the
            // data's actions: offline it learns the data's mean team reward
            // (uniform play: 14/6) as the value of whatever policy it holds,
            // which then has nothing to climb (docs/learners.md).
            let v = sqddpg_value.unwrap();
            assert!((v - 14.0 / 6.0).abs() < 0.35, "SQDDPG's value of its policy: {v}");
            continue;
        }
        assert_ne!(untrained, vec![1, 1], "{algo:?}: the untrained networks would pass");
        assert_eq!(greedy, vec![1, 1], "{algo:?} {reward:?}: outputs {out}");
    }
}

/// A run that leaves the observations in the dataset's file samples the
/// batches the held episodes give, and a subset keeps the same episodes.
#[test]
fn batches_of_observations_left_on_disk_are_the_held_episodes_batches() {
    let ds = expert_3m();
    let dir = tmpdir("on-disk");
    ds.save(&dir, false).unwrap();
    let held = EpisodeData::new(&ds).unwrap().subset(150, 3);
    let disk = EpisodeData::load(&dir).unwrap().subset(150, 3);
    assert!(disk.obs_on_disk.is_some() && held.obs_on_disk.is_none());
    for k in 0..3 {
        let (a, b) = (held.sample(64, 0, k).unwrap(), disk.sample(64, 0, k).unwrap());
        assert!(
            a.x.equal(&b.x) && a.state.equal(&b.state) && a.avail.equal(&b.avail),
            "round {k}"
        );
        assert!(
            a.reward == b.reward && a.mask == b.mask && a.credit == b.credit,
            "round {k}"
        );
    }
    std::fs::remove_dir_all(&dir).unwrap();
}
