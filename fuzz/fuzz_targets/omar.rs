//! Fuzz target `omar`: see `macca_data::fuzzing::omar`.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let _ = macca_data::fuzzing::run("omar", data);
});
