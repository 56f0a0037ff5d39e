//! Replays the settings and run-directory fuzz targets' committed inputs
//! (`fuzz/seeds/TARGET/`: files the project wrote or reads; `fuzz/regressions/TARGET/`:
//! what a fuzzer found, fixed since) through the entry points the fuzzer calls
//! (`macca_sweep::fuzzing`), so that `cargo test` catches a regression without
//! a fuzzer. Each must return, not panic.

use macca_sweep::fuzzing;

#[test]
fn every_committed_settings_fuzz_input_is_answered_without_a_panic() {
    for t in fuzzing::TARGETS {
        let seeds = macca_data::fuzzing::committed_inputs("seeds", t);
        assert!(!seeds.is_empty(), "fuzz/seeds/{t}/ is empty");
        for p in &seeds {
            assert!(
                fuzzing::run(t, &std::fs::read(p).unwrap()).unwrap(),
                "{t}: seed {} is refused",
                p.display()
            );
        }
        for p in macca_data::fuzzing::committed_inputs("regressions", t) {
            let _ = fuzzing::run(t, &std::fs::read(&p).unwrap()).unwrap();
        }
    }
    assert_eq!(fuzzing::run("nothing", b""), None);
    // A damaged seed is an answer, not a panic: each seed cut in half.
    for t in fuzzing::TARGETS {
        for p in macca_data::fuzzing::committed_inputs("seeds", t) {
            let b = std::fs::read(&p).unwrap();
            let _ = fuzzing::run(t, &b[..b.len() / 2]);
        }
    }
}

/// What the `causal` target found: a sidecar whose joint-action width was not
/// its agent count times one agent's action size made the model's
/// construction index past a slice (a panic); such a sidecar is now refused.
#[test]
fn a_causal_sidecar_whose_action_dims_disagree_is_refused() {
    let p = macca_data::fuzzing::committed_inputs("regressions", "causal");
    assert!(!p.is_empty());
    for p in p {
        assert!(
            !fuzzing::run("causal", &std::fs::read(&p).unwrap()).unwrap(),
            "{}",
            p.display()
        );
    }
}
