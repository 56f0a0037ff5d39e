//! Scoring a fitted model against a dataset whose card has `true_parents`.
//!
//! - **Parents**: the predicted parents are the binary masks of the run's
//!   `masks.json`; for the union over agents (a joint dimension is a parent if
//!   it is one of any agent) precision, recall and F1, over the state and action
//!   dimensions together (and each alone).
//! - **Per-agent reward MSE**: a team reward alone cannot say which agent earned
//!   which term, nor how a constant splits among them: `(r^0 + c, r^1 - c)` sums
//!   to the same team reward as `(r^0, r^1)`. So predicted agents are matched to
//!   true agents by the best of the `N!` permutations, and each matched pair's
//!   mean difference (a constant whose sum over agents the team reward fixes)
//!   is removed before the squared error is averaged over transitions and
//!   agents. The uncentred figure is reported too (`per_agent_mse_raw`).
//!   Without individual rewards in the dataset (a non-additive team reward),
//!   the figure is the team-reward MSE `(R - sum_i r_hat^i)^2` instead.
//! - **Reference**: a psi_r of the run's size and training options, given the
//!   true parents as fixed binary masks (graph `true-parents`), fitted to the
//!   true individual rewards (or to the team reward when there are none), and
//!   scored the same way.
//! - **Equal split**: every agent given `R / N`, scored in the same convention
//!   (own order, offsets removed): what a split with no causal model achieves.
//! - **Targets**, by the dataset's identifiability class (its card's
//!   `extra.identifiability`, see [`crate::families`]; *per-agent* when it
//!   names none): union F1 `>= 0.9` in every class, and `per_agent_mse <= 2 *
//!   reference_mse` where the per-agent split is identified.

use std::path::Path;

use macca_data::{Identifiability, TrueParents};
use serde::{Deserialize, Serialize};
use tch::Kind;

use crate::config::{CausalConfig, Graph, Inputs, Supervision};
use crate::data::Prepared;
use crate::fit::{FitProgress, MaskReport};
use crate::fit_run::fit_on;
use crate::model::CausalModel;
use crate::tensors::DatasetTensors;
use crate::CausalError;

/// Precision, recall and F1 of a predicted set of parents.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Prf {
    pub precision: f64,
    pub recall: f64,
    pub f1: f64,
    /// Dimensions both predicted and true.
    pub hits: usize,
    pub predicted: usize,
    pub actual: usize,
}

impl Prf {
    /// Scores `pred` against `truth` (same length). An empty prediction of an
    /// empty truth is perfect.
    pub(crate) fn of(pred: &[bool], truth: &[bool]) -> Prf {
        let hits = pred.iter().zip(truth).filter(|(p, t)| **p && **t).count();
        let predicted = pred.iter().filter(|p| **p).count();
        let actual = truth.iter().filter(|t| **t).count();
        let precision = if predicted > 0 {
            hits as f64 / predicted as f64
        } else if actual == 0 {
            1.0
        } else {
            0.0
        };
        let recall = if actual > 0 { hits as f64 / actual as f64 } else { 1.0 };
        let f1 = if precision + recall > 0.0 {
            2.0 * precision * recall / (precision + recall)
        } else {
            0.0
        };
        Prf {
            precision,
            recall,
            f1,
            hits,
            predicted,
            actual,
        }
    }
}

/// What `macca causal eval` reports (and writes as JSON).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EvalReport {
    pub run: String,
    pub dataset: String,
    /// Union over agents, state and action dimensions together.
    pub union: Prf,
    pub union_state: Prf,
    pub union_action: Prf,
    /// `individual` (per-agent MSE against the true individual rewards) or
    /// `team` (team-reward MSE: the dataset has no individual rewards).
    pub mse_basis: String,
    /// Best-permutation, offset-centred per-agent MSE (or the team MSE).
    pub per_agent_mse: f64,
    /// The same permutation without removing the offsets.
    pub per_agent_mse_raw: f64,
    /// Per true agent, the centred MSE of its matched predicted agent.
    pub per_agent: Vec<f64>,
    /// Best-permutation, offset-centred per-agent mean absolute error (or the
    /// team reward's).
    #[serde(default)]
    pub per_agent_mae: f64,
    /// What the team reward identifies: `per-agent`, `union` or `team`.
    #[serde(default)]
    pub identifiability: String,
    /// `permutation[i]`: the predicted agent matched to true agent `i`.
    pub permutation: Vec<usize>,
    /// Per true agent, the parents of its matched predicted agent's masks.
    pub per_agent_parents: Vec<Prf>,
    /// Per agent, the centred MSE of the model's own agent `i` against true agent
    /// `i` (no permutation: the split as a learner receives it), with offsets
    /// removed; empty without individual rewards.
    #[serde(default)]
    pub own_order: Vec<f64>,
    /// Their mean, and the same mean without removing the offsets.
    #[serde(default)]
    pub own_order_mse: f64,
    #[serde(default)]
    pub own_order_mse_raw: f64,
    /// The centred mean absolute error in the same order.
    #[serde(default)]
    pub own_order_mae: f64,
    /// Per agent, agent `i`'s own masks against its own true parents.
    #[serde(default)]
    pub own_order_parents: Vec<Prf>,
    /// Team-reward MSE of the model on the dataset.
    pub team_mse: f64,
    /// The same figure for the true-parents regression.
    pub reference_mse: f64,
    /// Its mean absolute error, as `per_agent_mae`.
    #[serde(default)]
    pub reference_mae: f64,
    pub reference: String,
    /// The equal split's per-agent MSE (every agent given `R / N`), in the
    /// convention of `own_order_mse`, and per agent; NaN and empty without
    /// individual rewards.
    #[serde(default)]
    pub equal_split_mse: f64,
    #[serde(default)]
    pub equal_split: Vec<f64>,
    /// `per_agent_mse / reference_mse`.
    pub ratio: f64,
    /// Union F1 >= 0.9, and ratio <= 2 where the per-agent split is identified.
    pub targets_met: bool,
}

impl EvalReport {
    /// The last line `macca causal eval` prints.
    pub fn summary_line(&self) -> String {
        format!(
            "union-f1 {:.4} precision {:.4} recall {:.4} per-agent-mse {:.6}",
            self.union.f1, self.union.precision, self.union.recall, self.per_agent_mse
        )
    }
}

fn union_flags(lists: &[Vec<usize>], dim: usize) -> Vec<bool> {
    let mut v = vec![false; dim];
    for l in lists {
        for &k in l {
            v[k] = true;
        }
    }
    v
}

fn binary_flags(rows: &[Vec<u8>], dim: usize) -> Vec<bool> {
    let mut v = vec![false; dim];
    for r in rows {
        for (k, &b) in r.iter().enumerate().take(dim) {
            v[k] |= b != 0;
        }
    }
    v
}

/// Union-over-agents scores of `masks` against `tp`: (all, state, action).
pub(crate) fn union_scores(masks: &MaskReport, tp: &TrueParents, discrete: Option<usize>) -> (Prf, Prf, Prf) {
    let ds = masks.state_features.len();
    let da = masks.action_features.len();
    let ps = binary_flags(&masks.state_to_reward.binary, ds);
    let pa = action_variables(binary_flags(&masks.action_to_reward.binary, da), discrete);
    let ts = union_flags(&tp.state, ds);
    let ta = action_variables(union_flags(&tp.action, da), discrete);
    let all_p: Vec<bool> = ps.iter().chain(&pa).copied().collect();
    let all_t: Vec<bool> = ts.iter().chain(&ta).copied().collect();
    (Prf::of(&all_p, &all_t), Prf::of(&ps, &ts), Prf::of(&pa, &ta))
}

/// Action parents as scored: per dimension for continuous actions; for `k`
/// discrete actions per agent, per agent's action (a parent when any of its
/// one-hot columns is). The columns are the values of one variable, and with
/// a bias any `k - 1` of them encode the same function of it, so which
/// columns a fit keeps is not identified; whether it keeps the action is.
fn action_variables(flags: Vec<bool>, discrete: Option<usize>) -> Vec<bool> {
    match discrete {
        Some(k) if k > 0 => flags.chunks(k).map(|c| c.iter().any(|&b| b)).collect(),
        _ => flags,
    }
}

/// All permutations of `0..n` (Heap's algorithm).
fn permutations(n: usize) -> Vec<Vec<usize>> {
    fn go(k: usize, a: &mut Vec<usize>, out: &mut Vec<Vec<usize>>) {
        if k <= 1 {
            out.push(a.clone());
            return;
        }
        for i in 0..k {
            go(k - 1, a, out);
            if k.is_multiple_of(2) {
                a.swap(i, k - 1);
            } else {
                a.swap(0, k - 1);
            }
        }
    }
    let mut out = Vec::new();
    let mut a: Vec<usize> = (0..n).collect();
    go(n, &mut a, &mut out);
    out
}

/// Best-permutation per-agent MSE of predictions `pred` against `truth` (both
/// `[T, N]` row-major): `(centred mean, raw mean, per-agent centred, permutation)`.
pub(crate) fn matched_mse(pred: &[f64], truth: &[f64], n: usize) -> (f64, f64, Vec<f64>, Vec<usize>) {
    let t = truth.len() / n.max(1);
    // Centred and raw squared error of predicted agent p against true agent i.
    let mut cen = vec![0f64; n * n];
    let mut raw = vec![0f64; n * n];
    for i in 0..n {
        for p in 0..n {
            let mut sum = 0f64;
            let mut sq = 0f64;
            for r in 0..t {
                let d = pred[r * n + p] - truth[r * n + i];
                sum += d;
                sq += d * d;
            }
            let m = sum / t.max(1) as f64;
            raw[i * n + p] = sq / t.max(1) as f64;
            cen[i * n + p] = (raw[i * n + p] - m * m).max(0.0);
        }
    }
    let mut best: Option<(f64, Vec<usize>)> = None;
    if n <= 8 {
        for perm in permutations(n) {
            let c: f64 = (0..n).map(|i| cen[i * n + perm[i]]).sum::<f64>() / n as f64;
            if best.as_ref().is_none_or(|(b, _)| c < *b) {
                best = Some((c, perm));
            }
        }
    } else {
        best = Some(((0..n).map(|i| cen[i * n + i]).sum::<f64>() / n as f64, (0..n).collect()));
    }
    let (c, perm) = best.expect("at least one permutation");
    let r = (0..n).map(|i| raw[i * n + perm[i]]).sum::<f64>() / n.max(1) as f64;
    let per: Vec<f64> = (0..n).map(|i| cen[i * n + perm[i]]).collect();
    (c, r, per, perm)
}

fn to_f64(t: &tch::Tensor) -> Vec<f64> {
    Vec::<f64>::try_from(t.to_kind(Kind::Double).reshape([-1])).unwrap_or_default()
}

/// Centred mean absolute error of predicted agent `perm[i]` against true agent
/// `i` (both `[T, N]`), averaged over agents.
pub(crate) fn matched_mae(pred: &[f64], truth: &[f64], n: usize, perm: &[usize]) -> f64 {
    let t = truth.len() / n.max(1);
    let mut total = 0.0;
    for i in 0..n {
        let d: Vec<f64> = (0..t).map(|r| pred[r * n + perm[i]] - truth[r * n + i]).collect();
        let m = d.iter().sum::<f64>() / t.max(1) as f64;
        total += d.iter().map(|x| (x - m).abs()).sum::<f64>() / t.max(1) as f64;
    }
    total / n.max(1) as f64
}

/// Per-agent MSE of predicted agent `i` against true agent `i` (both `[T, N]`):
/// `(centred mean, raw mean, per-agent centred)`.
pub(crate) fn own_order_mse(pred: &[f64], truth: &[f64], n: usize) -> (f64, f64, Vec<f64>) {
    let t = (truth.len() / n.max(1)).max(1) as f64;
    let (mut per, mut raw) = (vec![0f64; n], 0f64);
    for (i, c) in per.iter_mut().enumerate() {
        let (mut sum, mut sq) = (0f64, 0f64);
        for (p, q) in pred.iter().skip(i).step_by(n).zip(truth.iter().skip(i).step_by(n)) {
            sum += p - q;
            sq += (p - q) * (p - q);
        }
        raw += sq / t;
        *c = (sq / t - (sum / t) * (sum / t)).max(0.0);
    }
    let nf = n.max(1) as f64;
    (per.iter().sum::<f64>() / nf, raw / nf, per)
}

/// The equal split's errors: every agent of `team` (`[T]`) given `R / n`,
/// against `truth` (`[T, N]`), as [`own_order_mse`]: `(centred mean, per agent)`.
pub(crate) fn equal_split_mse(team: &[f64], truth: &[f64], n: usize) -> (f64, Vec<f64>) {
    let share = 1.0 / n.max(1) as f64;
    let pred: Vec<f64> = team.iter().flat_map(|r| std::iter::repeat_n(r * share, n)).collect();
    let (mse, _, per) = own_order_mse(&pred, truth, n);
    (mse, per)
}

/// A model's reward errors on a dataset (see [`reward_figures`]).
struct Figures {
    mse: f64,
    raw: f64,
    per_agent: Vec<f64>,
    permutation: Vec<usize>,
    mae: f64,
    /// Without permutation: (centred mean, raw mean, per agent, centred MAE).
    own: (f64, f64, Vec<f64>, f64),
    team_mse: f64,
}

/// The reward errors of `model` on `data`, on the basis the data allows.
fn reward_figures(model: &CausalModel, data: &Prepared) -> Result<Figures, CausalError> {
    let r = model.assign_all(&data.state, &data.action)?;
    let team_err = data.team.to_kind(Kind::Double) - r.to_kind(Kind::Double).sum_dim_intlist(1, false, Kind::Double);
    let team_mse = f64::try_from(team_err.square().mean(Kind::Double)).unwrap_or(f64::NAN);
    let n = data.dims.n_agents;
    match &data.individual {
        Some(truth) => {
            let (pred, truth) = (to_f64(&r), to_f64(truth));
            let (mse, raw, per_agent, permutation) = matched_mse(&pred, &truth, n);
            let mae = matched_mae(&pred, &truth, n, &permutation);
            let (own_mse, own_raw, own_per) = own_order_mse(&pred, &truth, n);
            let own_mae = matched_mae(&pred, &truth, n, &(0..n).collect::<Vec<_>>());
            Ok(Figures {
                mse,
                raw,
                per_agent,
                permutation,
                mae,
                own: (own_mse, own_raw, own_per, own_mae),
                team_mse,
            })
        }
        None => Ok(Figures {
            mse: team_mse,
            raw: team_mse,
            per_agent: vec![],
            permutation: (0..n).collect(),
            mae: f64::try_from(team_err.abs().mean(Kind::Double)).unwrap_or(f64::NAN),
            own: (f64::NAN, f64::NAN, vec![], f64::NAN),
            team_mse,
        }),
    }
}

/// Scores `model` (with its `masks`) on `ds`, fitting the true-parents
/// reference with `reference_cfg` (the run's options, by default).
pub fn evaluate(
    model: &CausalModel,
    masks: &MaskReport,
    ds: &DatasetTensors,
    labels: (&str, &str),
    reference_cfg: &CausalConfig,
    progress: &mut dyn FitProgress,
) -> Result<EvalReport, CausalError> {
    let (run_l, ds_l) = labels;
    model.check_dataset(&ds.card, ds_l)?;
    let tp = ds.card.true_parents.as_ref().ok_or_else(|| {
        CausalError::BadInput(format!(
            "{ds_l}: the card has no true_parents to score against (e.g. 'macca causal synth' writes them)"
        ))
    })?;
    if masks.state_features.len() != model.dims.state_dim || masks.action_features.len() != model.dims.action_dim {
        return Err(CausalError::Mismatch(format!(
            "{run_l}: masks.json has {} state and {} action dimensions, the checkpoint {} and {}",
            masks.state_features.len(),
            masks.action_features.len(),
            model.dims.state_dim,
            model.dims.action_dim
        )));
    }
    let discrete = ds.card.action_space.n_discrete();
    let (union, union_state, union_action) = union_scores(masks, tp, discrete);
    let data = Prepared::new(ds)?;
    let fig = reward_figures(model, &data)?;
    let perm = fig.permutation.clone();
    let n = model.dims.n_agents;
    let parents_of = |i: usize, p: usize| {
        let flags = |v: &[u8]| v.iter().map(|&b| b != 0).collect::<Vec<bool>>();
        let (mut ts, mut ta) = (vec![false; model.dims.state_dim], vec![false; model.dims.action_dim]);
        tp.state[i].iter().for_each(|&k| ts[k] = true);
        tp.action[i].iter().for_each(|&k| ta[k] = true);
        let pred: Vec<bool> = flags(&masks.state_to_reward.binary[p])
            .into_iter()
            .chain(action_variables(flags(&masks.action_to_reward.binary[p]), discrete))
            .collect();
        let truth: Vec<bool> = ts.into_iter().chain(action_variables(ta, discrete)).collect();
        Prf::of(&pred, &truth)
    };
    let own_order_parents: Vec<Prf> = (0..n).map(|i| parents_of(i, i)).collect();
    let per_agent_parents: Vec<Prf> = (0..n).map(|i| parents_of(i, perm[i])).collect();
    let individual = data.individual.is_some();
    // The true parents are named in the joint frame: the reference reads it
    // whatever frame the scored model used.
    let rcfg = CausalConfig {
        graph: Graph::TrueParents,
        inputs: Inputs::Joint,
        supervision: if individual {
            Supervision::Individual
        } else {
            Supervision::Team
        },
        ..reference_cfg.clone()
    };
    progress.note("fitting the true-parents reference");
    let reference = fit_on(ds, &rcfg, None, progress)?;
    let ref_fig = reward_figures(&reference.model, &data)?;
    let ref_mse = ref_fig.mse;
    let (equal_split_mse, equal_split) = match &data.individual {
        Some(truth) => self::equal_split_mse(&to_f64(&data.team), &to_f64(truth), n),
        None => (f64::NAN, vec![]),
    };
    let ratio = fig.mse / ref_mse.max(1e-300);
    let class = ds.card.identifiability();
    let split_scored = class == Identifiability::PerAgent && individual;
    let identifiability = class.name().to_string();
    Ok(EvalReport {
        run: run_l.to_string(),
        dataset: ds_l.to_string(),
        union,
        union_state,
        union_action,
        mse_basis: if individual { "individual" } else { "team" }.into(),
        per_agent_mse: fig.mse,
        per_agent_mse_raw: fig.raw,
        per_agent: fig.per_agent,
        per_agent_mae: fig.mae,
        identifiability,
        permutation: perm,
        per_agent_parents,
        own_order: fig.own.2,
        own_order_mse: fig.own.0,
        own_order_mse_raw: fig.own.1,
        own_order_mae: fig.own.3,
        own_order_parents,
        team_mse: fig.team_mse,
        reference_mse: ref_mse,
        reference_mae: ref_fig.mae,
        reference: format!(
            "psi_r ({} hidden units, {} steps of batch {}) with the true parents as fixed masks, fitted to the {} reward",
            rcfg.hidden,
            rcfg.steps,
            rcfg.batch_size,
            if individual { "true individual" } else { "team" }
        ),
        equal_split_mse,
        equal_split,
        ratio,
        targets_met: union.f1 >= 0.9 && (!split_scored || ratio <= 2.0),
    })
}

/// [`evaluate`] for run directory `run` (its checkpoint, `masks.json` and options).
pub fn evaluate_run(
    run: &Path,
    ds: &DatasetTensors,
    ds_label: &str,
    progress: &mut dyn FitProgress,
) -> Result<EvalReport, CausalError> {
    let model = crate::fit_run::load_fitted(run)?;
    let masks = MaskReport::load(run)?;
    let cfg = model.cfg.clone();
    evaluate(
        &model,
        &masks,
        ds,
        (&run.display().to_string(), ds_label),
        &cfg,
        progress,
    )
}

/// How close a model's split is to a dataset's true individual rewards,
/// beside the equal split `R / N` (a dataset without known parents whose
/// simulator records each agent's credit, e.g. a SMAC map's): the figures of
/// `macca causal eval` there. Per agent, in the model's own agent order.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CreditReport {
    pub run: String,
    pub dataset: String,
    pub env: String,
    pub tier: String,
    pub rows: usize,
    pub team_mse: f64,
    pub per_agent_mse: Vec<f64>,
    pub per_agent_mae: Vec<f64>,
    pub equal_split_mse: Vec<f64>,
    pub equal_split_mae: Vec<f64>,
}

impl CreditReport {
    /// The mean over agents of a per-agent figure.
    pub fn mean(v: &[f64]) -> f64 {
        v.iter().sum::<f64>() / v.len().max(1) as f64
    }
}

/// The [`CreditReport`] of `model` on every row of `ds`, which must hold
/// individual rewards.
pub fn credit_errors(
    model: &CausalModel,
    ds: &DatasetTensors,
    labels: (&str, &str),
) -> Result<CreditReport, CausalError> {
    let (run_l, ds_l) = labels;
    model.check_dataset(&ds.card, ds_l)?;
    let data = Prepared::new(ds)?;
    if data.individual.is_none() {
        return Err(CausalError::BadInput(format!(
            "{ds_l}: the dataset has neither true_parents nor individual_rewards to score against"
        )));
    }
    let (team_mse, ind) = crate::fit::reward_errors(model, &data)?;
    let (mse, mae) = ind.expect("individual rewards checked");
    let (emse, emae) = crate::fit::equal_split_errors(&data).expect("individual rewards checked");
    Ok(CreditReport {
        run: run_l.to_string(),
        dataset: ds_l.to_string(),
        env: ds.card.env.clone(),
        tier: ds.card.tier.to_string(),
        rows: data.len(),
        team_mse,
        per_agent_mse: mse,
        per_agent_mae: mae,
        equal_split_mse: emse,
        equal_split_mae: emae,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn prf_edge_cases() {
        let p = Prf::of(&[true, true, false, false], &[true, false, true, false]);
        assert_eq!((p.precision, p.recall, p.f1), (0.5, 0.5, 0.5));
        let e = Prf::of(&[false, false], &[false, false]);
        assert_eq!(e.f1, 1.0);
        let z = Prf::of(&[false, false], &[true, false]);
        assert_eq!(z.f1, 0.0);
    }

    #[test]
    fn permutations_and_offsets_are_forgiven() {
        assert_eq!(permutations(3).len(), 6);
        // Truth [T=4, N=3]; predictions: agents relabelled (2, 0, 1) and offset by (+1, -1, 0).
        let truth = [1.0, 2.0, 3.0, 0.5, -1.0, 2.0, 0.0, 0.0, 1.0, -2.0, 1.0, 0.0];
        let mut pred = vec![0.0; 12];
        let off = [1.0, -1.0, 0.0];
        for r in 0..4 {
            for i in 0..3 {
                let p = [2, 0, 1][i];
                pred[r * 3 + p] = truth[r * 3 + i] + off[p];
            }
        }
        let (c, raw, per, perm) = matched_mse(&pred, &truth, 3);
        assert!(c < 1e-12, "{c}");
        assert_eq!(perm, vec![2, 0, 1]);
        assert!((raw - 2.0 / 3.0).abs() < 1e-12, "{raw}");
        assert!(per.iter().all(|&v| v < 1e-12));
        // In the model's own order the relabelling is an error; the offsets are not.
        let (own, own_raw, own_per) = own_order_mse(&pred, &truth, 3);
        assert!(own > 0.5 && own_per.iter().all(|&v| v > 0.1), "{own} {own_per:?}");
        assert!(own_raw > own);
        let shifted: Vec<f64> = truth.iter().enumerate().map(|(k, v)| v + off[k % 3]).collect();
        let (own, own_raw, own_per) = own_order_mse(&shifted, &truth, 3);
        assert!(own < 1e-12 && own_per.iter().all(|&v| v < 1e-12), "{own}");
        assert!((own_raw - 2.0 / 3.0).abs() < 1e-12, "{own_raw}");
    }

    #[test]
    fn equal_split_scores_r_over_n() {
        // Truth that is R/2 each plus constant offsets: the equal split is exact.
        let team = [2.0, -4.0, 6.0];
        let truth = [2.0, 0.0, -1.0, -3.0, 4.0, 2.0];
        let (mse, per) = equal_split_mse(&team, &truth, 2);
        assert!(mse < 1e-12 && per.iter().all(|&v| v < 1e-12), "{mse} {per:?}");
        // Agent 0 earns everything: its error R/2 - R = -R/2 has variance var(R)/4,
        // and agent 1's R/2 the same.
        let team = [1.0, 3.0, 0.0, 4.0];
        let truth: Vec<f64> = team.iter().flat_map(|&r| [r, 0.0]).collect();
        let mean = team.iter().sum::<f64>() / 4.0;
        let var = team.iter().map(|r| (r - mean) * (r - mean)).sum::<f64>() / 4.0;
        let (mse, per) = equal_split_mse(&team, &truth, 2);
        assert!(
            (per[0] - var / 4.0).abs() < 1e-12 && (per[1] - var / 4.0).abs() < 1e-12,
            "{per:?}"
        );
        assert!((mse - var / 4.0).abs() < 1e-12, "{mse}");
    }
}
