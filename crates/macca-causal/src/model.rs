//! The causal model: psi_g (masks), psi_r (individual rewards), one training
//! step, reward assignment and checkpoints.

use macca_nn::checkpoint::Checkpoint;

use macca_data::Card;
use macca_nn::nets;
use macca_nn::optim::Adam;
use serde::{Deserialize, Serialize};
use tch::{nn, Device, Kind, Tensor};

use crate::config::{CausalConfig, Graph, Inputs as InputForm, MaskTrain, RewardLoss, Supervision};
use crate::data::{ModelDims, Prepared};
use crate::tensors::DatasetTensors;
use crate::CausalError;

/// Rows per chunk when a whole dataset goes through the model.
const CHUNK: i64 = 8192;

/// What [`CausalModel::mask_stats`] measures over a set of rows.
#[derive(Clone, Debug, PartialEq)]
pub struct MaskStats {
    /// Mean soft state → reward masks `[N][D_s]`.
    pub state: Vec<Vec<f64>>,
    /// Mean soft action → reward masks `[N][D_a]`.
    pub action: Vec<Vec<f64>>,
    /// The paper's density rates: the fraction of mask entries that the masks
    /// inference uses keep (binarised at h per row with h clipping; every entry
    /// without it), averaged over the rows and over the entries an agent's masks
    /// may use (with the own-action prior, agent i's action block is its own
    /// action only, so a full graph has density 1 either way).
    pub rho_sr: f64,
    pub rho_ar: f64,
}

/// Figures of one training step (on its batch).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct StepMetrics {
    /// Steps done after this one.
    pub step: usize,
    /// `mse + reg`.
    pub loss: f64,
    /// The reward term: team `(R - sum_i r_hat^i)^2` or individual `sum_i (r^i - r_hat^i)^2`, batch mean.
    pub mse: f64,
    /// The sparsity term `lambda1 sum_i |c^{i,s->r}|_1 + lambda2 sum_i |c^{i,a->r}|_1`, batch mean.
    pub reg: f64,
    /// Mean soft state mask on the batch.
    pub mask_state: f64,
    /// Mean soft action mask on the batch.
    pub mask_action: f64,
}

/// An MLP `sizes[0] -> .. -> sizes[last]` with ReLU between layers; weights
/// `[in, out]`, PyTorch's `nn.Linear` initialisation (uniform ±1/sqrt(fan_in)).
struct Mlp {
    ws: Vec<Tensor>,
    bs: Vec<Tensor>,
}

impl Mlp {
    fn new(p: &nn::Path, sizes: &[i64]) -> Mlp {
        let mut ws = Vec::new();
        let mut bs = Vec::new();
        for (k, w) in sizes.windows(2).enumerate() {
            let bound = 1.0 / (w[0] as f64).sqrt();
            let init = nn::Init::Uniform { lo: -bound, up: bound };
            ws.push(p.var(&format!("w{k}"), &[w[0], w[1]], init));
            bs.push(p.var(&format!("b{k}"), &[w[1]], init));
        }
        Mlp { ws, bs }
    }

    /// The layers after the first, from the first layer's pre-activation `h` `[M, H]`.
    /// A one-output last layer (psi_r) adds its bias by `add_bias_exact`, so its
    /// gradient is the same on any thread count past libtorch's grain.
    fn rest(&self, h: Tensor) -> Tensor {
        let mut h = h;
        for k in 1..self.ws.len() {
            h = if self.ws[k].size()[1] == 1 && h.size()[0] > nets::TORCH_GRAIN {
                nets::add_bias_exact(&h.relu().matmul(&self.ws[k]), &self.bs[k])
            } else {
                self.bs[k].addmm(&h.relu(), &self.ws[k])
            };
        }
        h
    }

    /// First layer for an input `[x (per agent), one-hot i]` without building the
    /// one-hot: `x` `[B, N, D]` (or `[B, 1, D]` shared by the agents) gives
    /// `[B * N, H]`; rows of the weight past `D` are the agents' one-hot rows.
    /// A weight of `D` rows (inputs `shared`) has no agent index: `x` is then
    /// `[B, N, D]`, every agent through the same layer.
    fn first_with_agent(&self, x: &Tensor, n: i64) -> Tensor {
        let d = x.size()[2];
        let w = &self.ws[0];
        let h = w.size()[1];
        let b = x.size()[0];
        let xm = x.size()[1];
        if w.size()[0] == d {
            return self.bs[0].addmm(&x.reshape([b * xm, d]), w);
        }
        let wx = w.narrow(0, 0, d);
        let agent = w.narrow(0, d, n) + &self.bs[0]; // [N, H]
        let hx = x.reshape([b * xm, d]).matmul(&wx).view([b, xm, h]);
        (hx + agent.unsqueeze(0)).reshape([b * n, h])
    }
}

/// The causal model `psi_m = (psi_g, psi_r)` with its Adam optimiser.
pub struct CausalModel {
    pub(crate) vs: nn::VarStore,
    pub(crate) opt: Adam,
    pub dims: ModelDims,
    pub cfg: CausalConfig,
    /// Names of the joint-state dimensions.
    pub state_features: Vec<String>,
    /// Names of the joint-action dimensions.
    pub action_features: Vec<String>,
    pub(crate) env: String,
    pub(crate) tier: String,
    /// psi_g (graph `dynamic`).
    mask_net: Option<Mlp>,
    /// Mask logits `[N, D_s + D_a]` (graph `fixed`).
    fixed_logits: Option<Tensor>,
    /// `[1, N, D]` 0/1: the dimensions each agent's masks may use (`own_actions`).
    allowed: Option<Tensor>,
    /// Inputs `own-first`: the joint-state dimensions in each agent's frame,
    /// `[N * D_s]` (agent-major), and the inverse `[N, D_s]`.
    frame: Option<(Tensor, Tensor)>,
    /// Binary masks `[N, D_s + D_a]` (graph `true-parents`).
    given: Option<Tensor>,
    /// psi_r.
    reward_net: Mlp,
    s_mean: Tensor,
    s_std: Tensor,
    a_mean: Tensor,
    a_std: Tensor,
    /// `[N, D]`: the L1 weight of every mask entry (lambda1 / lambda2).
    l1_weight: Tensor,
    /// `[2]`: psi_r's output is `r_affine[0] + r_affine[1] * net(..)`.
    r_affine: Tensor,
    pub(crate) steps_done: usize,
}

/// The model's standardised input rows and, for discrete actions, the
/// entries their masks may use.
struct Inputs {
    /// `[B, D_s + D_a]`.
    x: Tensor,
    /// `[B, 1, D_s + D_a]` 0/1 (discrete actions only).
    avail: Option<Tensor>,
}

fn logit(p: f64) -> f64 {
    (p / (1.0 - p)).ln()
}

/// The width of an agent's action block in the masks: the joint action's, or
/// (inputs `own-first`) one agent's.
fn action_width(dims: &ModelDims, cfg: &CausalConfig) -> usize {
    match cfg.inputs {
        InputForm::Joint => dims.action_dim,
        InputForm::OwnFirst | InputForm::Shared => dims.agent_action_dim,
    }
}

fn scalar(t: &Tensor) -> f64 {
    f64::try_from(t).unwrap_or(f64::NAN)
}

impl CausalModel {
    /// A fresh model (identity input standardisation, output affine `0 + 1 * net`).
    /// Seeds libtorch's generator with `cfg.seed`.
    pub(crate) fn new(
        dims: ModelDims,
        cfg: &CausalConfig,
        state_features: Vec<String>,
        action_features: Vec<String>,
    ) -> Result<CausalModel, CausalError> {
        cfg.validate()?;
        if dims.n_agents == 0
            || dims.state_dim + dims.action_dim == 0
            || dims.n_agents.checked_mul(dims.agent_action_dim) != Some(dims.action_dim)
        {
            return Err(CausalError::BadInput(format!(
                "cannot build a causal model for {} (expected a joint action of every agent's)",
                dims.describe()
            )));
        }
        let frame = match cfg.inputs {
            InputForm::Joint => None,
            InputForm::OwnFirst | InputForm::Shared => {
                let order = crate::names::own_first_order(&state_features, dims.n_agents).ok_or_else(|| {
                    CausalError::BadInput(format!(
                        "causal inputs '{}': the joint state's features ({} of them) are not agents' blocks \
                         named ally<i>.* or agent<i>.* (use inputs = \"joint\")",
                        cfg.inputs.name(),
                        state_features.len()
                    ))
                })?;
                let inverse: Vec<i64> = order
                    .iter()
                    .flat_map(|o| {
                        let mut inv = vec![0i64; o.len()];
                        for (k, &j) in o.iter().enumerate() {
                            inv[j] = k as i64;
                        }
                        inv
                    })
                    .collect();
                let flat: Vec<i64> = order.concat().into_iter().map(|j| j as i64).collect();
                let (n, ds) = (dims.n_agents as i64, dims.state_dim as i64);
                Some((Tensor::from_slice(&flat), Tensor::from_slice(&inverse).view([n, ds])))
            }
        };
        tch::manual_seed(cfg.seed as i64);
        let vs = nn::VarStore::new(Device::Cpu);
        let n = dims.n_agents as i64;
        let aw = action_width(&dims, cfg) as i64;
        let d = dims.state_dim as i64 + aw;
        let root = vs.root();
        let rp = root.set_group(0).sub("reward");
        let hid = cfg.hidden as i64;
        // The agent's one-hot index among the inputs (none when shared).
        let id = if cfg.inputs.agent_index() { n } else { 0 };
        let reward_net = Mlp::new(&rp, &[d + id, hid, hid, hid, 1]);
        let mp = root.set_group(1).sub("mask");
        let init_logit = match cfg.max_logit {
            m if m > 0.0 => m * (logit(cfg.mask_init) / m).clamp(-0.999, 0.999).atanh(),
            _ => logit(cfg.mask_init),
        };
        let (mask_net, fixed_logits, given) = match cfg.graph {
            Graph::Dynamic => {
                let mh = cfg.mask_hidden as i64;
                let net = Mlp::new(&mp, &[d + id, mh, mh, d]);
                tch::no_grad(|| {
                    // Every mask starts near mask_init: small last-layer weights.
                    let mut w = net.ws[2].shallow_clone();
                    let _ = w.g_mul_scalar_(0.1);
                    let mut b = net.bs[2].shallow_clone();
                    let _ = b.fill_(init_logit);
                });
                (Some(net), None, None)
            }
            Graph::Fixed => {
                let l = mp.var("logits", &[if id > 0 { n } else { 1 }, d], nn::Init::Const(init_logit));
                (None, Some(l), None)
            }
            Graph::Full => (None, None, None),
            Graph::TrueParents => (None, None, Some(root.sub("given").ones_no_train("masks", &[n, d]))),
        };
        let allowed = (cfg.own_actions && frame.is_none()).then(|| {
            let (ds, a) = (dims.state_dim, dims.agent_action_dim);
            let mut v = vec![0f32; dims.n_agents * dims.mask_dim()];
            for i in 0..dims.n_agents {
                let row = &mut v[i * dims.mask_dim()..(i + 1) * dims.mask_dim()];
                row[..ds].fill(1.0);
                row[ds + i * a..ds + (i + 1) * a].fill(1.0);
            }
            Tensor::from_slice(&v).view([1, n, d])
        });
        let np = root.sub("norm");
        let s_mean = np.zeros_no_train("s_mean", &[dims.state_dim as i64]);
        let s_std = np.ones_no_train("s_std", &[dims.state_dim as i64]);
        let a_mean = np.zeros_no_train("a_mean", &[dims.action_dim as i64]);
        let a_std = np.ones_no_train("a_std", &[dims.action_dim as i64]);
        let r_affine = np.zeros_no_train("r_affine", &[2]);
        let l1_weight = np.zeros_no_train("l1_weight", &[n, d]);
        tch::no_grad(|| {
            let w = l1_weight.shallow_clone();
            let _ = w.narrow(1, 0, dims.state_dim as i64).fill_(cfg.lambda1);
            let _ = w.narrow(1, dims.state_dim as i64, aw).fill_(cfg.lambda2);
        });
        tch::no_grad(|| {
            let _ = r_affine.shallow_clone().get(1).fill_(1.0);
        });
        // Adam with its state in tensors (checkpointed with the weights): psi_r at
        // lr_reward, psi_g (or the fixed-graph logits) at lr_mask.
        let mut named: Vec<(String, Tensor)> = vs.variables().into_iter().filter(|(_, t)| t.requires_grad()).collect();
        named.sort_by(|a, b| a.0.cmp(&b.0));
        let opt = Adam::new(
            named
                .into_iter()
                .map(|(name, t)| {
                    let lr = if name.starts_with("mask") {
                        cfg.lr_mask
                    } else {
                        cfg.lr_reward
                    };
                    (t, lr)
                })
                .collect(),
        );
        Ok(CausalModel {
            vs,
            opt,
            dims,
            cfg: cfg.clone(),
            state_features,
            action_features,
            env: String::new(),
            tier: String::new(),
            mask_net,
            fixed_logits,
            allowed,
            frame,
            given,
            reward_net,
            s_mean,
            s_std,
            a_mean,
            a_std,
            l1_weight,
            r_affine,
            steps_done: 0,
        })
    }

    /// A fresh model for dataset `card` / `data`: input standardisation and
    /// output scale from the data, the card's true parents for graph
    /// `true-parents`.
    pub fn for_dataset(card: &Card, data: &Prepared, cfg: &CausalConfig) -> Result<CausalModel, CausalError> {
        let dims = ModelDims::of(card);
        let mut m = CausalModel::new(
            dims,
            cfg,
            crate::state_feature_names(card),
            crate::action_feature_names(card),
        )?;
        m.env = card.env.clone();
        m.tier = card.tier.to_string();
        let target = data.target(cfg.supervision)?;
        tch::no_grad(|| {
            if cfg.normalise {
                let std = |x: &Tensor| {
                    let s = x.std_dim(0, false, false);
                    let ok = s.gt(1e-6);
                    s.where_self(&ok, &s.ones_like())
                };
                m.s_mean
                    .shallow_clone()
                    .copy_(&data.state.mean_dim(0, false, Kind::Float));
                m.s_std.shallow_clone().copy_(&std(&data.state));
                // Discrete actions: the one-hot part of the input (-1, not
                // available, reads as 0, not taken).
                let action = if dims.discrete {
                    data.action.clamp_min(0.0)
                } else {
                    data.action.shallow_clone()
                };
                m.a_mean.shallow_clone().copy_(&action.mean_dim(0, false, Kind::Float));
                m.a_std.shallow_clone().copy_(&std(&action));
            }
            let n = dims.n_agents as f64;
            let (mean, spread) = match cfg.supervision {
                Supervision::Team => (
                    scalar(&target.mean(Kind::Float)) / n,
                    scalar(&target.std(false)) / n.sqrt(),
                ),
                Supervision::Individual => (scalar(&target.mean(Kind::Float)), scalar(&target.std(false))),
            };
            let spread = if spread.is_finite() && spread > 1e-6 {
                spread
            } else {
                1.0
            };
            let mean = if mean.is_finite() { mean } else { 0.0 };
            m.r_affine
                .shallow_clone()
                .copy_(&Tensor::from_slice(&[mean as f32, spread as f32]));
        });
        if cfg.other_obs_scale != 1.0 && card.state_dim.is_none() {
            let w = m.l1_weight.shallow_clone();
            let price = cfg.lambda1 * cfg.other_obs_scale;
            tch::no_grad(|| {
                if m.frame.is_some() {
                    // The agent's own frame: its own observation first, the others' after it.
                    let ds = dims.state_dim as i64;
                    for (i, &own) in card.obs_dims.iter().enumerate() {
                        let _ = w.get(i as i64).narrow(0, own as i64, ds - own as i64).fill_(price);
                    }
                } else {
                    let mut start = 0i64;
                    for (j, &d) in card.obs_dims.iter().enumerate() {
                        for i in 0..dims.n_agents as i64 {
                            if i != j as i64 {
                                let _ = w.get(i).narrow(0, start, d as i64).fill_(price);
                            }
                        }
                        start += d as i64;
                    }
                }
            });
        }
        let factor = cfg.lambda_factor(data.len());
        if factor != 1.0 {
            tch::no_grad(|| {
                let _ = m.l1_weight.shallow_clone().g_mul_scalar_(factor);
            });
        }
        if cfg.graph == Graph::TrueParents {
            let tp = card.true_parents.as_ref().ok_or_else(|| {
                CausalError::BadInput(format!(
                    "graph 'true-parents' needs a card with true_parents; the card of '{}' has none",
                    card.env
                ))
            })?;
            let (n, ds) = (dims.n_agents, dims.state_dim);
            let mut masks = vec![0f32; n * dims.mask_dim()];
            for i in 0..n {
                for &k in &tp.state[i] {
                    masks[i * dims.mask_dim() + k] = 1.0;
                }
                for &k in &tp.action[i] {
                    masks[i * dims.mask_dim() + ds + k] = 1.0;
                }
            }
            let given = m.given.as_ref().expect("built for true-parents").shallow_clone();
            tch::no_grad(|| {
                given
                    .shallow_clone()
                    .copy_(&Tensor::from_slice(&masks).view([n as i64, dims.mask_dim() as i64]))
            });
        }
        Ok(m)
    }

    /// Every tensor a resumed training needs, named under `prefix`: the weights and
    /// buffers, Adam's moments and step count, and the model's step count. For a
    /// checkpoint that holds the model in the same file as a learner.
    pub fn state(&self, prefix: &str) -> Vec<(String, Tensor)> {
        let mut v: Vec<(String, Tensor)> = self
            .vs
            .variables()
            .into_iter()
            .map(|(name, t)| (format!("{prefix}.{name}"), t))
            .collect();
        v.sort_by(|a, b| a.0.cmp(&b.0));
        v.extend(self.opt.state(&format!("{prefix}.adam")));
        v.push((
            format!("{prefix}.steps_done"),
            Tensor::from_slice(&[self.steps_done as i64]),
        ));
        v
    }

    /// Loads what [`CausalModel::state`] gave under `prefix` from the checkpoint
    /// `saved` (whose path errors name), in place.
    pub fn restore_state(&mut self, prefix: &str, saved: &Checkpoint) -> Result<(), CausalError> {
        let steps_name = format!("{prefix}.steps_done");
        let mismatch = |e: macca_nn::checkpoint::CheckpointError| CausalError::Mismatch(e.to_string());
        saved.load_into(&self.state(prefix), "causal model").map_err(mismatch)?;
        let steps = i64::try_from(saved.get(&steps_name).map_err(mismatch)?).unwrap_or(-1);
        self.steps_done = usize::try_from(steps).map_err(|_| {
            CausalError::Mismatch(format!("{}: tensor '{steps_name}' is {steps}", saved.path.display()))
        })?;
        Ok(())
    }

    /// Training steps done so far.
    pub fn steps_done(&self) -> usize {
        self.steps_done
    }

    /// Standardised `[state, action]` `[B, D_s + D_a]`, and for discrete
    /// actions the entries each row's masks may use (`[B, 1, D]` 0/1: every
    /// state entry and the actions that were available).
    fn inputs(&self, state: &Tensor, action: &Tensor) -> Inputs {
        let s = (state - &self.s_mean) / &self.s_std;
        let (a, avail) = if self.dims.discrete {
            (action.clamp_min(0.0), Some(action.ge(0.0).to_kind(Kind::Float)))
        } else {
            (action.shallow_clone(), None)
        };
        let a = (a - &self.a_mean) / &self.a_std;
        let b = s.size()[0];
        let ds = self.dims.state_dim as i64;
        match &self.frame {
            None => Inputs {
                x: Tensor::cat(&[s, a], 1).unsqueeze(1),
                avail: avail.map(|v| {
                    let ones = Tensor::ones([b, ds], (Kind::Float, Device::Cpu));
                    Tensor::cat(&[ones, v], 1).unsqueeze(1)
                }),
            },
            Some((order, _)) => {
                let (n, aw) = (self.dims.n_agents as i64, self.dims.agent_action_dim as i64);
                let s = s.index_select(1, order).view([b, n, ds]);
                Inputs {
                    x: Tensor::cat(&[s, a.view([b, n, aw])], 2),
                    avail: avail.map(|v| {
                        let ones = Tensor::ones([b, n, ds], (Kind::Float, Device::Cpu));
                        Tensor::cat(&[ones, v.view([b, n, aw])], 2)
                    }),
                }
            }
        }
    }

    /// The width `D` of an agent's masks: `D_s + D_a`, or (inputs `own-first`) `D_s + A`.
    fn width(&self) -> usize {
        self.dims.state_dim + action_width(&self.dims, &self.cfg)
    }

    /// Masks `[B, N, D]` in the joint frame `[B, N, D_s + D_a]` (inputs
    /// `own-first`: agent i's state entries back in the joint order, its
    /// action entries in its own block of the joint action, 0 elsewhere).
    fn to_joint(&self, m: Tensor) -> Tensor {
        let Some((_, inverse)) = &self.frame else { return m };
        let (b, n) = (m.size()[0], self.dims.n_agents as i64);
        let (ds, aw) = (self.dims.state_dim as i64, self.dims.agent_action_dim as i64);
        let m = m.expand([b, n, ds + aw], false);
        let s = m
            .narrow(2, 0, ds)
            .gather(2, &inverse.unsqueeze(0).expand([b, n, ds], false), false);
        let eye = Tensor::eye(n, (m.kind(), Device::Cpu)).view([1, n, n, 1]);
        let a = (m.narrow(2, ds, aw).unsqueeze(2) * eye).view([b, n, n * aw]);
        Tensor::cat(&[s, a], 2)
    }

    /// `m` `[B or 1, N, D]` restricted to the entries the masks may use: the
    /// action prior (`own_actions`) and, for discrete actions, the available ones.
    fn allow(&self, m: Tensor, inp: &Inputs) -> Tensor {
        let m = match &self.allowed {
            Some(a) => m * a,
            None => m,
        };
        match &inp.avail {
            Some(v) => m * v,
            None => m,
        }
    }

    /// Mask logits `[B, N, D_s + D_a]` (graph `dynamic`) or `[1, N, D]`
    /// (graph `fixed`); `None` for graphs with given masks.
    fn mask_logits(&self, inp: &Inputs) -> Option<Tensor> {
        let x = &inp.x;
        let b = x.size()[0];
        let n = self.dims.n_agents as i64;
        let d = self.width() as i64;
        let l = match self.cfg.graph {
            Graph::Dynamic => {
                let net = self.mask_net.as_ref().expect("dynamic graph");
                let h = net.first_with_agent(x, n);
                net.rest(h).view([b, n, d])
            }
            Graph::Fixed => self
                .fixed_logits
                .as_ref()
                .expect("fixed graph")
                .unsqueeze(0)
                .expand([1, n, d], false),
            Graph::Full | Graph::TrueParents => return None,
        };
        let m = self.cfg.max_logit;
        Some(if m > 0.0 { (l / m).tanh() * m } else { l })
    }

    /// Soft masks `[B, N, D_s + D_a]` for standardised inputs `inp` (for graphs
    /// without a psi_g, an expanded view of `[1, N, D]`).
    fn soft_masks(&self, inp: &Inputs) -> Tensor {
        let b = inp.x.size()[0];
        let n = self.dims.n_agents as i64;
        let d = self.width() as i64;
        let m = match self.cfg.graph {
            Graph::Dynamic => self.allow(self.mask_logits(inp).expect("dynamic").sigmoid(), inp),
            Graph::Fixed => self.allow(self.mask_logits(inp).expect("fixed").sigmoid(), inp),
            Graph::Full => match (&self.allowed, &inp.avail) {
                (Some(a), None) => a.shallow_clone(),
                (None, None) => Tensor::ones([1, n, d], (Kind::Float, Device::Cpu)),
                _ => self.allow(Tensor::ones([1, n, d], (Kind::Float, Device::Cpu)), inp),
            },
            Graph::TrueParents => {
                let g = self.given.as_ref().expect("true-parents graph").unsqueeze(0);
                match &inp.avail {
                    Some(v) => g * v,
                    None => g,
                }
            }
        };
        m.expand([b, n, d], false)
    }

    /// The masks psi_r sees in training, from the logits `[B or 1, N, D]`
    /// (see [`MaskTrain`]), expanded to `[b, N, D]`.
    fn training_masks(&self, logits: &Tensor, inp: &Inputs, noise: Option<&Tensor>) -> Tensor {
        let b = inp.x.size()[0];
        let n = self.dims.n_agents as i64;
        let d = self.width() as i64;
        let m = match self.cfg.mask_train {
            MaskTrain::Soft => logits.sigmoid(),
            MaskTrain::StraightThrough => {
                let soft = logits.sigmoid();
                let hard = soft.ge(self.cfg.threshold).to_kind(Kind::Float);
                hard + &soft - soft.detach()
            }
            MaskTrain::Gumbel => {
                // One Bernoulli draw per transition, agent and dimension.
                let l = logits.expand([b, n, d], false);
                let u = noise.expect("checked in train_step_with");
                // z = l + log u - log(1 - u), as written but in place on the
                // terms that need no gradient (one [b, N, D] tensor, not four).
                let mut z = u.log();
                let _ = z.g_add_(&l);
                let mut tail = -u;
                let _ = tail.log1p_();
                let _ = z.g_sub_(&tail);
                drop(tail);
                let relaxed = (z.shallow_clone() / self.cfg.gumbel_tau).sigmoid();
                let hard = z.gt(0.0).to_kind(Kind::Float);
                hard + &relaxed - relaxed.detach()
            }
        };
        self.allow(m, inp).expand([b, n, d], false)
    }

    /// psi_r on masked inputs: `x` `[B, D]`, masks `[B, N, D]` → `[B, N]`.
    fn rewards(&self, inp: &Inputs, masks: &Tensor) -> Tensor {
        let x = &inp.x;
        let b = x.size()[0];
        let n = self.dims.n_agents as i64;
        let xm = if self.cfg.graph == Graph::Full && self.allowed.is_none() && inp.avail.is_none() {
            x.expand([b, n, x.size()[2]], false)
        } else {
            x * masks
        };
        let h = self.reward_net.first_with_agent(&xm, n);
        let out = self.reward_net.rest(h).view([b, n]);
        self.r_affine.get(0) + self.r_affine.get(1) * out
    }

    /// The masks inference uses: binarised at `threshold` with h clipping, else soft.
    fn inference_masks(&self, soft: &Tensor) -> Tensor {
        if self.cfg.h_clip {
            soft.ge(self.cfg.threshold).to_kind(Kind::Float)
        } else {
            soft.shallow_clone()
        }
    }

    fn check_batch(&self, state: &Tensor, action: &Tensor) -> Result<i64, CausalError> {
        let (ss, sa) = (state.size(), action.size());
        let want = (self.dims.state_dim as i64, self.dims.action_dim as i64);
        if ss.len() != 2 || sa.len() != 2 || ss[1] != want.0 || sa[1] != want.1 || ss[0] != sa[0] {
            return Err(CausalError::BadInput(format!(
                "causal model batch: expected state [B, {}] and action [B, {}], got {ss:?} and {sa:?}",
                want.0, want.1
            )));
        }
        Ok(ss[0])
    }

    /// Individual rewards `[B, N]` for joint states `[B, D_s]` and joint actions
    /// `[B, D_a]` (float32): masks binarised at `h` when h clipping is on.
    /// No gradient; panics on mis-shaped input (see [`CausalModel::try_assign`]).
    pub fn assign(&self, state: &Tensor, action: &Tensor) -> Tensor {
        self.try_assign(state, action).expect("assign: mis-shaped batch")
    }

    /// [`CausalModel::assign`] with a shape check.
    pub fn try_assign(&self, state: &Tensor, action: &Tensor) -> Result<Tensor, CausalError> {
        self.check_batch(state, action)?;
        Ok(tch::no_grad(|| {
            let x = self.inputs(state, action);
            let m = self.inference_masks(&self.soft_masks(&x));
            self.rewards(&x, &m)
        }))
    }

    /// [`CausalModel::assign`] on flat row-major slices: `state` `[B, D_s]`,
    /// `action` `[B, D_a]`; returns `[B, N]`.
    pub fn assign_slices(&self, state: &[f32], action: &[f32]) -> Result<Vec<f32>, CausalError> {
        let (ds, da) = (self.dims.state_dim, self.dims.action_dim);
        let b = state.len().checked_div(ds).unwrap_or(action.len() / da.max(1));
        if state.len() != b * ds || action.len() != b * da {
            return Err(CausalError::BadInput(format!(
                "assign: expected {ds} state and {da} action values per row, got {} and {} values",
                state.len(),
                action.len()
            )));
        }
        let s = Tensor::from_slice(state).view([b as i64, ds as i64]);
        let a = Tensor::from_slice(action).view([b as i64, da as i64]);
        let r = self.try_assign(&s, &a)?;
        let len = b * self.dims.n_agents;
        let mut out = vec![0f32; len];
        r.contiguous().copy_data(&mut out, len);
        Ok(out)
    }

    /// Soft masks `(state [B, N, D_s], action [B, N, D_a])`, no gradient.
    pub fn soft_mask_batch(&self, state: &Tensor, action: &Tensor) -> Result<(Tensor, Tensor), CausalError> {
        self.check_batch(state, action)?;
        Ok(tch::no_grad(|| {
            let m = self.to_joint(self.soft_masks(&self.inputs(state, action)));
            let ds = self.dims.state_dim as i64;
            (
                m.narrow(2, 0, ds).contiguous(),
                m.narrow(2, ds, self.dims.action_dim as i64).contiguous(),
            )
        }))
    }

    /// Mask statistics over the rows `[T, ..]` (in chunks): the mean soft masks
    /// `[N][D_s]`, `[N][D_a]`, and the density rates of the masks inference uses.
    pub fn mask_stats(&self, state: &Tensor, action: &Tensor) -> Result<MaskStats, CausalError> {
        let t = self.check_batch(state, action)?;
        let n = self.dims.n_agents as i64;
        let d = self.dims.mask_dim() as i64;
        let (soft_sum, used_sum, allowed_sum) = tch::no_grad(|| {
            let opts = (Kind::Double, Device::Cpu);
            let (mut soft_sum, mut used_sum) = (Tensor::zeros([n, d], opts), Tensor::zeros([n, d], opts));
            let mut allowed_sum = Tensor::zeros([n, d], opts);
            let mut start = 0;
            while start < t {
                let len = CHUNK.min(t - start);
                let x = self.inputs(&state.narrow(0, start, len), &action.narrow(0, start, len));
                let soft = self.soft_masks(&x);
                let used = self.used_entries(&soft, &x);
                soft_sum += self.to_joint(soft).sum_dim_intlist(0, false, Kind::Double);
                // 0/1 entries: their float sums over a chunk are exact.
                used_sum += self
                    .to_joint(used.sum_dim_intlist(0, true, Kind::Float))
                    .squeeze_dim(0)
                    .to_kind(Kind::Double);
                if self.dims.discrete || self.frame.is_some() {
                    let one = Tensor::ones([1, n, self.width() as i64], (Kind::Float, Device::Cpu));
                    let a = self.allow(one, &x);
                    // Entries that vary with the rows (available actions) are summed over
                    // them; entries that do not stand for every row of the chunk.
                    let a = if a.size()[0] == len {
                        a.sum_dim_intlist(0, true, Kind::Float)
                    } else {
                        a * len as f64
                    };
                    allowed_sum += self
                        .to_joint(a.expand([1, n, self.width() as i64], false))
                        .squeeze_dim(0)
                        .to_kind(Kind::Double);
                }
                start += len;
            }
            let rows = t.max(1) as f64;
            (soft_sum / rows, used_sum / rows, allowed_sum / rows)
        });
        let rows = |m: &Tensor| -> Result<Vec<Vec<f64>>, CausalError> {
            let flat = Vec::<f64>::try_from(m.reshape([-1])).map_err(|e| CausalError::Internal(e.to_string()))?;
            Ok(flat.chunks(d as usize).map(|r| r.to_vec()).collect())
        };
        let (soft, used) = (rows(&soft_sum)?, rows(&used_sum)?);
        let ds = self.dims.state_dim;
        // The entries the masks may use (for discrete actions, the mean over
        // rows of the available ones).
        let allowed = match &self.allowed {
            _ if self.dims.discrete || self.frame.is_some() => rows(&allowed_sum)?,
            Some(a) => rows(&a.view([n, d]).to_kind(Kind::Double))?,
            None => vec![vec![1.0; d as usize]; n as usize],
        };
        // Σ used / Σ allowed over the state or the action block of every agent.
        let rate = |lo: usize, hi: usize| {
            let u: f64 = used.iter().map(|r| r[lo..hi].iter().sum::<f64>()).sum();
            let a: f64 = allowed.iter().map(|r| r[lo..hi].iter().sum::<f64>()).sum();
            if a > 0.0 {
                u / a
            } else {
                0.0
            }
        };
        Ok(MaskStats {
            rho_sr: rate(0, ds),
            rho_ar: rate(ds, d as usize),
            state: soft.iter().map(|r| r[..ds].to_vec()).collect(),
            action: soft.iter().map(|r| r[ds..].to_vec()).collect(),
        })
    }

    /// 1 where the masks inference uses (from the soft masks `[B, N, D]`) keep an
    /// allowed entry: soft mask `>= h` with h clipping, any allowed entry without
    /// it (inference then uses every soft mask as it is). 0/1, `[B, N, D]`.
    fn used_entries(&self, soft: &Tensor, inp: &Inputs) -> Tensor {
        let used = if self.cfg.h_clip {
            soft.ge(self.cfg.threshold).to_kind(Kind::Float)
        } else {
            soft.ones_like()
        };
        self.allow(used, inp)
    }

    /// [`CausalModel::assign`] over many rows in chunks: `[T, N]`.
    pub fn assign_all(&self, state: &Tensor, action: &Tensor) -> Result<Tensor, CausalError> {
        let t = self.check_batch(state, action)?;
        let mut parts = Vec::new();
        let mut start = 0;
        while start < t {
            let len = CHUNK.min(t - start);
            parts.push(self.try_assign(&state.narrow(0, start, len), &action.narrow(0, start, len))?);
            start += len;
        }
        Ok(Tensor::cat(&parts, 0))
    }

    /// The individual rewards `[T, N]` (row-major) of every transition of `data`,
    /// a dataset of the task this model was fitted on: what `macca causal
    /// assign` writes and the Python package's `model.assign` returns.
    pub fn assign_dataset(&self, data: &DatasetTensors) -> Result<Vec<f32>, CausalError> {
        let r = self.assign_all(&data.state, &data.joint_action())?;
        let len = r.numel();
        let mut out = vec![0f32; len];
        r.contiguous().copy_data(&mut out, len);
        Ok(out)
    }

    /// One Adam step on a batch: `state` `[B, D_s]`, `action` `[B, D_a]` and
    /// `target` the team rewards `[B]` (supervision `team`) or the individual
    /// rewards `[B, N]` (supervision `individual`). The masks are soft
    /// (differentiable) in training. A non-finite loss leaves the parameters
    /// unchanged and returns [`CausalError::Diverged`].
    pub fn train_step(&mut self, state: &Tensor, action: &Tensor, target: &Tensor) -> Result<StepMetrics, CausalError> {
        let b = self.check_batch(state, action)?;
        self.check_target(b, target)?;
        let noise = self.step_noise(b);
        self.step_checked(b, state, action, target, noise)
    }

    /// The random numbers the next training step on a batch of `b` rows draws
    /// from libtorch's generator (the uniforms of `mask_train = "gumbel"`
    /// `[b, N, D]`, clamped to (1e-6, 1 - 1e-6)), drawn now; none where that
    /// step draws none. With [`CausalModel::train_step_with`] the step can run
    /// on another thread while this one goes on drawing in the same order.
    pub fn step_noise(&self, b: i64) -> Option<Tensor> {
        self.step_noise_shape(b)
            .map(|shape| Tensor::rand(shape, (Kind::Float, Device::Cpu)).clamp(1e-6, 1.0 - 1e-6))
    }

    fn step_noise_shape(&self, b: i64) -> Option<Vec<i64>> {
        let open_warmup = self.cfg.warmup_open && self.steps_done < self.cfg.l1_warmup;
        let has_logits = matches!(self.cfg.graph, Graph::Dynamic | Graph::Fixed);
        let (n, d) = (self.dims.n_agents as i64, self.width() as i64);
        (has_logits && !open_warmup && self.cfg.mask_train == MaskTrain::Gumbel).then(|| vec![b, n, d])
    }

    fn check_target(&self, b: i64, target: &Tensor) -> Result<(), CausalError> {
        let n = self.dims.n_agents as i64;
        let want: Vec<i64> = match self.cfg.supervision {
            Supervision::Team => vec![b],
            Supervision::Individual => vec![b, n],
        };
        if target.size() != want {
            return Err(CausalError::BadInput(format!(
                "causal model batch: expected a target of shape {want:?} (supervision '{}'), got {:?}",
                match self.cfg.supervision {
                    Supervision::Team => "team",
                    Supervision::Individual => "individual",
                },
                target.size()
            )));
        }
        Ok(())
    }

    /// [`CausalModel::train_step`] with its random numbers drawn before, by
    /// [`CausalModel::step_noise`] on a batch of the same size and at the same
    /// step; it draws nothing itself.
    pub fn train_step_with(
        &mut self,
        state: &Tensor,
        action: &Tensor,
        target: &Tensor,
        noise: Option<Tensor>,
    ) -> Result<StepMetrics, CausalError> {
        let b = self.check_batch(state, action)?;
        self.check_target(b, target)?;
        let want_noise = self.step_noise_shape(b);
        let got = noise.as_ref().map(|u| u.size());
        if got != want_noise {
            let show = |v: Option<Vec<i64>>| v.map_or("none".to_string(), |v| format!("{v:?}"));
            return Err(CausalError::BadInput(format!(
                "causal model step {}: expected noise of shape {} from step_noise, got {}",
                self.steps_done + 1,
                show(want_noise),
                show(got)
            )));
        }
        self.step_checked(b, state, action, target, noise)
    }

    /// The training step on a batch of `b` rows whose shapes and noise are checked.
    fn step_checked(
        &mut self,
        b: i64,
        state: &Tensor,
        action: &Tensor,
        target: &Tensor,
        noise: Option<Tensor>,
    ) -> Result<StepMetrics, CausalError> {
        let x = self.inputs(state, action);
        let logits = self.mask_logits(&x);
        let soft = match &logits {
            Some(l) if self.cfg.graph == Graph::Dynamic => self.allow(l.sigmoid(), &x),
            _ => self.soft_masks(&x),
        };
        let open_warmup = self.cfg.warmup_open && self.steps_done < self.cfg.l1_warmup;
        let used = match &logits {
            Some(_) if open_warmup => self.allow(Tensor::ones_like(&soft.detach()), &x),
            Some(l) => self.training_masks(l, &x, noise.as_ref()),
            None => soft.shallow_clone(),
        };
        debug_assert_eq!(used.size()[0], b);
        // Past this point only autograd's own references are needed: the
        // noise, the masks psi_r saw and (below) the soft masks and the
        // logits are let go before the backward pass (on MMM2 each is a
        // 249 MB tensor of a round's agent rows by inputs).
        drop(noise);
        let r = self.rewards(&x, &used);
        drop(used);
        let mse = match self.cfg.supervision {
            Supervision::Team => (target - r.sum_dim_intlist(1, false, Kind::Float))
                .square()
                .mean(Kind::Float),
            Supervision::Individual => (target - &r)
                .square()
                .sum_dim_intlist(1, false, Kind::Float)
                .mean(Kind::Float),
        };
        let ds = self.dims.state_dim as i64;
        let da = action_width(&self.dims, &self.cfg) as i64;
        let (reg, ms, ma) = match self.cfg.graph {
            Graph::Dynamic => {
                let s = soft.narrow(2, 0, ds);
                let a = soft.narrow(2, ds, da);
                let reg = (&soft * &self.l1_weight)
                    .sum_dim_intlist(&[1i64, 2][..], false, Kind::Float)
                    .mean(Kind::Float);
                (reg, s.mean(Kind::Float), a.mean(Kind::Float))
            }
            Graph::Fixed => {
                let m = logits.as_ref().expect("fixed").squeeze_dim(0).sigmoid();
                let m = match &self.allowed {
                    Some(a) => m * a.squeeze_dim(0),
                    None => m,
                };
                let s = m.narrow(1, 0, ds);
                let a = m.narrow(1, ds, da);
                let reg = (&m * &self.l1_weight).sum(Kind::Float);
                (reg, s.mean(Kind::Float), a.mean(Kind::Float))
            }
            Graph::Full | Graph::TrueParents => {
                let z = Tensor::zeros([], (Kind::Float, Device::Cpu));
                let s = soft.narrow(2, 0, ds).mean(Kind::Float);
                let a = soft.narrow(2, ds, da).mean(Kind::Float);
                (z, s, a)
            }
        };
        drop((soft, logits));
        // The reward term (see `RewardLoss`): the output scale was set from the
        // target's spread, so n · spread² is its variance.
        let spread = scalar(&self.r_affine.get(1));
        let variance = (self.dims.n_agents as f64 * spread * spread).max(1e-12);
        let mse_term = match self.cfg.reward_loss {
            RewardLoss::Mse => mse.shallow_clone(),
            RewardLoss::Variance => &mse / variance,
            // Floored at a millionth of the variance: a noise-free target must
            // not send the gradient to infinity.
            RewardLoss::Log => (&mse + 1e-6 * variance).log(),
        };
        let reg = &reg * self.cfg.l1_weight_at(self.steps_done + 1);
        let loss = &mse_term + &reg;
        let lv = scalar(&loss);
        let step = self.steps_done + 1;
        if !lv.is_finite() {
            return Err(CausalError::Diverged(format!(
                "causal model: non-finite loss ({lv}) at training step {step} (reward term {}, sparsity term {}); \
                 training stopped (lower lr_reward / lr_mask, or check the rewards)",
                scalar(&mse),
                scalar(&reg)
            )));
        }
        self.opt.zero_grad();
        loss.backward();
        self.opt.step();
        self.steps_done = step;
        Ok(StepMetrics {
            step,
            loss: lv,
            mse: scalar(&mse),
            reg: scalar(&reg),
            mask_state: if ds > 0 { scalar(&ms) } else { 0.0 },
            mask_action: scalar(&ma),
        })
    }

    /// Checks that this model fits a dataset with `card`; the error names both.
    pub fn check_dataset(&self, card: &Card, label: &str) -> Result<(), CausalError> {
        let d = ModelDims::of(card);
        if d != self.dims {
            return Err(CausalError::Mismatch(format!(
                "the checkpoint is for {} but dataset {label} has {}",
                self.dims.describe(),
                d.describe()
            )));
        }
        Ok(())
    }

    /// The environment id and tier of the dataset the model was built for.
    pub fn origin(&self) -> (&str, &str) {
        (&self.env, &self.tier)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::store::{SIDECAR_FILE, WEIGHTS_FILE};
    use std::path::Path;

    fn dims() -> ModelDims {
        ModelDims {
            n_agents: 3,
            state_dim: 5,
            action_dim: 6,
            agent_action_dim: 2,
            discrete: false,
        }
    }

    fn names(d: &ModelDims) -> (Vec<String>, Vec<String>) {
        (
            (0..d.state_dim).map(|k| format!("s{k}")).collect(),
            (0..d.action_dim).map(|k| format!("a{k}")).collect(),
        )
    }

    fn model(cfg: &CausalConfig) -> CausalModel {
        macca_nn::set_threads(1);
        let d = dims();
        let (s, a) = names(&d);
        CausalModel::new(d, cfg, s, a).unwrap()
    }

    /// A discrete model of 2 agents with 3 actions, states of named blocks
    /// (`ally0.*`, `ally1.*`, `enemy0.*`) for the `own-first` frame.
    fn discrete_model(cfg: &CausalConfig) -> CausalModel {
        macca_nn::set_threads(1);
        let states = ["ally0.health", "ally0.x", "ally1.health", "ally1.x", "enemy0.health"];
        let actions = ["a0", "a1", "a2"];
        let (d, s, a) = two_agents(&states, &actions, true);
        CausalModel::new(d, cfg, s, a).unwrap()
    }

    /// The dimensions and feature names of two agents with the named state
    /// features and, per agent, the named action parts (`agent{i}.{part}`).
    fn two_agents(states: &[&str], actions: &[&str], discrete: bool) -> (ModelDims, Vec<String>, Vec<String>) {
        let d = ModelDims {
            n_agents: 2,
            state_dim: states.len(),
            action_dim: 2 * actions.len(),
            agent_action_dim: actions.len(),
            discrete,
        };
        let s = states.iter().map(|x| x.to_string()).collect();
        let a = (0..2)
            .flat_map(|i| actions.iter().map(move |k| format!("agent{i}.{k}")))
            .collect();
        (d, s, a)
    }

    /// Discrete actions: every row's masks are 0 on the actions that were not
    /// available (never a cause), and the fraction of kept entries counts
    /// only the available ones; in the `own-first` frame the masks come back
    /// in the joint frame, each agent's action mask inside its own block.
    #[test]
    fn unavailable_actions_are_never_causes_and_own_first_masks_read_in_the_joint_frame() {
        // Row 0: agent 0 took action 1, action 2 unavailable; agent 1 took 0, all available.
        // Row 1: agent 0 took 0 (all available); agent 1 took 2, action 1 unavailable.
        let action =
            Tensor::from_slice(&[0.0f32, 1.0, -1.0, 1.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, -1.0, 1.0]).view([2, 6]);
        let state = Tensor::from_slice(&[0.5f32, 0.1, 0.2, 0.3, 0.9, 0.4, 0.2, 0.8, 0.1, 0.7]).view([2, 5]);
        let unavailable = action.lt(0.0).view([2, 1, 6]).expand([2, 2, 6], false);
        for inputs in [InputForm::Joint, InputForm::OwnFirst, InputForm::Shared] {
            for graph in [Graph::Dynamic, Graph::Fixed, Graph::Full] {
                let cfg = CausalConfig {
                    graph,
                    inputs,
                    ..CausalConfig::for_tier(macca_data::Tier::Expert)
                };
                let m = discrete_model(&cfg);
                let (ms, ma) = m.soft_mask_batch(&state, &action).unwrap();
                assert_eq!(ms.size(), [2, 2, 5]);
                assert_eq!(ma.size(), [2, 2, 6]);
                let on_unavailable = f64::try_from(ma.masked_select(&unavailable).abs().max()).unwrap();
                assert_eq!(on_unavailable, 0.0, "{inputs:?} {graph:?}");
                // Agent i's action mask stays in its own block (both forms: the
                // own-action prior, or the frame itself).
                for (i, other) in [(0, 1), (1, 0)] {
                    let v = f64::try_from(ma.narrow(1, i, 1).narrow(2, other * 3, 3).abs().max()).unwrap();
                    assert_eq!(v, 0.0, "{inputs:?} {graph:?}: agent {i} in agent {other}'s block");
                }
                if graph == Graph::Full {
                    // Every state entry, every available own action: 5 + 2 of 6 per agent over both rows... once each.
                    assert_eq!(f64::try_from(ms.min()).unwrap(), 1.0, "{inputs:?}");
                    let st = m.mask_stats(&state, &action).unwrap();
                    assert_eq!((st.rho_sr, st.rho_ar), (1.0, 1.0), "{inputs:?}");
                    // Agent 0's own block, rows averaged: action 2 available in one row of two.
                    assert_eq!(st.action[0][..3], [1.0, 1.0, 0.5], "{inputs:?}");
                    assert_eq!(st.action[1][3..], [1.0, 0.5, 1.0], "{inputs:?}");
                }
                let r = m.try_assign(&state, &action).unwrap();
                assert_eq!(r.size(), [2, 2]);
            }
        }
        // The own-first frame itself: agent 1 sees ally1's block first.
        let cfg = CausalConfig {
            inputs: InputForm::OwnFirst,
            ..CausalConfig::for_tier(macca_data::Tier::Expert)
        };
        let m = discrete_model(&cfg);
        let x = m.inputs(&state, &action).x;
        assert_eq!(x.size(), [2, 2, 8]);
        let v = Vec::<f32>::try_from(x.get(0).get(1).narrow(0, 0, 5)).unwrap();
        assert_eq!(v, [0.2, 0.3, 0.5, 0.1, 0.9]);
        // Names that are no agent's blocks cannot be put in an agent's frame.
        let e = CausalModel::new(dims(), &cfg, names(&dims()).0, names(&dims()).1)
            .err()
            .unwrap();
        assert!(e.to_string().contains("inputs 'own-first'"), "{e}");
    }

    /// Inputs `shared`: one function scores every agent, so exchanging two
    /// agents' blocks of the state and their actions exchanges their rewards
    /// and masks; `own-first` (an agent index among the inputs) does not.
    #[test]
    fn shared_inputs_score_every_agent_with_one_function() {
        let action =
            Tensor::from_slice(&[0.0f32, 1.0, -1.0, 1.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, -1.0, 1.0]).view([2, 6]);
        let state = Tensor::from_slice(&[0.5f32, 0.1, 0.2, 0.3, 0.9, 0.4, 0.2, 0.8, 0.1, 0.7]).view([2, 5]);
        let swap_state = Tensor::from_slice(&[2i64, 3, 0, 1, 4]);
        let swap_action = Tensor::from_slice(&[3i64, 4, 5, 0, 1, 2]);
        let (s2, a2) = (state.index_select(1, &swap_state), action.index_select(1, &swap_action));
        let agents = Tensor::from_slice(&[1i64, 0]);
        for graph in [Graph::Dynamic, Graph::Fixed, Graph::Full] {
            let gap = |inputs| {
                let cfg = CausalConfig {
                    graph,
                    inputs,
                    h_clip: false,
                    ..CausalConfig::for_tier(macca_data::Tier::Expert)
                };
                let m = discrete_model(&cfg);
                let r = m.try_assign(&state, &action).unwrap();
                let r2 = m.try_assign(&s2, &a2).unwrap();
                let (ms, _) = m.soft_mask_batch(&state, &action).unwrap();
                let (ms2, _) = m.soft_mask_batch(&s2, &a2).unwrap();
                let masks = (ms2.index_select(1, &agents).index_select(2, &swap_state) - ms)
                    .abs()
                    .max();
                let rewards = (r2.index_select(1, &agents) - r).abs().max();
                (f64::try_from(rewards).unwrap(), f64::try_from(masks).unwrap())
            };
            let (rewards, masks) = gap(InputForm::Shared);
            assert!(rewards < 1e-6 && masks < 1e-6, "{graph:?}: {rewards} {masks}");
            assert!(
                gap(InputForm::OwnFirst).0 > 1e-4,
                "{graph:?}: own-first tells the agents apart"
            );
        }
    }

    /// Continuous actions in an agent's own frame: a full graph keeps every
    /// entry an agent may use, so both density rates are 1 (they counted the
    /// allowed entries once per chunk, not once per row, before).
    #[test]
    fn own_frame_density_rates_of_a_full_graph_are_one() {
        macca_nn::set_threads(1);
        let (d, s, a) = two_agents(&["agent0.x", "agent0.y", "agent1.x", "agent1.y"], &["ax", "ay"], false);
        for inputs in [InputForm::OwnFirst, InputForm::Shared] {
            let cfg = CausalConfig {
                graph: Graph::Full,
                inputs,
                ..CausalConfig::for_tier(macca_data::Tier::Expert)
            };
            let m = CausalModel::new(d, &cfg, s.clone(), a.clone()).unwrap();
            let state = Tensor::randn([9, 4], (Kind::Float, Device::Cpu));
            let action = Tensor::randn([9, 4], (Kind::Float, Device::Cpu));
            let st = m.mask_stats(&state, &action).unwrap();
            assert_eq!((st.rho_sr, st.rho_ar), (1.0, 1.0), "{inputs:?}");
        }
    }

    fn batch(b: i64) -> (Tensor, Tensor) {
        let s = Tensor::randn([b, 5], (Kind::Float, Device::Cpu));
        let a = Tensor::randn([b, 6], (Kind::Float, Device::Cpu));
        (s, a)
    }

    #[test]
    fn assign_matches_a_per_agent_loop_with_one_hot_inputs() {
        // The plain formulation: unbounded logits, masks over the whole joint action.
        let m = model(&CausalConfig {
            max_logit: 0.0,
            own_actions: false,
            ..CausalConfig::default()
        });
        let (s, a) = batch(7);
        let r = m.assign(&s, &a);
        assert_eq!(r.size(), vec![7, 3]);
        // Reference: explicit concatenation [mask ⊙ x, one-hot i] per agent.
        let x = Tensor::cat(&[&s, &a], 1);
        let net = m.mask_net.as_ref().unwrap();
        for i in 0..3 {
            let oh = Tensor::zeros([7, 3], (Kind::Float, Device::Cpu));
            let _ = oh.narrow(1, i, 1).fill_(1.0);
            let inp = Tensor::cat(&[&x, &oh], 1);
            let mut h = inp;
            for k in 0..net.ws.len() {
                h = h.matmul(&net.ws[k]) + &net.bs[k];
                if k + 1 < net.ws.len() {
                    h = h.relu();
                }
            }
            let mask = h.sigmoid().ge(0.1).to_kind(Kind::Float);
            let mut h = Tensor::cat(&[&x * mask, oh], 1);
            let rn = &m.reward_net;
            for k in 0..rn.ws.len() {
                h = h.matmul(&rn.ws[k]) + &rn.bs[k];
                if k + 1 < rn.ws.len() {
                    h = h.relu();
                }
            }
            let diff = scalar(&(h.squeeze_dim(1) - r.select(1, i)).abs().max());
            assert!(diff < 1e-5, "agent {i}: {diff}");
        }
    }

    #[test]
    fn soft_masks_start_near_mask_init_and_full_is_ones() {
        let m = model(&CausalConfig {
            mask_init: 0.8,
            ..CausalConfig::default()
        });
        let (s, a) = batch(64);
        let (ms, ma) = m.soft_mask_batch(&s, &a).unwrap();
        assert_eq!(ms.size(), vec![64, 3, 5]);
        assert_eq!(ma.size(), vec![64, 3, 6]);
        let mean = scalar(&ms.mean(Kind::Float));
        assert!((mean - 0.8).abs() < 0.05, "{mean}");
        let f = model(&CausalConfig {
            graph: Graph::Full,
            ..CausalConfig::default()
        });
        let (ms, _) = f.soft_mask_batch(&s, &a).unwrap();
        assert_eq!(scalar(&ms.min()), 1.0);
    }

    /// The open warm-up: psi_r trains on every allowed edge, psi_g stays as it
    /// was and no sparsity term is paid; after it, the masks train.
    #[test]
    fn open_warm_up_trains_psi_r_alone_then_the_masks() {
        let cfg = CausalConfig {
            warmup_open: true,
            l1_warmup: 3,
            ..CausalConfig::default()
        };
        let mut m = model(&cfg);
        let (s, a) = batch(128);
        let target = s.select(1, 0) * 2.0 + a.select(1, 3);
        let (ms0, ma0) = m.soft_mask_batch(&s, &a).unwrap();
        let r0 = m.assign(&s, &a);
        for step in 1..=3 {
            let st = m.train_step(&s, &a, &target).unwrap();
            assert_eq!((st.step, st.reg), (step, 0.0));
        }
        let (ms1, ma1) = m.soft_mask_batch(&s, &a).unwrap();
        assert_eq!(scalar(&(&ms1 - &ms0).abs().max()), 0.0);
        assert_eq!(scalar(&(&ma1 - &ma0).abs().max()), 0.0);
        assert!(scalar(&(m.assign(&s, &a) - r0).abs().max()) > 0.0, "psi_r trained");
        let st = m.train_step(&s, &a, &target).unwrap();
        assert!(st.reg > 0.0);
        let (ms2, _) = m.soft_mask_batch(&s, &a).unwrap();
        assert!(
            scalar(&(&ms2 - &ms1).abs().max()) > 0.0,
            "psi_g trains after the warm-up"
        );
    }

    #[test]
    fn train_step_reduces_the_loss_and_non_finite_stops() {
        for graph in [Graph::Dynamic, Graph::Fixed, Graph::Full] {
            // The paper's settings: the sparsity term from the first step.
            let mut m = model(&CausalConfig {
                graph,
                ..CausalConfig::paper(macca_data::Tier::Expert)
            });
            let (s, a) = batch(256);
            let target = s.select(1, 0) * 2.0 + a.select(1, 3);
            let first = m.train_step(&s, &a, &target).unwrap();
            let mut last = first;
            for _ in 0..60 {
                last = m.train_step(&s, &a, &target).unwrap();
            }
            assert!(last.mse < 0.5 * first.mse, "{graph:?}: {} -> {}", first.mse, last.mse);
            assert_eq!(last.step, 61);
            if graph == Graph::Full {
                assert_eq!(last.reg, 0.0);
            } else {
                assert!(last.reg > 0.0);
            }
            let bad = target.copy();
            let _ = bad.narrow(0, 0, 1).fill_(f64::NAN);
            let before = m.assign(&s, &a);
            let e = m.train_step(&s, &a, &bad).unwrap_err();
            assert!(
                matches!(e, CausalError::Diverged(_)) && e.to_string().contains("non-finite"),
                "{e}"
            );
            let after = m.assign(&s, &a);
            assert_eq!(scalar(&(before - after).abs().max()), 0.0, "parameters unchanged");
        }
    }

    #[test]
    fn a_step_takes_exactly_the_noise_step_noise_draws() {
        let mut m = model(&CausalConfig {
            l1_warmup: 2,
            ..CausalConfig::paper(macca_data::Tier::Expert)
        });
        let mut open = model(&CausalConfig {
            l1_warmup: 2,
            warmup_open: true,
            ..CausalConfig::paper(macca_data::Tier::Expert)
        });
        let (s, a) = batch(16);
        let t = s.select(1, 0);
        assert_eq!(m.step_noise(16).map(|u| u.size()), Some(vec![16, 3, 11]));
        // Open warm-up steps draw none; the Gumbel steps after them do.
        assert!(open.step_noise(16).is_none());
        open.train_step_with(&s, &a, &t, None).unwrap();
        open.train_step_with(&s, &a, &t, None).unwrap();
        assert!(open.step_noise(16).is_some());
        let before = m.assign(&s, &a);
        for wrong in [None, Some(Tensor::rand([8, 3, 11], (Kind::Float, Device::Cpu)))] {
            let e = m.train_step_with(&s, &a, &t, wrong).unwrap_err();
            assert!(
                matches!(e, CausalError::BadInput(_)) && e.to_string().contains("expected noise of shape [16, 3, 11]"),
                "{e}"
            );
        }
        assert_eq!(
            scalar(&(before - m.assign(&s, &a)).abs().max()),
            0.0,
            "parameters unchanged"
        );
        let u = m.step_noise(16);
        assert_eq!(m.train_step_with(&s, &a, &t, u).unwrap().step, 1);
    }

    #[test]
    fn slices_and_shape_errors() {
        let m = model(&CausalConfig::default());
        let (s, a) = batch(4);
        let mut sv = vec![0f32; 20];
        let mut av = vec![0f32; 24];
        s.contiguous().copy_data(&mut sv, 20);
        a.contiguous().copy_data(&mut av, 24);
        let r = m.assign_slices(&sv, &av).unwrap();
        let mut want = vec![0f32; 12];
        m.assign(&s, &a).contiguous().copy_data(&mut want, 12);
        assert_eq!(r, want);
        assert!(m.assign_slices(&sv[..19], &av).is_err());
        let wrong = Tensor::zeros([4, 4], (Kind::Float, Device::Cpu));
        assert!(m.try_assign(&wrong, &a).is_err());
    }

    #[test]
    fn save_load_round_trip_and_mismatch() {
        let m = model(&CausalConfig {
            graph: Graph::Fixed,
            ..CausalConfig::default()
        });
        let dir = std::env::temp_dir().join(format!("macca-causal-model-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        m.save(&dir).unwrap();
        let l = CausalModel::load(&dir).unwrap();
        let (s, a) = batch(9);
        assert_eq!(scalar(&(m.assign(&s, &a) - l.assign(&s, &a)).abs().max()), 0.0);
        assert_eq!(l.cfg.graph, Graph::Fixed);
        // Weights from another save than the sidecar's (a kill between the renames).
        let other = model(&CausalConfig {
            graph: Graph::Fixed,
            seed: 1,
            ..CausalConfig::default()
        });
        let dir2 = dir.with_extension("other");
        std::fs::create_dir_all(&dir2).unwrap();
        other.save(&dir2).unwrap();
        let kept = std::fs::read(dir.join(WEIGHTS_FILE)).unwrap();
        std::fs::copy(dir2.join(WEIGHTS_FILE), dir.join(WEIGHTS_FILE)).unwrap();
        let e = CausalModel::load(&dir).err().unwrap();
        assert!(
            matches!(e, CausalError::Mismatch(_)) && e.to_string().contains("interrupted while saving"),
            "{e}"
        );
        std::fs::write(dir.join(WEIGHTS_FILE), kept).unwrap();
        std::fs::remove_dir_all(&dir2).unwrap();
        // A sidecar claiming other sizes than the weights: one-line mismatch.
        let text = std::fs::read_to_string(dir.join(SIDECAR_FILE)).unwrap();
        let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
        v["dims"]["state_dim"] = 4.into();
        v["state_features"] = serde_json::json!(["a", "b", "c", "d"]);
        std::fs::write(dir.join(SIDECAR_FILE), v.to_string()).unwrap();
        let e = CausalModel::load(&dir).err().unwrap();
        assert!(matches!(e, CausalError::Mismatch(_)), "{e}");
        assert!(!e.to_string().contains('\n'), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// `state` / `restore_state` carry a trained model, Adam's moments and the step
    /// count: the restored model's next step equals the original's; a missing or
    /// mis-shaped tensor is a one-line mismatch naming it.
    #[test]
    fn state_restores_training_exactly() {
        let cfg = CausalConfig::default();
        let mut a = model(&cfg);
        let (s, x) = batch(16);
        let t = Tensor::randn([16], (Kind::Float, Device::Cpu));
        for _ in 0..3 {
            a.train_step(&s, &x, &t).unwrap();
        }
        let saved: std::collections::HashMap<String, Tensor> =
            a.state("causal").into_iter().map(|(k, v)| (k, v.copy())).collect();
        let ck = |m: &std::collections::HashMap<String, Tensor>| {
            let m = m.iter().map(|(k, v)| (k.clone(), v.shallow_clone())).collect();
            Checkpoint::from_tensors(Path::new("ck.safetensors"), m)
        };
        let mut b = model(&cfg);
        b.restore_state("causal", &ck(&saved)).unwrap();
        assert_eq!(b.steps_done(), 3);
        // (The same draws for both: the Gumbel masks sample from libtorch's generator.)
        tch::manual_seed(7);
        let ma = a.train_step(&s, &x, &t).unwrap();
        tch::manual_seed(7);
        let mb = b.train_step(&s, &x, &t).unwrap();
        assert_eq!((ma.loss, ma.step), (mb.loss, mb.step));
        assert_eq!(scalar(&(a.assign(&s, &x) - b.assign(&s, &x)).abs().max()), 0.0);
        let mut missing = saved;
        let name = missing.keys().find(|k| k.contains("adam.m")).unwrap().clone();
        missing.remove(&name);
        let e = b.restore_state("causal", &ck(&missing)).unwrap_err();
        assert!(
            matches!(e, CausalError::Mismatch(_))
                && e.to_string() == format!("ck.safetensors: tensor '{name}' missing"),
            "{e}"
        );
        // (A shape no tensor of the model has: some moments are one-element.)
        missing.insert(name.clone(), Tensor::zeros([3, 1, 7], (Kind::Float, Device::Cpu)));
        let e = b.restore_state("causal", &ck(&missing)).unwrap_err();
        assert!(e.to_string().contains("has shape [3, 1, 7]"), "{e}");
    }

    #[test]
    fn sparsity_weights_shrink_with_the_dataset_at_the_lasso_rate() {
        macca_nn::set_threads(1);
        let data =
            crate::DatasetTensors::new(crate::synth(crate::SynthTask::Linear, 2000, 1, crate::SYNTH_NOISE).unwrap());
        let prepared = Prepared::new(&data).unwrap();
        let base = CausalConfig {
            lambda1: 0.01,
            lambda2: 0.03,
            lambda_rows: 0,
            ..CausalConfig::default()
        };
        let weights = |cfg: &CausalConfig| -> Vec<f32> {
            let m = CausalModel::for_dataset(&data.card, &prepared, cfg).unwrap();
            Vec::<f32>::try_from(m.l1_weight.flatten(0, -1)).unwrap()
        };
        let at_50k = CausalConfig {
            lambda_rows: 50_000,
            ..base.clone()
        };
        let (plain, scaled) = (weights(&base), weights(&at_50k));
        // 2,000 rows against 50,000: sqrt(25) = 5 times the weights.
        assert_eq!(base.lambda_factor(2000), 1.0);
        assert_eq!(at_50k.lambda_factor(2000), 5.0);
        let ds = data.card.joint_state_dim();
        let d = plain.len() / data.card.n_agents;
        for (k, (&p, &s)) in plain.iter().zip(&scaled).enumerate() {
            let want = if k % d < ds { 0.01f32 } else { 0.03 };
            assert!((p - want).abs() < 1e-9, "entry {k}: {p}");
            assert!((s - 5.0 * want).abs() < 1e-7, "entry {k}: {s}");
        }
        // Pricing the other agents' observations: in the joint frame, agent i's
        // entries over block j != i; in the agent's own frame, every entry after
        // its own block (which comes first there).
        let o = data.card.obs_dims[0];
        for inputs in [InputForm::Joint, InputForm::OwnFirst, InputForm::Shared] {
            let w = weights(&CausalConfig {
                inputs,
                other_obs_scale: 4.0,
                ..base.clone()
            });
            let d = w.len() / data.card.n_agents;
            for (k, &v) in w.iter().enumerate() {
                let (i, j) = (k / d, k % d);
                let own = match inputs {
                    InputForm::Joint => j / o == i,
                    _ => j < o,
                };
                let want = match () {
                    _ if j >= ds => 0.03f32,
                    _ if own => 0.01,
                    _ => 0.04,
                };
                assert!((v - want).abs() < 1e-9, "{inputs:?} agent {i} entry {j}: {v}");
            }
        }
    }
}
