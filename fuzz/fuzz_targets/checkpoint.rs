//! Fuzz target `checkpoint`: see `macca_sweep::fuzzing::checkpoint`.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let _ = macca_sweep::fuzzing::run("checkpoint", data);
});
