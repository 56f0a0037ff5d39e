//! The readers of a user's settings and run directories, as the fuzz targets
//! (`fuzz/`, cargo-fuzz; docs/reliability.md) and the test that replays their
//! committed corpora (`tests/fuzz_corpus.rs`) call them, beside
//! `macca_data::fuzzing` (the data files): each entry takes arbitrary bytes,
//! hands them to the readers the way `macca sweep`, `macca train --set` and a
//! resumed run would meet them, and says whether they were accepted. An error
//! is a correct answer; a panic, an abort, a hang or a huge allocation is the bug.

use macca_data::fuzzing::{scratch, write};
use macca_data::Card;
use macca_learn::{Algo, Flags, RewardMode, TrainConfig};

use crate::grid::Grid;

/// The fuzz targets, by name (`fuzz/fuzz_targets/NAME.rs`, `fuzz/corpus/NAME/`).
pub const TARGETS: [&str; 3] = ["grid", "settings", "run"];

/// Runs target `name` on `data`; `None` for an unknown name.
pub fn run(name: &str, data: &[u8]) -> Option<bool> {
    Some(match name {
        "grid" => grid(data),
        "settings" => settings(data),
        "run" => run_dir(data),
        _ => return None,
    })
}

/// The cards settings are resolved against: a particle scenario's and a SMAC
/// map's (the continuous and the discrete learners' keys differ).
fn cards() -> Vec<Card> {
    [
        include_str!("../../../fuzz/seeds/card/cn-random.json"),
        include_str!("../../../fuzz/seeds/card/smac-3m-random.json"),
    ]
    .iter()
    .map(|t| Card::from_json(t, "card.json").expect("the committed seed cards parse"))
    .collect()
}

/// Every algorithm and reward `--set` options are resolved for.
fn flag_sets() -> Vec<Flags> {
    let mut v = Vec::new();
    for a in Algo::ALL {
        for r in RewardMode::ALL {
            v.push(Flags::all(a, r, 0));
        }
    }
    v
}

/// Options resolved as `macca train` resolves them, against both cards and
/// every algorithm and reward; whether any combination took them.
fn resolve(sets: &[String]) -> bool {
    let mut any = false;
    for card in cards() {
        for f in flag_sets() {
            any |= TrainConfig::resolve(f, &card, None, sets).is_ok();
        }
    }
    any
}

/// A grid file, read as `macca sweep` reads it (its TOML, algorithms,
/// rewards and thread count), then each variant's options resolved as its
/// runs' would be (the datasets it names are not read).
pub fn grid(data: &[u8]) -> bool {
    let p = scratch("grid").join("grid.toml");
    write(&p, data);
    let Ok(g) = Grid::load(&p) else { return false };
    g.variants().iter().all(|(_, sets)| resolve(sets))
}

/// `--set KEY=VALUE` options, one per line, as `macca train` takes them.
pub fn settings(data: &[u8]) -> bool {
    let Ok(text) = std::str::from_utf8(data) else {
        return false;
    };
    let sets: Vec<String> = text.lines().map(str::to_string).collect();
    resolve(&sets)
}

/// A run directory a user hands back (to resume, to `macca table`): its
/// `config.json`, `metrics.jsonl` and `summary.json`, in one input as three
/// parts, each after its length (four bytes, little-endian); read as the
/// resume and the tables read them.
pub fn run_dir(data: &[u8]) -> bool {
    let mut rest = data;
    let dir = scratch("run");
    for name in [
        macca_learn::records::CONFIG_FILE,
        macca_learn::records::METRICS_FILE,
        macca_learn::records::SUMMARY_FILE,
    ] {
        let n = rest
            .get(..4)
            .map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as usize)
            .unwrap_or(0);
        rest = rest.get(4..).unwrap_or(&[]);
        let (part, tail) = rest.split_at(n.min(rest.len()));
        write(&dir.join(name), part);
        rest = tail;
    }
    let config = macca_learn::records::read_config(&dir).is_ok();
    let curve = macca_learn::records::read_curve(&dir).is_ok();
    let summary = macca_learn::records::read_summary(&dir).is_ok();
    config && curve && summary
}

/// Joins a run directory's three files into one [`run_dir`] input (the seeds).
pub fn run_input(config: &[u8], metrics: &[u8], summary: &[u8]) -> Vec<u8> {
    let mut v = Vec::new();
    for part in [config, metrics, summary] {
        v.extend_from_slice(&(part.len() as u32).to_le_bytes());
        v.extend_from_slice(part);
    }
    v
}
