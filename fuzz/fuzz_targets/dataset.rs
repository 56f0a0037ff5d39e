//! Fuzz target `dataset`: see `macca_data::fuzzing::dataset`.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let _ = macca_data::fuzzing::dataset(data);
});
