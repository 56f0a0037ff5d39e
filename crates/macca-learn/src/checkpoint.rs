//! A learner run's checkpoint: one file, `checkpoint.safetensors`, renamed into
//! place once complete: the learner's tensors, the round, the meta (its text as
//! a byte tensor; `checkpoint.json` is a copy to read) and, for TCPA, the causal
//! model with its optimiser. A kill at any moment leaves either the old
//! checkpoint or the new one.

use std::path::Path;

use macca_data::store::write_atomic_with;
use macca_data::write_atomic;
use macca_nn::checkpoint::{self, Checkpoint};
use serde::{Deserialize, Serialize};
use tch::Tensor;

use crate::learner::OfflineLearner;
use crate::plumbing::Terms;
use crate::records::{EvalRow, CAUSAL_DIR, CHECKPOINT_FILE, CHECKPOINT_META};
use crate::rewards::RewardSource;
use crate::LearnError;

/// The entry of the checkpoint tensors that holds their round.
const ROUND_TENSOR: &str = "checkpoint.round";

/// What a checkpoint records beside the tensors.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct CheckpointMeta {
    pub round: usize,
    pub curve: Vec<EvalRow>,
    pub seconds: f64,
    /// The loss terms of the round before the checkpoint and the causal model's
    /// loss sum and count since the last evaluation: what the next evaluation
    /// row reports (absent in checkpoints written before they were kept).
    #[serde(default)]
    pub last_terms: Option<Terms>,
    #[serde(default)]
    pub causal_mse: Option<(f64, usize)>,
    /// Transitions the batches held so far (the SMAC maps' budget; absent, 0,
    /// on the particle scenarios and in checkpoints written before it).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub consumed: usize,
}

fn is_zero(n: &usize) -> bool {
    *n == 0
}

/// The prefix of the causal model's tensors in a TCPA run's checkpoint.
pub(crate) const CAUSAL_PREFIX: &str = "causal";

/// Writes the checkpoint as one file, renamed into place once complete: the
/// learner's tensors, its round and `checkpoint.json`'s text as tensors, and (TCPA)
/// the causal model's. A kill at any moment leaves either the old checkpoint or
/// the new one. `checkpoint.json` and `causal/` are then written as copies to read.
pub(crate) fn save_checkpoint(
    dir: &Path,
    learner: &impl OfflineLearner,
    src: &RewardSource,
    meta: &CheckpointMeta,
) -> Result<(), LearnError> {
    let mut state = learner.state();
    let text = serde_json::to_string(meta).expect("checkpoint meta serialises");
    state.push((ROUND_TENSOR.to_string(), Tensor::from_slice(&[meta.round as i64])));
    if let Some(m) = src.trained_model() {
        state.extend(m.state(CAUSAL_PREFIX));
    }
    write_atomic_with(&dir.join(CHECKPOINT_FILE), |tmp| {
        checkpoint::write_meta_bytes(tmp, &state, text.as_bytes())
    })?;
    write_atomic(&dir.join(CHECKPOINT_META), text.as_bytes())?;
    if let Some(m) = src.model() {
        let cd = dir.join(CAUSAL_DIR);
        std::fs::create_dir_all(&cd).map_err(|e| LearnError::io(&cd, e))?;
        m.save(&cd)?;
    }
    Ok(())
}

/// A checkpoint read back: its meta and every tensor but the round and meta entries.
pub struct SavedCheckpoint {
    pub meta: CheckpointMeta,
    pub file: Checkpoint,
}

impl SavedCheckpoint {
    /// Whether the causal model is in the file (checkpoints before it was kept there
    /// left it in `causal/` only).
    pub(crate) fn has_causal(&self) -> bool {
        self.file.tensors.contains_key(&format!("{CAUSAL_PREFIX}.steps_done"))
    }
}

/// Reads the checkpoint of `dir`; `None` when there is none to resume from.
pub fn read_checkpoint(dir: &Path) -> Result<Option<SavedCheckpoint>, LearnError> {
    let path = dir.join(CHECKPOINT_FILE);
    let meta_p = dir.join(CHECKPOINT_META);
    if !path.is_file() {
        if meta_p.is_file() {
            return Err(LearnError::Mismatch(format!(
                "{}: missing, though {} is there; rerun with --fresh",
                path.display(),
                meta_p.display()
            )));
        }
        return Ok(None);
    }
    let mut file = Checkpoint::read(&path, &[]).map_err(|e| LearnError::Mismatch(e.to_string()))?;
    let round = file.tensors.remove(ROUND_TENSOR);
    let meta = match file.has_meta() {
        true => file
            .meta::<CheckpointMeta>("a learner run's checkpoint")
            .map_err(|e| LearnError::Mismatch(e.to_string()))?,
        // Checkpoints written before the meta was kept in the file: checkpoint.json,
        // checked against the round the tensors hold (when they hold it).
        false => {
            if !meta_p.is_file() {
                // The first checkpoint, killed between its two renames: start afresh.
                return Ok(None);
            }
            let text = std::fs::read_to_string(&meta_p).map_err(|e| LearnError::io(&meta_p, e))?;
            let meta: CheckpointMeta = serde_json::from_str(&text)
                .map_err(|e| LearnError::BadInput(format!("{}: not a macca checkpoint: {e}", meta_p.display())))?;
            if let Some(r) = round {
                let r = i64::try_from(&r).unwrap_or(-1);
                if r != meta.round as i64 {
                    return Err(LearnError::Mismatch(format!(
                        "{}: tensors of round {r} but {} says round {} (interrupted while saving); rerun with --fresh",
                        path.display(),
                        meta_p.display(),
                        meta.round
                    )));
                }
            }
            meta
        }
    };
    Ok(Some(SavedCheckpoint { meta, file }))
}

/// The round of the checkpoint in run directory `dir`, if it has one: read from
/// the checkpoint file's meta entry alone (through the safetensors header), or,
/// for checkpoints of the older format, from `checkpoint.json`.
pub fn checkpoint_round(dir: &Path) -> Option<usize> {
    let from_file = || checkpoint::read_meta::<CheckpointMeta>(&dir.join(CHECKPOINT_FILE)).map(|m| m.round);
    from_file().or_else(|| {
        let text = std::fs::read_to_string(dir.join(CHECKPOINT_META)).ok()?;
        serde_json::from_str::<CheckpointMeta>(&text).ok().map(|m| m.round)
    })
}

/// Loads the learner's tensors of `saved` into `learner`.
pub(crate) fn load_learner(saved: &SavedCheckpoint, learner: &impl OfflineLearner) -> Result<(), LearnError> {
    let path = &saved.file.path;
    let prefix = format!("{CAUSAL_PREFIX}.");
    let own = saved.file.tensors.keys().filter(|k| !k.starts_with(&prefix)).count();
    let state = learner.state();
    if own != state.len() {
        return Err(LearnError::Mismatch(format!(
            "{}: holds {own} learner tensors, the configured learner has {}",
            path.display(),
            state.len()
        )));
    }
    saved
        .file
        .load_into(&state, "learner")
        .map_err(|e| LearnError::Mismatch(e.to_string()))
}
