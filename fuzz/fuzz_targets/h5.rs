//! Fuzz target `h5`: see `macca_data::fuzzing::h5`.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let _ = macca_data::fuzzing::run("h5", data);
});
