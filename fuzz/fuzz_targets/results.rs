//! Fuzz target `results`: see `macca_sweep::fuzzing::results`.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let _ = macca_sweep::fuzzing::run("results", data);
});
