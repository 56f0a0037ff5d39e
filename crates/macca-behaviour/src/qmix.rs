//! Online QMIX, the behaviour-policy trainer of the SMAC maps (PyMARL2's
//! recipe, as CFCQL and MACCA made their datasets).
//!
//! One recurrent agent network Q(τ_i, ·) shared by all agents (inputs: the
//! observation, the last action one-hot, the agent id one-hot), mixed by QMIX:
//!   Q_tot(τ, u, s) = Mixer([Q_i(τ_i, u_i)]_i, s)
//! trained on whole episodes sampled from a buffer of the last `buffer`
//! episodes, with TD(λ) targets of the target networks and double-Q
//! action choice over the available actions:
//!   ū_{t,i} = argmax_{u available} Q_i(τ_{t,i}, u)            (online network)
//!   G_T = Q'_tot(ū_T, s_T) (0 after a terminal step)
//!   G_t = λγ G_{t+1} + r_t + (1 − λ) γ (1 − d_t) Q'_tot(ū_{t+1}, s_{t+1})
//!   L = Σ_{t < len} (Q_tot(u_t, s_t) − G_t)² / Σ_{t < len} 1
//! with Adam, global gradient-norm clipping and the target networks copied
//! every `target_every` episodes. Acting is ε-greedy over the available
//! actions (ε annealed linearly over `eps_anneal` steps); a round of `n_envs`
//! battles runs to its end, goes into the buffer, and one update follows.
//!
//! Every random choice has its own stream of the seed: episode `k`'s battle
//! and ε draws (by its index), each update's batch (by its number); the
//! networks start from libtorch's generator seeded with the seed. So a run
//! resumed from its checkpoint continues to the numbers of an uninterrupted
//! one (for a fixed libtorch thread count).

use std::collections::VecDeque;
use std::io::{BufReader, BufWriter};
use std::path::{Path, PathBuf};

use macca_data::smac::{pool, run_round, Episode};
use macca_envs::smac::SmacMap;
use macca_envs::Rng;
use macca_nn::checkpoint::{self, Checkpoint};
use macca_nn::nets::clip_grad_norm_per_group;
use macca_nn::optim::{Adam, Optimizer, RmsProp};
use macca_nn::qnets::{QMixer, RnnAgent};
use serde::{Deserialize, Serialize};
use tch::{Kind, Tensor};

pub use crate::discrete::{evaluate, input_size, Greedy, QPolicy};
use crate::discrete::{masked, sample_without_replacement, td_lambda_targets, EpisodeBatch};
use crate::episode_log::{EpisodeLog, LogState};
use crate::{io_err, BehaviourError};

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct QmixConfig {
    pub hidden: usize,
    pub mixer_embed: usize,
    pub hypernet: usize,
    pub lr: f64,
    /// Episodes per update.
    pub batch: usize,
    /// Episodes the buffer keeps (the latest).
    pub buffer: usize,
    /// Battles run in parallel per round (one update per round).
    pub n_envs: usize,
    pub eps_start: f64,
    pub eps_end: f64,
    /// Steps over which ε falls from `eps_start` to `eps_end`.
    pub eps_anneal: usize,
    pub td_lambda: f64,
    pub gamma: f64,
    /// Copy the target networks every this many episodes.
    pub target_every: usize,
    pub grad_clip: f64,
    /// Environment steps to train for.
    pub steps: usize,
    /// Evaluate greedily (and keep a snapshot of the agent) every this many steps.
    pub eval_every: usize,
    pub eval_episodes: usize,
    /// Write a resumable checkpoint every this many steps.
    pub checkpoint_every: usize,
    /// Greedy episodes measuring each snapshot when the tiers are chosen.
    pub tier_episodes: usize,
    /// Greedy episodes of a first pass over every snapshot when the tiers are
    /// chosen (0: none; every snapshot plays `tier_episodes`). With a first
    /// pass, only each tier's `tier_finalists` best candidates play the full
    /// `tier_episodes` (long runs have hundreds of snapshots).
    #[serde(default)]
    pub tier_screen: usize,
    #[serde(default = "default_finalists")]
    pub tier_finalists: usize,
    /// Append every episode of a run trained into a directory to its episode
    /// log ([`crate::episode_log`]), so the tiers take Medium-Replay from it
    /// (no re-run of the training). Disk: the buffer's size per 5,000
    /// episodes (once the tiers are chosen it may be removed).
    #[serde(default = "default_episode_log")]
    pub episode_log: bool,
    pub seed: u64,
    /// Episode counts at which the buffer was emptied: where a run was carried
    /// to another machine without its buffer (`macca behaviour carry`). A
    /// re-run with the same list empties it at the same points, so it
    /// reproduces the carried run exactly.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub buffer_drops: Vec<usize>,
    /// Adam (PyMARL2's, the default) or RMSprop (PyMARL's: α 0.99, ε 1e-5).
    #[serde(default)]
    pub optimizer: QmixOptimizer,
}

/// The optimiser of a QMIX run.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum QmixOptimizer {
    #[default]
    Adam,
    Rmsprop,
}

fn default_finalists() -> usize {
    5
}

fn default_episode_log() -> bool {
    true
}

impl Default for QmixConfig {
    fn default() -> Self {
        QmixConfig {
            hidden: 64,
            mixer_embed: 32,
            hypernet: 64,
            lr: 1e-3,
            batch: 128,
            buffer: 5000,
            n_envs: 8,
            eps_start: 1.0,
            eps_end: 0.05,
            eps_anneal: 100_000,
            td_lambda: 0.6,
            gamma: 0.99,
            target_every: 200,
            grad_clip: 10.0,
            steps: 2_000_000,
            eval_every: 20_000,
            eval_episodes: 32,
            checkpoint_every: 100_000,
            tier_episodes: 1000,
            tier_screen: 0,
            tier_finalists: default_finalists(),
            episode_log: default_episode_log(),
            seed: 0,
            buffer_drops: Vec::new(),
            optimizer: QmixOptimizer::Adam,
        }
    }
}

impl QmixConfig {
    /// PyMARL2's settings for `map`: the defaults, but on 6h_vs_8z ε falls over
    /// 500k steps and λ is 0.3 (its QMIX config's comments for that map).
    pub fn for_map(map: SmacMap) -> QmixConfig {
        let d = QmixConfig::default();
        if map.is(SmacMap::H6v8z) {
            QmixConfig {
                eps_anneal: 500_000,
                td_lambda: 0.3,
                ..d
            }
        } else {
            d
        }
    }

    /// Why option `key` would change nothing in a run of this configuration.
    pub fn unused(&self, key: &str) -> Option<String> {
        (key == "tier_finalists" && self.tier_screen == 0)
            .then(|| "only with a first pass over the snapshots (tier_screen above 0)".to_string())
    }

    /// Every field that must be positive is.
    pub(crate) fn check(&self) -> Result<(), BehaviourError> {
        let positive = [
            ("hidden", self.hidden),
            ("mixer_embed", self.mixer_embed),
            ("hypernet", self.hypernet),
            ("batch", self.batch),
            ("buffer", self.buffer),
            ("n_envs", self.n_envs),
            ("target_every", self.target_every),
            ("eval_every", self.eval_every),
            ("eval_episodes", self.eval_episodes),
            ("checkpoint_every", self.checkpoint_every),
            ("tier_episodes", self.tier_episodes),
            ("tier_finalists", self.tier_finalists),
        ];
        for (name, v) in positive {
            if v == 0 {
                return Err(BehaviourError::BadInput(format!("{name}: expected at least 1, got 0")));
            }
        }
        if self.batch > self.buffer {
            return Err(BehaviourError::BadInput(format!(
                "batch: expected at most buffer ({}), got {}",
                self.buffer, self.batch
            )));
        }
        for (name, v, lo, hi) in [
            ("lr", self.lr, f64::MIN_POSITIVE, f64::INFINITY),
            ("gamma", self.gamma, 0.0, 1.0),
            ("td_lambda", self.td_lambda, 0.0, 1.0),
            ("eps_start", self.eps_start, 0.0, 1.0),
            ("eps_end", self.eps_end, 0.0, 1.0),
            ("grad_clip", self.grad_clip, f64::MIN_POSITIVE, f64::INFINITY),
        ] {
            if !(v.is_finite() && v >= lo && v <= hi) {
                return Err(BehaviourError::BadInput(format!(
                    "{name}: expected a number in [{lo}, {hi}], got {v}"
                )));
            }
        }
        Ok(())
    }

    /// ε after `t_env` steps.
    pub(crate) fn epsilon(&self, t_env: usize) -> f64 {
        let frac = (t_env as f64 / self.eps_anneal.max(1) as f64).min(1.0);
        self.eps_start + (self.eps_end - self.eps_start) * frac
    }
}

/// One greedy evaluation of the training run.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct QmixPoint {
    pub steps: usize,
    pub episodes: usize,
    pub updates: usize,
    pub win_rate: f64,
    pub mean_return: f64,
    pub mean_length: f64,
    /// Mean TD loss of the updates since the previous point (none before the first update).
    pub loss: Option<f64>,
    pub epsilon: f64,
    pub seconds: f64,
}

/// The stream salt of the update batches.
const BATCH_SALT: u64 = 0xBA7C_0000;

/// A training run: the networks, the optimiser, the buffer and the counters.
pub struct Qmix {
    pub map: SmacMap,
    pub cfg: QmixConfig,
    pub agent: RnnAgent,
    target_agent: RnnAgent,
    mixer: QMixer,
    target_mixer: QMixer,
    /// Adam or RMSprop over the agent's and the mixer's variables.
    opt: Box<dyn Optimizer + Send>,
    pub buffer: VecDeque<Episode>,
    pub counters: Counters,
    pub curve: Vec<QmixPoint>,
    /// How far the run's episode log went (at its last checkpoint, or as trained).
    pub log: Option<LogState>,
}

/// Where a run stands (checkpointed with it).
#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct Counters {
    pub steps: usize,
    pub episodes: usize,
    pub updates: usize,
    pub last_target_update: usize,
    pub next_eval: usize,
    pub next_checkpoint: usize,
    /// Sum and count of the TD losses since the last evaluation point.
    pub loss_sum: f64,
    pub loss_count: usize,
    pub seconds: f64,
}

/// What a run's checkpoint records beside the tensors.
#[derive(Serialize, Deserialize)]
struct CheckpointRecord {
    map: String,
    config: QmixConfig,
    threads: usize,
    counters: Counters,
    curve: Vec<QmixPoint>,
    buffer_episodes: usize,
    #[serde(default)]
    log: Option<LogState>,
}

/// Whether `dir` holds a QMIX checkpoint (of this format or the one before).
pub(crate) fn has_checkpoint(dir: &Path) -> bool {
    let ck = dir.join(CHECKPOINT);
    ck.join(CHECKPOINT_FILE).is_file() || ck.join(LEGACY_RECORD).is_file()
}

/// Checks the map of a checkpoint's record.
fn check_map(rec: &CheckpointRecord, p: &Path, map: SmacMap) -> Result<(), BehaviourError> {
    if rec.map != map.id() {
        return Err(BehaviourError::BadInput(format!(
            "{}: map: the checkpoint is of {}, expected {}",
            p.display(),
            rec.map,
            map.id()
        )));
    }
    Ok(())
}

/// Reads the record of a checkpoint written before the one format (`state.json`).
fn read_legacy_record(p: &Path) -> Result<CheckpointRecord, BehaviourError> {
    let text = std::fs::read_to_string(p).map_err(|e| io_err(p, e))?;
    serde_json::from_str(&text)
        .map_err(|e| BehaviourError::BadInput(format!("{}: invalid checkpoint record: {e}", p.display())))
}

/// Reads (and checks the map of) the record of the checkpoint in `dir`, from the
/// checkpoint file's header alone.
fn read_record(dir: &Path, map: SmacMap) -> Result<(CheckpointRecord, PathBuf), BehaviourError> {
    let ck = dir.join(CHECKPOINT);
    let p = ck.join(CHECKPOINT_FILE);
    let rec = if p.is_file() {
        checkpoint::read_meta(&p).ok_or_else(|| {
            BehaviourError::BadInput(format!(
                "{}: not a QMIX run's checkpoint (no record in it)",
                p.display()
            ))
        })?
    } else {
        read_legacy_record(&ck.join(LEGACY_RECORD))?
    };
    check_map(&rec, &p, map)?;
    Ok((rec, p))
}

/// Reads the checkpoint in `dir` whole: its record, path and tensors.
fn read_checkpoint(dir: &Path, map: SmacMap) -> Result<(CheckpointRecord, PathBuf, Checkpoint), BehaviourError> {
    let (rec, p) = read_record(dir, map)?;
    let tensors = if p.is_file() {
        p.clone()
    } else {
        dir.join(CHECKPOINT).join(LEGACY_NETS)
    };
    let nets = Checkpoint::read(&tensors, &[]).map_err(|e| BehaviourError::BadInput(e.to_string()))?;
    Ok((rec, p, nets))
}

/// The settings and the curve so far of the run checkpointed in `dir` (its
/// record only, not the buffer: a run in training can be looked at).
pub fn checkpoint_curve(dir: &Path, map: SmacMap) -> Result<(QmixConfig, Vec<QmixPoint>), BehaviourError> {
    let (rec, _) = read_record(dir, map)?;
    Ok((rec.config, rec.curve))
}

/// Notified as a run goes.
pub trait QmixProgress {
    fn steps(&mut self, done: usize, total: usize);
    fn eval(&mut self, point: &QmixPoint);
    /// Asked after every round: true stops the run (after a checkpoint, where it has a directory).
    fn interrupted(&mut self) -> bool {
        false
    }
    /// A snapshot (after `steps` steps) measured for the tiers.
    fn measured(&mut self, _steps: usize, _greedy: &Greedy) {}
}

/// Progress that reports nothing.
pub struct Silent;
impl QmixProgress for Silent {
    fn steps(&mut self, _: usize, _: usize) {}
    fn eval(&mut self, _: &QmixPoint) {}
}

/// Seconds spent in each phase of the updates timed (`Qmix::bench_updates`).
#[derive(Clone, Debug, Default)]
pub struct Phases {
    /// Sampling the episodes and laying out the padded batch.
    pub batch: f64,
    /// The online agent's unroll (forward).
    pub online: f64,
    /// The target agent's unroll, the double-Q choice, the target mixer and TD(λ).
    pub target: f64,
    /// The online mixer and the loss (forward).
    pub mixer: f64,
    pub backward: f64,
    /// Gradient clipping and the optimiser's step.
    pub optimiser: f64,
    pub updates: usize,
    /// Padded episode steps (T × batch) summed over the updates.
    pub rows: usize,
}

impl Qmix {
    /// A fresh run on `map`.
    pub fn new(map: SmacMap, cfg: &QmixConfig) -> Result<Qmix, BehaviourError> {
        cfg.check()?;
        let info = map.info();
        tch::manual_seed(cfg.seed as i64 & i64::MAX);
        let agent = RnnAgent::new(input_size(map), cfg.hidden, info.n_actions);
        let mixer = QMixer::new(info.n_agents, info.state_size, cfg.mixer_embed, cfg.hypernet);
        let mut target_agent = RnnAgent::new(input_size(map), cfg.hidden, info.n_actions);
        target_agent.copy_from(&agent);
        let mut target_mixer = QMixer::new(info.n_agents, info.state_size, cfg.mixer_embed, cfg.hypernet);
        target_mixer.copy_from(&mixer);
        let mut vars = agent.vs.trainable_variables();
        vars.extend(mixer.vs.trainable_variables());
        let opt: Box<dyn Optimizer + Send> = match cfg.optimizer {
            QmixOptimizer::Adam => Box::new(Adam::for_vars(vars, cfg.lr)),
            QmixOptimizer::Rmsprop => Box::new(RmsProp::for_vars(vars, cfg.lr)),
        };
        Ok(Qmix {
            map,
            cfg: cfg.clone(),
            agent,
            target_agent,
            mixer,
            target_mixer,
            opt,
            buffer: VecDeque::with_capacity(cfg.buffer),
            counters: Counters::default(),
            curve: Vec::new(),
            log: None,
        })
    }

    /// One TD(λ) update on `batch` episodes sampled without replacement; returns the loss.
    fn update(&mut self) -> f64 {
        self.update_timed(&mut Phases::default())
    }

    /// [`Qmix::update`], adding each phase's seconds to `ph`.
    fn update_timed(&mut self, ph: &mut Phases) -> f64 {
        let mut clock = std::time::Instant::now();
        let mut lap = |slot: &mut f64| {
            let now = std::time::Instant::now();
            *slot += (now - clock).as_secs_f64();
            clock = now;
        };
        let info = self.map.info();
        let (n, o, na, s) = (info.n_agents, info.obs_size, info.n_actions, info.state_size);
        let bsz = self.cfg.batch;
        let mut rng = Rng::new(self.cfg.seed, BATCH_SALT ^ self.counters.updates as u64);
        let idx = sample_without_replacement(self.buffer.len(), bsz, &mut rng);
        let eps: Vec<&Episode> = idx.iter().map(|&k| &self.buffer[k]).collect();
        let batch = EpisodeBatch::of(&eps, n, o, na, s);
        lap(&mut ph.batch);
        let (t, t1, b) = (batch.t as i64, batch.t as i64 + 1, bsz as i64);
        let q = self.agent.unroll(&batch.x); // [T+1, B·N, A]
        lap(&mut ph.online);
        let targets = tch::no_grad(|| {
            let tq = self.target_agent.unroll(&batch.x);
            let choice = masked(&q.detach(), &batch.avail).argmax(2, true);
            let tmax = tq.gather(2, &choice, false).view([t1 * b, n as i64]);
            let ttot = self.target_mixer.forward(&tmax, &batch.state.view([t1 * b, s as i64]));
            let ttot = Vec::<f32>::try_from(ttot).expect("float target");
            td_lambda_targets(&batch, &ttot, self.cfg.gamma, self.cfg.td_lambda)
        });
        lap(&mut ph.target);
        let chosen = q
            .narrow(0, 0, t)
            .gather(2, &batch.actions, false)
            .view([t * b, n as i64]);
        let qtot = self
            .mixer
            .forward(&chosen, &batch.state.narrow(0, 0, t).view([t * b, s as i64]));
        let mask = Tensor::from_slice(&batch.mask);
        let td = (qtot - Tensor::from_slice(&targets)) * &mask;
        let loss = td.square().sum(Kind::Float) / mask.sum(Kind::Float);
        lap(&mut ph.mixer);
        self.opt.zero_grad();
        loss.backward();
        lap(&mut ph.backward);
        let mut params = self.agent.vs.trainable_variables();
        params.extend(self.mixer.vs.trainable_variables());
        let refs: Vec<&Tensor> = params.iter().collect();
        clip_grad_norm_per_group(&refs, 1, self.cfg.grad_clip);
        self.opt.step();
        self.counters.updates += 1;
        let loss = f64::try_from(loss).expect("scalar loss");
        lap(&mut ph.optimiser);
        ph.updates += 1;
        ph.rows += batch.t * bsz;
        loss
    }

    /// Times `updates` updates on a buffer of `batch` ε-greedy (ε = 1: uniform)
    /// episodes, after one untimed warm-up update.
    pub fn bench_updates(&mut self, updates: usize, threads: usize) -> Result<Phases, BehaviourError> {
        let pool = pool(threads)?;
        // As in training (see `train`).
        let _kept = macca_nn::TunedAllocator::new();
        while self.buffer.len() < self.cfg.batch {
            let mut policy = QPolicy::new(&self.agent, 1.0);
            let n = self.cfg.n_envs.min(self.cfg.batch - self.buffer.len());
            let first = self.counters.episodes;
            self.buffer
                .extend(run_round(self.map, self.cfg.seed, first, n, &mut policy, &pool));
            self.counters.episodes += n;
        }
        self.update();
        let mut ph = Phases::default();
        for _ in 0..updates {
            self.update_timed(&mut ph);
        }
        Ok(ph)
    }

    /// Trains until `until` steps (at most the configured steps), evaluating,
    /// snapshotting and checkpointing into `dir` where given; stops early (after
    /// a checkpoint) when `progress` says it was interrupted. Returns whether it
    /// reached `until`.
    pub fn train(
        &mut self,
        until: usize,
        threads: usize,
        dir: Option<&Path>,
        progress: &mut dyn QmixProgress,
    ) -> Result<bool, BehaviourError> {
        let pool = pool(threads)?;
        // The updates' batches and activations (hundreds of MB on the large
        // maps) reuse the heap's memory instead of fresh pages each update; the
        // memory goes back when training stops.
        let _kept = macca_nn::TunedAllocator::new();
        let until = until.min(self.cfg.steps);
        let start = std::time::Instant::now();
        let base_seconds = self.counters.seconds;
        // Opened at the first episode to log (a finished run asked again logs nothing).
        let mut log: Option<EpisodeLog> = None;
        let log_dir = dir.filter(|_| self.cfg.episode_log);
        loop {
            self.counters.seconds = base_seconds + start.elapsed().as_secs_f64();
            let at_end = self.counters.steps >= self.cfg.steps
                && self.curve.last().map(|p| p.steps) != Some(self.counters.steps);
            if self.counters.steps >= self.counters.next_eval || at_end {
                let point = self.eval_point(threads)?;
                if let Some(d) = dir {
                    self.save_snapshot(d)?;
                }
                progress.eval(&point);
                self.curve.push(point);
                self.counters.next_eval += self.cfg.eval_every;
            }
            if self.counters.steps >= until {
                if let Some(d) = dir {
                    self.sync_log(&mut log)?;
                    self.checkpoint(d, threads)?;
                }
                return Ok(true);
            }
            if self.cfg.buffer_drops.contains(&self.counters.episodes) {
                self.buffer.clear();
            }
            let epsilon = self.cfg.epsilon(self.counters.steps);
            let mut policy = QPolicy::new(&self.agent, epsilon);
            let round = run_round(
                self.map,
                self.cfg.seed,
                self.counters.episodes,
                self.cfg.n_envs,
                &mut policy,
                &pool,
            );
            for e in round {
                if let Some(d) = log_dir {
                    let l = match &mut log {
                        Some(l) => l,
                        None => log.insert(EpisodeLog::open(d, self.log.as_ref(), self.counters.episodes)?),
                    };
                    l.append(&e)?;
                }
                self.counters.steps += e.len();
                self.counters.episodes += 1;
                if self.buffer.len() == self.cfg.buffer {
                    self.buffer.pop_front();
                }
                self.buffer.push_back(e);
            }
            if self.buffer.len() >= self.cfg.batch {
                let loss = self.update();
                if !loss.is_finite() {
                    return Err(BehaviourError::Diverged(format!(
                        "QMIX on {}: the TD loss became {loss} at update {} (try a smaller lr)",
                        self.map.id(),
                        self.counters.updates
                    )));
                }
                self.counters.loss_sum += loss;
                self.counters.loss_count += 1;
            }
            if self.counters.episodes - self.counters.last_target_update >= self.cfg.target_every {
                self.target_agent.copy_from(&self.agent);
                self.target_mixer.copy_from(&self.mixer);
                self.counters.last_target_update = self.counters.episodes;
            }
            progress.steps(self.counters.steps, until);
            if let Some(d) = dir {
                if self.counters.steps >= self.counters.next_checkpoint {
                    self.counters.seconds = base_seconds + start.elapsed().as_secs_f64();
                    self.sync_log(&mut log)?;
                    self.checkpoint(d, threads)?;
                    self.counters.next_checkpoint += self.cfg.checkpoint_every;
                }
            }
            if progress.interrupted() {
                if let Some(d) = dir {
                    self.counters.seconds = base_seconds + start.elapsed().as_secs_f64();
                    self.sync_log(&mut log)?;
                    self.checkpoint(d, threads)?;
                }
                return Ok(false);
            }
        }
    }

    /// Flushes the episode log, so that the next checkpoint records what the file holds.
    fn sync_log(&mut self, log: &mut Option<EpisodeLog>) -> Result<(), BehaviourError> {
        if let Some(l) = log {
            self.log = Some(l.flush()?);
        }
        Ok(())
    }

    fn eval_point(&mut self, threads: usize) -> Result<QmixPoint, BehaviourError> {
        let g = evaluate(self.map, &self.agent, self.cfg.eval_episodes, self.cfg.seed, threads)?;
        let c = &mut self.counters;
        let loss = (c.loss_count > 0).then(|| c.loss_sum / c.loss_count as f64);
        c.loss_sum = 0.0;
        c.loss_count = 0;
        Ok(QmixPoint {
            steps: c.steps,
            episodes: c.episodes,
            updates: c.updates,
            win_rate: g.win_rate,
            mean_return: g.mean_return,
            mean_length: g.mean_length,
            loss,
            epsilon: self.cfg.epsilon(c.steps),
            seconds: c.seconds,
        })
    }

    fn save_snapshot(&self, dir: &Path) -> Result<(), BehaviourError> {
        let snaps = dir.join(SNAPSHOTS);
        std::fs::create_dir_all(&snaps).map_err(|e| io_err(&snaps, e))?;
        let path = snapshot_path(dir, self.counters.steps);
        let snapshot = format!("snapshot at {} steps", self.counters.steps);
        let map = self.map.id();
        let meta = macca_nn::checkpoint::PolicyMeta::new(&map, &snapshot);
        macca_data::store::write_atomic_with(&path, |p| self.agent.save(p, &meta))
            .map_err(|e| BehaviourError::Internal(format!("{}: cannot write snapshot: {e}", path.display())))
    }

    /// The four networks' and the optimiser's tensors, named (shallow: for saving, or for loading into in place).
    fn state_tensors(&self) -> Vec<(String, Tensor)> {
        let mut named: Vec<(String, Tensor)> = Vec::new();
        for (prefix, vs) in [
            ("agent", &self.agent.vs),
            ("target_agent", &self.target_agent.vs),
            ("mixer", &self.mixer.vs),
            ("target_mixer", &self.target_mixer.vs),
        ] {
            for (k, v) in vs.variables() {
                named.push((format!("{prefix}.{k}"), v));
            }
        }
        let prefix = match self.cfg.optimizer {
            QmixOptimizer::Adam => "adam",
            QmixOptimizer::Rmsprop => "rmsprop",
        };
        named.extend(self.opt.state(prefix));
        named
    }

    /// Writes the resumable state as `dir/checkpoint` (whole, or not at all).
    pub(crate) fn checkpoint(&self, dir: &Path, threads: usize) -> Result<(), BehaviourError> {
        std::fs::create_dir_all(dir).map_err(|e| io_err(dir, e))?;
        macca_data::write_dir_atomically(&dir.join(CHECKPOINT), true, |d| -> Result<(), BehaviourError> {
            let p = d.join("buffer.bin");
            let f = std::fs::File::create(&p).map_err(|e| io_err(&p, e))?;
            let mut w = BufWriter::new(f);
            for e in &self.buffer {
                e.write_to(&mut w).map_err(|e| io_err(&p, e))?;
            }
            std::io::Write::flush(&mut w).map_err(|e| io_err(&p, e))?;
            let rec = CheckpointRecord {
                map: self.map.id(),
                config: self.cfg.clone(),
                threads,
                counters: self.counters.clone(),
                curve: self.curve.clone(),
                buffer_episodes: self.buffer.len(),
                log: self.log.clone(),
            };
            let p = d.join(CHECKPOINT_FILE);
            checkpoint::write(&p, &self.state_tensors(), &rec).map_err(|e| BehaviourError::Internal(e.to_string()))?;
            let json = serde_json::to_vec_pretty(&rec).expect("a checkpoint record serialises");
            macca_data::write_atomic(&d.join(CHECKPOINT_COPY), &json)?;
            Ok(())
        })
    }

    /// Resumes the run checkpointed in `dir`, which must have been started with
    /// `cfg` on `map` (a different configuration is an error naming the field).
    pub(crate) fn resume(dir: &Path, map: SmacMap, cfg: &QmixConfig) -> Result<Qmix, BehaviourError> {
        let (mut q, episodes) = Qmix::resume_without_buffer(dir, map, cfg)?;
        let p = dir.join(CHECKPOINT).join("buffer.bin");
        let f = std::fs::File::open(&p).map_err(|e| io_err(&p, e))?;
        let mut r = BufReader::new(f);
        for _ in 0..episodes {
            let e = Episode::read_from(&mut r)
                .map_err(|e| BehaviourError::BadInput(format!("{}: truncated or corrupt episode: {e}", p.display())))?;
            q.buffer.push_back(e);
        }
        Ok(q)
    }

    /// [`Qmix::resume`] but for the buffer, which it leaves empty; also the
    /// count of episodes the checkpoint's buffer holds.
    fn resume_without_buffer(dir: &Path, map: SmacMap, cfg: &QmixConfig) -> Result<(Qmix, usize), BehaviourError> {
        cfg.check()?;
        let (rec, p, nets) = read_checkpoint(dir, map)?;
        // How long to train and how to measure the snapshots afterwards may
        // change; every setting of the training itself may not.
        // Whether to log the episodes may change too.
        const FREE: [&str; 5] = ["steps", "tier_episodes", "tier_screen", "tier_finalists", "episode_log"];
        let mut want = cfg.clone();
        want.steps = rec.config.steps;
        want.tier_episodes = rec.config.tier_episodes;
        want.tier_screen = rec.config.tier_screen;
        want.tier_finalists = rec.config.tier_finalists;
        want.episode_log = rec.config.episode_log;
        want.buffer_drops.clone_from(&rec.config.buffer_drops);
        if want != rec.config {
            let (a, b) = (serde_json::to_value(&rec.config).ok(), serde_json::to_value(cfg).ok());
            let field = match (a, b) {
                (Some(serde_json::Value::Object(a)), Some(serde_json::Value::Object(b))) => a
                    .iter()
                    .find(|(k, v)| !FREE.contains(&k.as_str()) && b.get(k.as_str()) != Some(v))
                    .map(|(k, v)| format!("{k}: the checkpoint has {v}, the run asks for {}", b[k.as_str()]))
                    .unwrap_or_default(),
                _ => String::new(),
            };
            return Err(BehaviourError::BadInput(format!(
                "{}: {field} (resume with the same settings, or train into a new directory)",
                p.display()
            )));
        }
        let mut q = Qmix::new(map, &rec.config)?;
        q.cfg.steps = cfg.steps;
        q.cfg.tier_episodes = cfg.tier_episodes;
        q.cfg.tier_screen = cfg.tier_screen;
        q.cfg.tier_finalists = cfg.tier_finalists;
        q.cfg.episode_log = cfg.episode_log;
        nets.load_into(&q.state_tensors(), "QMIX run")
            .map_err(|e| BehaviourError::BadInput(e.to_string()))?;
        q.counters = rec.counters;
        q.curve = rec.curve;
        q.log = rec.log;
        Ok((q, rec.buffer_episodes))
    }
}

/// What [`carry`] wrote.
#[derive(Clone, Debug, PartialEq)]
pub struct Carried {
    /// The run's steps and episodes at its checkpoint.
    pub steps: usize,
    pub episodes: usize,
    /// The snapshots kept, of the run's evaluation points.
    pub snapshots: usize,
    pub points: usize,
    /// The buffer's episodes left behind.
    pub dropped: usize,
}

/// Writes the QMIX run checkpointed in `dir` into `out` as a run directory
/// that travels: its checkpoint without the buffer (the episodes at which the
/// buffer was emptied, `buffer_drops`, gain the checkpoint's), and of its
/// snapshots the first at or after every `keep_every` steps, the `best` best
/// by the curve's win rate (then return) and the last. Training into `out`
/// resumes there with an empty buffer, as a re-run with the same
/// `buffer_drops` does; the tiers are chosen among the snapshots kept.
pub fn carry(dir: &Path, map: SmacMap, out: &Path, keep_every: usize, best: usize) -> Result<Carried, BehaviourError> {
    if keep_every == 0 {
        return Err(BehaviourError::BadInput(
            "--keep-every: expected at least 1 step, got 0".into(),
        ));
    }
    if macca_data::store::holds_something(out) {
        return Err(BehaviourError::BadInput(format!(
            "{}: exists and is not empty (expected a new directory for the carried run)",
            out.display()
        )));
    }
    let (rec, _) = read_record(dir, map)?;
    // The networks and counters only: the buffer stays behind, unread.
    let (mut q, _) = Qmix::resume_without_buffer(dir, map, &rec.config)?;
    let dropped = rec.buffer_episodes;
    q.log = None;
    if !q.cfg.buffer_drops.contains(&q.counters.episodes) {
        q.cfg.buffer_drops.push(q.counters.episodes);
    }
    // Which snapshots travel.
    let mut keep = vec![false; q.curve.len()];
    let mut next = 0;
    for (k, p) in q.curve.iter().enumerate() {
        if p.steps >= next {
            keep[k] = true;
            next = (p.steps / keep_every + 1) * keep_every;
        }
    }
    let mut order: Vec<usize> = (0..q.curve.len()).collect();
    order.sort_by(|&a, &b| {
        let (x, y) = (&q.curve[a], &q.curve[b]);
        y.win_rate
            .total_cmp(&x.win_rate)
            .then(y.mean_return.total_cmp(&x.mean_return))
            .then(a.cmp(&b))
    });
    for &k in order.iter().take(best) {
        keep[k] = true;
    }
    if let Some(last) = keep.last_mut() {
        *last = true;
    }
    let staged = out.with_extension("carrying");
    let _ = std::fs::remove_dir_all(&staged);
    let snaps = staged.join(SNAPSHOTS);
    std::fs::create_dir_all(&snaps).map_err(|e| io_err(&snaps, e))?;
    let mut kept = 0;
    for (p, _) in q.curve.iter().zip(&keep).filter(|(_, &k)| k) {
        let from = snapshot_path(dir, p.steps);
        if from.is_file() {
            let to = snapshot_path(&staged, p.steps);
            std::fs::copy(&from, &to).map_err(|e| io_err(&to, e))?;
            kept += 1;
        }
    }
    q.checkpoint(&staged, rec.threads)?;
    if out.is_dir() {
        std::fs::remove_dir(out).map_err(|e| io_err(out, e))?;
    }
    std::fs::rename(&staged, out).map_err(|e| io_err(out, e))?;
    Ok(Carried {
        steps: q.counters.steps,
        episodes: q.counters.episodes,
        snapshots: kept,
        points: q.curve.len(),
        dropped,
    })
}

/// A run directory's resumable state: [`CHECKPOINT_FILE`] (the networks, Adam
/// and the record), `buffer.bin` (the replay buffer's episodes) and
/// [`CHECKPOINT_COPY`], renamed into place together.
pub(crate) const CHECKPOINT: &str = "checkpoint";
/// The checkpoint proper, in the one format (`macca_nn::checkpoint`).
const CHECKPOINT_FILE: &str = "checkpoint.safetensors";
/// A copy of its record, to read.
const CHECKPOINT_COPY: &str = "checkpoint.json";
/// The networks and the record of checkpoints before the one format; still resumed.
const LEGACY_NETS: &str = "nets.safetensors";
const LEGACY_RECORD: &str = "state.json";
/// A run directory's agent snapshots, one per evaluation point.
pub(crate) const SNAPSHOTS: &str = "snapshots";

/// The agent snapshot after `steps` steps.
pub(crate) fn snapshot_path(dir: &Path, steps: usize) -> PathBuf {
    dir.join(SNAPSHOTS).join(format!("agent-{steps:09}.safetensors"))
}
