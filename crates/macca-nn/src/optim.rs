//! Adam and RMSprop with PyTorch's update rules, whose state (moments and
//! step count) is plain tensors, so a checkpoint can hold it and a resumed run
//! continues bit for bit (tch's `nn::Optimizer` keeps its state inside libtorch).
//!
//! Adam:
//! For every parameter `p` with gradient `g`, at step `t`:
//!   m ← β1 m + (1 − β1) g,   v ← β2 v + (1 − β2) g²
//!   p ← p − (lr / (1 − β1^t)) · m / (sqrt(v) / sqrt(1 − β2^t) + ε)
//! (`torch.optim.Adam` with its defaults β = (0.9, 0.999), ε = 1e-8, no weight decay).
//!
//! RMSprop, PyMARL's optimiser (`torch.optim.RMSprop` with α = 0.99, ε = 1e-5,
//! no momentum, not centred):
//!   v ← α v + (1 − α) g²,   p ← p − lr · g / (sqrt(v) + ε)

use tch::Tensor;

/// What a learner asks of its optimiser: clear the gradients, take a step on
/// them, and hand over its state for a checkpoint.
pub trait Optimizer {
    fn zero_grad(&mut self);
    fn step(&mut self);
    /// The state tensors by name under `prefix`, shallow, for saving or for
    /// loading into in place.
    fn state(&self, prefix: &str) -> Vec<(String, Tensor)>;
}

pub struct Adam {
    params: Vec<Tensor>,
    lrs: Vec<f64>,
    m: Vec<Tensor>,
    v: Vec<Tensor>,
    /// Scratch for the denominator, one per parameter (no allocation per step).
    denom: Vec<Tensor>,
    /// Steps taken, as a one-element tensor so that it checkpoints with the moments.
    step: Tensor,
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
}

impl Adam {
    /// `params` with one learning rate each.
    pub fn new(params: Vec<(Tensor, f64)>) -> Adam {
        let (params, lrs): (Vec<Tensor>, Vec<f64>) = params.into_iter().unzip();
        let zeros = |p: &Tensor| p.zeros_like().detach();
        Adam {
            m: params.iter().map(zeros).collect(),
            v: params.iter().map(zeros).collect(),
            denom: params.iter().map(zeros).collect(),
            params,
            lrs,
            step: Tensor::zeros([1], (tch::Kind::Int64, tch::Device::Cpu)),
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
        }
    }

    /// Every trainable variable of `vs` at learning rate `lr` (in the store's order).
    pub fn for_vars(vars: Vec<Tensor>, lr: f64) -> Adam {
        Adam::new(vars.into_iter().map(|t| (t, lr)).collect())
    }

    pub fn zero_grad(&mut self) {
        for p in &mut self.params {
            p.zero_grad();
        }
    }

    pub(crate) fn steps(&self) -> i64 {
        self.step.int64_value(&[0])
    }

    pub fn step(&mut self) {
        let t = self.steps() + 1;
        tch::no_grad(|| {
            let _ = self.step.fill_(t);
            let bc1 = 1.0 - self.beta1.powi(t as i32);
            let bc2 = 1.0 - self.beta2.powi(t as i32);
            for k in 0..self.params.len() {
                let g = self.params[k].grad();
                if !g.defined() {
                    continue;
                }
                let _ = self.m[k].lerp_(&g, 1.0 - self.beta1);
                let _ = self.v[k].g_mul_scalar_(self.beta2);
                let _ = self.v[k].addcmul_(&(&g * (1.0 - self.beta2)), &g);
                let _ = self.v[k].sqrt_out(&self.denom[k]);
                let _ = self.denom[k].g_div_scalar_(bc2.sqrt()).g_add_scalar_(self.eps);
                let step_size = self.lrs[k] / bc1;
                let upd = (&self.m[k] / &self.denom[k]) * step_size;
                let _ = self.params[k].g_sub_(&upd);
            }
        });
    }

    /// The state tensors (`prefix.m{k}`, `prefix.v{k}`, `prefix.step`), shallow, for
    /// saving or for loading into in place.
    pub fn state(&self, prefix: &str) -> Vec<(String, Tensor)> {
        let mut v: Vec<(String, Tensor)> = Vec::with_capacity(2 * self.m.len() + 1);
        for (k, (m, s)) in self.m.iter().zip(&self.v).enumerate() {
            v.push((format!("{prefix}.m{k}"), m.shallow_clone()));
            v.push((format!("{prefix}.v{k}"), s.shallow_clone()));
        }
        v.push((format!("{prefix}.step"), self.step.shallow_clone()));
        v
    }
}

impl Optimizer for Adam {
    fn zero_grad(&mut self) {
        Adam::zero_grad(self)
    }
    fn step(&mut self) {
        Adam::step(self)
    }
    fn state(&self, prefix: &str) -> Vec<(String, Tensor)> {
        Adam::state(self, prefix)
    }
}

pub struct RmsProp {
    params: Vec<Tensor>,
    lr: f64,
    /// The running mean of the squared gradient, and scratch for its root.
    v: Vec<Tensor>,
    denom: Vec<Tensor>,
    pub alpha: f64,
    pub eps: f64,
}

impl RmsProp {
    /// Every variable of `vars` at learning rate `lr`, PyMARL's α 0.99 and ε 1e-5.
    pub fn for_vars(vars: Vec<Tensor>, lr: f64) -> RmsProp {
        let zeros = |p: &Tensor| p.zeros_like().detach();
        RmsProp {
            v: vars.iter().map(zeros).collect(),
            denom: vars.iter().map(zeros).collect(),
            params: vars,
            lr,
            alpha: 0.99,
            eps: 1e-5,
        }
    }
}

impl Optimizer for RmsProp {
    fn zero_grad(&mut self) {
        for p in &mut self.params {
            p.zero_grad();
        }
    }

    fn step(&mut self) {
        tch::no_grad(|| {
            for k in 0..self.params.len() {
                let g = self.params[k].grad();
                if !g.defined() {
                    continue;
                }
                let _ = self.v[k].g_mul_scalar_(self.alpha);
                let _ = self.v[k].addcmul_(&(&g * (1.0 - self.alpha)), &g);
                let _ = self.v[k].sqrt_out(&self.denom[k]);
                let _ = self.denom[k].g_add_scalar_(self.eps);
                let upd = (&g / &self.denom[k]) * self.lr;
                let _ = self.params[k].g_sub_(&upd);
            }
        });
    }

    /// `prefix.v{k}`: the running mean of each parameter's squared gradient.
    fn state(&self, prefix: &str) -> Vec<(String, Tensor)> {
        self.v
            .iter()
            .enumerate()
            .map(|(k, v)| (format!("{prefix}.v{k}"), v.shallow_clone()))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::{nn, nn::OptimizerConfig, Device, Kind};

    /// Ten steps of ours and of libtorch's Adam from the same start give the same parameters.
    #[test]
    fn matches_libtorch_adam() {
        tch::manual_seed(3);
        let vs_a = nn::VarStore::new(Device::Cpu);
        let wa = vs_a.root().randn("w", &[4, 3], 0.0, 1.0);
        let mut vs_b = nn::VarStore::new(Device::Cpu);
        let wb = vs_b.root().randn("w", &[4, 3], 0.0, 1.0);
        vs_b.copy(&vs_a).unwrap();
        let mut ours = Adam::for_vars(vs_a.trainable_variables(), 0.01);
        let mut theirs = nn::Adam::default().build(&vs_b, 0.01).unwrap();
        let x = Tensor::randn([8, 4], (Kind::Float, Device::Cpu));
        for _ in 0..10 {
            ours.zero_grad();
            x.matmul(&wa).square().sum(Kind::Float).backward();
            ours.step();
            theirs.zero_grad();
            x.matmul(&wb).square().sum(Kind::Float).backward();
            theirs.step();
        }
        let diff = f64::try_from((&wa - &wb).abs().max()).unwrap();
        assert!(diff < 1e-6, "max difference {diff}");
        assert_eq!(ours.steps(), 10);
    }

    /// Ten steps of ours and of libtorch's RMSprop (α 0.99, ε 1e-5) give the same parameters.
    #[test]
    fn matches_libtorch_rmsprop() {
        tch::manual_seed(4);
        let vs_a = nn::VarStore::new(Device::Cpu);
        let wa = vs_a.root().randn("w", &[4, 3], 0.0, 1.0);
        let mut vs_b = nn::VarStore::new(Device::Cpu);
        let wb = vs_b.root().randn("w", &[4, 3], 0.0, 1.0);
        vs_b.copy(&vs_a).unwrap();
        let mut ours = RmsProp::for_vars(vs_a.trainable_variables(), 0.01);
        let mut theirs = nn::rms_prop(0.99, 1e-5, 0.0, 0.0, false).build(&vs_b, 0.01).unwrap();
        let x = Tensor::randn([8, 4], (Kind::Float, Device::Cpu));
        for _ in 0..10 {
            Optimizer::zero_grad(&mut ours);
            x.matmul(&wa).square().sum(Kind::Float).backward();
            Optimizer::step(&mut ours);
            theirs.zero_grad();
            x.matmul(&wb).square().sum(Kind::Float).backward();
            theirs.step();
        }
        let diff = f64::try_from((&wa - &wb).abs().max()).unwrap();
        assert!(diff < 1e-6, "max difference {diff}");
    }
}
