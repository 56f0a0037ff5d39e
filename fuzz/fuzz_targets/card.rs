//! Fuzz target `card`: see `macca_data::fuzzing::card`.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let _ = macca_data::fuzzing::card(data);
});
