//! Fuzz target `settings`: see `macca_sweep::fuzzing::settings`.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let _ = macca_sweep::fuzzing::run("settings", data);
});
