//! Fuzz target `causal`: see `macca_sweep::fuzzing::causal`.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let _ = macca_sweep::fuzzing::run("causal", data);
});
