//! Fuzz target `grid`: see `macca_sweep::fuzzing::grid`.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let _ = macca_sweep::fuzzing::run("grid", data);
});
