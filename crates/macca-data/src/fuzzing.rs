//! The readers of outside bytes, as the fuzz targets (`fuzz/`, run with
//! cargo-fuzz; docs/reliability.md) and the test that replays their committed
//! corpora (`tests/fuzz_corpus.rs`) call them: each entry takes arbitrary
//! bytes, hands them to one reader the way a file on disk would reach it, and
//! says whether the reader accepted them. An error is a correct answer; a
//! panic, an abort, a hang or a huge allocation is the bug.

use std::io::Write;
use std::path::PathBuf;

use crate::card::Card;
use crate::dataset::Dataset;

/// The fuzz targets, by name (`fuzz/fuzz_targets/NAME.rs`, `fuzz/corpus/NAME/`).
pub const TARGETS: [&str; 6] = ["dataset", "npy", "card", "episodes", "omar", "h5"];

/// Runs target `name` on `data`; `None` for an unknown name.
pub fn run(name: &str, data: &[u8]) -> Option<bool> {
    Some(match name {
        "dataset" => dataset(data),
        "npy" => npy(data),
        "card" => card(data),
        "episodes" => episodes(data),
        "omar" => omar(data),
        "h5" => h5(data),
        _ => return None,
    })
}

/// The committed inputs of fuzz target `target` (`fuzz/KIND/TARGET/`, KIND
/// `seeds` or `regressions`), sorted; none where the folder is absent.
pub fn committed_inputs(kind: &str, target: &str) -> Vec<PathBuf> {
    let d = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../fuzz")
        .join(kind)
        .join(target);
    let Ok(rd) = std::fs::read_dir(&d) else {
        return Vec::new();
    };
    let mut v: Vec<PathBuf> = rd
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_file())
        .collect();
    v.sort();
    v
}

/// A scratch directory of this process (and thread), made once.
pub fn scratch(what: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!(
        "macca-fuzz-{}-{:?}-{what}",
        std::process::id(),
        std::thread::current().id()
    ));
    std::fs::create_dir_all(&d).expect("the scratch directory");
    d
}

/// Writes `bytes` to scratch file `path`.
pub fn write(path: &std::path::Path, bytes: &[u8]) {
    let mut f = std::fs::File::create(path).expect("a scratch file");
    f.write_all(bytes).expect("a scratch file");
}

/// The two files of a dataset directory in one input ([`split_parts`]:
/// `card.json` after its length, then `data.npz`). Loaded as `macca train`
/// loads it (card, arrays, cross-checks).
pub fn dataset(data: &[u8]) -> bool {
    let dir = scratch("dataset");
    write_parts(&dir, &["card.json", "data.npz"], data);
    Dataset::load(&dir).is_ok()
}

/// Writes the parts of one input ([`split_parts`]) into `dir`, one file of
/// `files` each, in order.
pub fn write_parts(dir: &std::path::Path, files: &[&str], data: &[u8]) {
    for (name, part) in files.iter().zip(split_parts(data, files.len())) {
        write(&dir.join(name), part);
    }
}

/// The `k` files of one fuzz input: each but the last after its length (four
/// bytes, little-endian), the last the rest; a part cut short takes what is
/// there, and the parts after it are empty.
pub fn split_parts(data: &[u8], k: usize) -> Vec<&[u8]> {
    let mut rest = data;
    let mut parts = Vec::with_capacity(k);
    for _ in 1..k {
        let n = rest
            .get(..4)
            .map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as usize)
            .unwrap_or(0);
        rest = rest.get(4..).unwrap_or(&[]);
        let (part, tail) = rest.split_at(n.min(rest.len()));
        parts.push(part);
        rest = tail;
    }
    parts.push(rest);
    parts
}

/// Joins files into one input that [`split_parts`] takes apart (the seeds).
pub fn join_parts(parts: &[&[u8]]) -> Vec<u8> {
    let mut v = Vec::new();
    for (k, part) in parts.iter().enumerate() {
        if k + 1 < parts.len() {
            v.extend_from_slice(&(part.len() as u32).to_le_bytes());
        }
        v.extend_from_slice(part);
    }
    v
}

/// One `.npy` file, as the OMAR import reads its arrays.
pub fn npy(data: &[u8]) -> bool {
    let p = scratch("npy").join("array.npy");
    write(&p, data);
    crate::npy::read_npy_f32(&p, "array.npy", "array").is_ok()
}

/// `card.json` text, parsed and checked.
pub fn card(data: &[u8]) -> bool {
    let Ok(text) = std::str::from_utf8(data) else {
        return false;
    };
    Card::from_json(text, "card.json").is_ok_and(|c| c.check("card.json").is_ok())
}

/// Episode records, as a QMIX checkpoint's buffer and its episode log hold
/// them: read one after another to the end.
pub fn episodes(data: &[u8]) -> bool {
    let mut r = data;
    let mut all = true;
    while !r.is_empty() {
        if crate::smac::Episode::read_from(&mut r).is_err() {
            all = false;
            break;
        }
    }
    all
}

/// The files of a three-agent OMAR directory, in the order of an `omar` input.
pub const OMAR_FILES: [&str; 16] = [
    "obs_0.npy",
    "acs_0.npy",
    "rews_0.npy",
    "next_obs_0.npy",
    "dones_0.npy",
    "obs_1.npy",
    "acs_1.npy",
    "rews_1.npy",
    "next_obs_1.npy",
    "dones_1.npy",
    "obs_2.npy",
    "acs_2.npy",
    "rews_2.npy",
    "next_obs_2.npy",
    "dones_2.npy",
    crate::omar::EXPORT_NOTE,
];

/// An OMAR dataset directory ([`OMAR_FILES`], each part [`split_parts`] gives;
/// an empty part is a file that is not there), imported as `macca dataset
/// import --format omar` imports it: every array, the export note, and the
/// cross-checks between the agents' files.
pub fn omar(data: &[u8]) -> bool {
    let dir = scratch("omar");
    for (name, part) in OMAR_FILES.iter().zip(split_parts(data, OMAR_FILES.len())) {
        let p = dir.join(name);
        if part.is_empty() {
            let _ = std::fs::remove_file(&p);
        } else {
            write(&p, part);
        }
    }
    crate::omar::import_omar(&dir, &crate::omar::ImportOptions::default()).is_ok()
}

/// A CFCQL / MACCA SMAC `.h5` file, imported as `macca dataset import
/// --format cfcql` imports it (through the HDF5 C library), its map and tier
/// named by the file name as theirs are.
pub fn h5(data: &[u8]) -> bool {
    let p = scratch("h5").join("3m_medium.h5");
    write(&p, data);
    crate::cfcql::import_cfcql(&p, &crate::cfcql::CfcqlImport::default()).is_ok()
}
