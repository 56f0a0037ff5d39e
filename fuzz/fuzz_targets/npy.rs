//! Fuzz target `npy`: see `macca_data::fuzzing::npy`.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let _ = macca_data::fuzzing::npy(data);
});
