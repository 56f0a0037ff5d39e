//! Fuzz target `episodes`: see `macca_data::fuzzing::episodes`.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let _ = macca_data::fuzzing::episodes(data);
});
