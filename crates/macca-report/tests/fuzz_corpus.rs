//! Replays the curve record's fuzz inputs (`fuzz/seeds/record/`,
//! `fuzz/regressions/record/`) through the fuzzer's entry point
//! (`macca_report::fuzzing`), and checks that a small file cannot make the
//! reader allocate what it decompresses to.

use std::io::Write;

use macca_report::fuzzing;

#[test]
fn every_committed_record_fuzz_input_is_answered_without_a_panic() {
    let seeds = macca_data::fuzzing::committed_inputs("seeds", "record");
    assert!(!seeds.is_empty(), "fuzz/seeds/record/ is empty");
    for p in &seeds {
        let b = std::fs::read(p).unwrap();
        assert!(fuzzing::run("record", &b).unwrap(), "seed {} is refused", p.display());
        let _ = fuzzing::run("record", &b[..b.len() / 2]);
    }
    for p in macca_data::fuzzing::committed_inputs("regressions", "record") {
        let _ = fuzzing::run("record", &std::fs::read(&p).unwrap()).unwrap();
    }
    assert_eq!(fuzzing::run("nothing", b""), None);
}

/// 300 MB of zeros gzip to about 0.3 MB: the reader stops at its cap of
/// 256 MB with a one-line error instead of holding all of it.
#[test]
fn a_record_that_decompresses_past_the_cap_is_refused_in_one_line() {
    let mut gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::best());
    let zeros = vec![0u8; 1 << 20];
    for _ in 0..300 {
        gz.write_all(&zeros).unwrap();
    }
    let bomb = gz.finish().unwrap();
    assert!(bomb.len() < 1 << 20, "{} bytes", bomb.len());
    let d = std::env::temp_dir().join(format!("macca-record-bomb-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    let p = d.join("curves.json.gz");
    std::fs::write(&p, &bomb).unwrap();
    let e = macca_report::record::read(&p).unwrap_err().to_string();
    assert!(e.contains("decompresses past 256 MB") && !e.contains('\n'), "{e}");
    std::fs::remove_dir_all(&d).unwrap();
}
