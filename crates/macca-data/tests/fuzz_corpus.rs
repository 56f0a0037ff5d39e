//! Replays the fuzz targets' committed inputs (`fuzz/seeds/TARGET/`: valid
//! files the project writes; `fuzz/regressions/TARGET/`: every input a fuzzer
//! found that crashed, hung or over-allocated, fixed since) through the same
//! entry points the fuzzer calls (`macca_data::fuzzing`), so that `cargo test`
//! catches a regression without a fuzzer. Each must return, not panic.

use std::path::PathBuf;

use macca_data::fuzzing;

#[test]
fn every_committed_fuzz_input_is_answered_without_a_panic() {
    for t in fuzzing::TARGETS {
        let seeds = fuzzing::committed_inputs("seeds", t);
        assert!(!seeds.is_empty(), "fuzz/seeds/{t}/ is empty");
        // The seeds are files the project wrote: the reader takes at least one.
        let accepted = seeds
            .iter()
            .filter(|p| fuzzing::run(t, &std::fs::read(p).unwrap()).unwrap())
            .count();
        assert!(accepted > 0, "{t}: no seed is accepted");
        for p in fuzzing::committed_inputs("regressions", t) {
            let _ = fuzzing::run(t, &std::fs::read(&p).unwrap()).unwrap();
        }
    }
    assert_eq!(fuzzing::run("nothing", b""), None);
}

/// A header that claims more than the record holds is an error, not an
/// allocation of what it claims (found by reading the reader, before fuzzing).
#[test]
fn a_damaged_episode_header_is_an_error_not_a_16_gb_allocation() {
    // Outcome "won", then an observation array claimed at 2^32 floats, and nothing after.
    let mut rec = vec![1u8];
    rec.extend_from_slice(&(1u64 << 32).to_le_bytes());
    rec.extend_from_slice(&[0u8; 40]);
    let e = macca_data::smac::Episode::read_from(&mut rec.as_slice()).unwrap_err();
    assert!(e.to_string().contains("cut short: 0 of 17179869184 bytes"), "{e}");
}

/// The fuzzer's first find (`npy`, a timeout): a header whose dict opens a
/// hundred brackets kept the header parser busy for seconds; it is refused
/// before parsing, in one line.
#[test]
fn a_header_of_nested_brackets_is_refused_before_it_is_parsed() {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../fuzz/regressions/npy/nested-brackets-timeout");
    let e = macca_data::npy::read_npy_f32(&p, "nested.npy", "array")
        .unwrap_err()
        .to_string();
    assert!(e.contains("a plain dtype") && !e.contains('\n'), "{e}");
}

/// What the `h5` target found: a CFCQL file whose `obs` claims 4.5e15 steps
/// made the import allocate for them and abort; the shape is now checked
/// against the bytes the file stores, and refused in one line.
#[test]
fn an_h5_shape_beyond_what_the_file_stores_is_refused_before_allocating() {
    let src = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../fuzz/regressions/h5/shape-beyond-storage-oom");
    let dir = std::env::temp_dir().join(format!("macca-h5-regression-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join("3m_medium.h5");
    std::fs::copy(&src, &p).unwrap();
    let e = macca_data::cfcql::import_cfcql(&p, &Default::default())
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("array 'obs'") && e.contains("but the file stores 43920 bytes") && !e.contains('\n'),
        "{e}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}
