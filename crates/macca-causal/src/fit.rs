//! Training the causal model: the loop of `L_m` steps on uniformly drawn
//! batches, mask snapshots over training, and the final mask report. Where its
//! checkpoints and metrics go is a [`FitSink`]'s business: nowhere
//! ([`NoSink`]), or a run directory ([`crate::fit_run`], which also has the
//! entry points [`crate::fit_run::fit`] and [`crate::fit_run::fit_on`]); this
//! module does no I/O.

use std::time::Instant;

use serde::{Deserialize, Serialize};
use tch::{Device, Kind, Tensor};

use crate::config::{CausalConfig, Graph, Supervision};
use crate::data::Prepared;
use crate::model::{CausalModel, StepMetrics};
use crate::CausalError;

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
    /// Asked after every `log_every` steps: true writes a checkpoint there at
    /// once (in a run directory) and stops with [`CausalError::Interrupted`]
    /// (an interrupt from the user: Ctrl-C in Python).
    fn interrupted(&mut self) -> bool {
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
    /// Per agent, the MSE and MAE of the equal split `R_t / N` against the
    /// true individual rewards: what a split without a causal model achieves.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub equal_split_mse: Option<Vec<f64>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub equal_split_mae: Option<Vec<f64>>,
    /// Mean soft masks over training (on `snapshot_rows` evenly spaced transitions).
    pub snapshots: Vec<Snapshot>,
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

/// Per-agent MSE and MAE of rewards `r` `[T, N]` against `truth` `[T, N]`.
fn errors(r: &Tensor, truth: &Tensor) -> (Vec<f64>, Vec<f64>) {
    let d = r.to_kind(Kind::Double) - truth.to_kind(Kind::Double);
    (
        to_vec(&d.square().mean_dim(0, false, Kind::Double)),
        to_vec(&d.abs().mean_dim(0, false, Kind::Double)),
    )
}

/// The equal split's per-agent MSE and MAE on `data` (with individual rewards).
pub(crate) fn equal_split_errors(data: &Prepared) -> Option<(Vec<f64>, Vec<f64>)> {
    let n = data.dims.n_agents as i64;
    data.individual.as_ref().map(|truth| {
        let equal = (data.team.to_kind(Kind::Double) / n as f64)
            .unsqueeze(1)
            .expand([-1, n], false);
        errors(&equal, truth)
    })
}

/// Reward errors of `model` on `data`: team MSE, and per-agent MSE and MAE
/// against the true individual rewards when present.
pub(crate) fn reward_errors(
    model: &CausalModel,
    data: &Prepared,
) -> Result<(f64, Option<(Vec<f64>, Vec<f64>)>), CausalError> {
    let r = model.assign_all(&data.state, &data.action)?.to_kind(Kind::Double);
    let team = data.team.to_kind(Kind::Double);
    let team_mse = f64::try_from(
        (team - r.sum_dim_intlist(1, false, Kind::Double))
            .square()
            .mean(Kind::Double),
    )
    .unwrap_or(f64::NAN);
    let ind = data.individual.as_ref().map(|truth| errors(&r, truth));
    Ok((team_mse, ind))
}

/// The mask report of a trained model over all of `data`.
pub fn mask_report(model: &CausalModel, data: &Prepared, snapshots: Vec<Snapshot>) -> Result<MaskReport, CausalError> {
    let h = model.cfg.threshold;
    let m = model.mask_stats(&data.state, &data.action)?;
    let (s, a) = (MaskMatrix::new(m.state, h), MaskMatrix::new(m.action, h));
    let (team_mse, ind) = reward_errors(model, data)?;
    let equal = equal_split_errors(data);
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
        equal_split_mse: equal.as_ref().map(|(m, _)| m.clone()),
        equal_split_mae: equal.map(|(_, m)| m),
        snapshots,
    })
}

/// The most dataset rows (evenly spaced) the final mask report is computed over.
pub const REPORT_ROWS: usize = 100_000;

/// Where a fit stands: what a checkpoint records beside the model.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub(crate) struct FitState {
    pub step: usize,
    pub seconds: f64,
    pub snapshots: Vec<Snapshot>,
    pub last: StepMetrics,
}

/// Where a fit's metrics and checkpoints go.
pub(crate) trait FitSink {
    /// The figures of a logged step (every `log_every` steps and the last).
    fn log(&mut self, _m: &StepMetrics, _seconds: f64) -> Result<(), CausalError> {
        Ok(())
    }
    /// Whether checkpoints are kept at all.
    fn keeps_checkpoints(&self) -> bool {
        false
    }
    /// A checkpoint of `model` at `state` (after the step count it holds).
    fn checkpoint(&mut self, _model: &CausalModel, _state: &FitState) -> Result<(), CausalError> {
        Ok(())
    }
    /// The fit ended with `masks`.
    fn finish(&mut self, _masks: &MaskReport) -> Result<(), CausalError> {
        Ok(())
    }
    /// Where the last good checkpoint is, for the message of a diverged fit.
    fn last_good(&self, _step: usize) -> Option<String> {
        None
    }
}

/// A fit that keeps nothing.
pub(crate) struct NoSink;
impl FitSink for NoSink {}

/// What step `k` of a fit with seed `seed` draws from: its own stream, apart from
/// the learner rounds' (a TCB run's causal step `k` and round `k` share the seed).
fn seed_fit_step(seed: u64, k: usize) {
    macca_nn::seed_step(seed ^ 0xCA05_A1F1_7000_0000, k);
}

/// Steps `from.step + 1 ..= cfg.steps` (all of them without `from`), the
/// checkpoints (every `checkpoint_every` steps and the last, when `sink` keeps
/// them), and the final report. A non-finite loss stops training with
/// [`CausalError::Diverged`]; the last good checkpoint stays where `sink` keeps it.
pub(crate) fn run_steps(
    data: &Prepared,
    cfg: &CausalConfig,
    mut model: CausalModel,
    from: Option<FitState>,
    sink: &mut dyn FitSink,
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
    let state = |model: &CausalModel, seconds: f64, snaps: &[Snapshot], last: &StepMetrics| FitState {
        step: model.steps_done(),
        seconds,
        snapshots: snaps.to_vec(),
        last: *last,
    };
    if first == 1 && sink.keeps_checkpoints() {
        sink.checkpoint(&model, &state(&model, 0.0, &snapshots, &last))?;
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
            Err(CausalError::Diverged(e)) => {
                return Err(CausalError::Diverged(match sink.last_good(last_ckpt) {
                    Some(at) => format!("{e}; the last good checkpoint (step {last_ckpt}) is kept in {at}"),
                    None => e,
                }))
            }
            Err(e) => return Err(e),
        };
        if step % cfg.log_every == 0 || step == cfg.steps {
            progress.step(&last, cfg.steps);
            sink.log(&last, offset + start.elapsed().as_secs_f64())?;
        }
        if snap_steps[1..].contains(&step) {
            snapshots.push(snapshot(&model, &snap_s, &snap_a)?);
        }
        if sink.keeps_checkpoints() && step % cfg.checkpoint_every == 0 && step != cfg.steps {
            sink.checkpoint(
                &model,
                &state(&model, offset + start.elapsed().as_secs_f64(), &snapshots, &last),
            )?;
            last_ckpt = step;
            if progress.stop_after_checkpoint(step) {
                return Err(CausalError::Interrupted(format!(
                    "stopped after step {step} of {}",
                    cfg.steps
                )));
            }
        }
        if step % cfg.log_every == 0 && step != cfg.steps && progress.interrupted() {
            if sink.keeps_checkpoints() && last_ckpt != step {
                sink.checkpoint(
                    &model,
                    &state(&model, offset + start.elapsed().as_secs_f64(), &snapshots, &last),
                )?;
            }
            return Err(CausalError::Interrupted(format!(
                "interrupted after step {step} of {}",
                cfg.steps
            )));
        }
    }
    let train_seconds = offset + start.elapsed().as_secs_f64();
    // The last checkpoint: a kill while the report is computed resumes to the report.
    if sink.keeps_checkpoints() && first <= cfg.steps {
        sink.checkpoint(&model, &state(&model, train_seconds, &snapshots, &last))?;
    }
    progress.note("computing the masks and reward errors over (at most 100,000 rows of) the dataset");
    let masks = mask_report(&model, &data.sample(REPORT_ROWS), snapshots)?;
    sink.finish(&masks)?;
    Ok(FitResult {
        model,
        masks,
        last,
        train_seconds,
    })
}
