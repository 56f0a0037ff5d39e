//! Fuzz target `masks`: see `macca_sweep::fuzzing::masks`.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let _ = macca_sweep::fuzzing::run("masks", data);
});
