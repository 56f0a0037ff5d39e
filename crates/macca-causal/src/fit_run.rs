//! A fit's run directory: `fit-checkpoint.safetensors` (the model, its
//! optimiser and the fit state in one file, renamed into place once complete),
//! `fit-state.json`, `model.safetensors`, `optim.safetensors` and `model.json`
//! (copies to read, written after it), `metrics.jsonl` (one JSON object every
//! `log_every` steps), `config.toml` (the resolved configuration) and, at the
//! end, `masks.json` ([`MaskReport`]). A fit stopped at a checkpoint resumes
//! from the checkpoint file to the numbers the uninterrupted fit gives.

use macca_nn::checkpoint::{self, Checkpoint};
use std::io::Write;
use std::path::{Path, PathBuf};

use macca_data::store::write_atomic_with;
use macca_data::{replace_dir, write_atomic, Dataset, RunLayout};
use serde::{Deserialize, Serialize};

use crate::config::CausalConfig;
use crate::data::Prepared;
use crate::fit::{run_steps, FitProgress, FitResult, FitSink, FitState, MaskReport, NoSink};
use crate::model::{CausalModel, StepMetrics};
use crate::store::WEIGHTS_FILE;
use crate::tensors::DatasetTensors;
use crate::CausalError;

/// The masks file of a run.
pub const MASKS_FILE: &str = "masks.json";
/// The metrics file of a run.
pub const METRICS_FILE: &str = "metrics.jsonl";
/// The resolved configuration of a run.
pub const CONFIG_FILE: &str = "config.toml";
/// A copy to read of the fit state the checkpoint file holds.
pub const FIT_STATE_FILE: &str = "fit-state.json";
/// The fit's checkpoint: the model's tensors, its optimiser's and the fit state,
/// in one file renamed into place once complete, so that a kill at any moment
/// leaves the old checkpoint or the new one.
pub const FIT_CHECKPOINT_FILE: &str = "fit-checkpoint.safetensors";
/// The files of a fit's run directory that are written through temporary files.
pub const RUN_FILES: [&str; 8] = [
    FIT_CHECKPOINT_FILE,
    FIT_STATE_FILE,
    METRICS_FILE,
    MASKS_FILE,
    "model.safetensors",
    "optim.safetensors",
    "model.json",
    CONFIG_FILE,
];
/// A fit's run directory, for the run-directory rule ([`macca_data::RunLayout`]):
/// finished once `masks.json` is written, resumable while its checkpoint is there.
pub(crate) const FIT_LAYOUT: RunLayout<'static> = RunLayout {
    finished: MASKS_FILE,
    checkpoints: &[FIT_CHECKPOINT_FILE],
    files: &RUN_FILES,
    dirs: &[],
};
/// The entry that held [`FitMeta`] in fit checkpoints written before the one
/// checkpoint format (now [`checkpoint::META`]); still read.
const LEGACY_META_TENSOR: &str = "fit.meta";
/// The prefix of the model's tensors in the checkpoint file.
const MODEL_PREFIX: &str = "causal";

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
    let tensors = model.state(MODEL_PREFIX);
    write_atomic_with(&dir.join(FIT_CHECKPOINT_FILE), |tmp| {
        checkpoint::write(tmp, &tensors, &meta)
    })?;
    Ok(())
}

/// Refuses the checkpoint in `out` unless it was written with configuration `cfg`
/// for a dataset of `data`'s env and tier (`saved` and `origin` are what it records).
fn check_origin(
    out: &Path,
    saved: &CausalConfig,
    origin: (&str, &str),
    data: &DatasetTensors,
    cfg: &CausalConfig,
) -> Result<(), CausalError> {
    if saved != cfg || origin != (data.card.env.as_str(), data.card.tier.as_str()) {
        return Err(CausalError::Mismatch(format!(
            "{}: the checkpoint is from another configuration or dataset than this fit; use another --out or \
             --overwrite",
            out.display()
        )));
    }
    Ok(())
}

/// Reads the checkpoint file of `out` into a model built for `data` with `cfg`,
/// refusing one of another configuration or dataset.
fn read_checkpoint(
    out: &Path,
    data: &DatasetTensors,
    prepared: &Prepared,
    cfg: &CausalConfig,
) -> Result<(CausalModel, FitState), CausalError> {
    let path = out.join(FIT_CHECKPOINT_FILE);
    let mismatch = |e: checkpoint::CheckpointError| CausalError::Mismatch(e.to_string());
    let saved = Checkpoint::read(&path, &[LEGACY_META_TENSOR]).map_err(mismatch)?;
    let meta: FitMeta = saved.meta("a causal fit's checkpoint").map_err(mismatch)?;
    check_origin(out, &meta.config, (&meta.env, &meta.tier), data, cfg)?;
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
    let mut model = CausalModel::for_dataset(&data.card, prepared, cfg)?;
    model.restore_state(MODEL_PREFIX, &saved)?;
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

/// The sink of a fit in run directory `dir`: `metrics.jsonl` lines, the
/// checkpoint file and its copies, and `masks.json` at the end.
struct RunSink {
    dir: PathBuf,
    metrics: std::io::BufWriter<std::fs::File>,
}

impl RunSink {
    /// A sink appending to `metrics` (the file's lines up to a checkpoint are kept).
    fn new(dir: &Path, metrics: std::fs::File) -> RunSink {
        RunSink {
            dir: dir.to_path_buf(),
            metrics: std::io::BufWriter::new(metrics),
        }
    }

    fn flush(&mut self) -> Result<(), CausalError> {
        self.metrics
            .flush()
            .map_err(|e| CausalError::io(&self.dir.join(METRICS_FILE), e))
    }
}

impl FitSink for RunSink {
    fn log(&mut self, m: &StepMetrics, seconds: f64) -> Result<(), CausalError> {
        let line = serde_json::json!({
            "step": m.step,
            "loss": m.loss,
            "mse": m.mse,
            "reg": m.reg,
            "mask_state": m.mask_state,
            "mask_action": m.mask_action,
            "seconds": seconds,
        });
        writeln!(self.metrics, "{line}").map_err(|e| CausalError::io(&self.dir.join(METRICS_FILE), e))
    }

    fn keeps_checkpoints(&self) -> bool {
        true
    }

    /// `metrics.jsonl` first (a resume keeps its lines up to the checkpoint's
    /// step), then the checkpoint file, then its copies to read: the fit state and
    /// the model's files (whose sidecar is written last).
    fn checkpoint(&mut self, model: &CausalModel, state: &FitState) -> Result<(), CausalError> {
        self.flush()?;
        write_checkpoint(&self.dir, model, state)?;
        write_atomic(
            &self.dir.join(FIT_STATE_FILE),
            serde_json::to_string(state).expect("fit state serialises").as_bytes(),
        )?;
        model.save(&self.dir)
    }

    fn finish(&mut self, masks: &MaskReport) -> Result<(), CausalError> {
        self.flush()?;
        let mut text = serde_json::to_string_pretty(masks).expect("masks serialise");
        text.push('\n');
        write_atomic(&self.dir.join(MASKS_FILE), text.as_bytes())?;
        let _ = std::fs::remove_file(self.dir.join(FIT_STATE_FILE));
        let _ = std::fs::remove_file(self.dir.join(FIT_CHECKPOINT_FILE));
        Ok(())
    }

    fn last_good(&self, _step: usize) -> Option<String> {
        Some(self.dir.join(WEIGHTS_FILE).display().to_string())
    }
}

/// Names the run directory in a fit's stop message.
fn stopped_in(dir: &Path, e: CausalError) -> CausalError {
    match e {
        CausalError::Interrupted(m) => {
            CausalError::Interrupted(format!("{m}; the run in {} resumes from there", dir.display()))
        }
        e => e,
    }
}

/// Trains a causal model on `ds` for `cfg.steps` steps of `cfg.batch_size`
/// transitions drawn uniformly with replacement (step `k` draws from the
/// generator seeded by `cfg.seed` and `k`); with `out`, in that run directory
/// ([`fit_in`]). A copy of `ds` becomes tensors: see [`fit_on`].
pub fn fit(
    ds: &Dataset,
    cfg: &CausalConfig,
    out: Option<&Path>,
    progress: &mut dyn FitProgress,
) -> Result<FitResult, CausalError> {
    fit_on(&DatasetTensors::of(ds), cfg, out, progress)
}

/// [`fit`] on a dataset already in tensors.
pub fn fit_on(
    data: &DatasetTensors,
    cfg: &CausalConfig,
    out: Option<&Path>,
    progress: &mut dyn FitProgress,
) -> Result<FitResult, CausalError> {
    match out {
        Some(dir) => fit_in(data, cfg, dir, progress),
        None => {
            cfg.validate()?;
            let prepared = Prepared::new(data)?;
            let model = CausalModel::for_dataset(&data.card, &prepared, cfg)?;
            run_steps(&prepared, cfg, model, None, &mut NoSink, progress)
        }
    }
}

/// [`fit`] on rows a caller built (a learner's episodes), with no run directory.
pub fn fit_rows(
    card: &macca_data::Card,
    rows: &Prepared,
    cfg: &CausalConfig,
    progress: &mut dyn FitProgress,
) -> Result<FitResult, CausalError> {
    cfg.validate()?;
    let model = CausalModel::for_dataset(card, rows, cfg)?;
    run_steps(rows, cfg, model, None, &mut NoSink, progress)
}

/// A fresh fit of `data` in run directory `dir`: a checkpoint at step 0, every
/// `checkpoint_every` steps and at the end, `metrics.jsonl`, `config.toml` and
/// `masks.json`. A non-finite loss stops training with [`CausalError::Diverged`];
/// the last good checkpoint stays in `dir`.
pub(crate) fn fit_in(
    data: &DatasetTensors,
    cfg: &CausalConfig,
    dir: &Path,
    progress: &mut dyn FitProgress,
) -> Result<FitResult, CausalError> {
    cfg.validate()?;
    let prepared = Prepared::new(data)?;
    let model = CausalModel::for_dataset(&data.card, &prepared, cfg)?;
    // A fresh start: the run's files go (an unfinished fit there is no longer
    // resumable once its metrics go).
    FIT_LAYOUT.clear(dir)?;
    write_atomic(&dir.join(CONFIG_FILE), macca_data::settings::to_toml(cfg).as_bytes())?;
    let p = dir.join(METRICS_FILE);
    let metrics = std::fs::File::create(&p).map_err(|e| CausalError::io(&p, e))?;
    let mut sink = RunSink::new(dir, metrics);
    run_steps(&prepared, cfg, model, None, &mut sink, progress).map_err(|e| stopped_in(dir, e))
}

/// Whether run directory `dir` holds an unfinished fit that [`resume_fit`] can continue.
pub fn resumable(dir: &Path) -> bool {
    FIT_LAYOUT.has_checkpoint(dir)
}

/// The model of a finished fit in `dir` (or of a model directory that
/// [`CausalModel::save`] wrote). A fit stopped at a checkpoint is refused: its
/// model files are a copy of the checkpoint, not the fitted model.
pub fn load_fitted(dir: &Path) -> Result<CausalModel, CausalError> {
    if resumable(dir) && !dir.join(MASKS_FILE).is_file() {
        let at = std::fs::read_to_string(dir.join(FIT_STATE_FILE))
            .ok()
            .and_then(|t| serde_json::from_str::<FitState>(&t).ok())
            .map(|s| format!(" (stopped at step {})", s.step))
            .unwrap_or_default();
        return Err(CausalError::BadInput(format!(
            "{}: the causal fit there is unfinished{at}; finish it first (rerun 'macca causal fit' with this --out)",
            dir.display()
        )));
    }
    CausalModel::load(dir)
}

/// What [`fit_run_dir`] did.
pub enum FitOutcome {
    /// It trained (a fresh fit, or one resumed from its checkpoint).
    Trained(FitResult),
    /// The fit asked for was finished there already: its model and masks.
    Finished { model: CausalModel, masks: MaskReport },
}

impl FitOutcome {
    pub fn model(&self) -> &CausalModel {
        match self {
            FitOutcome::Trained(r) => &r.model,
            FitOutcome::Finished { model, .. } => model,
        }
    }
    pub fn masks(&self) -> &MaskReport {
        match self {
            FitOutcome::Trained(r) => &r.masks,
            FitOutcome::Finished { masks, .. } => masks,
        }
    }
    pub fn into_model(self) -> CausalModel {
        match self {
            FitOutcome::Trained(r) => r.model,
            FitOutcome::Finished { model, .. } => model,
        }
    }
}

/// The finished fit in `out` when it is the fit of `cfg` on `data` asked for;
/// `None` where `out` holds no finished fit; a mismatch where it holds another.
fn finished_fit(data: &DatasetTensors, cfg: &CausalConfig, out: &Path) -> Result<Option<FitOutcome>, CausalError> {
    if resumable(out) || !out.join(MASKS_FILE).is_file() {
        return Ok(None);
    }
    let saved = std::fs::read_to_string(out.join(CONFIG_FILE)).unwrap_or_default();
    let model = CausalModel::load(out)?;
    let same = saved == macca_data::settings::to_toml(cfg)
        && model.origin() == (data.card.env.as_str(), data.card.tier.as_str())
        && model.check_dataset(&data.card, "").is_ok();
    if !same {
        return Err(CausalError::Mismatch(format!(
            "{}: holds a finished fit of another configuration or dataset than this one; use another --out, or \
             --overwrite to replace it",
            out.display()
        )));
    }
    let masks = MaskReport::load(out)?;
    Ok(Some(FitOutcome::Finished { model, masks }))
}

/// Continues the fit in run directory `out` from its last checkpoint, to the
/// numbers the uninterrupted fit gives. The checkpoint must be of configuration
/// `cfg` and of a dataset shaped like `ds` (a copy of which becomes tensors).
pub fn resume_fit(
    ds: &Dataset,
    cfg: &CausalConfig,
    out: &Path,
    progress: &mut dyn FitProgress,
) -> Result<FitResult, CausalError> {
    resume_on(&DatasetTensors::of(ds), cfg, out, progress)
}

/// [`resume_fit`] on a dataset already in tensors.
pub fn resume_on(
    data: &DatasetTensors,
    cfg: &CausalConfig,
    out: &Path,
    progress: &mut dyn FitProgress,
) -> Result<FitResult, CausalError> {
    cfg.validate()?;
    let prepared = Prepared::new(data)?;
    if !resumable(out) {
        return Err(CausalError::BadInput(format!(
            "{}: no unfinished fit to resume (no {FIT_CHECKPOINT_FILE})",
            out.display()
        )));
    }
    // The run-directory rule: a checkpoint there, its dead writers' temporaries
    // removed; the checkpoint itself says whether it is this fit's.
    FIT_LAYOUT.open(out, false, |_| Ok(()))?;
    let (model, state) = read_checkpoint(out, data, &prepared, cfg)?;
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
    progress.note(&format!("resuming at step {} of {}", state.step, cfg.steps));
    let mut sink = RunSink::new(out, f);
    run_steps(&prepared, cfg, model, Some(state), &mut sink, progress).map_err(|e| stopped_in(out, e))
}

/// The sibling `.{name}.new` of directory `out`, where `--overwrite` builds a
/// fit (a rerun of the same command resumes there).
fn sibling(out: &Path) -> Result<PathBuf, CausalError> {
    let name = out.file_name().ok_or_else(|| {
        CausalError::BadInput(format!("{}: expected a directory path ending in a name", out.display()))
    })?;
    Ok(out.with_file_name(format!(".{}.new", name.to_string_lossy())))
}

/// `macca causal fit`: a fit of `data` in run directory `out`, by the rule of
/// every run directory: an unfinished fit there resumes; the same fit finished
/// there is found finished (nothing is trained); another fit or any other
/// non-empty directory is refused unless `overwrite`, in which case the new
/// fit is built beside it (in a sibling that a rerun of the same command
/// resumes) and replaces it once complete.
pub fn fit_run_dir(
    data: &DatasetTensors,
    cfg: &CausalConfig,
    out: &Path,
    overwrite: bool,
    progress: &mut dyn FitProgress,
) -> Result<FitOutcome, CausalError> {
    let _lock = macca_data::DirLock::take(out)?;
    if !overwrite {
        if let Some(done) = finished_fit(data, cfg, out)? {
            return Ok(done);
        }
    }
    fit_or_resume(data, cfg, out, overwrite, progress).map(FitOutcome::Trained)
}

fn fit_or_resume(
    data: &DatasetTensors,
    cfg: &CausalConfig,
    out: &Path,
    overwrite: bool,
    progress: &mut dyn FitProgress,
) -> Result<FitResult, CausalError> {
    if out.is_file() {
        return Err(CausalError::BadInput(format!(
            "{}: exists and is not a directory",
            out.display()
        )));
    }
    let new = sibling(out)?;
    let io = |p: &Path, e: std::io::Error| CausalError::Data(macca_data::DataError::write(p.display(), e));
    // A swap of an --overwrite cut off between its two renames: finish it.
    if !out.exists() && new.join(MASKS_FILE).is_file() && !resumable(&new) {
        std::fs::rename(&new, out).map_err(|e| io(out, e))?;
    }
    let replacing = overwrite && out.is_dir() && !resumable(out);
    let work = if replacing { new } else { out.to_path_buf() };
    let non_empty = macca_data::store::holds_something(out);
    if !resumable(out) && non_empty && !overwrite {
        return Err(CausalError::BadInput(format!(
            "{}: exists and holds no fit (pass --overwrite to replace it)",
            out.display()
        )));
    }
    let fresh = |progress: &mut dyn FitProgress| {
        if work != out {
            let _ = std::fs::remove_dir_all(&work);
        }
        fit_in(data, cfg, &work, progress)
    };
    let r = if resumable(&work) {
        match resume_on(data, cfg, &work, progress) {
            // --overwrite of an unfinished fit of another configuration: start afresh.
            Err(CausalError::Mismatch(_)) if overwrite => fresh(progress),
            Err(CausalError::Mismatch(m)) => {
                return Err(CausalError::Mismatch(format!(
                    "{m} (the unfinished fit in {})",
                    work.display()
                )))
            }
            r => r,
        }
    } else {
        fresh(progress)
    };
    if replacing && r.is_ok() {
        replace_dir(&work, out)?;
    }
    r
}
