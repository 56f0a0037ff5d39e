//! Fuzz target `run`: see `macca_sweep::fuzzing::run_dir`.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let _ = macca_sweep::fuzzing::run("run", data);
});
