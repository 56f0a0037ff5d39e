//! The pieces every learner on the SMAC maps shares, written once: the agent
//! network's input rows, masking of unavailable actions (for an arg-max and
//! for uniform sampling), the padded episode batch with its fill mask, the
//! buffer's sampler, TD(λ) targets, ε-greedy play of a recurrent agent
//! ([`QPolicy`]) and greedy evaluation rounds over the batched simulator
//! ([`evaluate`]). Online QMIX ([`crate::qmix`]) uses them; the agent network
//! and the QMIX mixer are `macca_nn::qnets`.

use macca_data::smac::{pool, run_rounds, BatchPolicy, Episode};
use macca_envs::smac::{SmacEnv, SmacMap};
use macca_envs::Rng;
use macca_nn::qnets::RnnAgent;
use serde::{Deserialize, Serialize};
use tch::{Device, Kind, Tensor};

use crate::BehaviourError;

/// The stream salt of the evaluation battles.
pub const EVAL_SALT: u64 = 0xE7A1_0000;

/// The agent network's input size on a map: observation, last action, agent id.
pub fn input_size(map: SmacMap) -> usize {
    let info = map.info();
    info.obs_size + info.n_actions + info.n_agents
}

/// Writes agent `i`'s input row: its observation `obs`, its last action one-hot
/// (zeros at the first step) and its id one-hot.
pub(crate) fn input_row(obs: &[f32], last: Option<u16>, i: usize, n_actions: usize, out: &mut [f32]) {
    let o = obs.len();
    out[..o].copy_from_slice(obs);
    out[o..].iter_mut().for_each(|v| *v = 0.0);
    if let Some(a) = last {
        out[o + a as usize] = 1.0;
    }
    out[o + n_actions + i] = 1.0;
}

/// Masks unavailable actions of `q` `[..., A]` with −∞ (`avail` 0/1, the same
/// shape): an arg-max, a max or a softmax over the result never picks one.
pub fn masked(q: &Tensor, avail: &Tensor) -> Tensor {
    q.masked_fill(&avail.eq(0), f64::NEG_INFINITY)
}

/// One action drawn uniformly among the available ones of `avail` (0/1 per action).
pub(crate) fn uniform_available(avail: &[u8], rng: &mut Rng) -> usize {
    let choices: Vec<usize> = (0..avail.len()).filter(|&k| avail[k] == 1).collect();
    choices[(rng.next_u64() % choices.len() as u64) as usize]
}

/// ε-greedy (ε = 0: greedy) play of a recurrent agent network over battles.
pub struct QPolicy<'a> {
    pub agent: &'a RnnAgent,
    pub epsilon: f64,
    h: Tensor,
    x: Vec<f32>,
    avail: Vec<u8>,
}

impl<'a> QPolicy<'a> {
    pub(crate) fn new(agent: &'a RnnAgent, epsilon: f64) -> QPolicy<'a> {
        QPolicy {
            agent,
            epsilon,
            h: Tensor::zeros([0], (Kind::Float, Device::Cpu)),
            x: Vec::new(),
            avail: Vec::new(),
        }
    }
}

impl BatchPolicy for QPolicy<'_> {
    /// Clears the memory; the first step of the round sizes it.
    fn begin(&mut self, _n: usize) {
        self.h = self.agent.initial(0);
    }

    fn act(&mut self, envs: &[SmacEnv], live: &[bool], rngs: &mut [Rng], out: &mut [usize]) {
        let (n, o, na) = (envs[0].n_agents(), envs[0].obs_size(), envs[0].n_actions());
        let inp = o + na + n;
        let rows = envs.len() * n;
        self.x.resize(rows * inp, 0.0);
        self.avail.resize(rows * na, 0);
        let mut obs = vec![0.0f32; o];
        for (b, env) in envs.iter().enumerate() {
            for i in 0..n {
                let r = b * n + i;
                env.obs_into(i, &mut obs);
                let last = (env.steps() > 0).then(|| env.last_actions()[i] as u16);
                input_row(&obs, last, i, na, &mut self.x[r * inp..(r + 1) * inp]);
                env.avail_into(i, &mut self.avail[r * na..(r + 1) * na]);
            }
        }
        let greedy: Vec<i64> = tch::no_grad(|| {
            if self.h.size()[0] != rows as i64 {
                self.h = self.agent.initial(rows as i64);
            }
            let x = Tensor::from_slice(&self.x).view([rows as i64, inp as i64]);
            let (q, h) = self.agent.step(&x, &self.h);
            self.h = h;
            let avail = Tensor::from_slice(&self.avail).view([rows as i64, na as i64]);
            Vec::<i64>::try_from(masked(&q, &avail).argmax(1, false)).expect("argmax is int64")
        });
        for (b, rng) in rngs.iter_mut().enumerate() {
            if !live[b] {
                continue;
            }
            for i in 0..n {
                let r = b * n + i;
                let av = &self.avail[r * na..(r + 1) * na];
                out[r] = if self.epsilon > 0.0 && rng.next_f64() < self.epsilon {
                    uniform_available(av, rng)
                } else {
                    greedy[r] as usize
                };
            }
        }
    }
}

/// The outcome of greedy episodes.
#[derive(Clone, Copy, Debug, Serialize, Deserialize, PartialEq)]
pub struct Greedy {
    pub episodes: usize,
    pub win_rate: f64,
    pub mean_return: f64,
    pub mean_length: f64,
}

impl Greedy {
    pub(crate) fn of(eps: &[Episode]) -> Greedy {
        let e = eps.len().max(1) as f64;
        Greedy {
            episodes: eps.len(),
            win_rate: eps.iter().filter(|x| x.won()).count() as f64 / e,
            mean_return: eps.iter().map(Episode::team_return).sum::<f64>() / e,
            mean_length: eps.iter().map(Episode::len).sum::<usize>() as f64 / e,
        }
    }
}

/// Greedy evaluation rounds: `episodes` greedy battles of `map` (the
/// evaluation battles of `seed`) in rounds of at most 256, stepping on
/// `threads` threads.
pub fn evaluate(
    map: SmacMap,
    agent: &RnnAgent,
    episodes: usize,
    seed: u64,
    threads: usize,
) -> Result<Greedy, BehaviourError> {
    let mut policy = QPolicy::new(agent, 0.0);
    let eps = run_rounds(map, seed ^ EVAL_SALT, episodes, &mut policy, &pool(threads)?);
    Ok(Greedy::of(&eps))
}

/// A padded, time-major batch of `B` episodes of `N` agents, `T` the longest's
/// length: every step's agent inputs (observation, last action one-hot, agent
/// id one-hot; [`input_row`]) and available actions for `T + 1` steps (the
/// last observation included), the actions, states, team rewards, and the
/// fill mask (1 on steps an episode has, 0 on its padding).
pub struct EpisodeBatch {
    /// `[T + 1, B·N, input]`.
    pub x: Tensor,
    /// `[T + 1, B·N, A]` 0/1; a padding step has only the no-op (so an arg-max stays finite).
    pub avail: Tensor,
    /// `[T, B·N, 1]`.
    pub actions: Tensor,
    /// `[T + 1, B, S]`.
    pub state: Tensor,
    /// `[T, B]` (row-major `t * B + b`).
    pub reward: Vec<f32>,
    /// `[T, B]`: 1 where the step is an episode's, 0 on padding.
    pub mask: Vec<f32>,
    /// `[T, B]`: 1 on an episode's last step where it ended terminally.
    pub terminal: Vec<f32>,
    /// `[T, B, N]` (row-major `(t * B + b) * N + i`): each agent's own reward
    /// where the episodes hold it (the simulator's credit; the oracle's
    /// reward), else 0.
    pub credit: Vec<f32>,
    pub t: usize,
    /// `B`, the episodes.
    pub b: usize,
}

impl EpisodeBatch {
    /// The batch of `eps` on a map of `n` agents, observations of `o`, `na`
    /// actions and states of `s`.
    pub fn of(eps: &[&Episode], n: usize, o: usize, na: usize, s: usize) -> EpisodeBatch {
        let obs: Vec<&[f32]> = eps.iter().map(|e| e.obs.as_slice()).collect();
        EpisodeBatch::of_with(eps, &obs, n, o, na, s)
    }

    /// [`EpisodeBatch::of`] with each episode's observations `[len + 1, N, O]`
    /// given apart (an episode whose observations were left on disk has none).
    pub fn of_with(eps: &[&Episode], obs: &[&[f32]], n: usize, o: usize, na: usize, s: usize) -> EpisodeBatch {
        let b = eps.len();
        let t = eps.iter().map(|e| e.len()).max().unwrap_or(0);
        let inp = o + na + n;
        let mut x = vec![0.0f32; (t + 1) * b * n * inp];
        let mut avail = vec![0u8; (t + 1) * b * n * na];
        let mut actions = vec![0i64; t * b * n];
        let mut state = vec![0.0f32; (t + 1) * b * s];
        let (mut reward, mut mask, mut terminal) = (vec![0.0; t * b], vec![0.0; t * b], vec![0.0; t * b]);
        let mut credit = vec![0.0f32; t * b * n];
        for (j, (e, eo)) in eps.iter().zip(obs).enumerate() {
            let l = e.len();
            for k in 0..=l {
                for i in 0..n {
                    let r = (k * b + j) * n + i;
                    let last = (k > 0).then(|| e.actions[(k - 1) * n + i]);
                    input_row(
                        &eo[(k * n + i) * o..(k * n + i + 1) * o],
                        last,
                        i,
                        na,
                        &mut x[r * inp..(r + 1) * inp],
                    );
                    avail[r * na..(r + 1) * na].copy_from_slice(&e.avail[(k * n + i) * na..(k * n + i + 1) * na]);
                    if k < l {
                        actions[r] = e.actions[k * n + i] as i64;
                    }
                }
                state[(k * b + j) * s..(k * b + j + 1) * s].copy_from_slice(&e.state[k * s..(k + 1) * s]);
                if k < l {
                    reward[k * b + j] = e.team[k];
                    mask[k * b + j] = 1.0;
                    terminal[k * b + j] = f32::from(k + 1 == l && e.terminal());
                    if !e.credit.is_empty() {
                        credit[(k * b + j) * n..(k * b + j + 1) * n].copy_from_slice(&e.credit[k * n..(k + 1) * n]);
                    }
                }
            }
            // Padding rows after the end: any available action (no-op) keeps the argmax finite.
            for k in l + 1..=t {
                for i in 0..n {
                    avail[((k * b + j) * n + i) * na] = 1;
                }
            }
        }
        let (t1, bn) = ((t + 1) as i64, (b * n) as i64);
        EpisodeBatch {
            x: Tensor::from_slice(&x).view([t1, bn, inp as i64]),
            avail: Tensor::from_slice(&avail).view([t1, bn, na as i64]),
            actions: Tensor::from_slice(&actions).view([t as i64, bn, 1]),
            state: Tensor::from_slice(&state).view([t1, b as i64, s as i64]),
            reward,
            mask,
            terminal,
            credit,
            t,
            b,
        }
    }
}

/// TD(λ) returns `[T, B]` of `batch` from the target values `[T + 1, B]`
/// (PyMARL's `build_td_lambda_targets`; terminals cut the bootstrap):
///   G_T = Q'(T) (0 after a terminal step),
///   G_t = λγ G_{t+1} + m_t (r_t + (1 − λ) γ (1 − d_t) Q'(t + 1)).
pub(crate) fn td_lambda_targets(batch: &EpisodeBatch, target_tot: &[f32], gamma: f64, lambda: f64) -> Vec<f32> {
    td_lambda_returns(batch, &batch.reward, target_tot, 1, gamma, lambda)
}

/// [`td_lambda_targets`] for `n` value streams at once (one per agent, for the
/// independent learners): `rewards` `[T, B, n]` and `target` `[T + 1, B, n]`
/// (row-major) give the returns `[T, B, n]`; the fill mask and terminals are
/// the batch's.
pub fn td_lambda_returns(
    batch: &EpisodeBatch,
    rewards: &[f32],
    target: &[f32],
    n: usize,
    gamma: f64,
    lambda: f64,
) -> Vec<f32> {
    let (t, b) = (batch.t, batch.b);
    assert_eq!(rewards.len(), t * b * n, "rewards are [T, B, n]");
    assert_eq!(target.len(), (t + 1) * b * n, "target values are [T + 1, B, n]");
    let mut g = vec![0.0f64; b * n];
    for j in 0..b {
        // After the longest episode: bootstrap unless the episode ended terminally.
        let ended = (0..t).any(|k| batch.terminal[k * b + j] > 0.0);
        for i in 0..n {
            g[j * n + i] = if ended { 0.0 } else { target[(t * b + j) * n + i] as f64 };
        }
    }
    let mut out = vec![0.0f32; t * b * n];
    for k in (0..t).rev() {
        for j in 0..b {
            let s = k * b + j;
            let (m, d) = (batch.mask[s] as f64, batch.terminal[s] as f64);
            for i in 0..n {
                let (x, y) = (s * n + i, ((k + 1) * b + j) * n + i);
                let boot = (1.0 - lambda) * gamma * target[y] as f64 * (1.0 - d);
                g[j * n + i] = lambda * gamma * g[j * n + i] + m * (rewards[x] as f64 + boot);
                out[x] = g[j * n + i] as f32;
            }
        }
    }
    out
}

/// `bsz` of the `len` episodes of a buffer, without replacement, from `rng`
/// (the first `bsz` of a random permutation: a partial Fisher–Yates shuffle).
pub fn sample_without_replacement(len: usize, bsz: usize, rng: &mut Rng) -> Vec<usize> {
    let mut idx: Vec<usize> = (0..len).collect();
    for k in 0..bsz {
        let j = k + (rng.next_u64() % (len - k) as u64) as usize;
        idx.swap(k, j);
    }
    idx.truncate(bsz);
    idx
}

#[cfg(test)]
mod tests {
    use super::*;

    fn episode(len: usize, terminal: bool, rewards: &[f32]) -> Episode {
        let (n, o, na, s) = (1, 1, 2, 1);
        Episode {
            obs: vec![0.0; (len + 1) * n * o],
            state: vec![0.0; (len + 1) * s],
            avail: vec![1; (len + 1) * n * na],
            actions: vec![0; len * n],
            team: rewards.to_vec(),
            credit: rewards.to_vec(),
            outcome: if terminal {
                macca_envs::smac::Outcome::Won
            } else {
                macca_envs::smac::Outcome::Timeout
            },
        }
    }

    /// TD(λ) targets equal the λ-return written out by hand: a terminal
    /// episode of 2 steps padded to 3, and a truncated one of 3 steps.
    #[test]
    fn td_lambda_targets_by_hand() {
        let a = episode(2, true, &[1.0, 2.0]);
        let b = episode(3, false, &[0.5, 0.0, 1.0]);
        let batch = EpisodeBatch::of(&[&a, &b], 1, 1, 2, 1);
        assert_eq!(batch.t, 3);
        // target Q_tot [T+1, B]: rows t, columns (a, b)
        let tq = [10.0, 20.0, 11.0, 21.0, 12.0, 22.0, 13.0, 23.0];
        let (g, l) = (0.9f64, 0.5f64);
        let out = td_lambda_targets(&batch, &tq, g, l);
        // a: G1 = 2 (terminal); G0 = r0 + γ((1−λ) Q'(1) + λ G1)
        let a1 = 2.0;
        let a0 = 1.0 + g * ((1.0 - l) * 11.0 + l * a1);
        // b: G3 = Q'(3) = 23; G2 = 1 + γ 23; G1 = 0 + γ((1−λ) 22 + λ G2); G0 = 0.5 + γ((1−λ) 21 + λ G1)
        let b2 = 1.0 + g * 23.0;
        let b1 = g * ((1.0 - l) * 22.0 + l * b2);
        let b0 = 0.5 + g * ((1.0 - l) * 21.0 + l * b1);
        let want = [a0, b0, a1, b1, 0.0, b2];
        for (k, (&got, w)) in out.iter().zip(want).enumerate() {
            assert!((got as f64 - w).abs() < 1e-4, "target {k}: {got} vs {w}");
        }
        assert_eq!(batch.mask, vec![1.0, 1.0, 1.0, 1.0, 0.0, 1.0]);
        // Two streams at once (the second's rewards and targets doubled):
        // the first is the one above, the second twice it.
        let r2: Vec<f32> = batch.reward.iter().flat_map(|&r| [r, 2.0 * r]).collect();
        let q2: Vec<f32> = tq.iter().flat_map(|&q| [q, 2.0 * q]).collect();
        let two = td_lambda_returns(&batch, &r2, &q2, 2, g, l);
        for (k, &w) in out.iter().enumerate() {
            assert_eq!(two[2 * k], w, "stream 0, target {k}");
            assert!((two[2 * k + 1] - 2.0 * w).abs() < 1e-4, "stream 1, target {k}");
        }
    }
}
