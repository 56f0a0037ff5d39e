//! One training run: the learner, its reward source, periodic evaluation in the
//! batched simulator, metrics, checkpoints and exact resumption.
//!
//! A run directory holds `config.json` (the resolved configuration and the
//! dataset it trains on), `metrics.jsonl` (one line per evaluation),
//! `checkpoint.safetensors` (every `checkpoint_every` rounds: everything a
//! resume needs, in one file; `checkpoint.json` is a copy of its meta to read),
//! `causal/` (reward mode `macca`: the causal model and its
//! `masks.json`), `actors.safetensors` (the final actors), `curve.png` and, when
//! the run has finished, `summary.json`.
//!
//! Every random draw of round `k` comes from libtorch's generator seeded with a
//! hash of `(seed, k)` at the start of the round, and every optimiser's state is
//! checkpointed, so a run resumed from round `k` computes what an uninterrupted
//! run computes (for one thread count).

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use macca_causal::FitProgress;
use macca_data::{normalised_score, Dataset};
use macca_envs::io::write_atomic;
use macca_envs::BatchEnv;
use serde::{Deserialize, Serialize};
use tch::Tensor;

use crate::common::{ActorCritic, Terms};
use crate::config::{Algo, RewardMode, Schedule, TrainConfig};
use crate::data::{Batch, OfflineData};
use crate::maicq::Mixer;
use crate::rewards::RewardSource;
use crate::{icql, maicq, omar, LearnError};

pub const CONFIG_FILE: &str = "config.json";
pub const METRICS_FILE: &str = "metrics.jsonl";
pub const CHECKPOINT_FILE: &str = "checkpoint.safetensors";
pub const CHECKPOINT_META: &str = "checkpoint.json";
/// The entry of the checkpoint tensors that holds their round.
const ROUND_TENSOR: &str = "checkpoint.round";
/// The entry that holds `checkpoint.json`'s text (UTF-8 bytes).
const META_TENSOR: &str = "checkpoint.meta";
pub const SUMMARY_FILE: &str = "summary.json";
pub const ACTORS_FILE: &str = "actors.safetensors";

/// An algorithm's networks.
pub struct Learner {
    pub cfg: TrainConfig,
    pub ac: ActorCritic,
    /// MA-ICQ on the team reward.
    pub mixer: Option<Mixer>,
}

impl Learner {
    pub fn new(cfg: &TrainConfig, data: &OfflineData) -> Learner {
        let ac = ActorCritic::new(cfg, data.n, data.obs_dim, data.act_dim);
        let mixer = (cfg.algo == Algo::Maicq && cfg.reward == RewardMode::Team)
            .then(|| Mixer::new(cfg, data.n, data.state_dim));
        Learner {
            cfg: cfg.clone(),
            ac,
            mixer,
        }
    }

    /// One update round of every agent on rewards `r` `[N, B]`.
    pub fn update(&mut self, b: &Batch, r: &Tensor) -> Terms {
        match self.cfg.algo {
            Algo::Icql => icql::update(&mut self.ac, &self.cfg, b, r),
            Algo::Omar => omar::update(&mut self.ac, &self.cfg, b, r),
            Algo::Maicq => maicq::update(&mut self.ac, self.mixer.as_mut(), &self.cfg, b, r),
        }
    }

    pub fn state(&self) -> Vec<(String, Tensor)> {
        let mut v = self.ac.state();
        if let Some(m) = &self.mixer {
            v.extend(m.state());
        }
        v
    }
}

/// Rows (evenly spaced over the dataset) of the final mask report of reward mode
/// `macca`: its masks, team MSE and per-agent errors.
pub const REPORT_ROWS: usize = 100_000;

/// One evaluation.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct EvalRow {
    /// Update rounds done before this evaluation.
    pub round: usize,
    /// Mean evaluation-metric return over the evaluation episodes.
    #[serde(rename = "return")]
    pub ret: f64,
    /// Normalised score, when the dataset card has reference scores.
    pub score: Option<f64>,
    /// Loss terms of the last round before the evaluation.
    pub terms: Option<Terms>,
    /// Mean causal-model reward loss over the rounds since the previous evaluation (TCPA).
    pub causal_mse: Option<f64>,
    /// Reward mode `macca`: the density rates ρ_sr and ρ_ar of the causal model's
    /// mean soft masks (entries `>= h`) over a fixed sample of dataset rows.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rho_sr: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rho_ar: Option<f64>,
    pub seconds: f64,
}

/// What `config.json` holds.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct RunConfig {
    pub dataset: String,
    pub env: String,
    pub tier: String,
    pub transitions: usize,
    /// libtorch's thread count (the numbers are reproducible for a fixed count, so a
    /// resume must use the same; absent in runs written before it was kept).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub threads: Option<usize>,
    pub config: TrainConfig,
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
struct CheckpointMeta {
    round: usize,
    curve: Vec<EvalRow>,
    seconds: f64,
    /// The loss terms of the round before the checkpoint and the causal model's
    /// loss sum and count since the last evaluation: what the next evaluation
    /// row reports (absent in checkpoints written before they were kept).
    #[serde(default)]
    last_terms: Option<Terms>,
    #[serde(default)]
    causal_mse: Option<(f64, usize)>,
}

/// What a finished run reports (`summary.json`).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct RunSummary {
    pub algo: String,
    pub reward: String,
    /// The paper's column name (`OMAR`, `MACCA-OMAR`, ...).
    pub column: String,
    pub schedule: String,
    pub env: String,
    pub tier: String,
    pub dataset: String,
    pub seed: u64,
    pub rounds: usize,
    pub final_return: f64,
    pub best_return: f64,
    pub final_score: Option<f64>,
    pub best_score: Option<f64>,
    pub seconds: f64,
    /// Reward mode `macca`: team-reward MSE of the causal model over the dataset,
    /// its density rates, and per-agent MSE against the true individual rewards.
    pub causal: Option<CausalSummary>,
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct CausalSummary {
    pub team_mse: f64,
    pub rho_sr: f64,
    pub rho_ar: f64,
    pub individual_mse: Option<Vec<f64>>,
}

/// Progress reports of a run.
pub trait TrainProgress {
    fn round(&mut self, done: usize, total: usize);
    fn eval(&mut self, row: &EvalRow);
    fn note(&mut self, msg: &str);
}

/// Reports nothing.
pub struct Quiet;
impl TrainProgress for Quiet {
    fn round(&mut self, _: usize, _: usize) {}
    fn eval(&mut self, _: &EvalRow) {}
    fn note(&mut self, _: &str) {}
}

struct FitNotes<'a>(&'a mut dyn TrainProgress);
impl FitProgress for FitNotes<'_> {
    fn step(&mut self, m: &macca_causal::StepMetrics, total: usize) {
        if m.step == total || m.step.is_multiple_of(1000) {
            self.0
                .note(&format!("causal model step {}/{total}: loss {:.5}", m.step, m.loss));
        }
    }
    fn note(&mut self, msg: &str) {
        self.0.note(msg);
    }
}

/// The files of a run directory (each written through a temporary file).
const RUN_FILES: [&str; 6] = [
    CONFIG_FILE,
    METRICS_FILE,
    CHECKPOINT_FILE,
    CHECKPOINT_META,
    SUMMARY_FILE,
    ACTORS_FILE,
];

/// The prefix of the causal model's tensors in a TCPA run's checkpoint.
const CAUSAL_PREFIX: &str = "causal";

/// Writes the checkpoint as one file, renamed into place once complete: the
/// learner's tensors, its round and `checkpoint.json`'s text as tensors, and (TCPA)
/// the causal model's. A kill at any moment leaves either the old checkpoint or
/// the new one. `checkpoint.json` and `causal/` are then written as copies to read.
fn save_checkpoint(dir: &Path, learner: &Learner, src: &RewardSource, meta: &CheckpointMeta) -> Result<(), LearnError> {
    let mut state = learner.state();
    let text = serde_json::to_string(meta).expect("checkpoint meta serialises");
    state.push((ROUND_TENSOR.to_string(), Tensor::from_slice(&[meta.round as i64])));
    state.push((META_TENSOR.to_string(), Tensor::from_slice(text.as_bytes())));
    if let Some(m) = src.trained_model() {
        state.extend(m.state(CAUSAL_PREFIX));
    }
    let path = dir.join(CHECKPOINT_FILE);
    let tmp = dir.join(format!(".{CHECKPOINT_FILE}.tmp-{}", std::process::id()));
    Tensor::write_safetensors(&state, &tmp).map_err(|e| LearnError::io(&path, e))?;
    macca_envs::io::sync_and_rename(&tmp, &path).map_err(|e| LearnError::io(&path, e))?;
    write_atomic(&dir.join(CHECKPOINT_META), text.as_bytes()).map_err(|e| LearnError::Io(e.to_string()))?;
    if let Some(m) = src.model() {
        let cd = dir.join("causal");
        std::fs::create_dir_all(&cd).map_err(|e| LearnError::io(&cd, e))?;
        m.save(&cd)?;
    }
    Ok(())
}

/// A checkpoint read back: its meta and every tensor but the round and meta entries.
struct SavedCheckpoint {
    meta: CheckpointMeta,
    tensors: std::collections::HashMap<String, Tensor>,
    path: PathBuf,
}

impl SavedCheckpoint {
    /// Whether the causal model is in the file (checkpoints before it was kept there
    /// left it in `causal/` only).
    fn has_causal(&self) -> bool {
        self.tensors.contains_key(&format!("{CAUSAL_PREFIX}.steps_done"))
    }
}

/// Reads the checkpoint of `dir`; `None` when there is none to resume from.
fn read_checkpoint(dir: &Path) -> Result<Option<SavedCheckpoint>, LearnError> {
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
    let saved = Tensor::read_safetensors(&path).map_err(|e| LearnError::io(&path, e))?;
    let mut tensors: std::collections::HashMap<String, Tensor> = saved.into_iter().collect();
    let round = tensors.remove(ROUND_TENSOR);
    let meta = match tensors.remove(META_TENSOR) {
        Some(t) => {
            let bytes = Vec::<u8>::try_from(&t).map_err(|e| LearnError::io(&path, e))?;
            serde_json::from_slice::<CheckpointMeta>(&bytes)
                .map_err(|e| LearnError::Mismatch(format!("{}: tensor '{META_TENSOR}': {e}", path.display())))?
        }
        // Checkpoints written before the meta was kept in the file: checkpoint.json,
        // checked against the round the tensors hold (when they hold it).
        None => {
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
    Ok(Some(SavedCheckpoint { meta, tensors, path }))
}

/// The round of the checkpoint in run directory `dir`, if it has one: read from
/// the checkpoint file's meta entry alone (through the safetensors header), or,
/// for checkpoints of the older format, from `checkpoint.json`.
pub fn checkpoint_round(dir: &Path) -> Option<usize> {
    use std::io::{Read, Seek, SeekFrom};
    let from_file = || -> Option<usize> {
        let mut f = std::fs::File::open(dir.join(CHECKPOINT_FILE)).ok()?;
        let mut n = [0u8; 8];
        f.read_exact(&mut n).ok()?;
        let n = u64::from_le_bytes(n);
        if n > 100_000_000 {
            return None;
        }
        let mut header = vec![0u8; n as usize];
        f.read_exact(&mut header).ok()?;
        let header: serde_json::Value = serde_json::from_slice(&header).ok()?;
        let at = header[META_TENSOR]["data_offsets"].as_array()?;
        let (a, b) = (at.first()?.as_u64()?, at.get(1)?.as_u64()?);
        f.seek(SeekFrom::Start(8 + n + a)).ok()?;
        let mut bytes = vec![0u8; b.checked_sub(a)? as usize];
        f.read_exact(&mut bytes).ok()?;
        serde_json::from_slice::<CheckpointMeta>(&bytes).ok().map(|m| m.round)
    };
    from_file().or_else(|| {
        let text = std::fs::read_to_string(dir.join(CHECKPOINT_META)).ok()?;
        serde_json::from_str::<CheckpointMeta>(&text).ok().map(|m| m.round)
    })
}

/// Loads the learner's tensors of `saved` into `learner`.
fn load_learner(saved: &SavedCheckpoint, learner: &Learner) -> Result<(), LearnError> {
    let path = &saved.path;
    let prefix = format!("{CAUSAL_PREFIX}.");
    let own = saved.tensors.keys().filter(|k| !k.starts_with(&prefix)).count();
    let state = learner.state();
    if own != state.len() {
        return Err(LearnError::Mismatch(format!(
            "{}: holds {own} learner tensors, the configured learner has {}",
            path.display(),
            state.len()
        )));
    }
    tch::no_grad(|| {
        for (name, t) in &state {
            let Some(s) = saved.tensors.get(name) else {
                return Err(LearnError::Mismatch(format!(
                    "{}: tensor '{name}' missing",
                    path.display()
                )));
            };
            if s.size() != t.size() {
                return Err(LearnError::Mismatch(format!(
                    "{}: tensor '{name}' has shape {:?}, the configured learner needs {:?}",
                    path.display(),
                    s.size(),
                    t.size()
                )));
            }
            t.shallow_clone().copy_(s);
        }
        Ok(())
    })
}

/// Options of [`train`] beyond the configuration.
pub struct RunOptions<'a> {
    /// The run directory (None: nothing is written; no resumption).
    pub out: Option<&'a Path>,
    /// What `config.json` records as the dataset.
    pub dataset_label: String,
    /// Start afresh even when `out` holds a checkpoint of the same configuration.
    pub fresh: bool,
    /// Stop after this many rounds with a checkpoint, returning
    /// [`LearnError::Interrupted`] (time-boxed jobs; `out` required).
    pub stop_after: Option<usize>,
}

/// Trains `cfg.algo` on `ds`, evaluating with `eval_env` (its controlled agents
/// are the dataset's agents; `eval_episodes` environments). Resumes from the
/// checkpoint in `opts.out` when there is one with the same configuration, and
/// refuses one with another configuration.
pub fn train(
    ds: &Dataset,
    cfg: &TrainConfig,
    eval_env: &mut BatchEnv,
    opts: &RunOptions,
    progress: &mut dyn TrainProgress,
) -> Result<RunSummary, LearnError> {
    cfg.validate()?;
    if cfg.reward == RewardMode::Individual
        && !ds
            .individual_rewards
            .as_ref()
            .is_some_and(|v| v.iter().all(|x| x.is_finite()))
    {
        return Err(LearnError::BadInput(format!(
            "--reward individual needs the dataset's individual_rewards, which dataset ({} {}) does not have",
            ds.card.env, ds.card.tier
        )));
    }
    let run_cfg = RunConfig {
        dataset: opts.dataset_label.clone(),
        env: ds.card.env.clone(),
        tier: ds.card.tier.clone(),
        transitions: ds.len(),
        threads: Some(tch::get_num_threads().max(1) as usize),
        config: cfg.clone(),
    };
    if eval_env.n_controlled() != ds.n_agents() {
        return Err(LearnError::BadInput(format!(
            "the evaluation environment controls {} agents, the dataset has {}",
            eval_env.n_controlled(),
            ds.n_agents()
        )));
    }
    // Resume or start afresh.
    let mut saved: Option<SavedCheckpoint> = None;
    if let Some(dir) = opts.out {
        let cp = dir.join(CONFIG_FILE);
        let has_checkpoint = dir.join(CHECKPOINT_FILE).is_file() || dir.join(CHECKPOINT_META).is_file();
        if !opts.fresh && cp.is_file() && has_checkpoint {
            let text = std::fs::read_to_string(&cp).map_err(|e| LearnError::io(&cp, e))?;
            let old: RunConfig = serde_json::from_str(&text)
                .map_err(|e| LearnError::Mismatch(format!("{}: not a macca run configuration: {e}", cp.display())))?;
            if old.config != run_cfg.config
                || old.env != run_cfg.env
                || old.tier != run_cfg.tier
                || old.transitions != run_cfg.transitions
            {
                return Err(LearnError::Mismatch(format!(
                    "{}: the checkpoint in this run directory is from a different configuration or dataset; \
                     use another --out or --fresh",
                    cp.display()
                )));
            }
            if let (Some(was), Some(now)) = (old.threads, run_cfg.threads) {
                if was != now {
                    return Err(LearnError::Mismatch(format!(
                        "{}: field threads: the run was started with {was} libtorch thread(s) and would resume \
                         with {now}, which changes its numbers; resume with --threads {was}, or use another --out or --fresh",
                        cp.display()
                    )));
                }
            }
            saved = read_checkpoint(dir)?;
            if saved.is_none() {
                progress.note(&format!(
                    "{}: a checkpoint of the older format without its {CHECKPOINT_META} (cut off at the first \
                     checkpoint); starting afresh",
                    dir.join(CHECKPOINT_FILE).display()
                ));
            }
        }
        // A TCB run stopped while fitting its causal model, or after the fit but
        // before its first learner checkpoint, keeps causal/: RewardSource resumes
        // the fit from its checkpoint, or takes the fitted model.
        let fit_dir = dir.join("causal");
        let keeps_fit = saved.is_none()
            && !opts.fresh
            && cfg.reward == RewardMode::Macca
            && cfg.schedule == Schedule::Tcb
            && (macca_causal::resumable(&fit_dir)
                || fit_dir.join("model.json").is_file() && fit_dir.join("masks.json").is_file())
            && std::fs::read_to_string(&cp)
                .ok()
                .and_then(|t| serde_json::from_str::<RunConfig>(&t).ok())
                .is_some_and(|old| old == run_cfg);
        if saved.is_some() || keeps_fit {
            macca_envs::io::remove_stale_temporaries(dir, &RUN_FILES);
            macca_envs::io::remove_stale_temporaries(&dir.join("causal"), &macca_causal::fit::RUN_FILES);
        } else {
            if dir.exists() {
                for f in RUN_FILES {
                    let _ = std::fs::remove_file(dir.join(f));
                }
                let _ = std::fs::remove_dir_all(dir.join("causal"));
            }
            std::fs::create_dir_all(dir).map_err(|e| LearnError::io(dir, e))?;
            let mut text = serde_json::to_string_pretty(&run_cfg).expect("config serialises");
            text.push('\n');
            write_atomic(&cp, text.as_bytes()).map_err(|e| LearnError::Io(e.to_string()))?;
        }
    }
    let data = OfflineData::new(ds)?;
    if data.obs_dim < eval_env.obs_dim() as i64 {
        return Err(LearnError::BadInput(format!(
            "the dataset's observations are {} wide, the environment's {}",
            data.obs_dim,
            eval_env.obs_dim()
        )));
    }
    tch::manual_seed(cfg.seed as i64);
    let causal_dir: Option<PathBuf> = opts.out.map(|d| d.join("causal"));
    // A checkpoint that holds the causal model resumes it from there; older ones from causal/.
    let causal_from_dir = saved.as_ref().is_some_and(|c| !c.has_causal());
    let mut src = RewardSource::new(
        cfg,
        ds,
        &data,
        causal_dir.as_deref(),
        causal_from_dir,
        &mut FitNotes(progress),
    )?;
    tch::manual_seed(cfg.seed as i64 ^ 0x5EED);
    let mut learner = Learner::new(cfg, &data);
    let mut batch = Batch::new(&data, cfg.batch);
    let (mut start_round, mut curve, mut seconds_before) = (0usize, Vec::new(), 0.0);
    let mut last_terms: Option<Terms> = None;
    if let Some(saved) = saved {
        let dir = opts.out.expect("resume needs a directory");
        load_learner(&saved, &learner)?;
        if saved.has_causal() {
            let m = src.trained_model_mut().ok_or_else(|| {
                LearnError::Mismatch(format!(
                    "{}: holds a causal model, which this configuration does not train",
                    saved.path.display()
                ))
            })?;
            m.restore_state(CAUSAL_PREFIX, &saved.tensors, &saved.path)?;
        }
        let meta = saved.meta;
        start_round = meta.round;
        curve = meta.curve;
        seconds_before = meta.seconds;
        last_terms = meta.last_terms;
        if let Some(acc) = meta.causal_mse {
            src.restore_causal_mse(acc);
        }
        // TCPA takes one causal step per round: a causal model at another step
        // count was saved by a checkpoint that did not finish.
        if let (Some(m), Schedule::Tcpa) = (src.model(), cfg.schedule) {
            if m.steps_done() != start_round {
                return Err(LearnError::Mismatch(format!(
                    "{}: the causal model is at step {}, the checkpoint at round {start_round} (a checkpoint cut off while being written); rerun with --fresh",
                    dir.join("causal").display(),
                    m.steps_done()
                )));
            }
        }
        progress.note(&format!("resuming from the checkpoint at round {start_round}"));
    }
    let mut metrics = match opts.out {
        Some(dir) => {
            let p = dir.join(METRICS_FILE);
            let mut text = String::new();
            for row in &curve {
                text.push_str(&serde_json::to_string(row).expect("row serialises"));
                text.push('\n');
            }
            write_atomic(&p, text.as_bytes()).map_err(|e| LearnError::Io(e.to_string()))?;
            let f = std::fs::OpenOptions::new()
                .append(true)
                .open(&p)
                .map_err(|e| LearnError::io(&p, e))?;
            Some((std::io::BufWriter::new(f), p))
        }
        None => None,
    };
    let refs = ds.card.reference_scores;
    let score_of = |ret: f64| match (refs.random, refs.expert) {
        (Some(r), Some(e)) => normalised_score(ret, r, e),
        _ => None,
    };
    let eval_seed = cfg.seed ^ 0xE7A1_0000;
    let started = Instant::now();
    let mut do_eval = |round: usize,
                       learner: &Learner,
                       src: &mut RewardSource,
                       last_terms: &Option<Terms>,
                       curve: &mut Vec<EvalRow>,
                       metrics: &mut Option<(std::io::BufWriter<std::fs::File>, PathBuf)>,
                       progress: &mut dyn TrainProgress|
     -> Result<(), LearnError> {
        let (ret, _) = macca_nn::matd3::evaluate(eval_env, &learner.ac.actors, eval_seed)?;
        let (rho_sr, rho_ar) = src.densities(&data)?.unzip();
        let row = EvalRow {
            round,
            ret,
            score: score_of(ret),
            terms: last_terms.clone(),
            causal_mse: src.take_causal_mse(),
            rho_sr,
            rho_ar,
            seconds: seconds_before + started.elapsed().as_secs_f64(),
        };
        if !ret.is_finite() {
            return Err(LearnError::Diverged(format!(
                "evaluation return is {ret} at round {round}; training stopped"
            )));
        }
        if let Some((w, p)) = metrics.as_mut() {
            writeln!(w, "{}", serde_json::to_string(&row).expect("row serialises"))
                .map_err(|e| LearnError::io(p, e))?;
        }
        progress.eval(&row);
        curve.push(row);
        Ok(())
    };
    for k in start_round..cfg.rounds {
        if k % cfg.eval_every == 0 && !curve.iter().any(|r| r.round == k) {
            do_eval(k, &learner, &mut src, &last_terms, &mut curve, &mut metrics, progress)?;
        }
        macca_nn::seed_step(cfg.seed, k);
        batch.sample(&data);
        let r = src.rewards(&batch, data.n)?;
        let terms = learner.update(&batch, &r);
        if !(terms.critic.is_finite() && terms.actor.is_finite()) {
            return Err(LearnError::Diverged(format!(
                "non-finite loss at round {k} (critic {}, actor {}); the last checkpoint is kept",
                terms.critic, terms.actor
            )));
        }
        last_terms = Some(terms);
        progress.round(k + 1, cfg.rounds);
        if let Some(dir) = opts.out {
            let stop = opts.stop_after == Some(k + 1);
            if ((k + 1) % cfg.checkpoint_every == 0 || stop) && k + 1 < cfg.rounds {
                if let Some((w, p)) = metrics.as_mut() {
                    w.flush().map_err(|e| LearnError::io(p, e))?;
                }
                let meta = CheckpointMeta {
                    round: k + 1,
                    curve: curve.clone(),
                    seconds: seconds_before + started.elapsed().as_secs_f64(),
                    last_terms: last_terms.clone(),
                    causal_mse: src.causal_mse_state(),
                };
                save_checkpoint(dir, &learner, &src, &meta)?;
                if stop {
                    return Err(LearnError::Interrupted(format!(
                        "stopped after round {} as asked; the run resumes from {}",
                        k + 1,
                        dir.display()
                    )));
                }
            }
        }
    }
    if !curve.iter().any(|r| r.round == cfg.rounds) {
        do_eval(
            cfg.rounds,
            &learner,
            &mut src,
            &last_terms,
            &mut curve,
            &mut metrics,
            progress,
        )?;
    }
    let seconds = seconds_before + started.elapsed().as_secs_f64();
    let causal = match src.model() {
        Some(model) => {
            let prepared = macca_causal::Prepared::new(ds)?.sample(REPORT_ROWS);
            progress.note(&format!(
                "computing the causal model's masks and reward errors over {} dataset rows",
                prepared.len()
            ));
            // TCB's fit left its mask snapshots over training in masks.json: keep them.
            let snapshots = causal_dir
                .as_ref()
                .and_then(|d| std::fs::read_to_string(d.join("masks.json")).ok())
                .and_then(|t| serde_json::from_str::<macca_causal::fit::MaskReport>(&t).ok())
                .map(|r| r.snapshots)
                .unwrap_or_default();
            let report = macca_causal::fit::mask_report(model, &prepared, snapshots)?;
            if let Some(dir) = &causal_dir {
                std::fs::create_dir_all(dir).map_err(|e| LearnError::io(dir, e))?;
                model.save(dir)?;
                let mut text = serde_json::to_string_pretty(&report).expect("masks serialise");
                text.push('\n');
                write_atomic(&dir.join("masks.json"), text.as_bytes()).map_err(|e| LearnError::Io(e.to_string()))?;
            }
            Some(CausalSummary {
                team_mse: report.team_mse,
                rho_sr: report.rho_sr,
                rho_ar: report.rho_ar,
                individual_mse: report.individual_mse.clone(),
            })
        }
        None => None,
    };
    let (last, best) = final_and_best(&curve).expect("at least one evaluation");
    let summary = RunSummary {
        algo: cfg.algo.name().into(),
        reward: cfg.reward.name().into(),
        column: cfg.algo.column(cfg.reward),
        schedule: match cfg.schedule {
            Schedule::Tcpa => "tcpa".into(),
            Schedule::Tcb => "tcb".into(),
        },
        env: ds.card.env.clone(),
        tier: ds.card.tier.clone(),
        dataset: opts.dataset_label.clone(),
        seed: cfg.seed,
        rounds: cfg.rounds,
        final_return: last.ret,
        best_return: best.ret,
        final_score: last.score,
        best_score: best.score,
        seconds,
        causal,
    };
    if let Some(dir) = opts.out {
        if let Some((mut w, p)) = metrics.take() {
            w.flush().map_err(|e| LearnError::io(&p, e))?;
        }
        learner.ac.actors.save(&dir.join(ACTORS_FILE))?;
        crate::plot::learning_curve(&dir.join("curve.png"), &summary.column, &[&curve])?;
        let mut text = serde_json::to_string_pretty(&summary).expect("summary serialises");
        text.push('\n');
        write_atomic(&dir.join(SUMMARY_FILE), text.as_bytes()).map_err(|e| LearnError::Io(e.to_string()))?;
        let _ = std::fs::remove_file(dir.join(CHECKPOINT_FILE));
        let _ = std::fs::remove_file(dir.join(CHECKPOINT_META));
    }
    Ok(summary)
}

/// Reads a finished run's `summary.json`.
pub fn read_summary(dir: &Path) -> Result<RunSummary, LearnError> {
    let p = dir.join(SUMMARY_FILE);
    let text = std::fs::read_to_string(&p).map_err(|e| LearnError::io(&p, e))?;
    serde_json::from_str(&text).map_err(|e| LearnError::BadInput(format!("{}: not a run summary: {e}", p.display())))
}

/// A curve's final evaluation (the last) and its best (the highest return), as
/// a run's summary reports them.
pub fn final_and_best(curve: &[EvalRow]) -> Option<(&EvalRow, &EvalRow)> {
    Some((curve.last()?, curve.iter().max_by(|a, b| a.ret.total_cmp(&b.ret))?))
}

/// Reads a run's evaluation curve from `metrics.jsonl`.
pub fn read_curve(dir: &Path) -> Result<Vec<EvalRow>, LearnError> {
    let p = dir.join(METRICS_FILE);
    let text = std::fs::read_to_string(&p).map_err(|e| LearnError::io(&p, e))?;
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(k, l)| {
            serde_json::from_str(l).map_err(|e| LearnError::BadInput(format!("{}: line {}: {e}", p.display(), k + 1)))
        })
        .collect()
}
