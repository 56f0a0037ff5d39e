//! One training run, in four phases: open the run directory (fresh, resume or
//! finished, [`macca_data::RunLayout`]), build the reward source, run the
//! update rounds with periodic evaluation in the batched simulator, and finish
//! (the mask report of reward mode `macca`, the final actors, `summary.json`).
//!
//! The run directory's files are in [`crate::records`]; its checkpoint in
//! [`crate::checkpoint`]. Every random draw of round `k` comes from libtorch's
//! generator seeded with a hash of `(seed, k)` at the start of the round, and
//! every optimiser's state is checkpointed, so a run resumed from round `k`
//! computes what an uninterrupted run computes (for one thread count).

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use macca_behaviour::discrete::EpisodeBatch;
use macca_behaviour::evaluate;
use macca_causal::{CausalModel, FitProgress, Prepared};
use macca_data::{normalised_score, write_atomic, Card, DataError, DirLock, RunState};
use macca_envs::BatchEnv;
use macca_nn::checkpoint::PolicyMeta;

use crate::checkpoint::{
    load_learner, read_checkpoint, save_checkpoint, CheckpointMeta, SavedCheckpoint, CAUSAL_PREFIX,
};
use crate::config::{RewardMode, Schedule, TrainConfig};
use crate::data::{Batch, OfflineData};
use crate::discrete::{DiscretePolicy, EpisodeData};
use crate::learner::{Learner, OfflineLearner};
use crate::phases::{self, timed, Phase};
use crate::plumbing::Terms;
use crate::records::{
    final_and_best, read_config, read_summary, CausalInit, CausalSummary, EvalRow, FinalTest, RunConfig, RunSummary,
    ACTORS_FILE, CAUSAL_DIR, CHECKPOINT_FILE, CHECKPOINT_META, CONFIG_FILE, METRICS_FILE, RUN_LAYOUT, SUMMARY_FILE,
};
use crate::rewards::RewardSource;
use crate::LearnError;

/// Progress reports of a run.
pub trait TrainProgress {
    /// After every round: how much of the budget is done, of how much (rounds,
    /// or the transitions a SMAC map's budget counts).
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
    fn stop_after_checkpoint(&mut self, step: usize) -> bool {
        self.0.note(&format!("causal model checkpoint at step {step}"));
        false
    }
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
    /// Reward mode `macca`: start from this fitted causal model (its run
    /// directory), as `macca causal fit` wrote it.
    pub causal_init: Option<&'a Path>,
}

/// The identity a run of `cfg` on the dataset with `card` records in `config.json`.
pub(crate) fn run_config(
    cfg: &TrainConfig,
    card: &Card,
    dataset_label: &str,
    causal_init: Option<CausalInit>,
) -> RunConfig {
    RunConfig {
        version: crate::records::CONFIG_VERSION,
        dataset: dataset_label.to_string(),
        env: card.env.clone(),
        tier: card.tier,
        transitions: card.transitions,
        threads: Some(tch::get_num_threads().max(1) as usize),
        causal_init,
        config: cfg.clone(),
    }
}

/// Refuses the run in `dir` unless it is the run `want` describes.
fn check_same_run(dir: &Path, want: &RunConfig) -> Result<(), DataError> {
    let p = dir.join(CONFIG_FILE);
    let mismatch = |msg: String| DataError::Mismatch {
        path: p.display().to_string(),
        msg,
    };
    let old = read_config(dir).map_err(|e| mismatch(e.to_string()))?;
    let finished = dir.join(SUMMARY_FILE).is_file();
    if !old.same_run_as(want) {
        return Err(mismatch(if finished {
            "finished with another configuration or dataset than this one; use another --out or --fresh".into()
        } else {
            "the checkpoint in this run directory is from a different configuration or dataset; use another --out \
             or --fresh"
                .into()
        }));
    }
    if let (Some(was), Some(now), false) = (old.threads, want.threads, finished) {
        if was != now {
            return Err(mismatch(format!(
                "field threads: the run was started with {was} libtorch thread(s) and would resume with {now}, \
                 which changes its numbers; resume with --threads {was}, or use another --out or --fresh"
            )));
        }
    }
    Ok(())
}

/// Set by [`request_stop`] (from a signal handler: a cluster's warning before
/// its time limit, say); a run asked to stop writes a checkpoint after its
/// current round and returns [`LearnError::Interrupted`].
static STOP: AtomicBool = AtomicBool::new(false);

/// Asks the running training to checkpoint and stop after its current round
/// (async-signal-safe: one atomic store).
pub fn request_stop() {
    STOP.store(true, Ordering::Relaxed);
}

/// Whether [`request_stop`] was called.
pub fn stop_requested() -> bool {
    STOP.load(Ordering::Relaxed)
}

/// Where the run of `want` in `dir` stands, without changing anything: finished
/// (an error if it finished as another run), at the checkpoint of a round, or
/// not started.
pub fn run_status(dir: &Path, want: &RunConfig) -> Result<RunStatus, LearnError> {
    if RUN_LAYOUT.is_finished(dir) {
        check_same_run(dir, want)?;
        return Ok(RunStatus::Finished(Box::new(read_summary(dir)?)));
    }
    Ok(match crate::checkpoint::checkpoint_round(dir) {
        Some(r) => RunStatus::AtCheckpoint(r),
        None => RunStatus::NotStarted,
    })
}

/// What [`run_status`] finds.
#[derive(Clone, Debug, PartialEq)]
pub enum RunStatus {
    Finished(Box<RunSummary>),
    AtCheckpoint(usize),
    NotStarted,
}

/// The fitted causal model at `dir` and its record in `config.json`.
pub(crate) fn load_causal_init(dir: &Path) -> Result<(CausalModel, CausalInit), LearnError> {
    let model = macca_causal::fit_run::load_fitted(dir)?;
    let digest = macca_causal::store::model_digest(dir)?;
    let init = CausalInit {
        run: dir.display().to_string(),
        digest,
        steps: model.steps_done(),
    };
    Ok((model, init))
}

/// A run of one learner on a dataset directory, as `macca train` and the
/// Python package's `macca.train` start it.
pub struct TrainRequest<'a> {
    /// icql, omar, maicq, qmix-cql, shaq, shaq-cql or sqddpg (`None`: from the configuration file or a `--set`).
    pub algo: Option<&'a str>,
    /// team, individual or macca (`None`: from the file or a `--set`, else team).
    pub reward: Option<&'a str>,
    pub dataset: &'a Path,
    /// `None`: from the file or a `--set`, else 0.
    pub seed: Option<u64>,
    pub out: &'a Path,
    /// Reward mode macca: start from the causal model fitted in this run directory.
    pub causal: Option<&'a Path>,
    /// A TOML configuration file, then `key=value` overrides.
    pub config: Option<&'a Path>,
    pub sets: &'a [String],
    pub fresh: bool,
    pub stop_after: Option<usize>,
}

/// The resolved configuration of `req` for a dataset with `card`.
pub(crate) fn request_config(req: &TrainRequest, card: &Card) -> Result<TrainConfig, LearnError> {
    let flags = crate::Flags {
        algo: req.algo.map(crate::Algo::parse).transpose()?,
        reward: req.reward.map(RewardMode::parse).transpose()?,
        seed: req.seed,
        causal_init: req.causal.is_some(),
    };
    let mut cfg = TrainConfig::resolve(flags, card, req.config, req.sets)?;
    // A fitted model brings its own settings: the run records those.
    if let (Some(dir), RewardMode::Macca) = (req.causal, cfg.reward) {
        cfg.causal = macca_causal::fit_run::load_fitted(dir)?.cfg.clone();
    }
    Ok(cfg)
}

/// Refuses a dataset the learners cannot take: one whose environment has no
/// simulator to evaluate in (a particle scenario for continuous actions, a SMAC
/// map for discrete ones).
pub fn trainable(card: &Card, dataset: &Path) -> Result<(), LearnError> {
    let known = match card.action_space.n_discrete() {
        Some(_) => macca_envs::smac::SmacMap::parse(&card.env).is_ok(),
        None => card.env_id().is_some(),
    };
    if known {
        return Ok(());
    }
    Err(LearnError::BadInput(format!(
        "{}: dataset card: env '{}' has no simulator to evaluate in (expected one of: {})",
        dataset.display(),
        card.env,
        macca_envs::catalog::all_scenario_names().join(", ")
    )))
}

/// Trains (or resumes, or finds finished) the run of `req`: its summary, and
/// whether it was finished already.
pub fn train_request(req: &TrainRequest, progress: &mut dyn TrainProgress) -> Result<(RunSummary, bool), LearnError> {
    let card = macca_data::Dataset::load_card(req.dataset)?;
    let cfg = request_config(req, &card)?;
    let label = req.dataset.display().to_string();
    let init = match req.causal {
        Some(dir) if cfg.reward == RewardMode::Macca => Some(load_causal_init(dir)?.1),
        _ => None,
    };
    let want = run_config(&cfg, &card, &label, init);
    if !req.fresh {
        if let RunStatus::Finished(s) = run_status(req.out, &want)? {
            return Ok((*s, true));
        }
    }
    let opts = RunOptions {
        out: Some(req.out),
        dataset_label: label,
        fresh: req.fresh,
        stop_after: req.stop_after,
        causal_init: req.causal,
    };
    trainable(&card, req.dataset)?;
    if cfg.discrete {
        let data = EpisodeData::load(req.dataset)?.subset(cfg.episodes.subset, cfg.seed);
        return Ok((train_episodes(&data, &cfg, &opts, progress)?, false));
    }
    let env = card.env_id().expect("trainable: a particle scenario");
    let data = OfflineData::new(macca_causal::DatasetTensors::new(macca_data::Dataset::load(
        req.dataset,
    )?))?;
    let mut eval_env = macca_behaviour::eval_env(env, cfg.eval_episodes, cfg.seed)?;
    Ok((train(&data, &cfg, &mut eval_env, &opts, progress)?, false))
}

/// Trains `cfg.algo` on `data`, evaluating with `eval_env` (its controlled agents
/// are the dataset's agents; `eval_episodes` environments). Resumes from the
/// checkpoint in `opts.out` when there is one of the same run, refuses one of
/// another run, and returns a finished run's summary as it is.
pub fn train(
    data: &OfflineData,
    cfg: &TrainConfig,
    eval_env: &mut BatchEnv,
    opts: &RunOptions,
    progress: &mut dyn TrainProgress,
) -> Result<RunSummary, LearnError> {
    check_run(cfg, opts)?;
    let card = &data.tensors.card;
    if cfg.reward == RewardMode::Individual && data.individual().is_none() {
        return Err(LearnError::BadInput(format!(
            "--reward individual needs the dataset's individual_rewards, which dataset ({} {}) does not have",
            card.env, card.tier
        )));
    }
    if eval_env.n_controlled() as i64 != data.n {
        return Err(LearnError::BadInput(format!(
            "the evaluation environment controls {} agents, the dataset has {}",
            eval_env.n_controlled(),
            data.n
        )));
    }
    if data.obs_dim < eval_env.obs_dim() as i64 {
        return Err(LearnError::BadInput(format!(
            "the dataset's observations are {} wide, the environment's {}",
            data.obs_dim,
            eval_env.obs_dim()
        )));
    }
    let (init_model, init) = causal_init(cfg, card, opts)?;
    let run_cfg = run_config(cfg, card, &opts.dataset_label, init);
    // Phase 1: the run directory.
    let (opened, _lock) = open(&run_cfg, opts, progress)?;
    let saved = match opened {
        Opened::Finished(s) => return Ok(*s),
        Opened::Fresh => None,
        Opened::Resume(saved) => saved.map(|s| *s),
    };
    // Phase 2: the reward source and the learner.
    tch::manual_seed(cfg.seed as i64);
    let causal_dir: Option<PathBuf> = opts.out.map(|d| d.join(CAUSAL_DIR));
    let mut src = RewardSource::new(cfg, data, causal_dir.as_deref(), init_model, &mut FitNotes(progress))?;
    tch::manual_seed(cfg.seed as i64 ^ 0x5EED);
    let learner = Learner::new(cfg, data);
    let kind = Transitions {
        data,
        batch: Batch::new(data, cfg.batch),
        eval_env,
        seed: cfg.seed,
    };
    // Phases 3 and 4.
    drive(
        kind,
        learner,
        &mut src,
        saved,
        &run_cfg,
        cfg,
        opts,
        progress,
        |src, progress| match src.model() {
            Some(model) => {
                let rows = Prepared::new(&data.tensors)?.sample(macca_causal::fit::REPORT_ROWS);
                Ok(Some(causal_report(model, &rows, causal_dir.as_deref(), progress)?))
            }
            None => Ok(None),
        },
    )
}

/// The fitted causal model a run starts from (`--causal`), checked against the
/// dataset, and its record for the run's configuration.
fn causal_init(
    cfg: &TrainConfig,
    card: &Card,
    opts: &RunOptions,
) -> Result<(Option<CausalModel>, Option<CausalInit>), LearnError> {
    Ok(match opts.causal_init {
        Some(dir) if cfg.reward == RewardMode::Macca => {
            let (m, rec) = load_causal_init(dir)?;
            m.check_dataset(card, &format!("{} ({} {})", opts.dataset_label, card.env, card.tier))?;
            (Some(m), Some(rec))
        }
        Some(dir) => {
            return Err(LearnError::BadInput(format!(
                "--causal {}: only reward mode macca uses a causal model (this run's is {})",
                dir.display(),
                cfg.reward.name()
            )))
        }
        None => (None, None),
    })
}

/// Trains `cfg.algo` (a discrete learner) on the episodes of a SMAC dataset,
/// evaluating it in greedy battles of the dataset's map; otherwise as [`train`].
pub fn train_episodes(
    data: &EpisodeData,
    cfg: &TrainConfig,
    opts: &RunOptions,
    progress: &mut dyn TrainProgress,
) -> Result<RunSummary, LearnError> {
    check_run(cfg, opts)?;
    let card = &data.card;
    let (init_model, init) = causal_init(cfg, card, opts)?;
    let run_cfg = run_config(cfg, card, &opts.dataset_label, init);
    let (opened, _lock) = open(&run_cfg, opts, progress)?;
    let saved = match opened {
        Opened::Finished(s) => return Ok(*s),
        Opened::Fresh => None,
        Opened::Resume(saved) => saved.map(|s| *s),
    };
    tch::manual_seed(cfg.seed as i64);
    let causal_dir: Option<PathBuf> = opts.out.map(|d| d.join(CAUSAL_DIR));
    // The causal model's rows: every step of the episodes the run learns from.
    let rows = match cfg.reward {
        RewardMode::Macca => Some(data.causal_rows()?),
        _ => None,
    };
    let mut src = RewardSource::for_episodes(
        cfg,
        data,
        rows.as_ref(),
        causal_dir.as_deref(),
        init_model,
        &mut FitNotes(progress),
    )?;
    // Past the fit, the masks' figures need only a sample of the rows.
    let rows = rows.map(|r| r.sample(macca_causal::fit::REPORT_ROWS.max(crate::rewards::DENSITY_ROWS)));
    tch::manual_seed(cfg.seed as i64 ^ 0x5EED);
    // One driver, whichever learner: the batch kind of episodes.
    macro_rules! drive_with {
        ($learner:expr) => {
            drive(
                Episodes::new(data, cfg, rows.as_ref()),
                $learner,
                &mut src,
                saved,
                &run_cfg,
                cfg,
                opts,
                progress,
                |src, progress| match (src.model(), &rows) {
                    (Some(model), Some(rows)) => Ok(Some(causal_report(
                        model,
                        &rows.sample(macca_causal::fit::REPORT_ROWS),
                        causal_dir.as_deref(),
                        progress,
                    )?)),
                    _ => Ok(None),
                },
            )
        };
    }
    use crate::discrete::{icql::DiscreteIcql, maicq::DiscreteMaicq, omar::DiscreteOmar};
    use crate::discrete::{qmix_cql::DiscreteQmixCql, shaq::DiscreteShaq, sqddpg::DiscreteSqddpg};
    match cfg.algo {
        crate::Algo::Icql => drive_with!(DiscreteIcql::new(cfg, data)),
        crate::Algo::Omar => drive_with!(DiscreteOmar::new(cfg, data)),
        crate::Algo::Maicq => drive_with!(DiscreteMaicq::new(cfg, data)),
        crate::Algo::QmixCql => drive_with!(DiscreteQmixCql::new(cfg, data)),
        crate::Algo::Shaq | crate::Algo::ShaqCql => drive_with!(DiscreteShaq::new(cfg, data)),
        crate::Algo::Sqddpg => drive_with!(DiscreteSqddpg::new(cfg, data)),
    }
}

/// Refuses a configuration or options a run cannot start with.
fn check_run(cfg: &TrainConfig, opts: &RunOptions) -> Result<(), LearnError> {
    cfg.validate()?;
    if opts.stop_after == Some(0) {
        return Err(LearnError::BadInput(
            "--stop-after: expected at least 1 round (0 would stop before the first)".into(),
        ));
    }
    Ok(())
}

/// Phase 1: opens the run directory of `run_cfg` (none: a fresh run), and
/// holds its lock for as long as the run writes there.
fn open(
    run_cfg: &RunConfig,
    opts: &RunOptions,
    progress: &mut dyn TrainProgress,
) -> Result<(Opened, Option<DirLock>), LearnError> {
    match opts.out {
        Some(dir) => {
            let lock = DirLock::take(dir)?;
            Ok((open_run(dir, run_cfg, opts.fresh, progress)?, Some(lock)))
        }
        None => Ok((Opened::Fresh, None)),
    }
}

/// Phases 3 and 4 of a run of either batch kind: resumes `learner` and `src`
/// from `saved`, runs the rounds, and writes the report (`report` gives the
/// causal model's part).
#[allow(clippy::too_many_arguments)]
fn drive<K: BatchKind>(
    mut kind: K,
    mut learner: K::Learner,
    src: &mut RewardSource,
    saved: Option<SavedCheckpoint>,
    run_cfg: &RunConfig,
    cfg: &TrainConfig,
    opts: &RunOptions,
    progress: &mut dyn TrainProgress,
    report: impl FnOnce(&RewardSource, &mut dyn TrainProgress) -> Result<Option<CausalSummary>, LearnError>,
) -> Result<RunSummary, LearnError> {
    let init_steps = run_cfg.causal_init.as_ref().map_or(0, |c| c.steps);
    let mut state = LoopState::default();
    if let Some(saved) = saved {
        state = resume(&saved, &learner, src, cfg.schedule, init_steps)?;
        progress.note(&format!("resuming from the checkpoint at round {}", state.round));
    }
    // Phase 3: the update rounds (the dataset is in tensors by now: see tune_allocator).
    macca_nn::tune_allocator();
    let mut rounds = Rounds {
        kind: &mut kind,
        cfg,
        metrics: match opts.out {
            Some(dir) => Some(Metrics::open(dir, &state.curve)?),
            None => None,
        },
        started: Instant::now(),
        state,
    };
    rounds.run(&mut learner, src, opts, progress)?;
    let Rounds { mut metrics, state, .. } = rounds;
    // Phase 4: the report.
    let seconds = state.seconds;
    if let Some(m) = metrics.as_mut() {
        m.flush()?;
    }
    let causal = report(src, progress)?;
    let final_test = timed(Phase::Eval, || kind.final_test(&learner))?;
    if let Some(f) = &final_test {
        progress.note(&format!(
            "final test: win rate {:.3}, mean return {:.3} over {} greedy battles",
            f.win_rate, f.mean_return, f.battles
        ));
    }
    let mut summary = summarise(cfg, run_cfg, &state.curve, seconds, causal);
    summary.final_test = final_test;
    if let Some(dir) = opts.out {
        finish(dir, &learner, &summary)?;
    }
    Ok(summary)
}

/// What the driver samples and how it plays a learner: a batch kind. Round
/// `k` samples its batch and runs the update round on it; an evaluation gives
/// the mean return (and, where the simulator has battles, the win rate).
pub trait BatchKind {
    type Learner: OfflineLearner;
    fn card(&self) -> &Card;
    /// How long a run of `cfg` trains, and when it is evaluated.
    fn budget(&self, cfg: &TrainConfig) -> Budget;
    /// Round `k`: its loss terms and the transitions its batch held (counted
    /// by a [`Budget::Transitions`]).
    fn round(
        &mut self,
        k: usize,
        learner: &mut Self::Learner,
        src: &mut RewardSource,
    ) -> Result<(Terms, usize), LearnError>;
    fn evaluate(&mut self, learner: &Self::Learner) -> Result<(f64, Option<f64>), LearnError>;
    /// Reward mode `macca`: the causal model's density rates.
    fn densities(&self, src: &mut RewardSource) -> Result<Option<(f64, f64)>, LearnError>;
    /// The test after the last round, where the kind has one.
    fn final_test(&mut self, _learner: &Self::Learner) -> Result<Option<FinalTest>, LearnError> {
        Ok(None)
    }
}

/// How long a run trains, and when it is evaluated.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Budget {
    /// `rounds` update rounds, an evaluation every `every` rounds and after
    /// the last (the particle scenarios, as OMAR's code).
    Rounds { rounds: usize, every: usize },
    /// Rounds until `total` transitions were consumed (the steps the batches'
    /// episodes have), an evaluation whenever another `every` were, and after
    /// the last round (the SMAC code's `t_max` and `test_interval`).
    Transitions { total: usize, every: usize },
}

impl Budget {
    fn finished(self, round: usize, consumed: usize) -> bool {
        match self {
            Budget::Rounds { rounds, .. } => round >= rounds,
            Budget::Transitions { total, .. } => consumed >= total,
        }
    }

    /// Whether an evaluation is due before round `round`, with `curve` so far.
    fn eval_due(self, round: usize, consumed: usize, curve: &[EvalRow]) -> bool {
        match self {
            Budget::Rounds { every, .. } => round.is_multiple_of(every) && !curve.iter().any(|r| r.round == round),
            Budget::Transitions { every, .. } => match curve.last() {
                None => true,
                Some(r) => r.round != round && consumed / every > r.transitions.unwrap_or(0) / every,
            },
        }
    }

    /// What a progress report counts: rounds, or transitions.
    fn progress(self, round: usize, consumed: usize) -> (usize, usize) {
        match self {
            Budget::Rounds { rounds, .. } => (round, rounds),
            Budget::Transitions { total, .. } => (consumed.min(total), total),
        }
    }
}

/// Transitions `[N, B, ...]` of a continuous dataset, evaluated with the
/// deterministic actors in the batched particle simulator.
struct Transitions<'a> {
    data: &'a OfflineData,
    batch: Batch,
    eval_env: &'a mut BatchEnv,
    seed: u64,
}

impl BatchKind for Transitions<'_> {
    type Learner = Learner;
    fn card(&self) -> &Card {
        &self.data.tensors.card
    }
    fn budget(&self, cfg: &TrainConfig) -> Budget {
        Budget::Rounds {
            rounds: cfg.rounds,
            every: cfg.eval_every,
        }
    }
    fn round(&mut self, k: usize, learner: &mut Learner, src: &mut RewardSource) -> Result<(Terms, usize), LearnError> {
        macca_nn::seed_step(self.seed, k);
        timed(Phase::Sample, || self.batch.sample(self.data));
        Ok((round(learner, src, &self.batch)?, 0))
    }
    fn evaluate(&mut self, learner: &Learner) -> Result<(f64, Option<f64>), LearnError> {
        let (ret, _) = evaluate(self.eval_env, &learner.ac.actors, self.seed ^ 0xE7A1_0000)?;
        Ok((ret, None))
    }
    fn densities(&self, src: &mut RewardSource) -> Result<Option<(f64, f64)>, LearnError> {
        src.densities(self.data)
    }
}

/// Padded episodes `[T, B, N, ...]` of a SMAC dataset, evaluated in greedy
/// battles of its map (over the available actions of the learner's agent network).
struct Episodes<'a, L> {
    data: &'a EpisodeData,
    cfg: &'a TrainConfig,
    /// A sample of the episodes' steps as the causal model's rows (reward mode macca).
    rows: Option<&'a Prepared>,
    _learner: std::marker::PhantomData<L>,
}

impl<'a, L: DiscretePolicy> Episodes<'a, L> {
    fn new(data: &'a EpisodeData, cfg: &'a TrainConfig, rows: Option<&'a Prepared>) -> Episodes<'a, L> {
        Episodes {
            data,
            cfg,
            rows,
            _learner: std::marker::PhantomData,
        }
    }

    /// `battles` greedy battles of the learner's agent network, those of `seed`.
    fn battles(&self, learner: &L, battles: usize, seed: u64) -> Result<macca_behaviour::discrete::Greedy, LearnError> {
        let threads = tch::get_num_threads().max(1) as usize;
        Ok(macca_behaviour::discrete::evaluate(
            self.data.map,
            learner.agent(),
            battles,
            seed,
            threads,
        )?)
    }
}

impl<L> BatchKind for Episodes<'_, L>
where
    L: OfflineLearner<Batch = EpisodeBatch> + DiscretePolicy,
{
    type Learner = L;
    fn card(&self) -> &Card {
        &self.data.card
    }
    fn budget(&self, cfg: &TrainConfig) -> Budget {
        Budget::Transitions {
            total: cfg.episodes.transitions,
            every: cfg.episodes.eval_transitions,
        }
    }
    fn round(&mut self, k: usize, learner: &mut L, src: &mut RewardSource) -> Result<(Terms, usize), LearnError> {
        let seed = self.cfg.seed;
        macca_nn::seed_step(seed, k);
        let b = timed(Phase::Sample, || self.data.sample(self.cfg.batch, seed, k))?;
        let consumed = b.mask.iter().filter(|&&m| m > 0.0).count();
        // Under TCPA the causal step runs before the update, not beside its
        // first part as on transitions: two streams of libtorch's ops on its
        // two threads took MACCA-OMAR's round on 5m_vs_6m from 400 to 580 ms.
        let r = timed(Phase::Causal, || src.episode_rewards(&b, self.data.n as i64))?;
        Ok((learner.update(&b, &r), consumed))
    }
    fn evaluate(&mut self, learner: &L) -> Result<(f64, Option<f64>), LearnError> {
        let g = self.battles(learner, self.cfg.eval_episodes, self.cfg.seed)?;
        Ok((g.mean_return, Some(g.win_rate)))
    }
    fn densities(&self, src: &mut RewardSource) -> Result<Option<(f64, f64)>, LearnError> {
        match self.rows {
            Some(rows) => src.densities_on(rows),
            None => Ok(None),
        }
    }
    /// `episodes.final_battles` greedy battles on battles no evaluation saw.
    fn final_test(&mut self, learner: &L) -> Result<Option<FinalTest>, LearnError> {
        if self.cfg.episodes.final_battles == 0 {
            return Ok(None);
        }
        let g = self.battles(
            learner,
            self.cfg.episodes.final_battles,
            self.cfg.seed ^ FINAL_TEST_SALT,
        )?;
        Ok(Some(FinalTest {
            battles: g.episodes,
            win_rate: g.win_rate,
            mean_return: g.mean_return,
        }))
    }
}

/// The stream of the final test's battles (another than the evaluations').
const FINAL_TEST_SALT: u64 = 0xF1A7_7E57;

/// One update round on batch `b`. Under TCPA the causal-model step (its
/// random numbers drawn first, here, in the order of a sequential round) runs
/// beside the part of the update that does not need the rewards, on two of
/// libtorch's threads where there are two: the numbers do not depend on
/// which thread runs which, as neither draws nor shares what the other writes.
pub fn round<L>(learner: &mut L, src: &mut RewardSource, b: &Batch) -> Result<Terms, LearnError>
where
    L: OfflineLearner<Batch = Batch> + Send,
    L::Part: Send,
{
    let n = b.obs.size()[0];
    let Some(inputs) = src.step_inputs(b)? else {
        let r = timed(Phase::Causal, || src.rewards(b, n))?;
        return Ok(learner.update(b, &r));
    };
    let threads = tch::get_num_threads().max(1) as usize;
    let own = b.shallow();
    let (l, s) = (&mut *learner, &mut *src);
    let start = Instant::now();
    let ((part, inner_a), (r, inner_b)) = macca_kernels::pool::join(
        threads,
        move || phases::carried(|| l.before_reward(&own)),
        move || phases::carried(|| timed(Phase::Causal, || s.step(inputs))),
    );
    let wall = start.elapsed().as_secs_f64();
    phases::add(&inner_a);
    phases::add(&inner_b);
    let busy: f64 = inner_a.iter().chain(&inner_b).sum();
    phases::add_seconds(Phase::Overlap, (wall - busy).min(0.0));
    Ok(learner.after_reward(part, b, &r?))
}

/// Phase 3: the update rounds from `state.round` to `cfg.rounds`, with an
/// evaluation every `eval_every` rounds (and after the last), a checkpoint every
/// `checkpoint_every` rounds, and `metrics.jsonl` appended to.
struct Rounds<'a, K: BatchKind> {
    kind: &'a mut K,
    cfg: &'a TrainConfig,
    metrics: Option<Metrics>,
    started: Instant,
    state: LoopState,
}

impl<K: BatchKind> Rounds<'_, K> {
    /// Seconds of the run so far (before this process and since it started).
    fn seconds(&self) -> f64 {
        self.state.seconds + self.started.elapsed().as_secs_f64()
    }

    fn run(
        &mut self,
        learner: &mut K::Learner,
        src: &mut RewardSource,
        opts: &RunOptions,
        progress: &mut dyn TrainProgress,
    ) -> Result<(), LearnError> {
        let cfg = self.cfg;
        let budget = self.kind.budget(cfg);
        let mut k = self.state.round;
        while !budget.finished(k, self.state.consumed) {
            if budget.eval_due(k, self.state.consumed, &self.state.curve) {
                self.evaluate(k, budget, learner, src, progress)?;
            }
            let (terms, consumed) = self.kind.round(k, learner, src)?;
            if !(terms.critic.is_finite() && terms.actor.is_finite()) {
                return Err(LearnError::Diverged(format!(
                    "non-finite loss at round {k} (critic {}, actor {}); the last checkpoint is kept",
                    terms.critic, terms.actor
                )));
            }
            self.state.last_terms = Some(terms);
            self.state.consumed += consumed;
            k += 1;
            self.state.round = k;
            let (done, total) = budget.progress(k, self.state.consumed);
            progress.round(done, total);
            let stop = opts.stop_after == Some(k) || stop_requested();
            if let (Some(dir), true) = (
                opts.out,
                (k.is_multiple_of(cfg.checkpoint_every) || stop) && !budget.finished(k, self.state.consumed),
            ) {
                self.checkpoint(dir, k, learner, src)?;
                progress.note(&format!("checkpoint after round {k}"));
                if stop {
                    return Err(LearnError::Interrupted(format!(
                        "stopped after round {k} as asked (--stop-after or a signal); the run resumes from {}",
                        dir.display()
                    )));
                }
            }
        }
        if !self.state.curve.iter().any(|r| r.round == k) {
            self.evaluate(k, budget, learner, src, progress)?;
        }
        self.state.seconds = self.seconds();
        self.started = Instant::now();
        Ok(())
    }

    /// One evaluation before round `round` (the deterministic actors in the
    /// simulator), appended to the curve and `metrics.jsonl`.
    fn evaluate(
        &mut self,
        round: usize,
        budget: Budget,
        learner: &K::Learner,
        src: &mut RewardSource,
        progress: &mut dyn TrainProgress,
    ) -> Result<(), LearnError> {
        let (ret, win_rate) = timed(Phase::Eval, || self.kind.evaluate(learner))?;
        if !ret.is_finite() {
            return Err(LearnError::Diverged(format!(
                "evaluation return is {ret} at round {round}; training stopped"
            )));
        }
        // The masks' density rates are part of the evaluation's cost.
        let (rho_sr, rho_ar) = timed(Phase::Eval, || self.kind.densities(src))?.unzip();
        let refs = self.kind.card().reference_scores;
        let row = EvalRow {
            round,
            ret,
            score: match (refs.random, refs.expert) {
                (Some(r), Some(e)) => normalised_score(ret, r, e),
                _ => None,
            },
            terms: self.state.last_terms.clone(),
            causal_mse: src.take_causal_mse(),
            rho_sr,
            rho_ar,
            win_rate,
            transitions: matches!(budget, Budget::Transitions { .. }).then_some(self.state.consumed),
            seconds: self.seconds(),
        };
        if let Some(m) = self.metrics.as_mut() {
            m.append(&row)?;
        }
        progress.eval(&row);
        self.state.curve.push(row);
        Ok(())
    }

    /// The checkpoint after round `round` (metrics flushed first: a resume keeps
    /// the curve the checkpoint holds).
    fn checkpoint(
        &mut self,
        dir: &Path,
        round: usize,
        learner: &K::Learner,
        src: &RewardSource,
    ) -> Result<(), LearnError> {
        if let Some(m) = self.metrics.as_mut() {
            m.flush()?;
        }
        let meta = CheckpointMeta {
            round,
            curve: self.state.curve.clone(),
            seconds: self.seconds(),
            last_terms: self.state.last_terms.clone(),
            causal_mse: src.causal_mse_state(),
            consumed: self.state.consumed,
        };
        save_checkpoint(dir, learner, src, &meta)
    }
}

/// What a run directory holds when it is opened.
enum Opened {
    Fresh,
    /// A checkpoint of the same run (none: a TCB run stopped in its causal fit,
    /// which the reward source resumes).
    Resume(Option<Box<SavedCheckpoint>>),
    Finished(Box<RunSummary>),
}

/// Phase 1: opens run directory `dir` for `run_cfg` (see [`RUN_LAYOUT`]).
fn open_run(
    dir: &Path,
    run_cfg: &RunConfig,
    fresh: bool,
    progress: &mut dyn TrainProgress,
) -> Result<Opened, LearnError> {
    Ok(match RUN_LAYOUT.open(dir, fresh, |d| check_same_run(d, run_cfg))? {
        RunState::Finished => Opened::Finished(Box::new(read_summary(dir)?)),
        RunState::Resume => {
            let saved = read_checkpoint(dir)?;
            let fit_kept = dir.join(CAUSAL_DIR).is_dir();
            if saved.is_none() && !(run_cfg.config.schedule == Schedule::Tcb && fit_kept) {
                progress.note(&format!(
                    "{}: a checkpoint of the older format without its {CHECKPOINT_META} (cut off at the first \
                     checkpoint); starting afresh",
                    dir.join(CHECKPOINT_FILE).display()
                ));
                RUN_LAYOUT.clear(dir)?;
                write_config(dir, run_cfg)?;
                return Ok(Opened::Fresh);
            }
            Opened::Resume(saved.map(Box::new))
        }
        RunState::Fresh => {
            write_config(dir, run_cfg)?;
            Opened::Fresh
        }
    })
}

fn write_config(dir: &Path, run_cfg: &RunConfig) -> Result<(), LearnError> {
    let mut text = serde_json::to_string_pretty(run_cfg).expect("config serialises");
    text.push('\n');
    Ok(write_atomic(&dir.join(CONFIG_FILE), text.as_bytes())?)
}

/// Where the loop stands: the next round, the curve so far, the seconds spent
/// before this process, and the last round's loss terms.
#[derive(Default)]
struct LoopState {
    round: usize,
    /// Transitions the batches held so far (the SMAC maps' budget).
    consumed: usize,
    curve: Vec<EvalRow>,
    seconds: f64,
    last_terms: Option<Terms>,
}

/// Loads checkpoint `saved` into `learner` and `src`.
fn resume(
    saved: &SavedCheckpoint,
    learner: &impl OfflineLearner,
    src: &mut RewardSource,
    schedule: Schedule,
    init_steps: usize,
) -> Result<LoopState, LearnError> {
    load_learner(saved, learner)?;
    match (saved.has_causal(), src.trained_model_mut()) {
        (true, Some(m)) => m.restore_state(CAUSAL_PREFIX, &saved.file)?,
        (true, None) => {
            return Err(LearnError::Mismatch(format!(
                "{}: holds a causal model, which this configuration does not train",
                saved.file.path.display()
            )))
        }
        (false, Some(_)) => {
            return Err(LearnError::Mismatch(format!(
                "{}: a checkpoint without its causal model (an older format); rerun with --fresh",
                saved.file.path.display()
            )))
        }
        (false, None) => {}
    }
    let meta = &saved.meta;
    if let Some(acc) = meta.causal_mse {
        src.restore_causal_mse(acc);
    }
    // TCPA takes one causal step per round.
    if let (Some(m), Schedule::Tcpa) = (src.model(), schedule) {
        if m.steps_done() != init_steps + meta.round {
            return Err(LearnError::Mismatch(format!(
                "{}: the causal model is at step {}, the checkpoint at round {} (a checkpoint cut off while being \
                 written); rerun with --fresh",
                saved.file.path.display(),
                m.steps_done() - init_steps.min(m.steps_done()),
                meta.round
            )));
        }
    }
    Ok(LoopState {
        round: meta.round,
        consumed: meta.consumed,
        curve: meta.curve.clone(),
        seconds: meta.seconds,
        last_terms: meta.last_terms.clone(),
    })
}

/// `metrics.jsonl`: rewritten with the curve so far, then appended to.
struct Metrics {
    w: std::io::BufWriter<std::fs::File>,
    path: PathBuf,
}

impl Metrics {
    fn open(dir: &Path, curve: &[EvalRow]) -> Result<Metrics, LearnError> {
        let path = dir.join(METRICS_FILE);
        let mut text = String::new();
        for row in curve {
            text.push_str(&serde_json::to_string(row).expect("row serialises"));
            text.push('\n');
        }
        write_atomic(&path, text.as_bytes())?;
        let f = std::fs::OpenOptions::new()
            .append(true)
            .open(&path)
            .map_err(|e| LearnError::io(&path, e))?;
        Ok(Metrics {
            w: std::io::BufWriter::new(f),
            path,
        })
    }

    fn append(&mut self, row: &EvalRow) -> Result<(), LearnError> {
        writeln!(self.w, "{}", serde_json::to_string(row).expect("row serialises"))
            .map_err(|e| LearnError::io(&self.path, e))
    }

    fn flush(&mut self) -> Result<(), LearnError> {
        self.w.flush().map_err(|e| LearnError::io(&self.path, e))
    }
}

/// The causal model's masks and reward errors over [`macca_causal::fit::REPORT_ROWS`] dataset rows,
/// kept in the run's `causal/` (with the mask snapshots a TCB fit left there).
fn causal_report(
    model: &CausalModel,
    prepared: &Prepared,
    causal_dir: Option<&Path>,
    progress: &mut dyn TrainProgress,
) -> Result<CausalSummary, LearnError> {
    progress.note(&format!(
        "computing the causal model's masks and reward errors over {} dataset rows",
        prepared.len()
    ));
    let snapshots = causal_dir
        .and_then(|d| macca_causal::MaskReport::load(d).ok())
        .map(|r| r.snapshots)
        .unwrap_or_default();
    let report = macca_causal::fit::mask_report(model, prepared, snapshots)?;
    if let Some(dir) = causal_dir {
        std::fs::create_dir_all(dir).map_err(|e| LearnError::io(dir, e))?;
        model.save(dir)?;
        let mut text = serde_json::to_string_pretty(&report).expect("masks serialise");
        text.push('\n');
        write_atomic(&dir.join(macca_causal::fit_run::MASKS_FILE), text.as_bytes())?;
    }
    Ok(CausalSummary {
        team_mse: report.team_mse,
        rho_sr: report.rho_sr,
        rho_ar: report.rho_ar,
        individual_mse: report.individual_mse.clone(),
    })
}

/// The summary of a run with `curve`.
fn summarise(
    cfg: &TrainConfig,
    run_cfg: &RunConfig,
    curve: &[EvalRow],
    seconds: f64,
    causal: Option<CausalSummary>,
) -> RunSummary {
    let (last, best) = final_and_best(curve).expect("at least one evaluation");
    RunSummary {
        algo: cfg.algo.name().into(),
        reward: cfg.reward.name().into(),
        column: cfg.algo.column(cfg.reward),
        // (Without a causal model the schedule means nothing: the default is recorded.)
        schedule: match (cfg.reward, cfg.schedule) {
            (RewardMode::Macca, Schedule::Tcb) => "tcb".into(),
            _ => "tcpa".into(),
        },
        env: run_cfg.env.clone(),
        tier: run_cfg.tier,
        dataset: run_cfg.dataset.clone(),
        seed: cfg.seed,
        rounds: last.round,
        final_return: last.ret,
        best_return: best.ret,
        final_score: last.score,
        best_score: best.score,
        final_win_rate: last.win_rate,
        best_win_rate: curve.iter().filter_map(|r| r.win_rate).max_by(f64::total_cmp),
        final_test: None,
        seconds,
        causal,
    }
}

/// Phase 4's files: the final actors and `summary.json`; the checkpoint goes.
fn finish(dir: &Path, learner: &impl OfflineLearner, summary: &RunSummary) -> Result<(), LearnError> {
    let policy = format!("{} actors after {} rounds", summary.column, summary.rounds);
    let meta = PolicyMeta::new(&summary.env, &policy);
    macca_data::store::write_atomic_with(&dir.join(ACTORS_FILE), |p| learner.save_policy(p, &meta))?;
    let mut text = serde_json::to_string_pretty(summary).expect("summary serialises");
    text.push('\n');
    write_atomic(&dir.join(SUMMARY_FILE), text.as_bytes())?;
    let _ = std::fs::remove_file(dir.join(CHECKPOINT_FILE));
    let _ = std::fs::remove_file(dir.join(CHECKPOINT_META));
    Ok(())
}
