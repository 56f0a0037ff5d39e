//! Variants, run directories, figures and bad input.

use macca_causal::fit::MaskReport;
use macca_causal::fit_run::{MASKS_FILE, METRICS_FILE};
use macca_causal::plot::plot_run;
use macca_causal::store::{SIDECAR_FILE, WEIGHTS_FILE};
use macca_causal::*;
use tch::{Device, Kind, Tensor};

mod common;
use common::{tiny, tmp};

/// libtorch's random generator is global: one fit at a time keeps every
/// result reproducible (the tests of this file run on parallel threads).
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn one_at_a_time() -> std::sync::MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

#[test]
fn every_variant_trains_and_reports() {
    let _one = one_at_a_time();
    set_threads(1);
    let ds = synth(SynthTask::Linear, 2000, 1, SYNTH_NOISE).unwrap();
    let variants = [
        ("dynamic", tiny(60)),
        (
            "fixed",
            CausalConfig {
                graph: Graph::Fixed,
                ..tiny(60)
            },
        ),
        (
            "full",
            CausalConfig {
                graph: Graph::Full,
                ..tiny(60)
            },
        ),
        (
            "no h clipping",
            CausalConfig {
                h_clip: false,
                ..tiny(60)
            },
        ),
        (
            "individual supervision",
            CausalConfig {
                supervision: Supervision::Individual,
                ..tiny(60)
            },
        ),
        (
            "soft masks, joint actions",
            CausalConfig {
                mask_train: MaskTrain::Soft,
                own_actions: false,
                max_logit: 0.0,
                ..tiny(60)
            },
        ),
        (
            "straight-through",
            CausalConfig {
                mask_train: MaskTrain::StraightThrough,
                ..tiny(60)
            },
        ),
        (
            "true parents",
            CausalConfig {
                graph: Graph::TrueParents,
                ..tiny(60)
            },
        ),
    ];
    for (name, cfg) in variants {
        let r = fit(&ds, &cfg, None, &mut NoProgress).unwrap();
        let m = &r.masks;
        assert_eq!(r.model.steps_done(), 60, "{name}");
        assert_eq!(m.state_to_reward.soft.len(), 3, "{name}");
        assert_eq!(m.state_to_reward.soft[0].len(), 18, "{name}");
        assert_eq!(m.action_to_reward.binary[2].len(), 6, "{name}");
        assert!(m.team_mse.is_finite() && m.team_mse < 3.0, "{name}: {}", m.team_mse);
        assert_eq!(m.individual_mse.as_ref().map(|v| v.len()), Some(3), "{name}");
        assert_eq!(m.snapshots.len(), 4, "{name}");
        assert_eq!(m.snapshots.last().unwrap().step, 60, "{name}");
        match cfg.graph {
            Graph::Full => {
                assert_eq!(m.rho_sr, 1.0, "{name}");
                // Every allowed entry (with the own-action prior, an agent's own action).
                assert_eq!(m.rho_ar, 1.0, "{name}");
                assert_eq!(r.last.reg, 0.0);
            }
            Graph::TrueParents => {
                let tp = ds.card.true_parents.as_ref().unwrap();
                for i in 0..3 {
                    let on: Vec<usize> = (0..18).filter(|&k| m.state_to_reward.binary[i][k] == 1).collect();
                    let mut want = tp.state[i].clone();
                    want.sort_unstable();
                    assert_eq!(on, want);
                }
            }
            _ => assert!(r.last.reg > 0.0, "{name}"),
        }
        if cfg.own_actions {
            for i in 0..3 {
                for k in 0..6 {
                    if k / 2 != i {
                        assert_eq!(m.action_to_reward.soft[i][k], 0.0, "{name}: agent {i} action {k}");
                    }
                }
            }
        }
    }
}

/// The density rates are those of the masks inference uses, row by row: the
/// fraction of allowed entries (own action only, under the prior) whose soft
/// mask reaches h, averaged over rows — not the threshold of the row-averaged
/// masks — and every allowed entry without h clipping.
#[test]
fn density_rates_are_per_row_over_the_allowed_entries() {
    let _one = one_at_a_time();
    set_threads(1);
    let ds = synth(SynthTask::Linear, 1000, 3, SYNTH_NOISE).unwrap();
    let data = Prepared::new(&DatasetTensors::of(&ds)).unwrap();
    let r = fit(&ds, &tiny(100), None, &mut NoProgress).unwrap();
    let m = r.model.mask_stats(&data.state, &data.action).unwrap();
    let (ss, sa) = r.model.soft_mask_batch(&data.state, &data.action).unwrap();
    let h = r.model.cfg.threshold;
    let frac = |t: &Tensor| f64::try_from(t.ge(h).to_kind(Kind::Double).mean(Kind::Double)).unwrap();
    assert!((m.rho_sr - frac(&ss)).abs() < 1e-9, "{} vs {}", m.rho_sr, frac(&ss));
    // Agent i may use its own 2 of the 6 action dimensions: 1/3 of the entries.
    assert!(
        (m.rho_ar - 3.0 * frac(&sa)).abs() < 1e-9,
        "{} vs {}",
        m.rho_ar,
        3.0 * frac(&sa)
    );
    assert!(
        m.rho_sr > 0.0 && m.rho_sr < 1.0 && m.rho_ar > 0.0 && m.rho_ar < 1.0,
        "a trained dynamic graph is neither empty nor full: {} {}",
        m.rho_sr,
        m.rho_ar
    );
    // Per row, not of the mean masks: the binarised mean differs here.
    let of_mean = fit::MaskMatrix::new(m.state.clone(), h);
    let ones: usize = of_mean.binary.iter().flatten().map(|&b| b as usize).sum();
    assert!(
        (ones as f64 / 54.0 - m.rho_sr).abs() > 1e-6,
        "the test tells the two definitions apart"
    );
    let unclipped = fit(
        &ds,
        &CausalConfig {
            h_clip: false,
            ..tiny(40)
        },
        None,
        &mut NoProgress,
    )
    .unwrap();
    let m0 = unclipped.model.mask_stats(&data.state, &data.action).unwrap();
    assert_eq!(
        (m0.rho_sr, m0.rho_ar),
        (1.0, 1.0),
        "without h clipping every soft mask is used"
    );
    let joint = fit(
        &ds,
        &CausalConfig {
            graph: Graph::Full,
            own_actions: false,
            ..tiny(20)
        },
        None,
        &mut NoProgress,
    )
    .unwrap();
    let mj = joint.model.mask_stats(&data.state, &data.action).unwrap();
    assert_eq!(
        (mj.rho_sr, mj.rho_ar),
        (1.0, 1.0),
        "the full graph over the joint action"
    );
}

#[test]
fn run_directory_checkpoint_and_plots() {
    let _one = one_at_a_time();
    set_threads(1);
    let ds = synth(SynthTask::Interaction, 1000, 2, SYNTH_NOISE).unwrap();
    let dir = tmp("run");
    let r = fit(&ds, &tiny(50), Some(&dir), &mut NoProgress).unwrap();
    for f in [WEIGHTS_FILE, SIDECAR_FILE, MASKS_FILE, METRICS_FILE] {
        assert!(dir.join(f).is_file(), "{f}");
    }
    let lines = std::fs::read_to_string(dir.join(METRICS_FILE)).unwrap();
    assert_eq!(lines.lines().count(), 5);
    let first: serde_json::Value = serde_json::from_str(lines.lines().next().unwrap()).unwrap();
    assert_eq!(first["step"], 10);
    // masks.json has the keys.
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(dir.join(MASKS_FILE)).unwrap()).unwrap();
    for k in [
        "threshold",
        "state_features",
        "action_features",
        "state_to_reward",
        "action_to_reward",
        "rho_sr",
        "rho_ar",
        "team_mse",
        "individual_mse",
        "individual_mae",
        "snapshots",
    ] {
        assert!(v.get(k).is_some(), "masks.json lacks {k}");
    }
    assert_eq!(v["state_features"][7], "agent1.x1");
    assert_eq!(v["action_features"][3], "agent1.act.y");
    assert!(v["state_to_reward"]["soft"][0].as_array().unwrap().len() == 18);
    assert_eq!(MaskReport::load(&dir).unwrap(), r.masks);
    // The checkpoint reproduces the model's assignments (tensor and slice APIs).
    let loaded = CausalModel::load(&dir).unwrap();
    let js = ds.joint_state();
    let s = Tensor::from_slice(&js[..18 * 64]).view([64, 18]);
    let a = Tensor::from_slice(&ds.actions[..6 * 64]).view([64, 6]);
    let want = r.model.assign(&s, &a);
    assert_eq!(want.size(), vec![64, 3]);
    assert_eq!(f64::try_from((loaded.assign(&s, &a) - &want).abs().max()).unwrap(), 0.0);
    let slices = loaded.assign_slices(&js[..18 * 64], &ds.actions[..6 * 64]).unwrap();
    assert_eq!(slices.len(), 64 * 3);
    // A learner can keep training the loaded model.
    let mut m = loaded;
    let y = Tensor::from_slice(&ds.team_reward[..64]);
    let step = m.train_step(&s, &a, &y).unwrap();
    assert_eq!(step.step, 51);
    // Figures.
    let out = dir.join("plots");
    let p = plot_run(&dir, &out).unwrap();
    assert_eq!(p.files.len(), 3);
    for f in &p.files {
        let bytes = std::fs::read(f).unwrap();
        assert!(bytes.len() > 1000 && bytes.starts_with(b"\x89PNG"), "{}", f.display());
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn bad_input_is_one_line() {
    let _one = one_at_a_time();
    set_threads(1);
    let one_line = |e: &CausalError| {
        let s = e.to_string();
        assert!(!s.contains('\n'), "{s}");
        // The input's fault (exit 2), except a divergence (exit 1).
        let want = match e {
            CausalError::Diverged(_) => 1,
            _ => 2,
        };
        assert_eq!(e.kind().exit_code(), want, "{s}");
        s
    };
    let ds = synth(SynthTask::Linear, 500, 3, SYNTH_NOISE).unwrap();
    // Threshold outside (0, 1).
    for h in [0.0, 1.0, 1.5] {
        let e = fit(
            &ds,
            &CausalConfig {
                threshold: h,
                ..tiny(5)
            },
            None,
            &mut NoProgress,
        )
        .err()
        .unwrap();
        assert!(one_line(&e).contains("threshold"));
    }
    // No team reward to assign.
    let mut flat = ds.clone();
    flat.team_reward.iter_mut().for_each(|v| *v = 0.0);
    let e = fit(&flat, &tiny(5), None, &mut NoProgress).err().unwrap();
    assert!(one_line(&e).contains("no team reward"), "{e}");
    // Individual supervision without individual rewards.
    let na = synth(SynthTask::Nonadditive, 500, 3, SYNTH_NOISE).unwrap();
    let cfg = CausalConfig {
        supervision: Supervision::Individual,
        ..tiny(5)
    };
    let e = fit(&na, &cfg, None, &mut NoProgress).err().unwrap();
    assert!(one_line(&e).contains("individual_rewards"), "{e}");
    // Non-finite loss: stops, names the kept checkpoint, which still loads.
    let mut huge = ds.clone();
    huge.team_reward
        .iter_mut()
        .enumerate()
        .for_each(|(k, v)| *v = if k % 2 == 0 { 3e38 } else { -3e38 });
    let dir = tmp("diverge");
    let e = fit(&huge, &tiny(30), Some(&dir), &mut NoProgress).err().unwrap();
    let s = one_line(&e);
    assert!(
        matches!(e, CausalError::Diverged(_)) && s.contains("non-finite") && s.contains("checkpoint"),
        "{s}"
    );
    let kept = CausalModel::load(&dir).unwrap();
    assert_eq!(kept.steps_done(), 0);
    std::fs::remove_dir_all(&dir).unwrap();
    // Checkpoint and dataset of other sizes.
    let r = fit(&ds, &tiny(5), None, &mut NoProgress).unwrap();
    let mut other = ds.clone();
    other.card.obs_dims = vec![6, 6, 5];
    let e = r.model.check_dataset(&other.card, "other").err().unwrap();
    assert!(
        matches!(e, CausalError::Mismatch(_)) && one_line(&e).contains("joint state 18"),
        "{e}"
    );
    let e = evaluate(
        &r.model,
        &r.masks,
        &DatasetTensors::of(&other),
        ("run", "other"),
        &tiny(5),
        &mut NoProgress,
    )
    .err()
    .unwrap();
    assert!(matches!(e, CausalError::Mismatch(_)), "{e}");
    // A dataset without true parents cannot be scored.
    let mut bare = ds.clone();
    bare.card.true_parents = None;
    let e = evaluate(
        &r.model,
        &r.masks,
        &DatasetTensors::of(&bare),
        ("run", "bare"),
        &tiny(5),
        &mut NoProgress,
    )
    .err()
    .unwrap();
    assert!(one_line(&e).contains("true_parents"), "{e}");
    // Mis-shaped batches.
    let s = Tensor::zeros([4, 17], (Kind::Float, Device::Cpu));
    let a = Tensor::zeros([4, 6], (Kind::Float, Device::Cpu));
    assert!(r.model.try_assign(&s, &a).is_err());
}

#[test]
fn bench_reports_positive_timings() {
    let _one = one_at_a_time();
    let cfg = CausalConfig {
        batch_size: 64,
        hidden: 32,
        mask_hidden: 32,
        ..CausalConfig::default()
    };
    let b = bench(&cfg, 1, 2).unwrap();
    assert!(b.step_ms > 0.0 && b.assign_ms > 0.0);
    assert!(b.line().contains("ms per training step"));
}
