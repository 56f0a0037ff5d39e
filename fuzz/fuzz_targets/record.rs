//! Fuzz target `record`: see `macca_report::fuzzing::record`.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let _ = macca_report::fuzzing::run("record", data);
});
