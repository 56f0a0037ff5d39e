//! The readers of a user's settings and run directories, as the fuzz targets
//! (`fuzz/`, cargo-fuzz; docs/reliability.md) and the test that replays their
//! committed corpora (`tests/fuzz_corpus.rs`) call them, beside
//! `macca_data::fuzzing` (the data files): each entry takes arbitrary bytes,
//! hands them to the readers the way `macca sweep`, `macca train --set` and a
//! resumed run would meet them, and says whether they were accepted. An error
//! is a correct answer; a panic, an abort, a hang or a huge allocation is the bug.

use macca_data::fuzzing::{scratch, write, write_parts};
use macca_data::Card;
use macca_learn::{Algo, Flags, RewardMode, TrainConfig};

use crate::grid::Grid;

/// The fuzz targets, by name (`fuzz/fuzz_targets/NAME.rs`, `fuzz/corpus/NAME/`).
pub const TARGETS: [&str; 7] = ["grid", "settings", "run", "results", "masks", "checkpoint", "causal"];

/// Runs target `name` on `data`; `None` for an unknown name.
pub fn run(name: &str, data: &[u8]) -> Option<bool> {
    Some(match name {
        "grid" => grid(data),
        "settings" => settings(data),
        "run" => run_dir(data),
        "results" => results(data),
        "masks" => masks(data),
        "checkpoint" => checkpoint(data),
        "causal" => causal(data),
        _ => return None,
    })
}

/// The cards settings are resolved against: a particle scenario's and a SMAC
/// map's (the continuous and the discrete learners' keys differ), parsed once.
fn cards() -> &'static [Card] {
    static CARDS: std::sync::OnceLock<Vec<Card>> = std::sync::OnceLock::new();
    CARDS.get_or_init(|| {
        [
            include_str!("../../../fuzz/seeds/card/cn-random.json"),
            include_str!("../../../fuzz/seeds/card/smac-3m-random.json"),
        ]
        .iter()
        .map(|t| Card::from_json(t, "card.json").expect("the committed seed cards parse"))
        .collect()
    })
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
            any |= TrainConfig::resolve(f, card, None, sets).is_ok();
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
/// `config.json`, `metrics.jsonl` and `summary.json` in one input
/// ([`macca_data::fuzzing::split_parts`]); read as the resume and the tables
/// read them.
pub fn run_dir(data: &[u8]) -> bool {
    let dir = scratch("run");
    let files = [
        macca_learn::records::CONFIG_FILE,
        macca_learn::records::METRICS_FILE,
        macca_learn::records::SUMMARY_FILE,
    ];
    write_parts(&dir, &files, data);
    let config = macca_learn::records::read_config(&dir).is_ok();
    let curve = macca_learn::records::read_curve(&dir).is_ok();
    let summary = macca_learn::records::read_summary(&dir).is_ok();
    config && curve && summary
}

/// A sweep's `results.jsonl`, read as a resumed sweep reads it (the runs it
/// lists already).
pub fn results(data: &[u8]) -> bool {
    let p = crate::pool::results_file(&scratch("results"));
    write(&p, data);
    !crate::pool::listed(&p).is_empty()
}

/// A causal fit's `masks.json`, read as `macca causal plot` and a run's report read it.
pub fn masks(data: &[u8]) -> bool {
    let dir = scratch("masks");
    write(&dir.join(macca_causal::fit_run::MASKS_FILE), data);
    macca_causal::MaskReport::load(&dir).is_ok()
}

/// A learner run's checkpoint, `checkpoint.safetensors` then its copy
/// `checkpoint.json` ([`macca_data::fuzzing::split_parts`]), read as a resumed run and `macca sweep
/// --status` read them (the tensors through libtorch's safetensors reader).
pub fn checkpoint(data: &[u8]) -> bool {
    let dir = scratch("checkpoint");
    let files = [
        macca_learn::records::CHECKPOINT_FILE,
        macca_learn::records::CHECKPOINT_META,
    ];
    write_parts(&dir, &files, data);
    let round = macca_learn::checkpoint::checkpoint_round(&dir);
    matches!(macca_learn::checkpoint::read_checkpoint(&dir), Ok(Some(_))) && round.is_some()
}

/// A fitted causal model's directory as `macca train --causal DIR` and
/// `macca causal assign` read it: `model.json` (its sidecar) after its length,
/// then `model.safetensors` ([`macca_data::fuzzing::split_parts`]).
pub fn causal(data: &[u8]) -> bool {
    let dir = scratch("causal");
    let files = [macca_causal::store::SIDECAR_FILE, macca_causal::store::WEIGHTS_FILE];
    write_parts(&dir, &files, data);
    macca_causal::fit_run::load_fitted(&dir).is_ok()
}
