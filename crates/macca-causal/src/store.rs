//! The causal model on disk: `model.safetensors` (weights and buffers),
//! `optim.safetensors` (Adam's state) and `model.json` (the sidecar: sizes,
//! configuration, feature names, step count and the digests of the two
//! tensor files, so that a kill between the renames is detected).

use std::path::{Path, PathBuf};

use macca_data::store::{sync_and_rename, temporary_for};
use macca_data::write_atomic;
use serde::{Deserialize, Serialize};
use tch::Tensor;

use crate::config::CausalConfig;
use crate::data::ModelDims;
use crate::model::CausalModel;
use crate::CausalError;

/// The weights file of a run.
pub const WEIGHTS_FILE: &str = "model.safetensors";
/// The optimiser's state (Adam moments and step count), beside the weights.
pub(crate) const OPTIM_FILE: &str = "optim.safetensors";
/// The JSON sidecar of the weights (dimensions, configuration, names).
pub const SIDECAR_FILE: &str = "model.json";
const SIDECAR_FORMAT: &str = "macca-causal-model";
const SIDECAR_VERSION: u32 = 1;

/// The JSON sidecar of a checkpoint.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Sidecar {
    format: String,
    version: u32,
    dims: ModelDims,
    config: CausalConfig,
    env: String,
    tier: String,
    state_features: Vec<String>,
    action_features: Vec<String>,
    steps_done: usize,
    /// Digests of the weights and optimiser files this sidecar was written with
    /// (absent in older runs): the three files are renamed one after another, and
    /// a kill in between must not pair new weights with an old step count.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    digests: Option<[String; 2]>,
}

/// `len:FNV-1a-64` of a file's bytes.
fn file_digest(path: &Path) -> Result<String, CausalError> {
    let bytes = std::fs::read(path).map_err(|e| CausalError::io(path, e))?;
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in &bytes {
        h = (h ^ b as u64).wrapping_mul(0x0100_0000_01b3);
    }
    Ok(format!("{}:{h:016x}", bytes.len()))
}

/// The digest of a run directory's weights file: what a learner run that starts
/// from the model records.
pub fn model_digest(dir: &Path) -> Result<String, CausalError> {
    file_digest(&dir.join(WEIGHTS_FILE))
}

impl CausalModel {
    /// Writes `dir/model.safetensors` and `dir/model.json` (each through a temporary file).
    pub fn save(&self, dir: &Path) -> Result<(), CausalError> {
        let path = dir.join(WEIGHTS_FILE);
        let tmp = temporary_for(&path);
        self.vs.save(&tmp).map_err(|e| CausalError::io(&path, e))?;
        let opath = dir.join(OPTIM_FILE);
        let otmp = temporary_for(&opath);
        Tensor::write_safetensors(&self.opt.state("adam"), &otmp).map_err(|e| CausalError::io(&opath, e))?;
        let digests = [file_digest(&tmp)?, file_digest(&otmp)?];
        sync_and_rename(&tmp, &path).map_err(|e| CausalError::io(&path, e))?;
        sync_and_rename(&otmp, &opath).map_err(|e| CausalError::io(&opath, e))?;
        let side = Sidecar {
            format: SIDECAR_FORMAT.into(),
            version: SIDECAR_VERSION,
            dims: self.dims,
            config: self.cfg.clone(),
            env: self.env.clone(),
            tier: self.tier.clone(),
            state_features: self.state_features.clone(),
            action_features: self.action_features.clone(),
            steps_done: self.steps_done,
            digests: Some(digests),
        };
        let mut text = serde_json::to_string_pretty(&side).expect("a sidecar serialises");
        text.push('\n');
        Ok(write_atomic(&dir.join(SIDECAR_FILE), text.as_bytes())?)
    }

    /// Loads a model written by [`CausalModel::save`] from directory `dir`
    /// (a run directory), with its optimiser state when the directory holds one.
    pub fn load(dir: &Path) -> Result<CausalModel, CausalError> {
        let side_p = dir.join(SIDECAR_FILE);
        let weights_p: PathBuf = dir.join(WEIGHTS_FILE);
        if !dir.is_dir() {
            return Err(CausalError::BadInput(format!(
                "{}: not a run directory (expected {SIDECAR_FILE} and {WEIGHTS_FILE} from 'macca causal fit')",
                dir.display()
            )));
        }
        let text = std::fs::read_to_string(&side_p).map_err(|e| {
            CausalError::BadInput(format!(
                "{}: {e} (a run directory holds {SIDECAR_FILE} and {WEIGHTS_FILE})",
                side_p.display()
            ))
        })?;
        let side: Sidecar = serde_json::from_str(&text)
            .map_err(|e| CausalError::BadInput(format!("{}: not a causal-model sidecar: {e}", side_p.display())))?;
        if side.format != SIDECAR_FORMAT || side.version != SIDECAR_VERSION {
            return Err(CausalError::BadInput(format!(
                "{}: expected format \"{SIDECAR_FORMAT}\" version {SIDECAR_VERSION}, got \"{}\" version {}",
                side_p.display(),
                side.format,
                side.version
            )));
        }
        if side.state_features.len() != side.dims.state_dim || side.action_features.len() != side.dims.action_dim {
            return Err(CausalError::Mismatch(format!(
                "{}: {} state and {} action feature names for {}",
                side_p.display(),
                side.state_features.len(),
                side.action_features.len(),
                side.dims.describe()
            )));
        }
        if !weights_p.is_file() {
            return Err(CausalError::BadInput(format!("{}: missing", weights_p.display())));
        }
        // A sidecar that describes more weights than the weights file holds is
        // refused before the model is built (and its memory taken): ψ_r's first
        // two layers alone hold (D_s + N)·H + H·H floats.
        let held = std::fs::metadata(&weights_p)
            .map_err(|e| CausalError::io(&weights_p, e))?
            .len();
        let (ds, n, h) = (
            side.dims.state_dim as u64,
            side.dims.n_agents as u64,
            side.config.hidden as u64,
        );
        let least = ds
            .checked_add(n)
            .and_then(|x| x.checked_mul(h))
            .and_then(|x| x.checked_add(h.checked_mul(h)?))
            .and_then(|x| x.checked_mul(4))
            .unwrap_or(u64::MAX);
        if least > held {
            return Err(CausalError::Mismatch(format!(
                "{}: describes a model of at least {least} bytes of weights ({}, hidden {h}); {} holds {held}",
                side_p.display(),
                side.dims.describe(),
                weights_p.display()
            )));
        }
        let mut m = CausalModel::new(side.dims, &side.config, side.state_features, side.action_features)
            .map_err(|e| CausalError::BadInput(format!("{}: {e}", side_p.display())))?;
        m.env = side.env;
        m.tier = side.tier;
        m.steps_done = side.steps_done;
        if let Some([w, o]) = &side.digests {
            let opath = dir.join(OPTIM_FILE);
            // The optimiser file is optional (a copied model may leave it out).
            for (p, want) in [(&weights_p, w), (&opath, o)] {
                if p.is_file() && file_digest(p)? != *want {
                    return Err(CausalError::Mismatch(format!(
                        "{}: not the file {} (step {}) was written with (interrupted while saving?)",
                        p.display(),
                        side_p.display(),
                        side.steps_done
                    )));
                }
            }
        }
        m.vs.load(&weights_p).map_err(|e| {
            let msg = e.to_string().replace('\n', " ");
            CausalError::Mismatch(format!(
                "{}: does not match {} ({}): {msg}",
                weights_p.display(),
                side_p.display(),
                side.dims.describe()
            ))
        })?;
        // The optimiser's state, when the run saved one (older runs: fresh Adam).
        let opath = dir.join(OPTIM_FILE);
        if opath.is_file() {
            let saved: std::collections::HashMap<String, Tensor> = Tensor::read_safetensors(&opath)
                .map_err(|e| CausalError::io(&opath, e))?
                .into_iter()
                .collect();
            tch::no_grad(|| {
                for (name, t) in m.opt.state("adam") {
                    match saved.get(&name) {
                        Some(s) if s.size() == t.size() => {
                            t.shallow_clone().copy_(s);
                        }
                        _ => {
                            return Err(CausalError::Mismatch(format!(
                                "{}: optimiser state '{name}' missing or mis-shaped",
                                opath.display()
                            )))
                        }
                    }
                }
                Ok(())
            })?;
        }
        Ok(m)
    }
}
