//! The networks of the Shapley-value credit learners (SHAQ, SQDDPG), both
//! read through sampled coalitions: for each row, sample `k` of `M` and agent
//! `i`, `before[r, k, i, j]` is 1 where agent `j` precedes `i` in the sample's
//! random order of the agents (`C_k^i`, the coalition `i` joins).
//!
//! [`ShapleyAlpha`] (SHAQ): the weight of agent `i`'s non-greedy action,
//!
//!   α̂_i(s) = 1 + (1/M) Σ_k | F_s( mean_{j ∈ C_k^i} Q_j, Q_i ) |,
//!
//! with `F_s(c, q) = ELU([c, q]·|W1(s)| + b1(s))·|w2(s)| + b2(s)`, a monotone
//! mixer of two inputs whose weights come from hypernetworks of the state
//! (`W1`, `w2`: two layers of `hypernet`; `b1`: linear; `b2`: two layers of
//! `embed`); the mean of an empty coalition is 0.
//!
//! [`MarginalCritic`] (SQDDPG): agent `i`'s Shapley Q
//!
//!   Q^Φ_i(s, u) = (1/M) Σ_k Φ(s, u ⊙ 1[C_k^i ∪ {i}]),
//!
//! where `u` `[N, A]` holds every agent's action vector (a policy's
//! probabilities), the coalition's members keep theirs (the others' without
//! gradient) and the rest are zeros; `Φ(s, x) = MLP([s, x]) + V(s)`, three
//! layers of `embed` with ReLU to one output, and `V` two layers.

use tch::nn::{self, Module};
use tch::{Device, Kind, Tensor};

/// SHAQ's α network.
pub struct ShapleyAlpha {
    pub vs: nn::VarStore,
    w1: nn::Sequential,
    b1: nn::Linear,
    w2: nn::Sequential,
    b2: nn::Sequential,
    embed: i64,
}

impl ShapleyAlpha {
    pub fn new(state: usize, embed: usize, hypernet: usize) -> ShapleyAlpha {
        let vs = nn::VarStore::new(Device::Cpu);
        let p = vs.root();
        let (s, e, h) = (state as i64, embed as i64, hypernet as i64);
        let lin = |name: &str, i, o| nn::linear(&p / name, i, o, Default::default());
        let w1 = nn::seq()
            .add(lin("w1_0", s, h))
            .add_fn(|x| x.relu())
            .add(lin("w1_1", h, 2 * e));
        let b1 = lin("b1", s, e);
        let w2 = nn::seq()
            .add(lin("w2_0", s, h))
            .add_fn(|x| x.relu())
            .add(lin("w2_1", h, e));
        let b2 = nn::seq()
            .add(lin("b2_0", s, e))
            .add_fn(|x| x.relu())
            .add(lin("b2_1", e, 1));
        ShapleyAlpha {
            vs,
            w1,
            b1,
            w2,
            b2,
            embed: e,
        }
    }

    /// `F_s` `[R, K]` of `K` input pairs `[R, K, 2]` (coalition mean, own Q)
    /// per state `[R, S]`: the hypernetworks run once per state.
    pub fn pairs(&self, s: &Tensor, x: &Tensor) -> Tensor {
        let e = self.embed;
        let w1 = self.w1.forward(s).abs().view([-1, 2, e]);
        let b1 = self.b1.forward(s).view([-1, 1, e]);
        let hidden = (x.bmm(&w1) + b1).elu();
        let w2 = self.w2.forward(s).abs().view([-1, e, 1]);
        let b2 = self.b2.forward(s).view([-1, 1, 1]);
        (hidden.bmm(&w2) + b2).squeeze_dim(2)
    }

    /// α̂ `[R, N]` of the agents' values `q` `[R, N]` in states `s` `[R, S]`
    /// over the coalitions `before` `[R, M, N, N]` (0/1 floats).
    pub fn alpha(&self, s: &Tensor, q: &Tensor, before: &Tensor) -> Tensor {
        let [r, m, n, _] = before.size()[..] else {
            panic!("coalitions are [R, M, N, N]")
        };
        // Σ_{j ∈ C} Q_j and |C| for every row, sample and agent `[R, M, N]`.
        let sum = before.view([r, m * n, n]).bmm(&q.view([r, n, 1])).view([r, m, n]);
        let size = before
            .sum_dim_intlist([3i64].as_slice(), false, Kind::Float)
            .clamp_min(1.0);
        let mean = sum / size;
        let own = q.view([r, 1, n]).expand([r, m, n], false);
        let x = Tensor::stack(&[mean, own], 3).view([r, m * n, 2]);
        let f = self.pairs(s, &x).view([r, m, n]).abs();
        f.mean_dim([1i64].as_slice(), false, Kind::Float) + 1.0
    }
}

/// SQDDPG's marginal-contribution critic.
pub struct MarginalCritic {
    pub vs: nn::VarStore,
    fc1: nn::Linear,
    fc2: nn::Linear,
    fc3: nn::Linear,
    out: nn::Linear,
    v: nn::Sequential,
    state: i64,
}

impl MarginalCritic {
    pub fn new(state: usize, n_agents: usize, n_actions: usize, embed: usize) -> MarginalCritic {
        let vs = nn::VarStore::new(Device::Cpu);
        let p = vs.root();
        let (s, e) = (state as i64, embed as i64);
        let lin = |name: &str, i, o| nn::linear(&p / name, i, o, Default::default());
        let fc1 = lin("fc1", s + (n_agents * n_actions) as i64, e);
        let fc2 = lin("fc2", e, e);
        let fc3 = lin("fc3", e, e);
        let out = lin("out", e, 1);
        let v = nn::seq()
            .add(lin("v_0", s, e))
            .add_fn(|x| x.relu())
            .add(lin("v_1", e, 1));
        MarginalCritic {
            vs,
            fc1,
            fc2,
            fc3,
            out,
            v,
            state: s,
        }
    }

    /// Every agent's Shapley Q `[R, N]` of the action vectors `u` `[R, N, A]`
    /// in states `s` over the coalitions `before` `[R, M, N, N]`: agent `i`'s
    /// own vector carries the gradient, the coalition's do not.
    ///
    /// The first layer is linear in the masked joint vector, so it is taken
    /// per agent once, `P_j = W_j u_j`, and summed over each coalition's
    /// members (`h = W_s s + Σ_{j ∈ C} P_j + P_i + b`) rather than formed on
    /// `R·M·N` copies of the joint vector.
    pub fn shapley(&self, s: &Tensor, u: &Tensor, before: &Tensor) -> Tensor {
        let [r, m, n, _] = before.size()[..] else {
            panic!("coalitions are [R, M, N, N]")
        };
        let a = u.size()[2];
        let w = &self.fc1.ws;
        let e = w.size()[0];
        let by_state = s.matmul(&w.narrow(1, 0, self.state).tr()).view([r, 1, e]);
        // W_j `[N, A, E]` and P_j = u_j W_j `[R, N, E]`.
        let w_agents = w.narrow(1, self.state, n * a).view([e, n, a]).permute([1, 2, 0]);
        let p = u.transpose(0, 1).bmm(&w_agents).transpose(0, 1);
        let mut h = before.view([r, m * n, n]).bmm(&p.detach()) + p.repeat([1, m, 1]) + by_state;
        if let Some(b) = &self.fc1.bs {
            h += b;
        }
        let h = self.fc3.forward(&self.fc2.forward(&h.relu()).relu()).relu();
        let phi = self.out.forward(&h).view([r, m, n]) + self.v.forward(s).view([r, 1, 1]);
        phi.mean_dim([1i64].as_slice(), false, Kind::Float)
    }

    pub fn copy_from(&mut self, src: &MarginalCritic) {
        self.vs.copy(&src.vs).expect("critics of one shape");
    }

    /// `self ← (1 − τ) self + τ src`, every variable.
    pub fn soft_update(&mut self, src: &MarginalCritic, tau: f64) {
        soft_update(&self.vs, &src.vs, tau);
    }
}

/// `target ← (1 − τ) target + τ src` for every variable of two stores of one shape.
pub fn soft_update(target: &nn::VarStore, src: &nn::VarStore, tau: f64) {
    let src = src.variables();
    tch::no_grad(|| {
        for (name, mut t) in target.variables() {
            let s = &src[&name];
            let _ = t.lerp_(s, tau);
        }
    });
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Sets every variable of `vs` to 0, then those named in `set` to the values given.
    fn set(vs: &nn::VarStore, values: &[(&str, &[f32])]) {
        let vars = vs.variables();
        tch::no_grad(|| {
            for t in vars.values() {
                let _ = t.shallow_clone().zero_();
            }
            for (name, v) in values {
                let mut t = vars[*name].shallow_clone();
                let shape = t.size();
                t.copy_(&Tensor::from_slice(v).view(shape.as_slice()));
            }
        });
    }

    /// The coalitions of the orders `orders` (each a permutation of the agents,
    /// first to last) as `[1, M, N, N]`.
    fn before_of(orders: &[&[usize]]) -> Tensor {
        let n = orders[0].len();
        let mut v = vec![0.0f32; orders.len() * n * n];
        for (k, order) in orders.iter().enumerate() {
            for (p, &i) in order.iter().enumerate() {
                for &j in &order[..p] {
                    v[(k * n + i) * n + j] = 1.0;
                }
            }
        }
        Tensor::from_slice(&v).view([1, orders.len() as i64, n as i64, n as i64])
    }

    /// Two agents, both orders: α̂_i = 1 + (|F(0, Q_i)| + |F(Q_j, Q_i)|) / 2,
    /// with F set by hand to `F(c, q) = ELU(c + 2q) + 3 ELU(c/2 + q) − 10`.
    #[test]
    fn shaq_alpha_matches_a_hand_computed_two_agent_case() {
        let net = ShapleyAlpha::new(1, 2, 3);
        // |W1| = [[1, 0.5], [2, 1]] (rows: coalition mean, own Q), |w2| = [1, 3], b2 = −10.
        set(
            &net.vs,
            &[
                ("w1_1.bias", &[1.0, 0.5, 2.0, -1.0]),
                ("w2_1.bias", &[1.0, -3.0]),
                ("b2_1.bias", &[-10.0]),
            ],
        );
        let f = |c: f64, q: f64| {
            let elu = |x: f64| if x > 0.0 { x } else { x.exp() - 1.0 };
            elu(c + 2.0 * q) + 3.0 * elu(0.5 * c + q) - 10.0
        };
        let s = Tensor::zeros([1, 1], (Kind::Float, Device::Cpu));
        for (q0, q1) in [(1.0, 2.0), (-1.5, 0.25)] {
            let q = Tensor::from_slice(&[q0 as f32, q1 as f32]).view([1, 2]);
            let a = net.alpha(&s, &q, &before_of(&[&[0, 1], &[1, 0]]));
            let got = Vec::<f32>::try_from(a.view([-1])).unwrap();
            let want = [
                1.0 + (f(0.0, q0).abs() + f(q1, q0).abs()) / 2.0,
                1.0 + (f(q0, q1).abs() + f(0.0, q1).abs()) / 2.0,
            ];
            for i in 0..2 {
                assert!(
                    (got[i] as f64 - want[i]).abs() < 1e-5,
                    "agent {i}: {got:?} against {want:?}"
                );
            }
        }
        // The first case by hand: F(0,1) = −5, F(2,1) = 0, F(1,2) = 2.5, F(0,2) = 0.
        let q = Tensor::from_slice(&[1.0f32, 2.0]).view([1, 2]);
        let a = Vec::<f32>::try_from(net.alpha(&s, &q, &before_of(&[&[0, 1], &[1, 0]])).view([-1])).unwrap();
        assert_eq!(a, vec![3.5, 2.25]);
    }

    /// Φ set to a sum of the members' contributions, `Φ(C) = Σ_{j ∈ C} c_j`:
    /// over all six orders of three agents, agent `i`'s Shapley Q is
    /// `c_i + ½ Σ_{j ≠ i} c_j` (each other agent precedes it in half the
    /// orders), and only its own action vector carries its gradient.
    #[test]
    fn sqddpg_shapley_q_matches_the_closed_form_of_a_three_agent_game() {
        let c = [1.0f32, 2.0, 4.0];
        let net = MarginalCritic::new(1, 3, 1, 2);
        // fc1: hidden unit 0 = Σ_j c_j x_j (the state's weight 0); fc2, fc3 and out pass it on.
        set(
            &net.vs,
            &[
                ("fc1.weight", &[0.0, c[0], c[1], c[2], 0.0, 0.0, 0.0, 0.0]),
                ("fc2.weight", &[1.0, 0.0, 0.0, 0.0]),
                ("fc3.weight", &[1.0, 0.0, 0.0, 0.0]),
                ("out.weight", &[1.0, 0.0]),
            ],
        );
        let all: [&[usize]; 6] = [&[0, 1, 2], &[0, 2, 1], &[1, 0, 2], &[1, 2, 0], &[2, 0, 1], &[2, 1, 0]];
        let s = Tensor::zeros([1, 1], (Kind::Float, Device::Cpu));
        let u = Tensor::ones([1, 3, 1], (Kind::Float, Device::Cpu)).set_requires_grad(true);
        let q = net.shapley(&s, &u, &before_of(&all));
        let got = Vec::<f32>::try_from(q.view([-1]).detach()).unwrap();
        let total: f32 = c.iter().sum();
        for i in 0..3 {
            let want = c[i] + 0.5 * (total - c[i]);
            assert!((got[i] - want).abs() < 1e-5, "agent {i}: {got:?}");
        }
        q.sum(Kind::Float).backward();
        let g = Vec::<f32>::try_from(u.grad().view([-1])).unwrap();
        assert_eq!(g, c.to_vec(), "each agent's own vector only: ∂Σ_i Q_i/∂u_j = c_j");
    }
}
