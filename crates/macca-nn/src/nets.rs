//! Groups of independent MLPs evaluated as one batched matrix product per layer:
//! `G` networks (one per agent, or per agent and twin) share a shape, and an input
//! `[G, B, in]` gives `[G, B, out]`. Adam is element-wise, so batching changes
//! nothing in the optimisation; gradient-norm clipping is done per group, as if
//! every network had its own optimiser.

use std::cell::RefCell;

use tch::{nn, Kind, Tensor};

/// `G` MLPs with layer sizes `sizes` (input first), ReLU between layers and no
/// activation after the last one.
#[derive(Debug)]
pub struct GroupMlp {
    pub groups: i64,
    pub sizes: Vec<i64>,
    ws: Vec<Tensor>,
    bs: Vec<Tensor>,
    /// Optional input BatchNorm (MADDPG-PyTorch's `norm_in`).
    pub norm: Option<GroupBatchNorm>,
}

/// `BatchNorm1d` over the input features, one per group, with PyTorch's
/// semantics: in training mode the batch's mean and biased variance normalise,
/// and the running statistics move by `momentum` towards the batch mean and the
/// unbiased variance; in evaluation mode the running statistics normalise.
#[derive(Debug)]
pub struct GroupBatchNorm {
    pub weight: Tensor,
    pub bias: Tensor,
    pub running_mean: Tensor,
    pub running_var: Tensor,
    pub momentum: f64,
    pub eps: f64,
    /// While `Some`, training mode records its running-statistics moves here
    /// instead of making them ([`GroupBatchNorm::defer_running_stats`]).
    deferred: RefCell<Option<Vec<RunningMove>>>,
}

/// One training-mode move of the running statistics, made later: the
/// statistics' views and the batch's mean and unbiased variance.
#[derive(Debug)]
struct RunningMove {
    mean: Tensor,
    var: Tensor,
    batch_mean: Tensor,
    batch_var: Tensor,
}

impl RunningMove {
    /// Moves the statistics by `momentum` towards the batch's.
    fn make(self, momentum: f64) {
        tch::no_grad(|| {
            let _ = self.mean.shallow_clone().lerp_(&self.batch_mean, momentum);
            let _ = self.var.shallow_clone().lerp_(&self.batch_var, momentum);
        });
    }
}

/// `t` on the same variable (a shallow clone) or, with `detach`, detached
/// from it (the same storage): what the `copy_of`s below hold.
fn alias(t: &Tensor, detach: bool) -> Tensor {
    if detach {
        t.detach()
    } else {
        t.shallow_clone()
    }
}

impl GroupBatchNorm {
    pub(crate) fn new(p: &nn::Path, groups: i64, dim: i64) -> Self {
        GroupBatchNorm {
            weight: p.ones("bn_weight", &[groups, 1, dim]),
            bias: p.zeros("bn_bias", &[groups, 1, dim]),
            running_mean: p.zeros_no_train("bn_running_mean", &[groups, 1, dim]),
            running_var: p.ones_no_train("bn_running_var", &[groups, 1, dim]),
            momentum: 0.1,
            eps: 1e-5,
            deferred: RefCell::new(None),
        }
    }

    /// The same normalisation on shallow copies of the tensors (the same
    /// variables: gradients reach them, and the running statistics move in
    /// place), or with `detach`, on tensors detached from them (the same
    /// storage; no gradient forms for them). A copy is `Send`: work on it may
    /// run on another thread while this one is read.
    pub(crate) fn copy_of(&self, detach: bool) -> GroupBatchNorm {
        let c = |t: &Tensor| alias(t, detach);
        GroupBatchNorm {
            weight: c(&self.weight),
            bias: c(&self.bias),
            running_mean: c(&self.running_mean),
            running_var: c(&self.running_var),
            momentum: self.momentum,
            eps: self.eps,
            deferred: RefCell::new(None),
        }
    }

    /// From now on training mode records its running-statistics moves rather
    /// than making them, until [`GroupBatchNorm::apply_deferred`] makes them in
    /// the order recorded. Work on a [`GroupBatchNorm::copy_of`] this one may
    /// then run at once and move the statistics itself first: the statistics
    /// end as if that work had run before this one's.
    pub(crate) fn defer_running_stats(&self) {
        let mut d = self.deferred.borrow_mut();
        assert!(d.is_none(), "running-statistics moves are deferred already");
        *d = Some(Vec::new());
    }

    /// Makes the moves recorded since [`GroupBatchNorm::defer_running_stats`],
    /// in order, and moves the statistics directly again.
    pub(crate) fn apply_deferred(&self) {
        for m in self.deferred.borrow_mut().take().unwrap_or_default() {
            m.make(self.momentum);
        }
    }

    /// `x`: `[G, B, D]`; groups `start..start + len` of the parameters.
    pub(crate) fn forward_t(&self, x: &Tensor, train: bool, start: i64, len: i64) -> Tensor {
        let d = self.weight.size()[2];
        self.forward_features_t(x, train, start, len, 0, d)
    }

    /// As [`GroupBatchNorm::forward_t`] for the features `f0..f0 + nf` only
    /// (`x`: `[G, B, nf]`): BatchNorm is per feature, so normalising a block of
    /// features on its own rows is exact.
    pub(crate) fn forward_features_t(&self, x: &Tensor, train: bool, start: i64, len: i64, f0: i64, nf: i64) -> Tensor {
        let sel = |t: &Tensor| t.narrow(0, start, len).narrow(2, f0, nf);
        let w = sel(&self.weight);
        let b = sel(&self.bias);
        if train {
            let (xc, var) = self.centre_t(x, start, len, f0, nf);
            xc * (var + self.eps).rsqrt() * w + b
        } else {
            let rm = sel(&self.running_mean);
            let rv = sel(&self.running_var);
            (x - rm) / (rv + self.eps).sqrt() * w + b
        }
    }

    /// Training mode's centred input `x − mean` and biased variance `[G, 1, nf]`
    /// of `x` `[G, B, nf]` (features `f0..f0 + nf` of groups `start..start + len`),
    /// moving the running statistics as [`GroupBatchNorm::forward_features_t`] does.
    fn centre_t(&self, x: &Tensor, start: i64, len: i64, f0: i64, nf: i64) -> (Tensor, Tensor) {
        // Two passes over the centred input: libtorch's `var_dim` over a
        // non-innermost dimension is several times slower.
        let mean = x.mean_dim(1, true, Kind::Float);
        let xc = x - &mean;
        let var = xc.square().mean_dim(1, true, Kind::Float);
        self.move_running(start, len, f0, nf, &mean, &var, x.size()[1]);
        (xc, var)
    }

    /// Training mode's move of the running statistics of features `f0..f0 + nf`
    /// of groups `start..start + len` towards a batch of `count` rows with mean
    /// `mean` and biased variance `var` (`[len, 1, nf]`): towards the mean and
    /// the unbiased variance, by `momentum` (recorded instead while deferred,
    /// [`GroupBatchNorm::defer_running_stats`]).
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn move_running(&self, start: i64, len: i64, f0: i64, nf: i64, mean: &Tensor, var: &Tensor, count: i64) {
        let sel = |t: &Tensor| t.narrow(0, start, len).narrow(2, f0, nf);
        let n = count as f64;
        let m = RunningMove {
            mean: sel(&self.running_mean),
            var: sel(&self.running_var),
            batch_mean: mean.detach(),
            batch_var: tch::no_grad(|| var * (n / (n - 1.0).max(1.0))),
        };
        match self.deferred.borrow_mut().as_mut() {
            Some(moves) => moves.push(m),
            None => m.make(self.momentum),
        }
    }

    /// Training mode split in two for an input `x` that carries no gradient:
    /// returns the standardised `x̂ = (x − mean) / sqrt(var + eps)` (no gradient)
    /// and the affine parameters `(γ, β)` `[len, 1, nf]`, so that the output is
    /// `x̂ γ + β` (a caller may fold `γ`, `β` into the next layer's weights; the
    /// running statistics move as in [`GroupBatchNorm::forward_features_t`]).
    pub(crate) fn standardise_t(&self, x: &Tensor, start: i64, len: i64, f0: i64, nf: i64) -> (Tensor, Tensor, Tensor) {
        debug_assert!(!x.requires_grad(), "standardise_t: the input must carry no gradient");
        let xh = tch::no_grad(|| {
            let (xc, var) = self.centre_t(x, start, len, f0, nf);
            xc * (var + self.eps).rsqrt()
        });
        let sel = |t: &Tensor| t.narrow(0, start, len).narrow(2, f0, nf);
        (xh, sel(&self.weight), sel(&self.bias))
    }
}

impl GroupMlp {
    /// PyTorch `nn.Linear` initialisation: weights and biases uniform in
    /// ±1/sqrt(fan_in).
    pub fn new(p: &nn::Path, groups: i64, sizes: &[i64]) -> Self {
        let mut ws = Vec::new();
        let mut bs = Vec::new();
        for (k, w) in sizes.windows(2).enumerate() {
            let bound = 1.0 / (w[0] as f64).sqrt();
            ws.push(p.var(
                &format!("w{k}"),
                &[groups, w[0], w[1]],
                nn::Init::Uniform { lo: -bound, up: bound },
            ));
            bs.push(p.var(
                &format!("b{k}"),
                &[groups, 1, w[1]],
                nn::Init::Uniform { lo: -bound, up: bound },
            ));
        }
        GroupMlp {
            groups,
            sizes: sizes.to_vec(),
            ws,
            bs,
            norm: None,
        }
    }

    /// The same networks on shallow copies of the tensors, or detached ones
    /// (see [`GroupBatchNorm::copy_of`]).
    pub(crate) fn copy_of(&self, detach: bool) -> GroupMlp {
        let c = |t: &Tensor| alias(t, detach);
        GroupMlp {
            groups: self.groups,
            sizes: self.sizes.clone(),
            ws: self.ws.iter().map(c).collect(),
            bs: self.bs.iter().map(c).collect(),
            norm: self.norm.as_ref().map(|bn| bn.copy_of(detach)),
        }
    }

    /// The same, with an input BatchNorm.
    pub fn with_input_norm(p: &nn::Path, groups: i64, sizes: &[i64]) -> Self {
        let mut m = Self::new(p, groups, sizes);
        m.norm = Some(GroupBatchNorm::new(p, groups, sizes[0]));
        m
    }

    /// `x`: `[G, B, in]` → `[G, B, out]`, BatchNorm (if any) in training mode.
    pub fn forward(&self, x: &Tensor) -> Tensor {
        self.forward_range_t(x, 0, self.groups, true)
    }

    /// As [`GroupMlp::forward`], with the BatchNorm in training (`train`) or evaluation mode.
    pub(crate) fn forward_t(&self, x: &Tensor, train: bool) -> Tensor {
        self.forward_range_t(x, 0, self.groups, train)
    }

    /// Only groups `start..start + len`: `x` is `[len, B, in]` (weights are views).
    pub fn forward_range(&self, x: &Tensor, start: i64, len: i64) -> Tensor {
        self.forward_range_t(x, start, len, true)
    }

    pub(crate) fn forward_range_t(&self, x: &Tensor, start: i64, len: i64, train: bool) -> Tensor {
        let n = self.ws.len();
        let full = start == 0 && len == self.groups;
        let w = |k: usize| {
            if full {
                self.ws[k].shallow_clone()
            } else {
                self.ws[k].narrow(0, start, len)
            }
        };
        let b = |k: usize| {
            if full {
                self.bs[k].shallow_clone()
            } else {
                self.bs[k].narrow(0, start, len)
            }
        };
        let x = match &self.norm {
            Some(bn) => bn.forward_t(x, train, start, len),
            None => x.shallow_clone(),
        };
        let mut h = b(0).baddbmm(&x, &w(0), 1.0, 1.0);
        for k in 1..n {
            // In place: the pre-activation is not needed again (ReLU's backward uses its output).
            let _ = h.relu_();
            h = b(k).baddbmm(&h, &w(k), 1.0, 1.0);
        }
        h
    }

    /// Layer `k`'s weights `[G, in, out]` and bias `[G, 1, out]`, groups `start..start + len`.
    pub(crate) fn layer(&self, k: usize, start: i64, len: i64) -> (Tensor, Tensor) {
        (self.ws[k].narrow(0, start, len), self.bs[k].narrow(0, start, len))
    }

    /// Continues a forward pass (no input BatchNorm) from layer `k`'s
    /// pre-activation `h` `[len, M, in]` of the previous layer: ReLU, then layers `k..`.
    /// For the large inputs it is made for, the bias is added in place after the
    /// product (measured faster than `baddbmm`, which first copies the bias into
    /// every row).
    pub(crate) fn forward_from(&self, mut h: Tensor, k: usize, start: i64, len: i64) -> Tensor {
        for j in k..self.ws.len() {
            let _ = h.relu_();
            let (w, b) = self.layer(j, start, len);
            h = h.bmm(&w);
            let _ = h.g_add_(&b);
        }
        h
    }

    /// Parameters and buffers (BatchNorm running statistics): what a snapshot copies.
    pub fn state(&self) -> Vec<&Tensor> {
        let mut v = self.params();
        if let Some(bn) = &self.norm {
            v.push(&bn.running_mean);
            v.push(&bn.running_var);
        }
        v
    }

    /// Re-draws the last layer's weights uniform in ±`bound` (small actor outputs
    /// at the start, as MADDPG-PyTorch's `constrain_out`).
    pub fn init_last_uniform(&self, bound: f64) {
        tch::no_grad(|| {
            let mut w = self.ws[self.ws.len() - 1].shallow_clone();
            let _ = w.uniform_(-bound, bound);
        });
    }

    /// The parameters, weights then biases per layer.
    pub fn params(&self) -> Vec<&Tensor> {
        let mut v: Vec<&Tensor> = self.ws.iter().zip(&self.bs).flat_map(|(w, b)| [w, b]).collect();
        if let Some(bn) = &self.norm {
            v.push(&bn.weight);
            v.push(&bn.bias);
        }
        v
    }
}

/// `target ← (1 − tau) target + tau source`, without gradient.
pub fn soft_update(target: &GroupMlp, source: &GroupMlp, tau: f64) {
    tch::no_grad(|| {
        for (t, s) in target.params().into_iter().zip(source.params()) {
            let mut t = t.shallow_clone();
            let _ = t.lerp_(s, tau);
        }
    });
}

/// `target ← source`, parameters and BatchNorm statistics, without gradient.
pub fn hard_update(target: &GroupMlp, source: &GroupMlp) {
    tch::no_grad(|| {
        for (t, s) in target.state().into_iter().zip(source.state()) {
            let mut t = t.shallow_clone();
            t.copy_(s);
        }
    });
}

/// Scales gradients so that each owner's global L2 norm (over all `params`) is at
/// most `max_norm`, as `torch.nn.utils.clip_grad_norm_` does for one network
/// (coefficient `max_norm / (norm + 1e-6)`, capped at 1). The first dimension of
/// every parameter holds its groups, a multiple of `owners`; group `g` belongs to
/// owner `g % owners` (twin-major layouts: an agent's two twin critics are groups
/// `i` and `owners + i`).
pub fn clip_grad_norm_per_group(params: &[&Tensor], owners: i64, max_norm: f64) {
    clip_with(params, owners, max_norm, |sq, owners| {
        let sq = sq.reshape([-1, owners, sq.numel() as i64 / sq.size()[0]]);
        sq.sum_dim_intlist(&[0i64, 2][..], false, Kind::Float)
    });
}

/// Clips the gradients of `params` to a global norm of `max_norm`, as
/// [`clip_grad_norm_per_group`] with one owner, with the norm summed in an
/// order that does not depend on the thread count: libtorch splits a sum over
/// all of a tensor's entries (past 32,768) across its threads, so each
/// gradient's squares are summed by [`exact_sum`].
pub fn clip_grad_norm_exact(params: &[&Tensor], max_norm: f64) {
    clip_with(params, 1, max_norm, |sq, _| exact_sum(sq).view([1]));
}

/// Scales the gradients of `params` so that each owner's norm is at most
/// `max_norm`, each gradient's squared entries summed per owner by `sum`.
fn clip_with(params: &[&Tensor], owners: i64, max_norm: f64, sum: impl Fn(&Tensor, i64) -> Tensor) {
    tch::no_grad(|| {
        let grads: Vec<Tensor> = params.iter().map(|p| p.grad()).filter(|g| g.defined()).collect();
        let mut total: Option<Tensor> = None;
        for g in &grads {
            let sq = sum(&g.square(), owners);
            total = Some(match total {
                None => sq,
                Some(t) => t + sq,
            });
        }
        let Some(total) = total else { return };
        let coef = (total.sqrt() + 1e-6).reciprocal().g_mul_scalar(max_norm).clamp_max(1.0);
        for g in grads {
            let per = g.numel() as i64 / g.size()[0];
            let _ = g.view([-1, owners, per]).g_mul_(&coef.view([1, owners, 1]));
        }
    });
}

/// The entries of a row of [`exact_sum`].
pub const NORM_ROW: i64 = 4096;

/// The sum of all of `x`'s entries `[]`, in an order that does not depend on
/// the thread count (rows of [`NORM_ROW`], zero-padded, summed each, then the
/// row sums: every reduction has several outputs or fewer entries than
/// libtorch splits).
pub fn exact_sum(x: &Tensor) -> Tensor {
    let flat = x.reshape([-1]);
    let pad = (NORM_ROW - flat.numel() as i64 % NORM_ROW) % NORM_ROW;
    let rows = flat.constant_pad_nd([0, pad]).view([-1, NORM_ROW]);
    let sums = rows.sum_dim_intlist([1i64].as_slice(), false, Kind::Float);
    sums.sum(Kind::Float)
}

/// The number of entries past which libtorch sums a tensor into one number on
/// several threads, in an order that depends on their count (its `GRAIN_SIZE`).
pub const TORCH_GRAIN: i64 = 32_768;

/// `b + x` for `x` `[M, 1]` and a one-entry bias `b`, whose gradient with
/// respect to `b` does not depend on the thread count. Autograd sums that
/// gradient over the `M` rows into one number, which libtorch splits across
/// threads past [`TORCH_GRAIN`] entries. Past it, the bias is broadcast in two
/// steps (to a row of [`NORM_ROW`], then to rows), so the backward pass sums
/// columns, with many outputs, and then one row, below the grain.
pub fn add_bias_exact(x: &Tensor, b: &Tensor) -> Tensor {
    let m = x.size()[0];
    let rows = (m + NORM_ROW - 1) / NORM_ROW;
    let full = b
        .view([1, 1])
        .expand([1, NORM_ROW], false)
        .expand([rows, NORM_ROW], false);
    x + full.reshape([-1]).narrow(0, 0, m).view([m, 1])
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    #[test]
    fn a_bias_added_exactly_has_one_gradient_on_any_thread_count() {
        let m = 3 * TORCH_GRAIN + 17;
        let x = Tensor::randn([m, 1], (Kind::Float, Device::Cpu));
        let up = Tensor::randn([m, 1], (Kind::Float, Device::Cpu));
        let grad = |threads: i32| {
            tch::set_num_threads(threads);
            let b = Tensor::from_slice(&[0.5f32]).set_requires_grad(true);
            let y = add_bias_exact(&x, &b);
            assert!((&y - &x - 0.5).abs().max().double_value(&[]) < 1e-6);
            (&y * &up).sum(Kind::Float).backward();
            b.grad().double_value(&[0])
        };
        let (one, two) = (grad(1), grad(2));
        tch::set_num_threads(1);
        assert_eq!(one.to_bits(), two.to_bits());
        let want: f64 = Vec::<f32>::try_from(&up.view([-1]))
            .unwrap()
            .iter()
            .map(|&v| v as f64)
            .sum();
        assert!((one - want).abs() < 1e-2, "{one} against {want}");
    }

    #[test]
    fn groups_are_independent_networks() {
        tch::manual_seed(0);
        let vs = nn::VarStore::new(Device::Cpu);
        let m = GroupMlp::new(&vs.root(), 3, &[4, 8, 2]);
        let x = Tensor::randn([3, 5, 4], (Kind::Float, Device::Cpu));
        let y = m.forward(&x);
        assert_eq!(y.size(), vec![3, 5, 2]);
        // Group 1 computed by hand.
        let h = (x.get(1).matmul(&m.ws[0].get(1)) + m.bs[0].get(1)).relu();
        let want = h.matmul(&m.ws[1].get(1)) + m.bs[1].get(1);
        assert!(f64::try_from((y.get(1) - want).abs().max()).unwrap() < 1e-6);
    }

    #[test]
    fn clipping_is_per_group() {
        let vs = nn::VarStore::new(Device::Cpu);
        let m = GroupMlp::new(&vs.root(), 2, &[3, 2]);
        let x = Tensor::ones([2, 1, 3], (Kind::Float, Device::Cpu));
        // Group 0's loss is 100x group 1's.
        let scale = Tensor::from_slice(&[100.0f32, 1.0]).reshape([2, 1, 1]);
        (m.forward(&x) * scale).sum(Kind::Float).backward();
        let norms_before: Vec<f64> = (0..2)
            .map(|g| {
                m.params()
                    .iter()
                    .map(|p| f64::try_from(p.grad().get(g).square().sum(Kind::Float)).unwrap())
                    .sum::<f64>()
                    .sqrt()
            })
            .collect();
        clip_grad_norm_per_group(&m.params(), 2, 0.5);
        for g in 0..2 {
            let n: f64 = m
                .params()
                .iter()
                .map(|p| f64::try_from(p.grad().get(g).square().sum(Kind::Float)).unwrap())
                .sum::<f64>()
                .sqrt();
            let nb = norms_before[g as usize];
            let want = nb.min(0.5 * nb / (nb + 1e-6));
            assert!((n - want).abs() < 1e-4, "group {g}: {n} vs {want}");
        }
    }

    #[test]
    fn soft_update_moves_towards_source() {
        let vs = nn::VarStore::new(Device::Cpu);
        let a = GroupMlp::new(&vs.root().sub("a"), 1, &[2, 2]);
        let b = GroupMlp::new(&vs.root().sub("b"), 1, &[2, 2]);
        let before = a.ws[0].copy();
        soft_update(&a, &b, 0.25);
        let want = &before * 0.75 + &b.ws[0] * 0.25;
        assert!(f64::try_from((&a.ws[0] - want).abs().max()).unwrap() < 1e-6);
        hard_update(&a, &b);
        assert!(f64::try_from((&a.ws[0] - &b.ws[0]).abs().max()).unwrap() == 0.0);
    }
}
