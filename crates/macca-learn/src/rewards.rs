//! Where each agent's reward comes from: the team reward (every agent gets
//! `R_t`), the dataset's true individual rewards (oracle), or the MACCA causal
//! model, trained alternately with the policy (TCPA: one step of `L_m` on every
//! sampled batch, then `r_hat = assign(batch)`) or before it (TCB).

use std::path::Path;

use macca_causal::{CausalModel, FitProgress, Prepared, Supervision};
use tch::Tensor;

use macca_behaviour::discrete::EpisodeBatch;

use crate::config::{RewardMode, Schedule, TrainConfig};
use crate::data::{Batch, OfflineData};
use crate::discrete::{BatchRows, EpisodeData};
use crate::LearnError;

/// Dataset rows behind the density rates logged at every evaluation.
pub(crate) const DENSITY_ROWS: usize = 8192;

pub enum RewardSource {
    Team,
    Individual,
    Macca {
        model: Box<CausalModel>,
        assigned: Assigned,
        /// Mean `L_m` reward term of the causal steps since the last report (TCPA).
        mse_sum: f64,
        mse_count: usize,
    },
}

/// How the causal model gives a batch its rewards.
pub enum Assigned {
    /// TCPA: the model takes one step on every batch, then assigns its rewards.
    Trained,
    /// TCB: `r_hat` for every dataset row `[T, N]`, from the frozen model.
    Rows(Tensor),
    /// TCB on episode batches: the frozen model assigns each batch's rewards.
    Frozen,
}

/// What one TCPA causal-model step takes: the batch's joint states, joint
/// actions and reward targets, and its random numbers, drawn beforehand
/// ([`RewardSource::step_inputs`]).
pub struct StepInputs {
    state: Tensor,
    action: Tensor,
    target: Tensor,
    noise: Option<Tensor>,
}

impl StepInputs {
    /// The step on rows `state`, `action` with the target of the model's
    /// supervision (`team`, or `individual`, which the rows must have), its
    /// random numbers drawn now.
    fn of(
        model: &CausalModel,
        state: &Tensor,
        action: &Tensor,
        team: &Tensor,
        individual: Option<&Tensor>,
    ) -> Result<StepInputs, LearnError> {
        let target = match model.cfg.supervision {
            Supervision::Team => team,
            Supervision::Individual => individual.ok_or_else(no_individual_rewards)?,
        };
        Ok(StepInputs {
            state: state.shallow_clone(),
            action: action.shallow_clone(),
            target: target.shallow_clone(),
            noise: model.step_noise(state.size()[0]),
        })
    }
}

/// The refusal of a causal model supervised by individual rewards on data without them.
fn no_individual_rewards() -> LearnError {
    LearnError::BadInput("causal.supervision = individual needs the dataset's individual_rewards".into())
}

impl RewardSource {
    /// Builds the source for `cfg`. Reward mode `macca` starts from the fitted
    /// model `init` when given (TCB assigns with it as it is; TCPA trains on from
    /// it), else builds (TCPA) or fits (TCB, into the run's `causal_dir`, resuming
    /// a fit stopped there, or taking one that finished there) the causal model.
    pub fn new(
        cfg: &TrainConfig,
        data: &OfflineData,
        causal_dir: Option<&Path>,
        init: Option<CausalModel>,
        progress: &mut dyn FitProgress,
    ) -> Result<RewardSource, LearnError> {
        let card = &data.tensors.card;
        Ok(match cfg.reward {
            RewardMode::Team => RewardSource::Team,
            RewardMode::Individual => {
                if data.individual().is_none() {
                    return Err(LearnError::BadInput(format!(
                        "--reward individual needs the dataset's individual_rewards, which dataset ({} {}) does not have",
                        card.env, card.tier
                    )));
                }
                RewardSource::Individual
            }
            RewardMode::Macca => {
                let ccfg = cfg.causal.clone();
                let label = format!("{} {}", card.env, card.tier);
                if let Some(m) = &init {
                    m.check_dataset(card, &label)?;
                }
                let (model, assigned) = match (cfg.schedule, init) {
                    (Schedule::Tcpa, Some(m)) => (m, Assigned::Trained),
                    (Schedule::Tcpa, None) => {
                        let prepared = Prepared::new(&data.tensors)?;
                        (CausalModel::for_dataset(card, &prepared, &ccfg)?, Assigned::Trained)
                    }
                    (Schedule::Tcb, init) => {
                        let fitted = match (init, causal_dir) {
                            (Some(m), _) => m,
                            (None, Some(dir))
                                if dir.join("model.json").is_file() && dir.join("masks.json").is_file() =>
                            {
                                let m = CausalModel::load(dir)?;
                                m.check_dataset(card, &label)?;
                                m
                            }
                            // A fit stopped at one of its checkpoints (the run kept it).
                            (None, Some(dir)) if macca_causal::resumable(dir) => {
                                macca_causal::fit_run::resume_on(&data.tensors, &ccfg, dir, progress)?.model
                            }
                            (None, dir) => macca_causal::fit_on(&data.tensors, &ccfg, dir, progress)?.model,
                        };
                        let r = fitted.assign_all(&data.tensors.state, &data.tensors.joint_action())?;
                        (fitted, Assigned::Rows(r))
                    }
                };
                RewardSource::Macca {
                    model: Box::new(model),
                    assigned,
                    mse_sum: 0.0,
                    mse_count: 0,
                }
            }
        })
    }

    /// The source for `cfg` on the episodes of a discrete dataset: the team
    /// reward, each agent's own (the oracle), which the episodes must hold, or
    /// the causal model's on `rows` (the episodes' steps,
    /// [`EpisodeData::causal_rows`]): built fresh or from `init` (TCPA, trained
    /// on every batch), or fitted on `rows` (TCB: taken from the run's
    /// `causal_dir` where an earlier process of the run left it, else fitted
    /// and kept there).
    pub fn for_episodes(
        cfg: &TrainConfig,
        data: &EpisodeData,
        rows: Option<&Prepared>,
        causal_dir: Option<&Path>,
        init: Option<CausalModel>,
        progress: &mut dyn FitProgress,
    ) -> Result<RewardSource, LearnError> {
        let card = &data.card;
        let label = format!("{} {}", card.env, card.tier);
        match (cfg.reward, rows) {
            (RewardMode::Team, _) => Ok(RewardSource::Team),
            (RewardMode::Individual, _) if data.has_individual => Ok(RewardSource::Individual),
            (RewardMode::Individual, _) => Err(LearnError::BadInput(format!(
                "--reward individual needs the dataset's individual_rewards, which dataset ({label}) does not have"
            ))),
            (RewardMode::Macca, None) => Err(LearnError::BadInput(
                "reward mode macca needs the episodes' causal rows".into(),
            )),
            (RewardMode::Macca, Some(rows)) => {
                if let Some(m) = &init {
                    m.check_dataset(card, &label)?;
                }
                let supervision = init.as_ref().map_or(cfg.causal.supervision, |m| m.cfg.supervision);
                if supervision == Supervision::Individual && !data.has_individual {
                    return Err(no_individual_rewards());
                }
                let kept = causal_dir.filter(|d| d.join("model.json").is_file() && d.join("masks.json").is_file());
                let (model, assigned) = match (cfg.schedule, init, kept) {
                    (Schedule::Tcpa, Some(m), _) => (m, Assigned::Trained),
                    (Schedule::Tcpa, None, _) => {
                        (CausalModel::for_dataset(card, rows, &cfg.causal)?, Assigned::Trained)
                    }
                    (Schedule::Tcb, Some(m), _) => (m, Assigned::Frozen),
                    (Schedule::Tcb, None, Some(dir)) => {
                        let m = CausalModel::load(dir)?;
                        m.check_dataset(card, &label)?;
                        (m, Assigned::Frozen)
                    }
                    (Schedule::Tcb, None, None) => {
                        let fit = macca_causal::fit_rows(card, rows, &cfg.causal, progress)?;
                        if let Some(dir) = causal_dir {
                            keep_fit(&fit, dir)?;
                        }
                        (fit.model, Assigned::Frozen)
                    }
                };
                Ok(RewardSource::Macca {
                    model: Box::new(model),
                    assigned,
                    mse_sum: 0.0,
                    mse_count: 0,
                })
            }
        }
    }

    /// The rewards `[N, B]` of batch `b` (TCPA: after one causal-model step on it).
    pub fn rewards(&mut self, b: &Batch, n: i64) -> Result<Tensor, LearnError> {
        Ok(match self.step_inputs(b)? {
            Some(inputs) => self.step(inputs)?,
            None => match self {
                RewardSource::Team => b.team.unsqueeze(0).expand([n, -1], false),
                RewardSource::Individual => b.individual.as_ref().expect("checked at construction").transpose(0, 1),
                RewardSource::Macca {
                    assigned: Assigned::Rows(r),
                    ..
                } => r.index_select(0, &b.rows).transpose(0, 1),
                RewardSource::Macca { .. } => unreachable!("TCPA has step inputs; TCB on transitions has rows"),
            },
        })
    }

    /// The rewards `[T, B, N]` of a padded episode batch (the discrete learners'
    /// batch kind): the team reward for every agent, each agent's own (the
    /// oracle; the episodes hold the simulator's credit), or the causal
    /// model's (TCPA: after one step on the batch's steps). Zero on padding.
    pub fn episode_rewards(&mut self, b: &EpisodeBatch, n: i64) -> Result<Tensor, LearnError> {
        let (t, bsz) = (b.t as i64, b.b as i64);
        match self {
            RewardSource::Team => Ok(Tensor::from_slice(&b.reward)
                .view([t, bsz, 1])
                .expand([t, bsz, n], false)),
            RewardSource::Individual => Ok(Tensor::from_slice(&b.credit).view([t, bsz, n])),
            RewardSource::Macca { model, assigned, .. } => {
                let rows = BatchRows::of(b, n as usize);
                match assigned {
                    Assigned::Trained => {
                        let inputs = StepInputs::of(model, &rows.state, &rows.action, &rows.team, Some(&rows.credit))?;
                        let r = self.step(inputs)?.transpose(0, 1);
                        Ok(rows.scatter(b, &r))
                    }
                    _ => Ok(rows.scatter(b, &model.try_assign(&rows.state, &rows.action)?)),
                }
            }
        }
    }

    /// TCPA: the inputs of the causal-model step on batch `b`, with the random
    /// numbers it needs drawn now (in the order [`RewardSource::rewards`]
    /// draws them); `None` for every other source.
    pub(crate) fn step_inputs(&self, b: &Batch) -> Result<Option<StepInputs>, LearnError> {
        let RewardSource::Macca {
            model,
            assigned: Assigned::Trained,
            ..
        } = self
        else {
            return Ok(None);
        };
        StepInputs::of(model, &b.state, &b.joint_action, &b.team, b.individual.as_ref()).map(Some)
    }

    /// TCPA: one causal-model step on `inputs`, then its rewards `[N, B]` for
    /// them. It draws no random numbers, so it may run on another thread.
    pub(crate) fn step(&mut self, inputs: StepInputs) -> Result<Tensor, LearnError> {
        let RewardSource::Macca {
            model,
            assigned: Assigned::Trained,
            mse_sum,
            mse_count,
        } = self
        else {
            return Err(LearnError::BadInput(
                "a causal-model step needs reward mode macca under TCPA".into(),
            ));
        };
        let StepInputs {
            state,
            action,
            target,
            noise,
        } = inputs;
        let m = model
            .train_step_with(&state, &action, &target, noise)
            .map_err(|e| match e {
                macca_causal::CausalError::Diverged(m) => LearnError::Diverged(m),
                e => e.into(),
            })?;
        *mse_sum += m.mse;
        *mse_count += 1;
        Ok(model.assign(&state, &action).transpose(0, 1))
    }

    /// The causal-model loss sum and count since the last
    /// [`RewardSource::take_causal_mse`] (TCPA), for a checkpoint.
    pub(crate) fn causal_mse_state(&self) -> Option<(f64, usize)> {
        match self {
            RewardSource::Macca { mse_sum, mse_count, .. } => Some((*mse_sum, *mse_count)),
            _ => None,
        }
    }

    /// Restores what [`RewardSource::causal_mse_state`] returned.
    pub(crate) fn restore_causal_mse(&mut self, (sum, count): (f64, usize)) {
        if let RewardSource::Macca { mse_sum, mse_count, .. } = self {
            (*mse_sum, *mse_count) = (sum, count);
        }
    }

    /// Mean causal-model reward loss since the last call (TCPA), if any.
    pub(crate) fn take_causal_mse(&mut self) -> Option<f64> {
        match self {
            RewardSource::Macca { mse_sum, mse_count, .. } if *mse_count > 0 => {
                let v = *mse_sum / *mse_count as f64;
                *mse_sum = 0.0;
                *mse_count = 0;
                Some(v)
            }
            _ => None,
        }
    }

    /// Density rates `(ρ_sr, ρ_ar)` of the masks the model assigns with
    /// ([`macca_causal::model::MaskStats`]) over [`DENSITY_ROWS`] evenly spaced
    /// dataset rows (reward mode `macca`).
    pub(crate) fn densities(&self, data: &OfflineData) -> Result<Option<(f64, f64)>, LearnError> {
        let Some(model) = self.model() else { return Ok(None) };
        let k = DENSITY_ROWS.min(data.len as usize) as i64;
        let idx = Tensor::from_slice(&(0..k).map(|i| i * data.len / k).collect::<Vec<i64>>());
        let (s, a) = data.tensors.rows(&idx);
        let m = model.mask_stats(&s, &a)?;
        Ok(Some((m.rho_sr, m.rho_ar)))
    }

    /// [`RewardSource::densities`] over [`DENSITY_ROWS`] evenly spaced rows of `rows`.
    pub(crate) fn densities_on(&self, rows: &Prepared) -> Result<Option<(f64, f64)>, LearnError> {
        let Some(model) = self.model() else { return Ok(None) };
        let p = rows.sample(DENSITY_ROWS);
        let m = model.mask_stats(&p.state, &p.action)?;
        Ok(Some((m.rho_sr, m.rho_ar)))
    }

    pub fn model(&self) -> Option<&CausalModel> {
        match self {
            RewardSource::Macca { model, .. } => Some(model),
            _ => None,
        }
    }

    /// The causal model when it trains alongside the learner (TCPA), whose state a
    /// checkpoint keeps.
    pub(crate) fn trained_model(&self) -> Option<&CausalModel> {
        match self {
            RewardSource::Macca {
                model,
                assigned: Assigned::Trained,
                ..
            } => Some(model),
            _ => None,
        }
    }

    pub(crate) fn trained_model_mut(&mut self) -> Option<&mut CausalModel> {
        match self {
            RewardSource::Macca {
                model,
                assigned: Assigned::Trained,
                ..
            } => Some(model),
            _ => None,
        }
    }
}

/// Keeps a TCB fit of a run in its `causal_dir` (the model and its masks), so a
/// resumed run takes it instead of fitting again.
fn keep_fit(fit: &macca_causal::FitResult, dir: &Path) -> Result<(), LearnError> {
    std::fs::create_dir_all(dir).map_err(|e| LearnError::io(dir, e))?;
    fit.model.save(dir)?;
    let mut text = serde_json::to_string_pretty(&fit.masks).expect("masks serialise");
    text.push('\n');
    macca_data::write_atomic(&dir.join(macca_causal::fit_run::MASKS_FILE), text.as_bytes())?;
    Ok(())
}
