//! The value networks of the discrete (SMAC) learners, as PyMARL2 builds them:
//! a recurrent agent shared by all agents, and QMIX's monotonic mixer.
//!
//! [`RnnAgent`]: input (observation, last action one-hot, agent id one-hot)
//! → fc `hidden` → ReLU → GRUCell `hidden` → fc → one Q per action.
//!
//! [`QMixer`]: Q_tot(q, s) = ELU(q·|W1(s)| + b1(s))·|w2(s)| + V(s), with
//! W1 and w2 from two-layer hypernetworks (`hypernet` hidden units) of the
//! state, b1 a linear map of it and V a two-layer network, `embed` mixing
//! units; the absolute values make Q_tot monotonic in every agent's Q.

use std::path::Path;

use tch::nn::{self, Module};
use tch::{Device, Kind, Tensor};

use crate::checkpoint::{self, Checkpoint, CheckpointError};

/// A GRU agent network shared across agents.
pub struct RnnAgent {
    pub vs: nn::VarStore,
    fc1: nn::Linear,
    w_ih: Tensor,
    w_hh: Tensor,
    b_ih: Tensor,
    b_hh: Tensor,
    fc2: nn::Linear,
    pub input: i64,
    pub hidden: i64,
    pub n_actions: i64,
}

impl RnnAgent {
    /// PyTorch's default initialisation (Linear: uniform ±1/√fan_in; GRUCell:
    /// uniform ±1/√hidden), from libtorch's generator.
    pub fn new(input: usize, hidden: usize, n_actions: usize) -> RnnAgent {
        let vs = nn::VarStore::new(Device::Cpu);
        let p = vs.root();
        let (i, h, a) = (input as i64, hidden as i64, n_actions as i64);
        let fc1 = nn::linear(&p / "fc1", i, h, Default::default());
        let k = 1.0 / (h as f64).sqrt();
        let u = nn::Init::Uniform { lo: -k, up: k };
        let g = &p / "gru";
        let w_ih = g.var("w_ih", &[3 * h, h], u);
        let w_hh = g.var("w_hh", &[3 * h, h], u);
        let b_ih = g.var("b_ih", &[3 * h], u);
        let b_hh = g.var("b_hh", &[3 * h], u);
        let fc2 = nn::linear(&p / "fc2", h, a, Default::default());
        RnnAgent {
            vs,
            fc1,
            w_ih,
            w_hh,
            b_ih,
            b_hh,
            fc2,
            input: i,
            hidden: h,
            n_actions: a,
        }
    }

    /// A zero hidden state for `rows` agent rows.
    pub fn initial(&self, rows: i64) -> Tensor {
        Tensor::zeros([rows, self.hidden], (Kind::Float, Device::Cpu))
    }

    /// One step: inputs `[R, input]`, hidden `[R, hidden]` → (Q `[R, A]`, new hidden).
    pub fn step(&self, x: &Tensor, h: &Tensor) -> (Tensor, Tensor) {
        let gi = self.fc1.forward(x).relu().linear(&self.w_ih, Some(&self.b_ih));
        let h = self.cell(&gi, h);
        (self.fc2.forward(&h), h)
    }

    /// PyTorch's GRU cell given the input gates `gi` = W_i·z + b_i `[R, 3H]`
    /// (order r, u, n): r, u = σ(gi + W_h·h + b_h), n = tanh(gi_n + r ⊙ (W_hn·h + b_hn)),
    /// h' = n + u ⊙ (h − n).
    fn cell(&self, gi: &Tensor, h: &Tensor) -> Tensor {
        let hh = self.hidden;
        let gh = h.linear(&self.w_hh, Some(&self.b_hh));
        let ru = (gi.narrow(1, 0, 2 * hh) + gh.narrow(1, 0, 2 * hh)).sigmoid();
        let (r, u) = (ru.narrow(1, 0, hh), ru.narrow(1, hh, hh));
        let n = (gi.narrow(1, 2 * hh, hh) + r * gh.narrow(1, 2 * hh, hh)).tanh();
        &n + u * (h - &n)
    }

    /// A whole sequence, time-major: inputs `[T, R, input]` from a zero hidden
    /// state → Q `[T, R, A]`. The input layer, the cell's input gates and the
    /// output layer run as one op each over the whole sequence; only the
    /// recurrent half of the cell runs step by step.
    pub fn unroll(&self, x: &Tensor) -> Tensor {
        let (t, r) = (x.size()[0], x.size()[1]);
        let gi = self.fc1.forward(x).relu().linear(&self.w_ih, Some(&self.b_ih));
        let mut h = self.initial(r);
        let mut hs = Vec::with_capacity(t as usize);
        // One unbind, not a select per step: select's backward writes a zero
        // tensor of the whole sequence per step (quadratic in its length),
        // unbind's stacks the steps' gradients once. The values are the same.
        for g in gi.unbind(0) {
            h = self.cell(&g, &h);
            hs.push(h.shallow_clone());
        }
        self.fc2.forward(&Tensor::stack(&hs, 0))
    }

    /// Writes the weights and `meta` to `path` in the one checkpoint format
    /// ([`crate::checkpoint`]): the caller makes the write atomic.
    pub fn save(&self, path: &Path, meta: &impl serde::Serialize) -> Result<(), CheckpointError> {
        checkpoint::write(path, &checkpoint::variables(&self.vs), meta)
    }

    /// Loads weights saved by [`RnnAgent::save`] (or, without a meta, by the
    /// versions before it); the shapes must match.
    pub fn load(path: &Path, input: usize, hidden: usize, n_actions: usize) -> Result<RnnAgent, CheckpointError> {
        let a = RnnAgent::new(input, hidden, n_actions);
        Checkpoint::read(path, &[])?.load_into(&checkpoint::variables(&a.vs), "agent network")?;
        Ok(a)
    }

    /// Copies `src`'s weights into this network.
    pub fn copy_from(&mut self, src: &RnnAgent) {
        self.vs.copy(&src.vs).expect("agent networks of one shape");
    }
}

/// QMIX's monotonic mixing network.
pub struct QMixer {
    pub vs: nn::VarStore,
    w1: nn::Sequential,
    b1: nn::Linear,
    w2: nn::Sequential,
    v: nn::Sequential,
    n_agents: i64,
    embed: i64,
}

impl QMixer {
    pub fn new(n_agents: usize, state: usize, embed: usize, hypernet: usize) -> QMixer {
        let vs = nn::VarStore::new(Device::Cpu);
        let p = vs.root();
        let (n, s, e, h) = (n_agents as i64, state as i64, embed as i64, hypernet as i64);
        let lin = |name: &str, i, o| nn::linear(&p / name, i, o, Default::default());
        let w1 = nn::seq()
            .add(lin("w1_0", s, h))
            .add_fn(|x| x.relu())
            .add(lin("w1_1", h, e * n));
        let b1 = lin("b1", s, e);
        let w2 = nn::seq()
            .add(lin("w2_0", s, h))
            .add_fn(|x| x.relu())
            .add(lin("w2_1", h, e));
        let v = nn::seq()
            .add(lin("v_0", s, e))
            .add_fn(|x| x.relu())
            .add(lin("v_1", e, 1));
        QMixer {
            vs,
            w1,
            b1,
            w2,
            v,
            n_agents: n,
            embed: e,
        }
    }

    /// Q_tot `[R]` of agents' Q `[R, N]` in states `[R, S]`.
    pub fn forward(&self, q: &Tensor, s: &Tensor) -> Tensor {
        let (n, e) = (self.n_agents, self.embed);
        let w1 = self.w1.forward(s).abs().view([-1, n, e]);
        let b1 = self.b1.forward(s).view([-1, 1, e]);
        let hidden = (q.view([-1, 1, n]).bmm(&w1) + b1).elu();
        let w2 = self.w2.forward(s).abs().view([-1, e, 1]);
        let v = self.v.forward(s).view([-1, 1, 1]);
        (hidden.bmm(&w2) + v).view([-1])
    }

    /// Q_tot `[R, K]` of `K` sets of agents' Q `[R, K, N]` per state `[R, S]`
    /// (the hypernetworks run once per state, not once per set).
    pub fn forward_many(&self, q: &Tensor, s: &Tensor) -> Tensor {
        let (n, e, k) = (self.n_agents, self.embed, q.size()[1]);
        let w1 = self.w1.forward(s).abs().view([-1, n, e]);
        let b1 = self.b1.forward(s).view([-1, 1, e]);
        let hidden = (q.bmm(&w1) + b1).elu();
        let w2 = self.w2.forward(s).abs().view([-1, e, 1]);
        let v = self.v.forward(s).view([-1, 1, 1]);
        (hidden.bmm(&w2) + v).view([-1, k])
    }

    pub fn copy_from(&mut self, src: &QMixer) {
        self.vs.copy(&src.vs).expect("mixers of one shape");
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The cell is libtorch's GRU cell, the unrolled sequence equals
    /// step-by-step calls, and the mixer is monotonic in every agent's Q.
    #[test]
    fn unroll_matches_steps_and_mixer_is_monotonic() {
        tch::manual_seed(1);
        let a = RnnAgent::new(7, 16, 5);
        let x = Tensor::randn([4, 3, 7], (Kind::Float, Device::Cpu));
        let q = a.unroll(&x);
        let (z, h0) = (
            Tensor::randn([3, 16], (Kind::Float, Device::Cpu)),
            Tensor::randn([3, 16], (Kind::Float, Device::Cpu)),
        );
        let ours = a.cell(&z.linear(&a.w_ih, Some(&a.b_ih)), &h0);
        let theirs = z.gru_cell(&h0, &a.w_ih, &a.w_hh, Some(&a.b_ih), Some(&a.b_hh));
        let d = f64::try_from((ours - theirs).abs().max()).unwrap();
        assert!(d < 1e-6, "cell: {d}");
        let mut h = a.initial(3);
        for t in 0..4 {
            let (qt, h2) = a.step(&x.get(t), &h);
            h = h2;
            let d = f64::try_from((qt - q.get(t)).abs().max()).unwrap();
            assert!(d < 1e-6, "step {t}: {d}");
        }
        let m = QMixer::new(3, 6, 8, 16);
        let s = Tensor::randn([10, 6], (Kind::Float, Device::Cpu));
        let qs = Tensor::randn([10, 3], (Kind::Float, Device::Cpu));
        let base = m.forward(&qs, &s);
        for i in 0..3 {
            let up = &qs + Tensor::eye(3, (Kind::Float, Device::Cpu)).get(i).view([1, 3]) * 0.5;
            let diff = m.forward(&up, &s) - &base;
            let min = f64::try_from(diff.min()).unwrap();
            assert!(min >= 0.0, "agent {i}: Q_tot fell by {min}");
        }
        // Many sets at once are each set on its own.
        let sets = Tensor::randn([10, 4, 3], (Kind::Float, Device::Cpu));
        let many = m.forward_many(&sets, &s);
        for k in 0..4 {
            let one = m.forward(&sets.select(1, k), &s);
            let d = f64::try_from((many.select(1, k) - one).abs().max()).unwrap();
            assert!(d < 1e-6, "set {k}: {d}");
        }
    }
}
