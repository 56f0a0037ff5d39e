//! Per-agent twin critics batched over agents, after OMAR's `DoubleMLPNetwork`:
//! one input BatchNorm per agent shared by its two heads, and the first layer
//! split into an observation part and an action part, so that calls on many
//! sampled actions per observation (CQL's, OMAR's search) compute the
//! observation part once and run their hidden layers fused ([`macca_kernels::fused`],
//! [`macca_kernels::fused_grad`]).

use tch::{nn, Device, Kind, Tensor};

use crate::nets::{hard_update, soft_update, GroupBatchNorm, GroupMlp};

/// `N` twin critics `Q_{i,k}(x_i)`, `k = 1, 2`, on per-agent inputs `x_i`
/// (OMAR: `(o_i, a_i)`): their variables, and the networks
/// ([`CriticNets`], which the critic derefs to).
pub struct TwinCritic {
    pub vs: nn::VarStore,
    nets: CriticNets,
}

/// A [`TwinCritic`]'s networks, without the variable store: the critic's own,
/// or a copy on the same tensors ([`CriticNets::copy_of`]) for work on
/// another thread.
pub struct CriticNets {
    bn: Option<GroupBatchNorm>,
    /// Twin-major groups: `i` is `Q_{i,1}`, `N + i` is `Q_{i,2}`.
    mlp: GroupMlp,
    n: i64,
}

impl std::ops::Deref for TwinCritic {
    type Target = CriticNets;
    fn deref(&self) -> &CriticNets {
        &self.nets
    }
}

impl TwinCritic {
    pub fn new(n: i64, input: i64, hidden: i64, input_norm: bool) -> TwinCritic {
        let vs = nn::VarStore::new(Device::Cpu);
        let p = vs.root().sub("critic");
        let bn = input_norm.then(|| GroupBatchNorm::new(&p, n, input));
        let mlp = GroupMlp::new(&p, 2 * n, &[input, hidden, hidden, 1]);
        TwinCritic {
            vs,
            nets: CriticNets { bn, mlp, n },
        }
    }
}

impl CriticNets {
    /// The networks on shallow copies of the tensors (the same variables:
    /// gradients reach them, and BatchNorm's running statistics move in place),
    /// or with `detach`, on tensors detached from them (the same storage: a
    /// graph through the copy reaches its inputs and forms no gradient for the
    /// critic's weights). The copy is `Send`, so work on it may run on another
    /// thread while the critic is read (not written) on this one.
    pub fn copy_of(&self, detach: bool) -> CriticNets {
        CriticNets {
            bn: self.bn.as_ref().map(|bn| bn.copy_of(detach)),
            mlp: self.mlp.copy_of(detach),
            n: self.n,
        }
    }

    /// Until [`CriticNets::apply_deferred_running_stats`], the input
    /// BatchNorm records its running-statistics moves instead of making them
    /// (see [`GroupBatchNorm::defer_running_stats`]): work on a copy that moves
    /// them may run beside this critic's and still come first.
    pub fn defer_running_stats(&self) {
        if let Some(bn) = &self.bn {
            bn.defer_running_stats();
        }
    }

    /// Makes the moves recorded since [`CriticNets::defer_running_stats`].
    pub fn apply_deferred_running_stats(&self) {
        if let Some(bn) = &self.bn {
            bn.apply_deferred();
        }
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

    /// [`CriticNets::q1`] for an actor's loss, on the critic's tensors detached
    /// ([`CriticNets::copy_of`]): a backward pass reaches `act` (and through it
    /// the actor) and forms no gradient for the critic's weights, which the
    /// actor's step would discard. The values and the gradient reaching `act`
    /// are those of [`CriticNets::q1`], bit for bit (the same ops run).
    pub fn q1_for_actor(&self, obs: &Tensor, act: &Tensor) -> Tensor {
        self.copy_of(true).q1(obs, act)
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

    /// Values of `K` actions per observation: `ho` from [`CriticNets::obs_part`]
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

    /// [`CriticNets::rep_forward`] without gradient, for the two-hidden-layer
    /// critics the learners build: the hidden layers run fused, observation by
    /// observation ([`macca_kernels::fused::head_values_on`], on libtorch's thread
    /// count), instead of as whole-batch tensors. The input BatchNorm's statistics and running averages move as in
    /// [`CriticNets::rep_forward`].
    pub fn rep_values(&self, ho: &Tensor, act: &Tensor) -> Tensor {
        self.rep_values_beside(ho, act, || ()).0
    }

    /// [`CriticNets::rep_values`] with `side` run beside the fused hidden
    /// layers as one more of their tasks ([`macca_kernels::fused::head_values_beside`];
    /// on one thread, or for critics without the fused head, before them);
    /// returns its result too. `side` must not write what this call reads (this
    /// critic's parameters; its running statistics may move if this critic's
    /// moves are deferred, [`CriticNets::defer_running_stats`]) and must set
    /// the gradient mode it needs (it may run on another thread).
    pub fn rep_values_beside<S: Send>(
        &self,
        ho: &Tensor,
        act: &Tensor,
        side: impl FnOnce() -> S + Send,
    ) -> (Tensor, S) {
        if !self.has_fused_head() {
            let s = side();
            return (tch::no_grad(|| self.rep_forward(ho, act)), s);
        }
        tch::no_grad(|| {
            let (d, xa, inputs) = self.head_inputs(ho, act);
            let v = inputs.each_ref().map(Flat::new);
            let mut q = vec![0f32; d.groups * d.obs * d.rows_per_obs];
            let threads = tch::get_num_threads().max(1) as usize;
            let s = macca_kernels::fused::head_values_beside(
                d,
                v[0].values(),
                Flat::new(&xa).values(),
                &head_params(&v),
                &mut q,
                threads,
                side,
            );
            let q = Tensor::from_slice(&q).view([d.groups as i64, d.obs as i64, d.rows_per_obs as i64]);
            (q, s)
        })
    }

    /// Whether the first heads take the fused kernels' path: two hidden layers
    /// of one width and a single output ([`macca_kernels::fused`], [`macca_kernels::fused_search`]).
    pub fn has_fused_head(&self) -> bool {
        let sz = &self.mlp.sizes;
        sz.len() == 4 && sz[3] == 1 && sz[2] == sz[1]
    }

    /// OMAR's zeroth-order search on the first heads, fused
    /// ([`macca_kernels::fused_search::search`], on libtorch's thread count): `obs`
    /// `[N, B, O]`, `noise` one `[N, B, K, A]` standard normal draw per
    /// iteration, the search starting from `mu0`, `sigma0`. Returns the last
    /// samples `[N, B, K, A]`, their values `[N, B, K]` and `side`'s result
    /// (`side` runs beside the first iteration; it must not write this
    /// critic's parameters). The input BatchNorm's running statistics move as
    /// in [`CriticNets::obs_part`] and one [`CriticNets::rep_forward`] per
    /// iteration. Panics unless [`CriticNets::has_fused_head`].
    pub fn search_first_heads<S: Send>(
        &self,
        obs: &Tensor,
        noise: &[Tensor],
        mu0: f64,
        sigma0: f64,
        side: impl FnOnce() -> S + Send,
    ) -> (Tensor, Tensor, S) {
        assert!(
            self.has_fused_head(),
            "search_first_heads: the critic has no fused head"
        );
        let s = noise.first().expect("one noise draw per iteration").size();
        let (n, b, k, a) = (s[0], s[1], s[2], s[3]);
        let o = self.mlp.sizes[0] - a;
        tch::no_grad(|| {
            let ho = Flat::new(&self.obs_part(obs, false));
            let (w1, _) = self.mlp.layer(0, 0, n);
            let (w2, b2) = self.mlp.layer(1, 0, n);
            let (w3, b3) = self.mlp.layer(2, 0, n);
            let lin = [w1.narrow(1, o, a), w2, b2, w3, b3].map(|t| Flat::new(&t));
            let norm = self
                .bn
                .as_ref()
                .map(|bn| [&bn.weight, &bn.bias].map(|t| Flat::new(&t.narrow(0, 0, n).narrow(2, o, a))));
            let eps: Vec<Flat> = noise.iter().map(Flat::new).collect();
            let eps: Vec<&[f32]> = eps.iter().map(Flat::values).collect();
            let d = macca_kernels::fused_search::SearchDims {
                agents: n as usize,
                obs: b as usize,
                samples: k as usize,
                act: a as usize,
                hidden: self.mlp.sizes[1] as usize,
                iters: noise.len(),
            };
            let p = macca_kernels::fused_search::SearchParams {
                ho: ho.values(),
                wa: lin[0].values(),
                norm: match (&norm, &self.bn) {
                    (Some([g, bt]), Some(bn)) => Some((g.values(), bt.values(), bn.eps)),
                    _ => None,
                },
                w2: lin[1].values(),
                b2: lin[2].values(),
                w3: lin[3].values(),
                b3: lin[4].values(),
            };
            let threads = tch::get_num_threads().max(1) as usize;
            let (out, side) =
                macca_kernels::fused_search::search(d, &p, &eps, mu0 as f32, sigma0 as f32, threads, side);
            if let Some(bn) = &self.bn {
                for (mean, var) in &out.stats {
                    let t = |v: &[f32]| Tensor::from_slice(v).view([n, 1, a]);
                    bn.move_running(0, n, o, a, &t(mean), &t(var), b * k);
                }
            }
            let samples = Tensor::from_slice(&out.samples).view([n, b, k, a]);
            let values = Tensor::from_slice(&out.values).view([n, b, k]);
            (samples, values, side)
        })
    }

    /// CQL's `l[g, b] = log Σ_k exp Q_g(o_b, a_{b,k})` over `K` actions per
    /// observation (`ho` and `act` as in [`CriticNets::rep_forward`]), for a loss
    /// whose gradient with respect to every `l[g, b]` is `w`. Returns `l` `[G, B]`
    /// without gradient and a term of value 0 whose gradient is that of `w Σ l`:
    /// add it to the loss. For the two-hidden-layer critics of 64 units the
    /// learners build, the head's forward and backward passes run fused,
    /// observation by observation, the groups split between libtorch's thread
    /// count of threads ([`macca_kernels::fused_grad::head_logsumexp_beside`]);
    /// other critics go through [`CriticNets::rep_forward`] and autograd.
    pub fn rep_logsumexp(&self, ho: &Tensor, act: &Tensor, w: f64) -> (Tensor, Tensor) {
        let (l, term, ()) = self.rep_logsumexp_beside(ho, act, w, || ());
        (l, term)
    }

    /// [`CriticNets::rep_logsumexp`] with `side` run beside the fused head as
    /// one more of its tasks ([`macca_kernels::fused_grad::head_logsumexp_beside`]; on
    /// one thread, or for critics without the fused head, before it); returns
    /// its result too. `side` must not write what the head reads (this
    /// critic's parameters; its running statistics may move if this critic's
    /// moves are deferred, [`CriticNets::defer_running_stats`]), and must set the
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
        if !self.has_fused_head() || !macca_kernels::fused_grad::supports(hid) {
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
        let (l, gr, s) = macca_kernels::fused_grad::head_logsumexp_beside(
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
    /// gradients; the first layer as in [`CriticNets::fold_actions`]).
    fn head_inputs(&self, ho: &Tensor, act: &Tensor) -> (macca_kernels::head::HeadDims, Tensor, [Tensor; 6]) {
        let s = act.size();
        let (g, hid) = (ho.size()[0], ho.size()[2]);
        let (xa, wa, ho) = self.fold_actions(ho, act);
        let (w2, b2) = self.mlp.layer(1, 0, g);
        let (w3, b3) = self.mlp.layer(2, 0, g);
        let d = macca_kernels::head::HeadDims {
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

    pub fn soft_update_from(&self, src: &CriticNets, tau: f64) {
        soft_update(&self.mlp, &src.mlp, tau);
        if let (Some(t), Some(s)) = (&self.bn, &src.bn) {
            tch::no_grad(|| {
                let _ = t.weight.shallow_clone().lerp_(&s.weight, tau);
                let _ = t.bias.shallow_clone().lerp_(&s.bias, tau);
            });
        }
    }

    pub fn copy_from(&self, src: &CriticNets) {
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
        // its storage lives as long as `self` and is not written meanwhile (the
        // tasks that run beside a fused kernel write none of its inputs).
        unsafe { std::slice::from_raw_parts(self.0.data_ptr() as *const f32, n) }
    }
}

/// The parameters of [`CriticNets::head_inputs`]' values `[ho', W_a, W2, b2, w3, b3]`.
fn head_params(v: &[Flat; 6]) -> macca_kernels::head::HeadParams<'_> {
    macca_kernels::head::HeadParams {
        wa: v[1].values(),
        w2: v[2].values(),
        b2: v[3].values(),
        w3: v[4].values(),
        b3: v[5].values(),
    }
}
