//! Online QMIX on the SMAC-style simulator: it learns 3m, a run resumed from
//! its checkpoint ends where an uninterrupted one does, the tiers come from
//! its snapshots, and Medium-Replay's re-run reproduces the Medium snapshot.

use std::path::PathBuf;
use std::sync::Mutex;

use macca_behaviour::qmix::{Qmix, QmixConfig, QmixPoint, QmixProgress, Silent};
use macca_behaviour::smac_tiers::{train_smac, SmacBehaviour};
use macca_behaviour::BehaviourError;
use macca_data::Tier;
use macca_envs::smac::SmacMap;

/// libtorch's generator is global: one training at a time.
static ONE: Mutex<()> = Mutex::new(());

fn map(s: &str) -> SmacMap {
    SmacMap::parse(s).unwrap()
}

fn tmpdir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("macca-qmix-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

struct Print;
impl QmixProgress for Print {
    fn steps(&mut self, _: usize, _: usize) {}
    fn eval(&mut self, p: &QmixPoint) {
        eprintln!(
            "{:>7} steps {:>5} updates: win {:.3} return {:6.2} length {:5.1} loss {:?}",
            p.steps, p.updates, p.win_rate, p.mean_return, p.mean_length, p.loss
        );
    }
}

/// The recipe with a smaller batch (32 episodes) and ε annealed over 50k steps,
/// so that the test runs in well under a minute: the greedy win rate on 3m
/// starts at 0 and reaches 0.9 within 120k steps.
#[test]
fn qmix_learns_3m() {
    let _one = ONE.lock().unwrap_or_else(|e| e.into_inner());
    let cfg = QmixConfig {
        steps: 120_000,
        eval_every: 10_000,
        eval_episodes: 64,
        batch: 32,
        eps_anneal: 50_000,
        seed: 1,
        ..QmixConfig::default()
    };
    let mut q = Qmix::new(map("smac:3m"), &cfg).unwrap();
    q.train(cfg.steps, 2, None, &mut Print).unwrap();
    assert_eq!(q.curve[0].win_rate, 0.0, "the untrained network does not win");
    let best = q.curve.iter().map(|p| p.win_rate).fold(0.0, f64::max);
    assert!(best >= 0.9, "best greedy win rate {best}: {:?}", q.curve);
}

fn tiny() -> QmixConfig {
    QmixConfig {
        steps: 2400,
        n_envs: 4,
        batch: 8,
        buffer: 24,
        eval_every: 600,
        eval_episodes: 4,
        checkpoint_every: 500,
        tier_episodes: 8,
        target_every: 8,
        seed: 3,
        ..QmixConfig::default()
    }
}

/// Stops after `n` rounds.
struct StopAfter(usize);
impl QmixProgress for StopAfter {
    fn steps(&mut self, _: usize, _: usize) {}
    fn eval(&mut self, _: &QmixPoint) {}
    fn interrupted(&mut self) -> bool {
        self.0 = self.0.saturating_sub(1);
        self.0 == 0
    }
}

/// Stops once the tier choice has measured a snapshot.
struct StopInTiers(bool);
impl QmixProgress for StopInTiers {
    fn steps(&mut self, _: usize, _: usize) {}
    fn eval(&mut self, _: &QmixPoint) {}
    fn interrupted(&mut self) -> bool {
        self.0
    }
    fn measured(&mut self, _: usize, _: &macca_behaviour::qmix::Greedy) {
        self.0 = true;
    }
}

fn without_seconds(mut v: Vec<QmixPoint>) -> Vec<QmixPoint> {
    v.iter_mut().for_each(|p| p.seconds = 0.0);
    v
}

/// Rewrites a QMIX checkpoint directory in the layout of the versions before
/// the one checkpoint format: the tensors in `nets.safetensors`, the record in
/// `state.json`.
fn to_legacy_checkpoint(ck: &std::path::Path) {
    let file = ck.join("checkpoint.safetensors");
    let mut tensors = tch::Tensor::read_safetensors(&file).unwrap();
    let at = tensors
        .iter()
        .position(|(k, _)| k == macca_nn::checkpoint::META)
        .unwrap();
    let (_, meta) = tensors.remove(at);
    std::fs::write(ck.join("state.json"), Vec::<u8>::try_from(&meta).unwrap()).unwrap();
    tch::Tensor::write_safetensors(&tensors, ck.join("nets.safetensors")).unwrap();
    std::fs::remove_file(&file).unwrap();
    std::fs::remove_file(ck.join("checkpoint.json")).unwrap();
}

#[test]
fn resumed_run_ends_where_an_uninterrupted_one_does_and_medium_replay_reproduces_medium() {
    let _one = ONE.lock().unwrap_or_else(|e| e.into_inner());
    let (a, b) = (tmpdir("whole"), tmpdir("resumed"));
    let m = map("smac:3m");
    let whole = train_smac(m, &tiny(), 1, &a, &mut Silent)
        .unwrap()
        .expect("not interrupted");
    // Interrupted twice, then resumed to the end.
    assert!(train_smac(m, &tiny(), 1, &b, &mut StopAfter(7)).unwrap().is_none());
    // The first stop's checkpoint rewritten as the format before the one
    // checkpoint format (nets.safetensors and state.json) resumes the same.
    to_legacy_checkpoint(&b.join("checkpoint"));
    assert!(train_smac(m, &tiny(), 1, &b, &mut StopAfter(5)).unwrap().is_none());
    assert!(b.join("checkpoint/checkpoint.safetensors").is_file() && !b.join("checkpoint/state.json").exists());
    let resumed = train_smac(m, &tiny(), 1, &b, &mut Silent).unwrap().expect("finished");
    assert_eq!(
        without_seconds(whole.record.curve.clone()),
        without_seconds(resumed.record.curve.clone())
    );
    assert_eq!(whole.record.snapshots, resumed.record.snapshots);
    for (x, y) in [(&whole.expert, &resumed.expert), (&whole.medium, &resumed.medium)] {
        for (k, v) in x.vs.variables() {
            assert!(v.equal(&y.vs.variables()[&k]), "{k} differs");
        }
    }
    // Ctrl-C while the tiers are chosen: stopped (the checkpoint is at the
    // end), then the same command chooses them again.
    let t = tmpdir("tiers-stopped");
    assert!(train_smac(m, &tiny(), 1, &t, &mut StopInTiers(false))
        .unwrap()
        .is_none());
    assert!(!t.join("behaviour.json").exists());
    let again = train_smac(m, &tiny(), 1, &t, &mut Silent).unwrap().expect("finished");
    assert_eq!(again.record.snapshots, whole.record.snapshots);
    let _ = std::fs::remove_dir_all(&t);
    // A different setting is refused by name.
    let other = QmixConfig { lr: 5e-4, ..tiny() };
    let e = train_smac(m, &other, 1, &b, &mut Silent)
        .err()
        .expect("refused")
        .to_string();
    assert!(e.contains("lr: the checkpoint has 0.001"), "{e}");
    // The tiers: Medium is no later than Expert; the record loads back.
    let loaded = SmacBehaviour::load(&a, m).unwrap();
    assert_eq!(loaded.record, whole.record);
    assert!(loaded.record.medium.steps <= loaded.record.expert.steps);
    // Medium-Replay from the run's episode log (its window kept as
    // `medium-replay.episodes`): the interrupted run's log is the whole one's.
    let log = std::fs::read(a.join("episodes.log")).unwrap();
    assert!(!log.is_empty());
    assert_eq!(log, std::fs::read(b.join("episodes.log")).unwrap());
    let logged = std::fs::read(a.join("medium-replay.episodes")).unwrap();
    assert_eq!(logged, std::fs::read(b.join("medium-replay.episodes")).unwrap());
    let from_log = loaded.collect(m, Tier::MediumReplay, 0, 0, 1, &mut Silent).unwrap();
    assert!(
        from_log.card.behaviour_policy.contains("from the run's episode log"),
        "{}",
        from_log.card.behaviour_policy
    );
    // Without it, Medium-Replay re-runs the training to Medium: the same
    // network, and the same buffer as data.
    std::fs::remove_file(a.join("medium-replay.episodes")).unwrap();
    let loaded = SmacBehaviour::load(&a, m).unwrap();
    let ds = loaded.collect(m, Tier::MediumReplay, 0, 0, 1, &mut Silent).unwrap();
    assert_eq!(
        (&ds.obs, &ds.state, &ds.actions, &ds.team_reward, &ds.individual_rewards),
        (
            &from_log.obs,
            &from_log.state,
            &from_log.actions,
            &from_log.team_reward,
            &from_log.individual_rewards
        )
    );
    assert_eq!((&ds.terminals, &ds.discrete), (&from_log.terminals, &from_log.discrete));
    assert_eq!(ds.card.episodes, from_log.card.episodes);
    // A file of another Medium snapshot is refused by name.
    let mut stale = logged.clone();
    stale[8] ^= 1;
    std::fs::write(a.join("medium-replay.episodes"), &stale).unwrap();
    let e = SmacBehaviour::load(&a, m)
        .unwrap()
        .collect(m, Tier::MediumReplay, 0, 0, 1, &mut Silent)
        .expect_err("refused")
        .to_string();
    assert!(e.contains("medium-replay.episodes: medium steps: expected"), "{e}");
    std::fs::remove_file(a.join("medium-replay.episodes")).unwrap();
    assert!(
        ds.card
            .behaviour_policy
            .contains("reproduced the Medium snapshot exactly"),
        "{}",
        ds.card.behaviour_policy
    );
    assert!(ds.card.episodes <= tiny().buffer && ds.card.episodes > 0);
    ds.validate().unwrap();
    // A re-run that checkpoints: stopped, then resumed to the same data; a
    // directory that is not a re-run is refused.
    let w = tmpdir("rerun");
    let e = loaded
        .medium_replay(m, Some(&w), &mut StopAfter(2))
        .expect_err("stopped");
    assert!(
        matches!(e, BehaviourError::Interrupted(_)) && e.to_string().contains("resume with the same command"),
        "{e}"
    );
    let again = loaded.medium_replay(m, Some(&w), &mut Silent).unwrap();
    assert_eq!(again.card.behaviour_policy, ds.card.behaviour_policy);
    assert_eq!((&again.actions, &again.team_reward), (&ds.actions, &ds.team_reward));
    let e = loaded
        .medium_replay(m, Some(&w.join("checkpoint")), &mut Silent)
        .expect_err("refused")
        .to_string();
    assert!(e.contains("holds no QMIX checkpoint"), "{e}");
    let _ = std::fs::remove_dir_all(&w);
    // Greedy Expert episodes: the same data on 1 and 2 threads.
    let e1 = loaded.collect(m, Tier::Expert, 12, 5, 1, &mut Silent).unwrap();
    let e2 = loaded.collect(m, Tier::Expert, 12, 5, 2, &mut Silent).unwrap();
    assert_eq!(e1.card.episodes, 12);
    assert_eq!(e1.actions, e2.actions);
    assert_eq!(e1.team_reward, e2.team_reward);
    // A directory that is not a run is refused before training.
    let c = tmpdir("other");
    std::fs::create_dir_all(&c).unwrap();
    std::fs::write(c.join("notes.txt"), "mine").unwrap();
    let e = train_smac(m, &tiny(), 1, &c, &mut Silent)
        .err()
        .expect("refused")
        .to_string();
    assert!(e.contains("holds no QMIX checkpoint"), "{e}");
    assert!(!c.join("checkpoint").exists());
    for d in [a, b, c] {
        let _ = std::fs::remove_dir_all(d);
    }
}

/// A run may be resumed with other tier settings (they measure snapshots and
/// leave the training alone): with a first pass, only the finalists play the
/// full count. A zero count of finalists is refused by name.
#[test]
fn tier_settings_may_change_at_resume_and_a_first_pass_measures_finalists_in_full() {
    let _one = ONE.lock().unwrap_or_else(|e| e.into_inner());
    let d = tmpdir("screened");
    let m = map("smac:3m");
    assert!(train_smac(m, &tiny(), 1, &d, &mut StopAfter(6)).unwrap().is_none());
    let bad = QmixConfig {
        tier_finalists: 0,
        ..tiny()
    };
    let e = train_smac(m, &bad, 1, &d, &mut Silent)
        .err()
        .expect("refused")
        .to_string();
    assert!(e.contains("tier_finalists: expected at least 1, got 0"), "{e}");
    let screened = QmixConfig {
        tier_screen: 3,
        tier_finalists: 1,
        ..tiny()
    };
    let b = train_smac(m, &screened, 1, &d, &mut Silent).unwrap().expect("finished");
    let r = &b.record;
    assert_eq!((r.config.tier_screen, r.config.tier_finalists), (3, 1));
    assert_eq!(r.snapshots.len(), r.curve.len());
    assert_eq!(r.expert.greedy.episodes, 8);
    assert_eq!(r.medium.greedy.episodes, 8);
    let full = r.snapshots.iter().filter(|s| s.greedy.episodes == 8).count();
    assert!((1..=2).contains(&full), "{:?}", r.snapshots);
    assert!(r.snapshots.iter().all(|s| [3, 8].contains(&s.greedy.episodes)));
    let _ = std::fs::remove_dir_all(d);
}

/// The per-map recipe: PyMARL2's slower ε and shorter λ on 6h_vs_8z only.
#[test]
fn six_hydralisks_anneal_longer_with_a_shorter_lambda() {
    let h = QmixConfig::for_map(map("smac:6h_vs_8z"));
    assert_eq!((h.eps_anneal, h.td_lambda), (500_000, 0.3));
    for id in ["smac:3m", "smac:2s3z", "smac:5m_vs_6m", "smac:MMM2"] {
        assert_eq!(QmixConfig::for_map(map(id)), QmixConfig::default(), "{id}");
    }
}

/// Every shipped SMAC policy directory: over 200 battles of a fresh seed, the
/// Expert tier wins more often than Medium and Medium more than Random (where
/// Expert hardly wins and Medium was chosen by return: Expert's mean return is
/// above Medium's and Medium's above Random's), and Expert is within 0.1 of
/// the win rate its record measured.
#[test]
fn shipped_smac_tiers_are_ordered_in_win_rate_or_return() {
    let _one = ONE.lock().unwrap_or_else(|e| e.into_inner());
    let mut maps = Vec::new();
    for id in [
        "smac:3m",
        "smac:2s3z",
        "smac:5m_vs_6m",
        "smac:6h_vs_8z",
        "smac:MMM2",
        "smac:5m_vs_6m@2",
        "smac:2s3z@2",
        "smac:3m@2",
        "smac:6h_vs_8z@2",
    ] {
        let m = map(id);
        let dir = macca_behaviour::smac_tiers::shipped(m);
        if !dir.join("behaviour.json").is_file() {
            continue;
        }
        let b = SmacBehaviour::load(&dir, m).unwrap();
        // The win rate and the mean team return of 200 battles.
        let play = |tier: Tier| {
            let ds = b.collect(m, tier, 200, 77, 2, &mut Silent).unwrap();
            let won = ds.discrete.as_ref().unwrap().battle_won.as_ref().unwrap();
            let w = won.iter().map(|&w| w as f64).sum::<f64>() / won.len() as f64;
            (w, ds.card.returns.team.mean)
        };
        let ((r, rr), (md, mr), (e, er)) = (play(Tier::Random), play(Tier::Medium), play(Tier::Expert));
        eprintln!("{id}: random {r:.3} ({rr:.2}), medium {md:.3} ({mr:.2}), expert {e:.3} ({er:.2})");
        if b.record.medium_by_return {
            // A map whose Expert hardly wins: its tiers are ordered in return.
            assert!(
                er > mr && mr > rr,
                "{id}: returns: random {rr}, medium {mr}, expert {er}"
            );
            assert!(e >= md && md >= r, "{id}: random {r}, medium {md}, expert {e}");
        } else {
            assert!(e > md && md > r, "{id}: random {r}, medium {md}, expert {e}");
        }
        assert!(
            (e - b.record.expert.greedy.win_rate).abs() <= 0.1,
            "{id}: expert {e} vs {:?}",
            b.record.expert
        );
        maps.push(id);
    }
    assert!(maps.contains(&"smac:3m"), "the shipped 3m policies are missing");
}

/// A run carried to another machine (`macca behaviour carry`: the checkpoint
/// without its buffer, some snapshots) trains on to the numbers of an
/// uninterrupted run whose buffer is emptied at the same episode, and its
/// tiers are chosen among the snapshots it kept.
#[test]
fn a_carried_run_goes_on_as_a_run_whose_buffer_was_dropped_there() {
    let _one = ONE.lock().unwrap_or_else(|e| e.into_inner());
    let m = map("smac:3m");
    let (a, c, b, w) = (
        tmpdir("carry-from"),
        tmpdir("carried"),
        tmpdir("dropped"),
        tmpdir("carry-whole"),
    );
    assert!(train_smac(m, &tiny(), 1, &a, &mut StopAfter(19)).unwrap().is_none());
    let carried = macca_behaviour::qmix::carry(&a, m, &c, 1200, 0).unwrap();
    assert!(carried.dropped > 0 && carried.episodes > 0);
    assert!(carried.snapshots < carried.points, "{carried:?}");
    assert!(!c.join("episodes.log").exists());
    // Into a directory that holds something: refused, nothing written.
    let e = macca_behaviour::qmix::carry(&a, m, &c, 1200, 0)
        .expect_err("refused")
        .to_string();
    assert!(e.contains("exists and is not empty"), "{e}");
    let on = train_smac(m, &tiny(), 1, &c, &mut Silent).unwrap().expect("finished");
    assert_eq!(on.record.config.buffer_drops, vec![carried.episodes]);
    let dropped_cfg = QmixConfig {
        buffer_drops: vec![carried.episodes],
        ..tiny()
    };
    let dropped = train_smac(m, &dropped_cfg, 1, &b, &mut Silent)
        .unwrap()
        .expect("finished");
    assert_eq!(
        without_seconds(on.record.curve.clone()),
        without_seconds(dropped.record.curve.clone())
    );
    // The drop changed the run: fewer updates than without it.
    let whole = train_smac(m, &tiny(), 1, &w, &mut Silent).unwrap().expect("finished");
    let updates = |r: &macca_behaviour::smac_tiers::SmacBehaviour| r.record.curve.last().unwrap().updates;
    assert!(updates(&on) < updates(&whole), "{} {}", updates(&on), updates(&whole));
    // The carried run measured the snapshots it kept as the other measured them.
    assert!(on.record.snapshots.len() < dropped.record.snapshots.len());
    for s in &on.record.snapshots {
        let same = dropped
            .record
            .snapshots
            .iter()
            .find(|d| d.steps == s.steps)
            .expect("a kept snapshot");
        assert_eq!(same, s);
    }
    for d in [a, b, c, w] {
        let _ = std::fs::remove_dir_all(d);
    }
}

/// PyMARL's optimiser (`--set optimizer=rmsprop`): a run resumed from its
/// checkpoint (RMSprop's state in it) ends where an uninterrupted one does,
/// and it is not Adam's run.
#[test]
fn an_rmsprop_run_resumes_exactly_and_differs_from_adams() {
    let _one = ONE.lock().unwrap_or_else(|e| e.into_inner());
    let m = map("smac:3m");
    let cfg = QmixConfig {
        optimizer: macca_behaviour::qmix::QmixOptimizer::Rmsprop,
        lr: 5e-4,
        ..tiny()
    };
    let (a, b) = (tmpdir("rms-whole"), tmpdir("rms-resumed"));
    let whole = train_smac(m, &cfg, 1, &a, &mut Silent).unwrap().expect("finished");
    assert!(train_smac(m, &cfg, 1, &b, &mut StopAfter(11)).unwrap().is_none());
    let names = macca_nn::checkpoint::Checkpoint::read(&b.join("checkpoint/checkpoint.safetensors"), &[]).unwrap();
    assert!(names.get("rmsprop.v0").is_ok() && names.get("adam.m0").is_err());
    let resumed = train_smac(m, &cfg, 1, &b, &mut Silent).unwrap().expect("finished");
    assert_eq!(
        without_seconds(whole.record.curve.clone()),
        without_seconds(resumed.record.curve.clone())
    );
    let adam = Qmix::new(m, &QmixConfig { lr: 5e-4, ..tiny() }).unwrap();
    let mut adam = adam;
    adam.train(tiny().steps, 1, None, &mut Silent).unwrap();
    let last = |c: &[QmixPoint]| c.last().unwrap().loss;
    assert_ne!(last(&adam.curve), last(&whole.record.curve));
    assert!(serde_json::to_string(&cfg)
        .unwrap()
        .contains("\"optimizer\":\"rmsprop\""));
    for d in [a, b] {
        let _ = std::fs::remove_dir_all(d);
    }
}
