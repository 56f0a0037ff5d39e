//! The reader of the results' compact curve records (`curves.json.gz`), as
//! its fuzz target (`fuzz/fuzz_targets/record.rs`; docs/reliability.md) and
//! the test that replays its committed inputs call it: arbitrary bytes,
//! written where `macca table` would read a record, and whether it was
//! accepted. An error is a correct answer; a panic, an abort, a hang or a
//! huge allocation is the bug.

use macca_data::fuzzing::{scratch, write};

/// Runs target `name` on `data`; `None` for an unknown name.
pub fn run(name: &str, data: &[u8]) -> Option<bool> {
    (name == "record").then(|| record(data))
}

/// A curve record, read as `macca table --record` reads it.
pub fn record(data: &[u8]) -> bool {
    let p = scratch("record").join("curves.json.gz");
    write(&p, data);
    crate::record::read(&p).is_ok()
}
