//! The ground-truth benchmark on small versions of the shipped synthetic tasks:
//! union F1 >= 0.95 and per-agent reward MSE within 2x of the true-parents
//! regression (team-reward MSE for the non-additive task).

use std::sync::Mutex;

use macca_causal::{evaluate, fit, synth, CausalConfig, NoProgress, SynthTask, SYNTH_NOISE};

/// libtorch's random generator is global: one fit at a time keeps every
/// result reproducible.
static SERIAL: Mutex<()> = Mutex::new(());

/// The synthetic defaults at a test size: psi_r and psi_g 128 wide, 2,500
/// steps of 256 transitions (the reference gets the same).
fn small() -> CausalConfig {
    CausalConfig {
        steps: 2500,
        batch_size: 256,
        hidden: 128,
        mask_hidden: 128,
        ..CausalConfig::for_tier("synthetic")
    }
}

fn check(task: SynthTask) {
    let _one = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    macca_causal::set_threads(1);
    let ds = synth(task, 10_000, 0, SYNTH_NOISE).unwrap();
    let cfg = small();
    let r = fit(&ds, &cfg, None, &mut NoProgress).unwrap();
    let e = evaluate(&r.model, &r.masks, &ds, ("run", "synth"), &cfg, &mut NoProgress).unwrap();
    eprintln!(
        "{}: {} ratio {:.3} reference {:.5}",
        task.name(),
        e.summary_line(),
        e.ratio,
        e.reference_mse
    );
    assert!(e.union.f1 >= 0.95, "{}: union F1 {}", task.name(), e.union.f1);
    assert!(
        e.per_agent_mse <= 2.0 * e.reference_mse,
        "{}: mse {} vs reference {}",
        task.name(),
        e.per_agent_mse,
        e.reference_mse
    );
    assert!(e.targets_met);
    assert_eq!(e.mse_basis, if task.additive() { "individual" } else { "team" });
    let line = e.summary_line();
    assert!(line.starts_with("union-f1 ") && line.contains(" precision ") && line.contains(" per-agent-mse "));
}

#[test]
fn linear_task_meets_the_targets() {
    check(SynthTask::Linear);
}

#[test]
fn nonlinear_task_meets_the_targets() {
    check(SynthTask::Nonlinear);
}

#[test]
fn interaction_task_meets_the_targets() {
    check(SynthTask::Interaction);
}

#[test]
fn nonadditive_task_meets_the_targets() {
    check(SynthTask::Nonadditive);
}
