//! Training the causal model on a dataset: checkpoints, `metrics.jsonl`, and
//! the run's `masks.json`.
//!
//! A run directory holds `model.safetensors` and `model.json` (the last
//! checkpoint and its sidecar), `metrics.jsonl` (one JSON object every
//! `log_every` steps) and, at the end, `masks.json` ([`MaskReport`]).

use std::io::Write;
use std::path::Path;
use std::time::Instant;

use macca_data::Dataset;
use serde::{Deserialize, Serialize};
use tch::{Device, Kind, Tensor};

use crate::config::{CausalConfig, Graph, Supervision};
use crate::data::Prepared;
use crate::model::{CausalModel, StepMetrics, WEIGHTS_FILE};
use crate::{write_atomic, CausalError};

/// The masks file of a run.
pub const MASKS_FILE: &str = "masks.json";
/// The metrics file of a run.
pub const METRICS_FILE: &str = "metrics.jsonl";

/// Receives training progress.
pub trait FitProgress {
    /// After every `log_every` steps (and the last).
    fn step(&mut self, _m: &StepMetrics, _total: usize) {}
    /// A phase message (e.g. "computing the masks over the dataset").
    fn note(&mut self, _msg: &str) {}
    /// Asked after each checkpoint of a run directory: true stops the fit there
    /// with [`CausalError::Interrupted`] (time-boxed jobs; [`resume_fit`] continues).
    fn stop_after_checkpoint(&mut self, _step: usize) -> bool {
        false
    }
}

/// Progress that goes nowhere.
pub struct NoProgress;
impl FitProgress for NoProgress {}

/// Per-agent masks: soft means over the dataset and their binarisation (`>= h`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MaskMatrix {
    /// `[N][D]` mean soft masks.
    pub soft: Vec<Vec<f64>>,
    /// `[N][D]` 1 where the mean soft mask is `>= threshold`.
    pub binary: Vec<Vec<u8>>,
}

impl MaskMatrix {
    /// Mean soft masks `soft` binarised at threshold `h`.
    pub fn new(soft: Vec<Vec<f64>>, h: f64) -> MaskMatrix {
        let binary = soft
            .iter()
            .map(|r| r.iter().map(|&v| u8::from(v >= h)).collect())
            .collect();
        MaskMatrix { soft, binary }
    }
}

/// Mean soft masks at one point of training.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Snapshot {
    pub step: usize,
    pub state_to_reward: Vec<Vec<f64>>,
    pub action_to_reward: Vec<Vec<f64>>,
    pub rho_sr: f64,
    pub rho_ar: f64,
}

/// `masks.json`: the learned causal structure of a run and its reward errors.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MaskReport {
    /// `h`.
    pub threshold: f64,
    pub graph: Graph,
    pub h_clip: bool,
    pub supervision: Supervision,
    pub env: String,
    pub tier: String,
    /// Training steps done.
    pub steps: usize,
    /// Transitions the means and errors are over.
    pub rows: usize,
    pub state_features: Vec<String>,
    pub action_features: Vec<String>,
    pub state_to_reward: MaskMatrix,
    pub action_to_reward: MaskMatrix,
    /// Density rate of the state masks inference uses (per row, over the
    /// allowed entries: [`crate::model::MaskStats`]).
    pub rho_sr: f64,
    /// Density rate of the action masks inference uses.
    pub rho_ar: f64,
    /// Mean of `(R_t - sum_i r_hat^i_t)^2` over the dataset (inference masks).
    pub team_mse: f64,
    /// Per agent, mean of `(r_hat^i_t - r^i_t)^2` (datasets with individual rewards).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub individual_mse: Option<Vec<f64>>,
    /// Per agent, mean of `|r_hat^i_t - r^i_t|`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub individual_mae: Option<Vec<f64>>,
    /// Mean soft masks over training (on `snapshot_rows` evenly spaced transitions).
    pub snapshots: Vec<Snapshot>,
}

impl MaskReport {
    /// Reads `masks.json` of run `dir`.
    pub fn load(dir: &Path) -> Result<MaskReport, CausalError> {
        let p = dir.join(MASKS_FILE);
        let text = std::fs::read_to_string(&p).map_err(|e| {
            CausalError::BadInput(format!(
                "{}: {e} (written by 'macca causal fit' when training ends)",
                p.display()
            ))
        })?;
        serde_json::from_str(&text)
            .map_err(|e| CausalError::BadInput(format!("{}: not a masks file: {e}", p.display())))
    }
}

/// What [`fit`] returns.
pub struct FitResult {
    pub model: CausalModel,
    pub masks: MaskReport,
    /// The last step's figures.
    pub last: StepMetrics,
    /// Seconds of the training loop.
    pub train_seconds: f64,
}

fn to_vec(t: &Tensor) -> Vec<f64> {
    Vec::<f64>::try_from(t.to_kind(Kind::Double).reshape([-1])).unwrap_or_default()
}

fn snapshot(model: &CausalModel, s: &Tensor, a: &Tensor) -> Result<Snapshot, CausalError> {
    let m = model.mask_stats(s, a)?;
    Ok(Snapshot {
        step: model.steps_done(),
        rho_sr: m.rho_sr,
        rho_ar: m.rho_ar,
        state_to_reward: m.state,
        action_to_reward: m.action,
    })
}

/// Reward errors of `model` on `data`: team MSE, and per-agent MSE and MAE
/// against the true individual rewards when present.
pub fn reward_errors(model: &CausalModel, data: &Prepared) -> Result<(f64, Option<(Vec<f64>, Vec<f64>)>), CausalError> {
    let r = model.assign_all(&data.state, &data.action)?.to_kind(Kind::Double);
    let team = data.team.to_kind(Kind::Double);
    let team_mse = f64::try_from(
        (team - r.sum_dim_intlist(1, false, Kind::Double))
            .square()
            .mean(Kind::Double),
    )
    .unwrap_or(f64::NAN);
    let ind = data.individual.as_ref().map(|truth| {
        let d = &r - truth.to_kind(Kind::Double);
        (
            to_vec(&d.square().mean_dim(0, false, Kind::Double)),
            to_vec(&d.abs().mean_dim(0, false, Kind::Double)),
        )
    });
    Ok((team_mse, ind))
}

/// The mask report of a trained model over all of `data`.
pub fn mask_report(model: &CausalModel, data: &Prepared, snapshots: Vec<Snapshot>) -> Result<MaskReport, CausalError> {
    let h = model.cfg.threshold;
    let m = model.mask_stats(&data.state, &data.action)?;
    let (s, a) = (MaskMatrix::new(m.state, h), MaskMatrix::new(m.action, h));
    let (team_mse, ind) = reward_errors(model, data)?;
    let (env, tier) = model.origin();
    Ok(MaskReport {
        threshold: h,
        graph: model.cfg.graph,
        h_clip: model.cfg.h_clip,
        supervision: model.cfg.supervision,
        env: env.to_string(),
        tier: tier.to_string(),
        steps: model.steps_done(),
        rows: data.len(),
        state_features: model.state_features.clone(),
        action_features: model.action_features.clone(),
        rho_sr: m.rho_sr,
        rho_ar: m.rho_ar,
        state_to_reward: s,
        action_to_reward: a,
        team_mse,
        individual_mse: ind.as_ref().map(|(m, _)| m.clone()),
        individual_mae: ind.map(|(_, m)| m),
        snapshots,
    })
}

/// Where a fit with a run directory stands at its last checkpoint (in the
/// checkpoint file; in fits before it, `fit-state.json`, written before the
/// model's files, so it may be one checkpoint ahead of them after a kill, and
/// [`resume_fit`] then follows the model).
#[derive(Clone, Debug, Serialize, Deserialize)]
struct FitState {
    step: usize,
    seconds: f64,
    snapshots: Vec<Snapshot>,
    last: StepMetrics,
}

/// What step `k` of a fit with seed `seed` draws from: its own stream, apart from
/// the learner rounds' (a TCB run's causal step `k` and round `k` share the seed).
fn seed_fit_step(seed: u64, k: usize) {
    macca_nn::seed_step(seed ^ 0xCA05_A1F1_7000_0000, k);
}

/// The resume state of a run (a copy to read of what the checkpoint file holds).
pub const FIT_STATE_FILE: &str = "fit-state.json";
/// The fit's checkpoint: the model's tensors, its optimiser's and the fit state,
/// in one file renamed into place once complete, so that a kill at any moment
/// leaves the old checkpoint or the new one.
pub const FIT_CHECKPOINT_FILE: &str = "fit-checkpoint.safetensors";
/// The files of a fit's run directory that are written through temporary files
/// (the model's weights and optimiser state as `.model.tmp-PID.safetensors`, `.optim.tmp-…`).
pub const RUN_FILES: [&str; 8] = [
    FIT_CHECKPOINT_FILE,
    FIT_STATE_FILE,
    METRICS_FILE,
    MASKS_FILE,
    "model",
    "optim",
    "model.json",
    "config.toml",
];
/// The entry of the checkpoint file that holds [`FitMeta`] as JSON bytes.
const FIT_META_TENSOR: &str = "fit.meta";
/// The prefix of the model's tensors in the checkpoint file.
const MODEL_PREFIX: &str = "causal";

/// What the checkpoint file records beside the tensors.
#[derive(Clone, Debug, Serialize, Deserialize)]
struct FitMeta {
    state: FitState,
    config: CausalConfig,
    env: String,
    tier: String,
    /// libtorch's thread count (the numbers are reproducible for a fixed count).
    threads: usize,
}

/// Writes the checkpoint file of `dir` (see [`FIT_CHECKPOINT_FILE`]).
fn write_checkpoint(dir: &Path, model: &CausalModel, state: &FitState) -> Result<(), CausalError> {
    let (env, tier) = model.origin();
    let meta = FitMeta {
        state: state.clone(),
        config: model.cfg.clone(),
        env: env.to_string(),
        tier: tier.to_string(),
        threads: tch::get_num_threads().max(1) as usize,
    };
    let text = serde_json::to_string(&meta).expect("fit meta serialises");
    let mut tensors = model.state(MODEL_PREFIX);
    tensors.push((FIT_META_TENSOR.to_string(), Tensor::from_slice(text.as_bytes())));
    let path = dir.join(FIT_CHECKPOINT_FILE);
    let tmp = dir.join(format!(".{FIT_CHECKPOINT_FILE}.tmp-{}", std::process::id()));
    Tensor::write_safetensors(&tensors, &tmp).map_err(|e| CausalError::io(&path, e))?;
    macca_envs::io::sync_and_rename(&tmp, &path).map_err(|e| CausalError::io(&path, e))
}

/// Refuses the checkpoint in `out` unless it was written with configuration `cfg`
/// for a dataset of `ds`'s env and tier (`saved` and `origin` are what it records).
fn check_origin(
    out: &Path,
    saved: &CausalConfig,
    origin: (&str, &str),
    ds: &Dataset,
    cfg: &CausalConfig,
) -> Result<(), CausalError> {
    if saved != cfg || origin != (ds.card.env.as_str(), ds.card.tier.as_str()) {
        return Err(CausalError::Mismatch(format!(
            "{}: the checkpoint is from another configuration or dataset than this fit; use another --out or \
             --overwrite",
            out.display()
        )));
    }
    Ok(())
}

/// Reads the checkpoint file of `out` into a model built for `ds` / `data` with
/// `cfg`, refusing one of another configuration or dataset.
fn read_checkpoint(
    out: &Path,
    ds: &Dataset,
    data: &Prepared,
    cfg: &CausalConfig,
) -> Result<(CausalModel, FitState), CausalError> {
    let path = out.join(FIT_CHECKPOINT_FILE);
    let tensors: std::collections::HashMap<String, Tensor> = Tensor::read_safetensors(&path)
        .map_err(|e| CausalError::io(&path, e))?
        .into_iter()
        .collect();
    let meta_t = tensors
        .get(FIT_META_TENSOR)
        .ok_or_else(|| CausalError::Mismatch(format!("{}: tensor '{FIT_META_TENSOR}' missing", path.display())))?;
    let bytes = Vec::<u8>::try_from(meta_t).map_err(|e| CausalError::io(&path, e))?;
    let meta: FitMeta = serde_json::from_slice(&bytes)
        .map_err(|e| CausalError::Mismatch(format!("{}: tensor '{FIT_META_TENSOR}': {e}", path.display())))?;
    check_origin(out, &meta.config, (&meta.env, &meta.tier), ds, cfg)?;
    let now = tch::get_num_threads().max(1) as usize;
    if meta.threads != now {
        return Err(CausalError::Mismatch(format!(
            "{}: field threads: the fit was started with {} libtorch thread(s) and would resume with {now}, \
             which changes its numbers; resume with --threads {}, or use --overwrite",
            path.display(),
            meta.threads,
            meta.threads
        )));
    }
    let mut model = CausalModel::for_dataset(&ds.card, data, cfg)?;
    model.restore_state(MODEL_PREFIX, &tensors, &path)?;
    if model.steps_done() != meta.state.step || meta.state.step > cfg.steps {
        return Err(CausalError::Mismatch(format!(
            "{}: the model is at step {} and the fit state at step {} (of {}); use --overwrite",
            path.display(),
            model.steps_done(),
            meta.state.step,
            cfg.steps
        )));
    }
    Ok((model, meta.state))
}

/// Trains a causal model on `ds` for `cfg.steps` steps of `cfg.batch_size`
/// transitions drawn uniformly with replacement (step `k` draws from the
/// generator seeded by `cfg.seed` and `k`). With `out`, writes the run there: a
/// checkpoint at step 0, every `checkpoint_every` steps and at the end,
/// `metrics.jsonl`, and `masks.json`. A non-finite loss stops training with
/// [`CausalError::Diverged`]; the last good checkpoint stays in `out`.
pub fn fit(
    ds: &Dataset,
    cfg: &CausalConfig,
    out: Option<&Path>,
    progress: &mut dyn FitProgress,
) -> Result<FitResult, CausalError> {
    cfg.validate()?;
    let data = Prepared::new(ds)?;
    let model = CausalModel::for_dataset(&ds.card, &data, cfg)?;
    let metrics = match out {
        Some(dir) => {
            std::fs::create_dir_all(dir).map_err(|e| CausalError::io(dir, e))?;
            // An older unfinished fit there is no longer resumable once its metrics go.
            for f in [FIT_CHECKPOINT_FILE, FIT_STATE_FILE] {
                match std::fs::remove_file(dir.join(f)) {
                    Err(e) if e.kind() != std::io::ErrorKind::NotFound => return Err(CausalError::io(&dir.join(f), e)),
                    _ => {}
                }
            }
            let p = dir.join(METRICS_FILE);
            Some(std::io::BufWriter::new(
                std::fs::File::create(&p).map_err(|e| CausalError::io(&p, e))?,
            ))
        }
        None => None,
    };
    run_steps(&data, cfg, model, out, metrics, None, progress)
}

/// Whether run directory `dir` holds an unfinished fit that [`resume_fit`] can continue.
pub fn resumable(dir: &Path) -> bool {
    (dir.join(FIT_CHECKPOINT_FILE).is_file() || dir.join(FIT_STATE_FILE).is_file()) && !dir.join(MASKS_FILE).is_file()
}

/// Continues the fit in run directory `out` from its last checkpoint, to the
/// numbers the uninterrupted fit gives. The checkpoint must be of configuration
/// `cfg` and of a dataset shaped like `ds`.
pub fn resume_fit(
    ds: &Dataset,
    cfg: &CausalConfig,
    out: &Path,
    progress: &mut dyn FitProgress,
) -> Result<FitResult, CausalError> {
    cfg.validate()?;
    let data = Prepared::new(ds)?;
    let (model, state) = if out.join(FIT_CHECKPOINT_FILE).is_file() {
        macca_envs::io::remove_stale_temporaries(out, &RUN_FILES);
        read_checkpoint(out, ds, &data, cfg)?
    } else {
        read_split_checkpoint(out, ds, cfg)?
    };
    resume_from(&data, cfg, out, model, state, progress)
}

/// The checkpoint of fits written before the checkpoint file: `fit-state.json`
/// and the model's files, checked against each other.
fn read_split_checkpoint(out: &Path, ds: &Dataset, cfg: &CausalConfig) -> Result<(CausalModel, FitState), CausalError> {
    let sp = out.join(FIT_STATE_FILE);
    let text = std::fs::read_to_string(&sp).map_err(|e| CausalError::io(&sp, e))?;
    let state: FitState = serde_json::from_str(&text)
        .map_err(|e| CausalError::BadInput(format!("{}: not a fit state: {e}", sp.display())))?;
    let model = CausalModel::load(out)?;
    model.check_dataset(&ds.card, &ds.card.env)?;
    check_origin(out, &model.cfg, model.origin(), ds, cfg)?;
    // The fit state is written before the model at each checkpoint, so a kill
    // between the two leaves the state one checkpoint ahead: resume from the model.
    let at = model.steps_done();
    if at > state.step || state.step > cfg.steps {
        return Err(CausalError::Mismatch(format!(
            "{}: step {} but the model's checkpoint is at step {at}; use --overwrite",
            sp.display(),
            state.step,
        )));
    }
    let mut state = state;
    state.snapshots.retain(|sn| sn.step <= at);
    state.step = at;
    Ok((model, state))
}

/// Continues a fit from `model` and `state` read from `out`'s checkpoint.
fn resume_from(
    data: &Prepared,
    cfg: &CausalConfig,
    out: &Path,
    model: CausalModel,
    state: FitState,
    progress: &mut dyn FitProgress,
) -> Result<FitResult, CausalError> {
    let at = state.step;
    // metrics.jsonl up to the checkpoint, then appended to.
    let mp = out.join(METRICS_FILE);
    let old = match std::fs::read_to_string(&mp) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => String::new(),
        Err(e) => return Err(CausalError::io(&mp, e)),
    };
    let mut kept = String::new();
    for line in old.lines() {
        let step = serde_json::from_str::<serde_json::Value>(line)
            .ok()
            .and_then(|v| v["step"].as_u64());
        match step {
            Some(k) if k as usize <= state.step => {
                kept.push_str(line);
                kept.push('\n');
            }
            _ => break,
        }
    }
    write_atomic(&mp, kept.as_bytes())?;
    let f = std::fs::OpenOptions::new()
        .append(true)
        .open(&mp)
        .map_err(|e| CausalError::io(&mp, e))?;
    progress.note(&format!("resuming at step {at} of {}", cfg.steps));
    run_steps(
        data,
        cfg,
        model,
        Some(out),
        Some(std::io::BufWriter::new(f)),
        Some(state),
        progress,
    )
}

/// Steps `from.step + 1 ..= cfg.steps` (all of them without `from`), the
/// checkpoints, and the final report.
fn run_steps(
    data: &Prepared,
    cfg: &CausalConfig,
    mut model: CausalModel,
    out: Option<&Path>,
    mut metrics: Option<std::io::BufWriter<std::fs::File>>,
    from: Option<FitState>,
    progress: &mut dyn FitProgress,
) -> Result<FitResult, CausalError> {
    let target = data.target(cfg.supervision)?.shallow_clone();
    let snap_idx = data.spaced_rows(cfg.snapshot_rows);
    let snap_s = data.state.index_select(0, &snap_idx);
    let snap_a = data.action.index_select(0, &snap_idx);
    let k = cfg.snapshots;
    let snap_steps: Vec<usize> = (0..k).map(|j| (j * cfg.steps + (k - 1) / 2) / (k - 1)).collect();
    let (first, offset, mut snapshots, mut last) = match from {
        Some(st) => (st.step + 1, st.seconds, st.snapshots, st.last),
        None => (
            1,
            0.0,
            vec![snapshot(&model, &snap_s, &snap_a)?],
            StepMetrics::default(),
        ),
    };
    // The checkpoint file, then its copies to read: the fit state and the model's
    // files (whose sidecar is written last).
    let checkpoint = |model: &CausalModel, dir: &Path, seconds: f64, snaps: &[Snapshot], last: &StepMetrics| {
        let st = FitState {
            step: model.steps_done(),
            seconds,
            snapshots: snaps.to_vec(),
            last: *last,
        };
        write_checkpoint(dir, model, &st)?;
        write_atomic(
            &dir.join(FIT_STATE_FILE),
            serde_json::to_string(&st).expect("fit state serialises").as_bytes(),
        )?;
        model.save(dir)
    };
    if let (Some(dir), 1) = (out, first) {
        checkpoint(&model, dir, 0.0, &snapshots, &last)?;
    }
    let t = data.len() as i64;
    let b = cfg.batch_size as i64;
    let start = Instant::now();
    let mut last_ckpt = first - 1;
    for step in first..=cfg.steps {
        seed_fit_step(cfg.seed, step);
        let idx = Tensor::randint(t, [b], (Kind::Int64, Device::Cpu));
        let s = data.state.index_select(0, &idx);
        let a = data.action.index_select(0, &idx);
        let y = target.index_select(0, &idx);
        last = match model.train_step(&s, &a, &y) {
            Ok(m) => m,
            Err(e @ CausalError::Diverged(_)) => {
                if let Some(w) = metrics.as_mut() {
                    let _ = w.flush();
                }
                return Err(match out {
                    Some(dir) => CausalError::Diverged(format!(
                        "{e}; the last good checkpoint (step {last_ckpt}) is kept in {}",
                        dir.join(WEIGHTS_FILE).display()
                    )),
                    None => e,
                });
            }
            Err(e) => return Err(e),
        };
        if step % cfg.log_every == 0 || step == cfg.steps {
            progress.step(&last, cfg.steps);
            if let Some(w) = metrics.as_mut() {
                let line = serde_json::json!({
                    "step": last.step,
                    "loss": last.loss,
                    "mse": last.mse,
                    "reg": last.reg,
                    "mask_state": last.mask_state,
                    "mask_action": last.mask_action,
                    "seconds": offset + start.elapsed().as_secs_f64(),
                });
                writeln!(w, "{line}").map_err(|e| CausalError::Io(format!("{METRICS_FILE}: {e}")))?;
            }
        }
        if snap_steps[1..].contains(&step) {
            snapshots.push(snapshot(&model, &snap_s, &snap_a)?);
        }
        if let (Some(dir), true) = (out, step % cfg.checkpoint_every == 0 && step != cfg.steps) {
            // metrics.jsonl first: a resume keeps its lines up to the checkpoint's step.
            if let Some(w) = metrics.as_mut() {
                w.flush().map_err(|e| CausalError::io(&dir.join(METRICS_FILE), e))?;
            }
            checkpoint(&model, dir, offset + start.elapsed().as_secs_f64(), &snapshots, &last)?;
            last_ckpt = step;
            if progress.stop_after_checkpoint(step) {
                return Err(CausalError::Interrupted(format!(
                    "stopped after step {step} of {}; the run in {} resumes from there",
                    cfg.steps,
                    dir.display()
                )));
            }
        }
    }
    let train_seconds = offset + start.elapsed().as_secs_f64();
    if let Some(dir) = out {
        // The last checkpoint: a kill while the report is computed resumes to the report.
        if let Some(w) = metrics.as_mut() {
            w.flush().map_err(|e| CausalError::io(&dir.join(METRICS_FILE), e))?;
        }
        if first <= cfg.steps {
            checkpoint(&model, dir, train_seconds, &snapshots, &last)?;
        }
    }
    progress.note("computing the masks and reward errors over the dataset");
    let masks = mask_report(&model, data, snapshots)?;
    if let Some(dir) = out {
        let mut text = serde_json::to_string_pretty(&masks).expect("masks serialise");
        text.push('\n');
        write_atomic(&dir.join(MASKS_FILE), text.as_bytes())?;
        let _ = std::fs::remove_file(dir.join(FIT_STATE_FILE));
        let _ = std::fs::remove_file(dir.join(FIT_CHECKPOINT_FILE));
    }
    Ok(FitResult {
        model,
        masks,
        last,
        train_seconds,
    })
}
