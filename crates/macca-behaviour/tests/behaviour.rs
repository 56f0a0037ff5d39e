//! Behaviour training and the tiers, on problems small enough for CI.

use macca_behaviour::matd3::{train, EvalPoint, Matd3Config, Progress};
use macca_behaviour::tiers::{replay_dataset, train_behaviour, Behaviour};
use macca_data::Tier;
use macca_envs::scenarios::Spread;
use macca_envs::EnvId;
use macca_envs::Scenario;

/// libtorch's random generator is global to the process: tests that train take
/// turns, or their numbers would depend on each other's timing.
static TORCH: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    TORCH.lock().unwrap_or_else(|e| e.into_inner())
}

struct Quiet;
impl Progress for Quiet {
    fn transitions(&mut self, _: usize, _: usize) {}
    fn eval(&mut self, _: &EvalPoint) {}
}

fn small(transitions: usize) -> Matd3Config {
    Matd3Config {
        batch: 256,
        n_envs: 50,
        transitions,
        eval_every: 5_000,
        eval_episodes: 50,
        warmup: 2_500,
        steps_per_update: 10,
        lr: 1e-3,
        ..Matd3Config::default()
    }
}

#[test]
fn matd3_learns_single_agent_navigation() {
    let _guard = serial();
    macca_nn::set_threads(1);
    // One agent, one landmark: the return of reaching the landmark quickly is far
    // above a random network's.
    let scn = Scenario::Spread(Spread::new(1, None).unwrap());
    let t = train(&scn, false, &small(40_000), None, &mut Quiet).unwrap();
    let first = t.curve[0].ret;
    let best_late = t.curve[t.curve.len() - 3..]
        .iter()
        .map(|p| p.ret)
        .fold(f64::MIN, f64::max);
    assert!(
        best_late > first + 60.0,
        "no learning: {:?}",
        t.curve.iter().map(|p| p.ret).collect::<Vec<_>>()
    );
}

#[test]
fn training_is_reproducible_and_the_replay_is_episode_contiguous() {
    let _guard = serial();
    macca_nn::set_threads(1);
    let scn = Scenario::from_id("cn").unwrap();
    let cfg = small(10_000);
    let a = train(&scn, false, &cfg, None, &mut Quiet).unwrap();
    let b = train(&scn, false, &cfg, Some(5_000), &mut Quiet).unwrap();
    for (x, y) in b.curve.iter().zip(&a.curve) {
        assert_eq!(x.transitions, y.transitions);
        assert_eq!(x.ret, y.ret, "same seed and threads must give the same numbers");
    }
    let meta = macca_data::CollectMeta::new(Tier::MediumReplay, 0);
    let ds = replay_dataset(&scn, &a, 10_000, &meta).unwrap();
    ds.validate().unwrap();
    assert_eq!(ds.len(), 10_000);
    let ind = ds.individual_rewards.as_ref().unwrap();
    for t in 0..ds.len() {
        let sum: f32 = ind[t * 3..t * 3 + 3].iter().sum();
        assert!((ds.team_reward[t] - sum).abs() < 1e-3 * sum.abs().max(1.0));
        if !ds.is_episode_end(t) {
            assert_eq!(ds.next_obs_at(t, 1), ds.obs_at(t + 1, 1), "transition {t}");
        }
    }
}

#[test]
fn predators_and_prey_train_together_and_ship_separately() {
    let _guard = serial();
    macca_nn::set_threads(1);
    let dir = std::env::temp_dir().join(format!("macca-bh-{}", std::process::id()));
    let b = train_behaviour(EnvId::Pp, &small(6_000), 1, &mut Quiet).unwrap();
    assert!(b.record.trains_prey && b.prey.is_some());
    assert_eq!(b.expert.n, 3);
    assert_eq!(b.prey.as_ref().unwrap().n, 1);
    b.write(&dir).unwrap();
    assert!(dir.join("config.toml").is_file());
    let c = Behaviour::load(&dir).unwrap();
    assert_eq!(c.record, b.record);
    // Collection with the frozen prey is deterministic for a seed.
    let d1 = c
        .collect_tier(EnvId::Pp, Tier::Expert, 40, 3, 0.1, 1, &mut Quiet)
        .unwrap();
    let d2 = c
        .collect_tier(EnvId::Pp, Tier::Expert, 40, 3, 0.1, 1, &mut Quiet)
        .unwrap();
    assert_eq!(d1.obs, d2.obs);
    assert_eq!(d1.card.n_agents, 3);
    assert_eq!(d1.card.reference_scores, b.record.reference_scores);
    let d3 = c
        .collect_tier(EnvId::Pp, Tier::Expert, 40, 4, 0.1, 1, &mut Quiet)
        .unwrap();
    assert_ne!(d1.obs, d3.obs);
    let e = c
        .collect_tier(EnvId::Cn, Tier::Expert, 40, 3, 0.1, 1, &mut Quiet)
        .unwrap_err()
        .to_string();
    assert!(e.contains("trained for 'pp'"), "{e}");
    let e = c
        .collect_tier(EnvId::Pp, Tier::Synthetic, 40, 3, 0.1, 1, &mut Quiet)
        .unwrap_err()
        .to_string();
    assert!(e.contains("tier 'synthetic' is not a behaviour tier"), "{e}");
    let e = c
        .collect_tier(EnvId::CnSparse, Tier::MediumReplay, 40, 3, 0.1, 1, &mut Quiet)
        .unwrap_err()
        .to_string();
    assert!(e.contains("trained for 'pp'"), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// `pp-credit` from `pp`'s policies: the same episodes (observations, actions,
/// the prey), the team reward equal to `pp`'s per-predator reward, individual
/// rewards that differ between predators and sum to it, and `pp`'s reference
/// scores; Medium-Replay re-runs `pp`'s training exactly and keeps each
/// predator's own reward.
#[test]
fn credit_variants_collect_the_bases_episodes_with_each_predators_own_reward() {
    let _guard = serial();
    macca_nn::set_threads(1);
    let cfg = small(6_000);
    let b = train_behaviour(EnvId::Pp, &cfg, 1, &mut Quiet).unwrap();
    for tier in [Tier::Expert, Tier::MediumReplay] {
        let base = b.collect_tier(EnvId::Pp, tier, 40, 3, 0.1, 1, &mut Quiet).unwrap();
        let ds = b
            .collect_tier(EnvId::PpCredit, tier, 40, 3, 0.1, 1, &mut Quiet)
            .unwrap();
        ds.validate().unwrap();
        assert!(!ds.is_empty() && ds.len() == base.len(), "{tier}");
        assert_eq!(ds.obs, base.obs, "{tier}");
        assert_eq!(ds.actions, base.actions, "{tier}");
        assert_eq!(ds.next_obs, base.next_obs, "{tier}");
        let (own, shared) = (
            ds.individual_rewards.as_ref().unwrap(),
            base.individual_rewards.as_ref().unwrap(),
        );
        let mut unequal = 0;
        for t in 0..ds.len() {
            assert_eq!(
                ds.team_reward[t],
                shared[t * 3],
                "{tier} {t}: the team reward is pp's shared reward"
            );
            let sum: f32 = own[t * 3..t * 3 + 3].iter().sum();
            assert!(
                (sum - ds.team_reward[t]).abs() < 1e-4,
                "{tier} {t}: {sum} vs {}",
                ds.team_reward[t]
            );
            unequal += (own[t * 3] != own[t * 3 + 1]) as usize;
        }
        assert_eq!(
            unequal,
            ds.len(),
            "{tier}: every step gives the predators unequal rewards"
        );
        assert_eq!(ds.card.env, "pp-credit");
        assert_eq!(ds.card.metric, macca_data::Metric::Team);
        assert_eq!(ds.card.reference_scores, b.record.reference_scores);
        assert!(
            ds.card.team_reward.contains("its own distance"),
            "{}",
            ds.card.team_reward
        );
        // The metric (the team return) is pp's (predator 0's shared return).
        assert!(
            (ds.card.returns.metric.mean - base.card.returns.metric.mean).abs()
                < 1e-6 * base.card.returns.metric.mean.abs().max(1.0)
        );
        let tp = ds.card.true_parents.as_ref().unwrap();
        assert_eq!(tp.state, vec![vec![12, 13], vec![28, 29], vec![44, 45]]);
        assert_eq!(ds.card.extra[macca_data::Identifiability::KEY], "per-agent");
    }
    let e = train_behaviour(EnvId::WorldCredit, &cfg, 1, &mut Quiet)
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("world-credit reuses world's behaviour policies"), "{e}");
}

#[test]
fn shipped_policies_give_ordered_tiers() {
    let _guard = serial();
    macca_nn::set_threads(1);
    let assets = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets/behaviour");
    for env in [EnvId::Cn, EnvId::Pp, EnvId::World] {
        let b = Behaviour::load(&assets.join(env.as_str())).unwrap();
        assert_eq!(b.record.env, env);
        let mean = |tier: Tier| {
            let ds = b.collect_tier(env, tier, 400, 11, 0.1, 1, &mut Quiet).unwrap();
            ds.validate().unwrap();
            assert_eq!(ds.card.reference_scores, b.record.reference_scores);
            ds.card.returns.metric.mean
        };
        let (r, m, e) = (mean(Tier::Random), mean(Tier::Medium), mean(Tier::Expert));
        assert!(r < m && m < e, "{env}: random {r:.2}, medium {m:.2}, expert {e:.2}");
        // Fresh noisy rollouts agree with the recorded (deterministic) evaluation
        // of the expert, within a fifth of the Random-to-Expert gap.
        let (rec, gap) = (b.record.expert.ret, b.record.expert.ret - b.record.random.ret);
        assert!((e - rec).abs() < 0.2 * gap, "{env}: expert {e:.2} vs recorded {rec:.2}");
    }
    // CN's Expert is comparable to OMAR's (its CN expert data averages about 516).
    let b = Behaviour::load(&assets.join("cn")).unwrap();
    assert!(b.record.expert.ret > 480.0, "cn expert {}", b.record.expert.ret);
}

/// Whether two actor sets hold the same parameters and statistics.
fn same(a: &macca_nn::actors::Actors, b: &macca_nn::actors::Actors) -> bool {
    a.net.state().iter().zip(b.net.state()).all(|(x, y)| x.equal(y))
}

#[test]
fn a_frozen_prey_stays_fixed_while_the_predators_learn() {
    let _guard = serial();
    macca_nn::set_threads(1);
    let scn = Scenario::from_id("pp").unwrap();
    let mut cfg = small(10_000);
    // Frozen once 2,500 transitions are in (after about 220 joint update rounds).
    cfg.prey_freeze_at = Some(2_500);
    let t = train(&scn, true, &cfg, None, &mut Quiet).unwrap();
    assert_eq!(t.snapshots.len(), 3, "snapshots at 0, 5,000 and 10,000 transitions");
    let prey = |k: usize| t.snapshots[k].select(&[3]);
    let predators = |k: usize| t.snapshots[k].select(&[0, 1, 2]);
    assert!(!same(&prey(0), &prey(1)), "the prey trained before the freeze");
    assert!(same(&prey(1), &prey(2)), "the prey did not change after the freeze");
    assert!(!same(&predators(1), &predators(2)), "the predators kept learning");
    // Never frozen: the prey keeps changing.
    cfg.prey_freeze_at = None;
    let t = train(&scn, true, &cfg, None, &mut Quiet).unwrap();
    assert!(!same(&t.snapshots[1].select(&[3]), &t.snapshots[2].select(&[3])));
}
