//! Per-agent twin critics batched over agents, after OMAR's `DoubleMLPNetwork`:
//! one input BatchNorm per agent shared by its two heads, and the first layer
//! split into an observation part and an action part, so that calls on many
//! sampled actions per observation (CQL's, OMAR's search) compute the
//! observation part once and run their hidden layers fused ([`crate::fused`],
//! [`crate::fused_grad`]).

use tch::{nn, Device, Kind, Tensor};

use crate::nets::{hard_update, soft_update, GroupBatchNorm, GroupMlp};

/// `N` twin critics `Q_{i,k}(x_i)`, `k = 1, 2`, on per-agent inputs `x_i`
/// (OMAR: `(o_i, a_i)`).
pub struct TwinCritic {
    pub vs: nn::VarStore,
    bn: Option<GroupBatchNorm>,
    /// Twin-major groups: `i` is `Q_{i,1}`, `N + i` is `Q_{i,2}`.
    mlp: GroupMlp,
    n: i64,
}

impl TwinCritic {
    pub fn new(n: i64, input: i64, hidden: i64, input_norm: bool) -> TwinCritic {
        let vs = nn::VarStore::new(Device::Cpu);
        let p = vs.root().sub("critic");
        let bn = input_norm.then(|| GroupBatchNorm::new(&p, n, input));
        let mlp = GroupMlp::new(&p, 2 * n, &[input, hidden, hidden, 1]);
        TwinCritic { vs, bn, mlp, n }
    }

    fn input(&self, obs: &Tensor, act: &Tensor) -> Tensor {
        let x = Tensor::cat(&[obs, act], 2);
        match &self.bn {
            Some(bn) => bn.forward_t(&x, true, 0, self.n),
            None => x,
        }
    }

    /// `obs` `[N, M, O]`, `act` `[N, M, A]` → `[2, N, M]` (BatchNorm in training mode:
    /// the statistics of these `M` rows, as every call of OMAR's critic).
    pub fn both(&self, obs: &Tensor, act: &Tensor) -> Tensor {
        let x = self.input(obs, act);
        let s = x.size();
        let x2 = x
            .unsqueeze(0)
            .expand([2, s[0], s[1], s[2]], false)
            .reshape([2 * s[0], s[1], s[2]]);
        self.mlp.forward(&x2).view([2, s[0], s[1]])
    }

    /// The first heads only: `[N, M]`.
    pub fn q1(&self, obs: &Tensor, act: &Tensor) -> Tensor {
        let x = self.input(obs, act);
        self.mlp.forward_range(&x, 0, self.n).squeeze_dim(2)
    }

    /// [`TwinCritic::q1`] for an actor's loss: the critic's parameters are held
    /// constant while the graph is recorded, so a backward pass reaches `act` (and
    /// through it the actor) and forms no gradient for the critic's weights, which
    /// the actor's step would discard. The values and the gradient reaching `act`
    /// are those of [`TwinCritic::q1`], bit for bit (the same ops run).
    pub fn q1_for_actor(&self, obs: &Tensor, act: &Tensor) -> Tensor {
        /// Makes the variables trainable again when dropped, even by a panic.
        struct Held(Vec<Tensor>);
        impl Drop for Held {
            fn drop(&mut self) {
                for v in &self.0 {
                    let _ = v.set_requires_grad(true);
                }
            }
        }
        let held = Held(self.vs.trainable_variables());
        for v in &held.0 {
            let _ = v.set_requires_grad(false);
        }
        self.q1(obs, act)
    }

    /// The observation half of the first layer (input BatchNorm on the `B`
    /// observations, weights, bias): `[G, B, H]`, `G = 2N` for both heads or `N`
    /// for the first. For calls on `K` actions per observation (CQL's uniform
    /// actions, OMAR's samples) the first layer splits exactly into this part,
    /// computed once per observation, plus an action part: BatchNorm is per
    /// feature, and an observation repeated `K` times has the same mean and
    /// (biased) variance as the `B` observations themselves.
    pub fn obs_part(&self, obs: &Tensor, twins: bool) -> Tensor {
        let o = obs.size()[2];
        let xo = match &self.bn {
            Some(bn) => bn.forward_features_t(obs, true, 0, self.n, 0, o),
            None => obs.shallow_clone(),
        };
        let (xo, g) = if twins {
            (xo.repeat([2, 1, 1]), 2 * self.n)
        } else {
            (xo, self.n)
        };
        let (w, b) = self.mlp.layer(0, 0, g);
        b.baddbmm(&xo, &w.narrow(1, 0, o), 1.0, 1.0)
    }

    /// The first layer's action part for `K` actions per observation, with the
    /// input BatchNorm folded in: returns `(x, W_a, ho')` such that the first
    /// pre-activation of row `r` of observation `b` is `ho'[g, b] + x[g, b K + r] W_a[g]`
    /// (`x` `[G, B K, A]`, `W_a` `[G, A, H]`, `ho'` `[G, B, H]`).
    ///
    /// The actions carry no gradient (they are sampled), so their BatchNorm folds
    /// into the action weights, as `(x̂ γ + β) W_a = x̂ (γᵀ ⊙ W_a)` plus `β W_a`,
    /// and a backward pass never forms a gradient for the `B K` action rows.
    fn fold_actions(&self, ho: &Tensor, act: &Tensor) -> (Tensor, Tensor, Tensor) {
        debug_assert!(!act.requires_grad(), "the sampled actions must carry no gradient");
        let s = act.size();
        let (n, b, k, a) = (s[0], s[1], s[2], s[3]);
        let g = ho.size()[0];
        let twins = |t: Tensor| if g == 2 * n { t.repeat([2, 1, 1]) } else { t };
        let o = self.mlp.sizes[0] - a;
        let xa = act.reshape([n, b * k, a]);
        let (w, _) = self.mlp.layer(0, 0, g);
        let wa = w.narrow(1, o, a); // [G, A, H]
        match &self.bn {
            Some(bn) => {
                let (xh, gamma, beta) = bn.standardise_t(&xa, 0, n, o, a);
                let (gamma, beta) = (twins(gamma), twins(beta)); // [G, 1, A]
                let shift = beta.bmm(&wa); // [G, 1, H]
                (twins(xh), gamma.transpose(1, 2) * wa, ho + shift)
            }
            None => (twins(xa), wa, ho.shallow_clone()),
        }
    }

    /// Values of `K` actions per observation: `ho` from [`TwinCritic::obs_part`]
    /// (`[G, B, H]`), `act` `[N, B, K, A]` → `[G, B, K]`; the first layer as in
    /// `fold_actions` (the actions' BatchNorm folded into the weights), the
    /// observation part added in place.
    pub fn rep_forward(&self, ho: &Tensor, act: &Tensor) -> Tensor {
        let s = act.size();
        let (b, k) = (s[1], s[2]);
        let (g, hid) = (ho.size()[0], ho.size()[2]);
        let (xa, wa, ho) = self.fold_actions(ho, act);
        // `_unsafe_view`: reshapes that autograd does not record as views, so the
        // in-place add is an ordinary add (an in-place op on a view would make the
        // backward pass copy the whole gradient of the product).
        let mut h = xa.bmm(&wa).internal_unsafe_view([g, b, k, hid]);
        let _ = h.g_add_(&ho.unsqueeze(2));
        let h = h.internal_unsafe_view([g, b * k, hid]);
        self.mlp.forward_from(h, 1, 0, g).view([g, b, k])
    }

    /// [`TwinCritic::rep_forward`] without gradient, for the two-hidden-layer
    /// critics the learners build: the hidden layers run fused, observation by
    /// observation ([`crate::fused::head_values_on`], on libtorch's thread
    /// count), instead of as whole-batch tensors. The input BatchNorm's statistics and running averages move as in
    /// [`TwinCritic::rep_forward`].
    pub fn rep_values(&self, ho: &Tensor, act: &Tensor) -> Tensor {
        let sz = &self.mlp.sizes;
        if sz.len() != 4 || sz[3] != 1 || sz[2] != sz[1] {
            return tch::no_grad(|| self.rep_forward(ho, act));
        }
        tch::no_grad(|| {
            let (d, xa, inputs) = self.head_inputs(ho, act);
            let v = inputs.each_ref().map(Flat::new);
            let mut q = vec![0f32; d.groups * d.obs * d.rows_per_obs];
            let threads = tch::get_num_threads().max(1) as usize;
            crate::fused::head_values_on(
                d,
                v[0].values(),
                Flat::new(&xa).values(),
                &head_params(&v),
                &mut q,
                threads,
            );
            Tensor::from_slice(&q).view([d.groups as i64, d.obs as i64, d.rows_per_obs as i64])
        })
    }

    /// CQL's `l[g, b] = log Σ_k exp Q_g(o_b, a_{b,k})` over `K` actions per
    /// observation (`ho` and `act` as in [`TwinCritic::rep_forward`]), for a loss
    /// whose gradient with respect to every `l[g, b]` is `w`. Returns `l` `[G, B]`
    /// without gradient and a term of value 0 whose gradient is that of `w Σ l`:
    /// add it to the loss. For the two-hidden-layer critics of 64 units the
    /// learners build, the head's forward and backward passes run fused,
    /// observation by observation, the groups split between libtorch's thread
    /// count of threads ([`crate::fused_grad::head_logsumexp_beside`]);
    /// other critics go through [`TwinCritic::rep_forward`] and autograd.
    pub fn rep_logsumexp(&self, ho: &Tensor, act: &Tensor, w: f64) -> (Tensor, Tensor) {
        let (l, term, ()) = self.rep_logsumexp_beside(ho, act, w, || ());
        (l, term)
    }

    /// [`TwinCritic::rep_logsumexp`] with `side` run beside the fused head as
    /// one more of its tasks ([`crate::fused_grad::head_logsumexp_beside`]; on
    /// one thread, or for critics without the fused head, before it); returns
    /// its result too. `side` must not touch this critic, and must set the
    /// gradient mode it needs (it may run on another thread).
    pub fn rep_logsumexp_beside<S: Send>(
        &self,
        ho: &Tensor,
        act: &Tensor,
        w: f64,
        side: impl FnOnce() -> S + Send,
    ) -> (Tensor, Tensor, S) {
        let hid = ho.size()[2] as usize;
        let zero_valued = |t: Tensor| &t - t.detach();
        let sz = &self.mlp.sizes;
        if sz.len() != 4 || sz[3] != 1 || sz[2] != sz[1] || !crate::fused_grad::supports(hid) {
            let s = side();
            let l = self.rep_forward(ho, act).logsumexp([2], false);
            let term = zero_valued((&l * w).sum(Kind::Float));
            return (l.detach(), term, s);
        }
        let (d, xa, inputs) = self.head_inputs(ho, act);
        let v = inputs.each_ref().map(Flat::new);
        let up = vec![w as f32; d.groups * d.obs];
        let threads = tch::get_num_threads().max(1) as usize;
        // No libtorch op in the kernel; `side` sets its own gradient mode.
        let (l, gr, s) = crate::fused_grad::head_logsumexp_beside(
            d,
            v[0].values(),
            Flat::new(&xa).values(),
            &head_params(&v),
            &up,
            threads,
            side,
        );
        // Σ_t <t, ∂t>: its gradient with respect to each input t is ∂t.
        let grads = [gr.ho, gr.wa, gr.w2, gr.b2, gr.w3, gr.b3];
        let mut term: Option<Tensor> = None;
        for (t, gt) in inputs.iter().zip(grads) {
            let part = (t * Tensor::from_slice(&gt).view(t.size().as_slice())).sum(Kind::Float);
            term = Some(match term {
                Some(acc) => acc + part,
                None => part,
            });
        }
        let term = zero_valued(term.expect("six inputs"));
        (Tensor::from_slice(&l).view([d.groups as i64, d.obs as i64]), term, s)
    }

    /// The fused head's inputs for `K` actions per observation: its shapes, the
    /// standardised actions and `[ho', W_a, W2, b2, w3, b3]` (with their
    /// gradients; the first layer as in [`TwinCritic::fold_actions`]).
    fn head_inputs(&self, ho: &Tensor, act: &Tensor) -> (crate::fused::HeadDims, Tensor, [Tensor; 6]) {
        let s = act.size();
        let (g, hid) = (ho.size()[0], ho.size()[2]);
        let (xa, wa, ho) = self.fold_actions(ho, act);
        let (w2, b2) = self.mlp.layer(1, 0, g);
        let (w3, b3) = self.mlp.layer(2, 0, g);
        let d = crate::fused::HeadDims {
            groups: g as usize,
            obs: s[1] as usize,
            rows_per_obs: s[2] as usize,
            act: s[3] as usize,
            hidden: hid as usize,
        };
        (d, xa, [ho, wa, w2, b2, w3, b3])
    }

    pub fn params(&self) -> Vec<&Tensor> {
        let mut v = self.mlp.params();
        if let Some(bn) = &self.bn {
            v.push(&bn.weight);
            v.push(&bn.bias);
        }
        v
    }

    /// Parameters and BatchNorm statistics.
    pub fn state(&self) -> Vec<&Tensor> {
        let mut v = self.params();
        if let Some(bn) = &self.bn {
            v.push(&bn.running_mean);
            v.push(&bn.running_var);
        }
        v
    }

    pub fn soft_update_from(&self, src: &TwinCritic, tau: f64) {
        soft_update(&self.mlp, &src.mlp, tau);
        if let (Some(t), Some(s)) = (&self.bn, &src.bn) {
            tch::no_grad(|| {
                let _ = t.weight.shallow_clone().lerp_(&s.weight, tau);
                let _ = t.bias.shallow_clone().lerp_(&s.bias, tau);
            });
        }
    }

    pub fn copy_from(&self, src: &TwinCritic) {
        hard_update(&self.mlp, &src.mlp);
        tch::no_grad(|| {
            for (t, s) in self.state().into_iter().zip(src.state()) {
                t.shallow_clone().copy_(s);
            }
        });
    }
}

/// A tensor's values as one contiguous run of `f32`, without gradient: the
/// tensor's own storage where it is contiguous (no copy), else a contiguous copy.
struct Flat(Tensor);

impl Flat {
    fn new(t: &Tensor) -> Flat {
        assert_eq!(t.kind(), Kind::Float, "a fused head's input is not f32");
        assert_eq!(t.device(), Device::Cpu, "a fused head's input is not on the CPU");
        Flat(t.detach().contiguous())
    }

    fn values(&self) -> &[f32] {
        let n = self.0.numel();
        debug_assert!(self.0.is_contiguous());
        if n == 0 {
            return &[];
        }
        // SAFETY: the tensor is contiguous f32 on the CPU with `n` elements, and
        // its storage lives (and is not written: nothing runs beside the fused
        // kernel that reads it) as long as `self`.
        unsafe { std::slice::from_raw_parts(self.0.data_ptr() as *const f32, n) }
    }
}

/// The parameters of [`TwinCritic::head_inputs`]' values `[ho', W_a, W2, b2, w3, b3]`.
fn head_params(v: &[Flat; 6]) -> crate::fused::HeadParams<'_> {
    crate::fused::HeadParams {
        wa: v[1].values(),
        w2: v[2].values(),
        b2: v[3].values(),
        w3: v[4].values(),
        b3: v[5].values(),
    }
}
