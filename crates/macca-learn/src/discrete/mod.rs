//! The discrete half: learners on the SMAC maps' datasets, over padded
//! episode batches (`macca_behaviour::discrete::EpisodeBatch`) with their
//! available-action masks. [`EpisodeData`] is the dataset as episodes and the
//! batch kind the driver samples; each algorithm is one file: the paper's
//! three ([`icql`], [`omar`], [`maicq`]) and the credit-assignment baselines
//! of its Table 3 ([`qmix_cql`], [`shaq`] with SHAQ-CQL, [`sqddpg`]), on the
//! pieces they share here (the fill mask per agent row, the critics on the
//! state, the policy, the sampled coalitions, the optimiser step).

pub mod icql;
pub mod maicq;
pub mod omar;
pub mod qmix_cql;
pub mod shaq;
pub mod sqddpg;

use std::path::Path;

use macca_behaviour::discrete::{masked, sample_without_replacement, td_lambda_returns, EpisodeBatch};
use macca_causal::{discrete_action_input, Prepared};
use macca_data::smac::{dataset_episodes, load_episodes_obs_on_disk, Episode, EpisodeObs};
use macca_data::{Card, Dataset};
use macca_envs::smac::SmacMap;
use macca_envs::Rng;
use macca_nn::nets::clip_grad_norm_exact;
use macca_nn::optim::Optimizer;
use macca_nn::qnets::RnnAgent;
use tch::nn::{self, Module};
use tch::{Device, Kind, Tensor};

use crate::LearnError;

/// The stream salt of round `k`'s episode draw.
const BATCH_SALT: u64 = 0xEB47_C400;
/// The stream salt of the subset of episodes a run learns from.
const SUBSET_SALT: u64 = 0x5B5E_7000;

/// A SMAC dataset as the episodes a discrete learner samples.
pub struct EpisodeData {
    pub card: Card,
    pub map: SmacMap,
    pub episodes: Vec<Episode>,
    /// Agents, observation width, actions and state width.
    pub n: usize,
    pub obs: usize,
    pub actions: usize,
    pub state: usize,
    /// Whether the episodes hold each agent's own reward (the simulator's credit).
    pub has_individual: bool,
    /// The episodes' observations where they were left in the dataset's file
    /// (the episodes' `obs` are then empty): read for each batch.
    pub obs_on_disk: Option<EpisodeObs>,
}

impl EpisodeData {
    /// The episodes of `ds`, a discrete dataset of one of the SMAC maps.
    pub fn new(ds: &Dataset) -> Result<EpisodeData, LearnError> {
        EpisodeData::of(ds.card.clone(), dataset_episodes(ds)?)
    }

    /// The episodes of the discrete dataset in directory `dir`, read without
    /// holding its observations: they stay in its file and each batch reads
    /// its episodes' ([`macca_data::smac::load_episodes_obs_on_disk`]; a
    /// compressed file's are held, an observation once).
    pub fn load(dir: &Path) -> Result<EpisodeData, LearnError> {
        let (card, episodes, obs) = load_episodes_obs_on_disk(dir)?;
        let mut data = EpisodeData::of(card, episodes)?;
        data.obs_on_disk = obs;
        Ok(data)
    }

    /// `episodes` of the dataset with `card`, which must be of a SMAC map.
    fn of(card: Card, episodes: Vec<Episode>) -> Result<EpisodeData, LearnError> {
        let map = SmacMap::parse(&card.env).map_err(|e| {
            LearnError::BadInput(format!(
                "dataset card: env '{}': {e} (the discrete learners evaluate on a SMAC map)",
                card.env
            ))
        })?;
        let info = map.info();
        let actions = card.action_space.n_discrete().unwrap_or(0);
        if (card.n_agents, card.obs_width(), actions) != (info.n_agents, info.obs_size, info.n_actions) {
            return Err(LearnError::BadInput(format!(
                "dataset card: {} agents, observations of {} and {actions} actions, but {} has {}, {} and {}",
                card.n_agents,
                card.obs_width(),
                card.env,
                info.n_agents,
                info.obs_size,
                info.n_actions
            )));
        }
        let has_individual = episodes.iter().all(|e| !e.credit.is_empty());
        Ok(EpisodeData {
            map,
            n: info.n_agents,
            obs: info.obs_size,
            actions: info.n_actions,
            state: info.state_size,
            has_individual,
            episodes,
            card,
            obs_on_disk: None,
        })
    }

    /// A random subset of `n` of the episodes (all where there are no more),
    /// drawn from the stream of `seed`, in the dataset's order.
    pub fn subset(mut self, n: usize, seed: u64) -> EpisodeData {
        if self.episodes.len() > n {
            let mut keep = vec![false; self.episodes.len()];
            let mut rng = Rng::new(seed, SUBSET_SALT);
            for k in sample_without_replacement(self.episodes.len(), n, &mut rng) {
                keep[k] = true;
            }
            if let Some(o) = &mut self.obs_on_disk {
                o.retain(&keep);
            }
            let mut kept = keep.into_iter();
            self.episodes.retain(|_| kept.next().unwrap_or(false));
        }
        self
    }

    /// Round `k`'s batch of `size` episodes, drawn without replacement from
    /// the stream of `seed` and `k` (so a resumed run draws what it would have).
    /// Observations left on disk are read here; an unreadable or non-finite
    /// one is an error naming the file.
    pub fn sample(&self, size: usize, seed: u64, k: usize) -> Result<EpisodeBatch, LearnError> {
        let mut rng = Rng::new(seed, BATCH_SALT ^ k as u64);
        let size = size.min(self.episodes.len());
        let idx = sample_without_replacement(self.episodes.len(), size, &mut rng);
        let eps: Vec<&Episode> = idx.iter().map(|&i| &self.episodes[i]).collect();
        let (n, o, na, s) = (self.n, self.obs, self.actions, self.state);
        let Some(disk) = &self.obs_on_disk else {
            return Ok(EpisodeBatch::of(&eps, n, o, na, s));
        };
        let mut read = vec![Vec::new(); idx.len()];
        for (out, &i) in read.iter_mut().zip(&idx) {
            disk.read(i, out)?;
        }
        let obs: Vec<&[f32]> = read.iter().map(Vec::as_slice).collect();
        Ok(EpisodeBatch::of_with(&eps, &obs, n, o, na, s))
    }
}

impl EpisodeData {
    /// Every step of the episodes as the causal model's rows: the states, the
    /// joint actions one-hot over the available actions, the team rewards and
    /// (where the episodes hold them) the simulator's credit.
    pub fn causal_rows(&self) -> Result<Prepared, LearnError> {
        let (n, na, s) = (self.n, self.actions, self.state);
        let t: usize = self.episodes.iter().map(Episode::len).sum();
        // The states go straight into their tensor, an episode at a time (on
        // MMM2 Expert they are 0.6 GB).
        let state = Tensor::zeros([t as i64, s as i64], (Kind::Float, Device::Cpu));
        let (mut actions, mut avail) = (Vec::with_capacity(t * n), Vec::with_capacity(t * n * na));
        let mut team = Vec::with_capacity(t);
        let mut credit = Vec::with_capacity(if self.has_individual { t * n } else { 0 });
        let mut start = 0;
        for e in &self.episodes {
            let l = e.len();
            let mut rows = state.narrow(0, start as i64, l as i64);
            rows.copy_(&Tensor::from_slice(&e.state[..l * s]).view([l as i64, s as i64]));
            start += l;
            actions.extend(e.actions.iter().map(|&a| a as i64));
            avail.extend_from_slice(&e.avail[..l * n * na]);
            team.extend_from_slice(&e.team);
            if self.has_individual {
                credit.extend_from_slice(&e.credit);
            }
        }
        let (ti, ni) = (t as i64, n as i64);
        let action = discrete_action_input(
            &Tensor::from_slice(&actions).view([ti, ni]),
            &Tensor::from_slice(&avail).view([ti, ni, na as i64]),
        );
        let individual = self.has_individual.then(|| Tensor::from_slice(&credit).view([ti, ni]));
        Ok(Prepared::of_rows(
            &self.card,
            state,
            action,
            Tensor::from_slice(&team),
            individual,
        )?)
    }
}

/// The steps of batch `b` that belong to an episode, as the causal model's
/// rows: their flat positions `t * B + j` `[R]`, states `[R, S]`, joint
/// actions `[R, N * A]` (one-hot over the available actions), team rewards
/// `[R]` and the simulator's credit `[R, N]`.
pub struct BatchRows {
    pub idx: Tensor,
    pub state: Tensor,
    pub action: Tensor,
    pub team: Tensor,
    pub credit: Tensor,
}

impl BatchRows {
    pub fn of(b: &EpisodeBatch, n: usize) -> BatchRows {
        let (t, bsz) = (b.t as i64, b.b as i64);
        let (ni, na, s) = (n as i64, b.avail.size()[2], b.state.size()[2]);
        let idx = Tensor::from_slice(&b.mask).gt(0.0).nonzero().view([-1]);
        let state = b.state.narrow(0, 0, t).reshape([t * bsz, s]).index_select(0, &idx);
        let actions = b.actions.reshape([t * bsz, ni]).index_select(0, &idx);
        let avail = b.avail.narrow(0, 0, t).reshape([t * bsz, ni, na]).index_select(0, &idx);
        BatchRows {
            state,
            action: discrete_action_input(&actions, &avail),
            team: Tensor::from_slice(&b.reward).index_select(0, &idx),
            credit: Tensor::from_slice(&b.credit).view([t * bsz, ni]).index_select(0, &idx),
            idx,
        }
    }

    /// Per-row rewards `r` `[R, N]` back in the batch's layout `[T, B, N]`, 0 on padding.
    pub fn scatter(&self, b: &EpisodeBatch, r: &Tensor) -> Tensor {
        let (t, bsz, n) = (b.t as i64, b.b as i64, r.size()[1]);
        Tensor::zeros([t * bsz, n], (Kind::Float, Device::Cpu))
            .index_copy(0, &self.idx, r)
            .view([t, bsz, n])
    }
}

/// What the driver asks of a discrete learner beyond `OfflineLearner`: the
/// recurrent network it plays with (greedy over the available actions of its
/// outputs: Q values, or a policy's logits).
pub trait DiscretePolicy {
    fn agent(&self) -> &RnnAgent;
}

/// TD(λ) returns of the rewards `r` `[T, B, n]` bootstrapped from the target
/// values `next` `[T + 1, B, n]` (`macca_behaviour::discrete::td_lambda_returns`),
/// flat, in `r`'s order.
pub(crate) fn returns(b: &EpisodeBatch, r: &Tensor, next: &Tensor, n: usize, gamma: f64, lambda: f64) -> Tensor {
    let next = Vec::<f32>::try_from(next.contiguous().view([-1])).expect("float values");
    let r = Vec::<f32>::try_from(r.contiguous().view([-1])).expect("float rewards");
    Tensor::from_slice(&td_lambda_returns(b, &r, &next, n, gamma, lambda))
}

/// The fill mask per agent row `[T, B·N]` of `b` (agents of a batch row share it).
pub(crate) fn agent_mask(b: &EpisodeBatch, n: usize) -> Tensor {
    let (t, bsz) = (b.t as i64, b.b as i64);
    Tensor::from_slice(&b.mask)
        .view([t, bsz, 1])
        .expand([t, bsz, n as i64], false)
        .reshape([t, bsz * n as i64])
}

/// What the critics on the state read of a batch, and at which agent rows:
/// only the rows of the episodes' steps are computed (a batch of episodes
/// padded to the longest is about a quarter padding on the SMAC maps), and the
/// state's share of the first layer once per step rather than once per agent.
pub(crate) struct CriticInputs {
    /// Every step's state `[(T + 1)·B, S]`.
    state: Tensor,
    /// Every agent row's observation and id `[(T + 1)·B·N, O + N]`.
    own: Tensor,
    /// The steps in the layout (`T`) and the agent rows per step (`B·N`).
    t: i64,
    bn: i64,
    /// Positions `t·B·N + j·N + i` of the agent rows of the episodes' steps `[R]`,
    /// and the positions `t·B + j` of their steps.
    rows: Tensor,
    row_steps: Tensor,
    /// The same one step on (`t + 1`): the rows a TD target bootstraps from.
    next: Tensor,
    next_steps: Tensor,
}

/// Which agent rows [`StateCritic::at`] computes.
#[derive(Clone, Copy)]
pub(crate) enum At {
    /// The episodes' steps, in a layout of `T` steps.
    Steps,
    /// The step after each of them, in a layout of `T + 1` steps.
    Next,
}

impl CriticInputs {
    /// The state, each agent's observation and its id (taken from the agent
    /// rows of `b`), and the rows that hold a step.
    pub(crate) fn of(b: &EpisodeBatch, n: usize, obs: usize, actions: usize) -> CriticInputs {
        let (t1, bsz, s) = (b.t as i64 + 1, b.b as i64, b.state.size()[2]);
        let (o, na, ni) = (obs as i64, actions as i64, n as i64);
        let x = b.x.reshape([t1 * bsz * ni, -1]);
        let own = Tensor::cat(&[x.narrow(1, 0, o), x.narrow(1, o + na, ni)], 1);
        let filled = b.mask.iter().filter(|&&m| m > 0.0).count();
        let (mut rows, mut row_steps) = (Vec::with_capacity(filled * n), Vec::with_capacity(filled * n));
        for (p, _) in b.mask.iter().enumerate().filter(|(_, &m)| m > 0.0) {
            for i in 0..n {
                rows.push((p * n + i) as i64);
                row_steps.push(p as i64);
            }
        }
        let (rows, row_steps) = (Tensor::from_slice(&rows), Tensor::from_slice(&row_steps));
        CriticInputs {
            state: b.state.reshape([t1 * bsz, s]),
            own,
            t: b.t as i64,
            bn: bsz * ni,
            next: &rows + bsz * ni,
            next_steps: &row_steps + bsz,
            rows,
            row_steps,
        }
    }
}

/// The hidden width of the critics on the state (their `DoubleMLPNetwork`
/// and `OffPGCritic`).
const CRITIC_HIDDEN: i64 = 256;

/// `Q_i(s, o_i, ·)` for every agent, one network shared by the agents: two
/// layers of 256 on `[s, o_i, i]` and `heads` output heads over the actions.
pub(crate) struct StateCritic {
    pub(crate) vs: nn::VarStore,
    fc1: nn::Linear,
    fc2: nn::Linear,
    heads: Vec<nn::Linear>,
}

impl StateCritic {
    pub(crate) fn new(input: i64, n_actions: i64, heads: usize) -> StateCritic {
        let vs = nn::VarStore::new(Device::Cpu);
        let p = vs.root();
        let fc1 = nn::linear(&p / "fc1", input, CRITIC_HIDDEN, Default::default());
        let fc2 = nn::linear(&p / "fc2", CRITIC_HIDDEN, CRITIC_HIDDEN, Default::default());
        let heads = (0..heads)
            .map(|k| nn::linear(&p / format!("q{}", k + 1), CRITIC_HIDDEN, n_actions, Default::default()))
            .collect();
        StateCritic { vs, fc1, fc2, heads }
    }

    /// Every head `[H, T | T + 1, B·N, A]` at the rows `at` of `x`, 0 on the
    /// other rows (padding). The first layer is split by its inputs,
    /// `W [s, o, i] = W_s s + W_oi [o, i]`, the state's term taken once per step.
    pub(crate) fn at(&self, x: &CriticInputs, at: At) -> Tensor {
        let (rows, steps, t) = match at {
            At::Steps => (&x.rows, &x.row_steps, x.t),
            At::Next => (&x.next, &x.next_steps, x.t + 1),
        };
        let (w, s) = (&self.fc1.ws, x.state.size()[1]);
        let by_state = x.state.matmul(&w.narrow(1, 0, s).tr());
        let by_own = x
            .own
            .index_select(0, rows)
            .matmul(&w.narrow(1, s, w.size()[1] - s).tr());
        let mut h = by_state.index_select(0, steps) + by_own;
        if let Some(bias) = &self.fc1.bs {
            h += bias;
        }
        let h = self.fc2.forward(&h.relu()).relu();
        let q = Tensor::stack(&self.heads.iter().map(|l| l.forward(&h)).collect::<Vec<_>>(), 0);
        let (heads, a) = (q.size()[0], q.size()[2]);
        Tensor::zeros([heads, t * x.bn, a], (Kind::Float, Device::Cpu))
            .index_copy(1, rows, &q)
            .view([heads, t, x.bn, a])
    }

    pub(crate) fn copy_from(&mut self, src: &StateCritic) {
        self.vs.copy(&src.vs).expect("critics of one shape");
    }
}

/// The recurrent softmax policy of `actor` over the available actions of the
/// batch's steps: `π` `[T, B·N, A]` and the log-probability of the data's
/// actions `[T, B·N]` (0 on padding, whose action 0 the last observation may
/// not allow: −∞ there, which the mask would turn into 0 · ∞).
pub(crate) fn policy(actor: &RnnAgent, b: &EpisodeBatch, mask: &Tensor) -> (Tensor, Tensor) {
    let t = b.t as i64;
    let logits = masked(&actor.unroll(&b.x).narrow(0, 0, t), &b.avail.narrow(0, 0, t));
    let pi = logits.softmax(2, Kind::Float);
    let log_pi_data = logits
        .log_softmax(2, Kind::Float)
        .gather(2, &b.actions, false)
        .squeeze_dim(2)
        .masked_fill(&mask.eq(0.0), 0.0);
    (pi, log_pi_data)
}

/// One optimiser step of `loss` over `params`, their gradient's global norm
/// clipped to `clip` (summed in an order the thread count does not change).
pub(crate) fn step(opt: &mut dyn Optimizer, loss: &Tensor, params: &[Tensor], clip: f64) {
    opt.zero_grad();
    loss.backward();
    clip_grad_norm_exact(&params.iter().collect::<Vec<_>>(), clip);
    opt.step();
}

/// `M` random orders of the `N` agents for each of `rows` rows, as the
/// coalitions the Shapley learners read (`macca_nn::shapley`): `[R, M, N, N]`,
/// 1 where agent `j` comes before agent `i`. Each order ranks `N` uniform
/// draws of libtorch's generator (the driver seeds it per round).
pub(crate) fn coalitions(rows: i64, m: usize, n: usize) -> Tensor {
    let u = Tensor::rand([rows, m as i64, n as i64], (Kind::Float, Device::Cpu));
    // [r, k, i, j]: u_j < u_i.
    u.unsqueeze(2).lt_tensor(&u.unsqueeze(3)).to_kind(Kind::Float)
}

/// Updates done, as a tensor the checkpoint keeps; `tick` counts one and
/// says whether the target networks are due a copy (every `every`).
pub(crate) struct Updates(pub(crate) Tensor);

impl Updates {
    pub(crate) fn new() -> Updates {
        Updates(Tensor::from_slice(&[0i64]))
    }
    pub(crate) fn tick(&mut self, every: usize) -> bool {
        let done = i64::try_from(&self.0).expect("an int64 counter") + 1;
        let _ = tch::no_grad(|| self.0.fill_(done));
        done % every as i64 == 0
    }
}

/// A learner's checkpoint tensors: each network's variables under its name
/// (`agent.…`), each optimiser's state under its name, and the update counter.
pub(crate) fn learner_state(
    nets: &[(&str, &tch::nn::VarStore)],
    opts: &[(&str, &dyn Optimizer)],
    updates: &Updates,
) -> Vec<(String, Tensor)> {
    let mut v = Vec::new();
    for (prefix, vs) in nets {
        v.extend(
            macca_nn::checkpoint::variables(vs)
                .into_iter()
                .map(|(k, t)| (format!("{prefix}.{k}"), t)),
        );
    }
    for (prefix, o) in opts {
        v.extend(o.state(prefix));
    }
    v.push(("updates".into(), updates.0.shallow_clone()));
    v
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Each sample is one order of the agents (agent `j` precedes `i` or `i`
    /// precedes `j`, never both, never itself), and the six orders of three
    /// agents come up about equally often.
    #[test]
    fn coalitions_are_uniform_random_orders() {
        tch::manual_seed(7);
        let (rows, m, n) = (6000, 2, 3);
        let before = coalitions(rows, m, n);
        assert_eq!(before.size(), [rows, m as i64, n as i64, n as i64]);
        let both = &before + before.transpose(2, 3);
        let eye = Tensor::eye(n as i64, (Kind::Float, Device::Cpu));
        let want = eye.ones_like().g_sub(&eye).expand_as(&both);
        assert!(both.equal(&want), "exactly one of i, j precedes the other");
        // The position of agent i is the size of its coalition: an order is its positions.
        let pos =
            Vec::<f32>::try_from(before.sum_dim_intlist([3i64].as_slice(), false, Kind::Float).view([-1])).unwrap();
        let mut counts = std::collections::HashMap::new();
        for p in pos.chunks(n) {
            *counts
                .entry(p.iter().map(|&x| x as u8).collect::<Vec<_>>())
                .or_insert(0usize) += 1;
        }
        assert_eq!(counts.len(), 6);
        let expect = (rows as usize * m) as f64 / 6.0;
        for (order, c) in counts {
            assert!(
                (c as f64 - expect).abs() < 5.0 * expect.sqrt(),
                "{order:?}: {c} of {expect}"
            );
        }
    }
}
