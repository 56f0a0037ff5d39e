//! Online MATD3, the behaviour-policy trainer (as OMAR produced its data, after
//! MADDPG-PyTorch): per-agent deterministic tanh actors on their own observation;
//! per-agent twin critics Q_i(s, a_1..a_N) on the joint observation and joint
//! action (centralised: this reaches expert behaviour reliably in the particle
//! worlds), trained on the agent's individual reward.
//!
//! For every agent i at once (agents batched):
//!   y_i = r_i + γ min_k Q'_{i,k}(s', ã'),  ã'_j = clip(π'_j(o'_j) + clip(ε, ±c), ±1)
//!   L_Q = Σ_k (Q_{i,k}(s, a) − y_i)²
//!   L_π = −Q_{i,1}(s, a_{−i}, π_i(o_i)) + 1e-3 π_i(o_i)²   (every `policy_delay` rounds)
//! with Adam, gradient-norm clipping per agent network, and soft target updates.
//! The particle worlds never terminate (episodes are truncated at 25 steps), so
//! the bootstrap is never cut.
//!
//! Cadence: one update round (every agent once, batch 1024) per
//! `steps_per_update` transitions collected, as in MADDPG-PyTorch.

use macca_envs::{BatchEnv, Rng, Scenario};
use macca_nn::actors::Actors;
use macca_nn::nets::{clip_grad_norm_per_group, hard_update, soft_update, GroupMlp};
use serde::{Deserialize, Serialize};
use tch::{nn, nn::OptimizerConfig, Device, Kind, Tensor};

use crate::policy::evaluate;
use crate::BehaviourError;

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Matd3Config {
    pub hidden: usize,
    pub lr: f64,
    pub batch: usize,
    pub gamma: f64,
    pub tau: f64,
    pub explore_noise: f32,
    pub target_noise: f64,
    pub target_noise_clip: f64,
    pub policy_delay: usize,
    pub grad_clip: f64,
    pub buffer: usize,
    pub steps_per_update: usize,
    /// Environments stepped in parallel while collecting.
    pub n_envs: usize,
    /// Transitions to collect in total.
    pub transitions: usize,
    /// Evaluate (and keep a checkpoint) every this many transitions.
    pub eval_every: usize,
    pub eval_episodes: usize,
    /// Transitions of uniform random actions before the policy acts.
    pub warmup: usize,
    pub seed: u64,
    /// Input BatchNorm on actors and critics (MADDPG-PyTorch's `norm_in`).
    pub input_norm: bool,
    /// When predators and prey train together: freeze the prey (the last agent)
    /// once this many transitions are collected; from then on it acts
    /// deterministically and only the predators learn. `None`: never.
    #[serde(default)]
    pub prey_freeze_at: Option<usize>,
}

impl Default for Matd3Config {
    fn default() -> Self {
        Matd3Config {
            hidden: 64,
            lr: 0.01,
            batch: 1024,
            gamma: 0.95,
            tau: 0.01,
            explore_noise: 0.1,
            target_noise: 0.2,
            target_noise_clip: 0.5,
            policy_delay: 2,
            grad_clip: 0.5,
            buffer: 1_000_000,
            steps_per_update: 100,
            n_envs: 100,
            transitions: 1_000_000,
            eval_every: 25_000,
            eval_episodes: 100,
            warmup: 25_000,
            seed: 0,
            input_norm: false,
            prey_freeze_at: None,
        }
    }
}

/// The replay buffer: preallocated tensors, filled in collection order.
pub struct Replay {
    pub obs: Tensor,
    pub actions: Tensor,
    /// The rewards the agents are trained on.
    pub rewards: Tensor,
    pub team: Tensor,
    pub next_obs: Tensor,
    /// In `pp-credit` and `world-credit`: every agent's own reward (the
    /// simulator's individual rewards), beside the base's rewards in `rewards`.
    pub own: Option<Tensor>,
    pub len: i64,
    cap: i64,
}

impl Replay {
    fn new(cap: usize, n: usize, o: usize, own: bool) -> Self {
        let (cap, n, o) = (cap as i64, n as i64, o as i64);
        let opts = (Kind::Float, Device::Cpu);
        Replay {
            obs: Tensor::zeros([cap, n, o], opts),
            actions: Tensor::zeros([cap, n, 2], opts),
            rewards: Tensor::zeros([cap, n], opts),
            team: Tensor::zeros([cap], opts),
            next_obs: Tensor::zeros([cap, n, o], opts),
            own: own.then(|| Tensor::zeros([cap, n], opts)),
            len: 0,
            cap,
        }
    }

    #[allow(clippy::too_many_arguments)]
    fn push(
        &mut self,
        obs: &[f32],
        actions: &[f32],
        rewards: &[f32],
        team: &[f32],
        next_obs: &[f32],
        own: Option<&[f32]>,
        b: i64,
    ) {
        if self.len + b > self.cap {
            return; // full: keep the first `cap` transitions (the run is sized to fit)
        }
        let (n, o) = (self.obs.size()[1], self.obs.size()[2]);
        tch::no_grad(|| {
            self.obs
                .narrow(0, self.len, b)
                .copy_(&Tensor::from_slice(obs).view([b, n, o]));
            self.actions
                .narrow(0, self.len, b)
                .copy_(&Tensor::from_slice(actions).view([b, n, 2]));
            self.rewards
                .narrow(0, self.len, b)
                .copy_(&Tensor::from_slice(rewards).view([b, n]));
            self.team.narrow(0, self.len, b).copy_(&Tensor::from_slice(team));
            self.next_obs
                .narrow(0, self.len, b)
                .copy_(&Tensor::from_slice(next_obs).view([b, n, o]));
            if let (Some(dst), Some(src)) = (&mut self.own, own) {
                dst.narrow(0, self.len, b).copy_(&Tensor::from_slice(src).view([b, n]));
            }
        });
        self.len += b;
    }
}

/// One evaluation point of the training run.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct EvalPoint {
    pub transitions: usize,
    pub update_rounds: usize,
    /// Mean evaluation-metric return of the deterministic policy.
    pub ret: f64,
    /// Per-agent mean returns (individual rewards), for every trained agent.
    pub agent_returns: Vec<f64>,
}

/// Everything a training run leaves behind.
pub struct Trained {
    pub config: Matd3Config,
    /// Actor snapshots: index 0 is the initial (random) network, then one per evaluation.
    pub snapshots: Vec<Actors>,
    pub curve: Vec<EvalPoint>,
    pub replay: Replay,
    /// Environments collected in parallel: the replay holds `[round, step, env]` order.
    pub n_envs: usize,
}

struct Learner {
    cfg: Matd3Config,
    n: i64,
    o: i64,
    actors: Actors,
    target_actors: Actors,
    critics_vs: nn::VarStore,
    critics: GroupMlp,
    target_critics_vs: nn::VarStore,
    target_critics: GroupMlp,
    actor_opt: nn::Optimizer,
    critic_opt: nn::Optimizer,
    /// `[n, 1, n, 1]` one-hot selector of each agent's own action slot.
    own_slot: Tensor,
    rounds: usize,
}

impl Learner {
    fn new(cfg: &Matd3Config, n: usize, o: usize) -> Result<Self, BehaviourError> {
        let actors = Actors::new(n, o, 2, cfg.hidden, cfg.input_norm);
        let target_actors = actors.duplicate();
        let d = (n * o + n * 2) as i64;
        let h = cfg.hidden as i64;
        let critics_vs = nn::VarStore::new(Device::Cpu);
        // Twin-major groups: i is Q_{i,1}, n + i is Q_{i,2}.
        let mlp = |p: &nn::Path| {
            if cfg.input_norm {
                GroupMlp::with_input_norm(p, 2 * n as i64, &[d, h, h, 1])
            } else {
                GroupMlp::new(p, 2 * n as i64, &[d, h, h, 1])
            }
        };
        let critics = mlp(&critics_vs.root().sub("critic"));
        let target_critics_vs = nn::VarStore::new(Device::Cpu);
        let target_critics = mlp(&target_critics_vs.root().sub("critic"));
        hard_update(&target_critics, &critics);
        let opt_err = |e: tch::TchError| BehaviourError::Internal(format!("optimizer: {e}"));
        let actor_opt = nn::Adam::default().build(&actors.vs, cfg.lr).map_err(opt_err)?;
        let critic_opt = nn::Adam::default().build(&critics_vs, cfg.lr).map_err(opt_err)?;
        let own_slot = Tensor::eye(n as i64, (Kind::Float, Device::Cpu)).view([n as i64, 1, n as i64, 1]);
        Ok(Learner {
            cfg: cfg.clone(),
            n: n as i64,
            o: o as i64,
            actors,
            target_actors,
            critics_vs,
            critics,
            target_critics_vs,
            target_critics,
            actor_opt,
            critic_opt,
            own_slot,
            rounds: 0,
        })
    }

    /// `[G, B, D]` critic input from the joint observation `[B, n*o]` and joint
    /// actions `[G, B, n*2]`.
    fn critic_in(s: &Tensor, a: &Tensor) -> Tensor {
        let g = a.size()[0];
        Tensor::cat(&[s.unsqueeze(0).expand([g, -1, -1], false), a.shallow_clone()], 2)
    }

    fn update(&mut self, replay: &Replay) -> (f64, f64) {
        let (n, o, bsz) = (self.n, self.o, self.cfg.batch as i64);
        let idx = Tensor::randint(replay.len, [bsz], (Kind::Int64, Device::Cpu));
        let obs = replay.obs.index_select(0, &idx); // [B, n, o]
        let act = replay.actions.index_select(0, &idx); // [B, n, 2]
        let rew = replay.rewards.index_select(0, &idx).transpose(0, 1); // [n, B]
        let obs2 = replay.next_obs.index_select(0, &idx);
        let s = obs.reshape([bsz, n * o]);
        let s2 = obs2.reshape([bsz, n * o]);
        let y = tch::no_grad(|| {
            let a2 = self.target_actors.forward(&obs2.transpose(0, 1).contiguous()); // [n, B, 2]
            let eps = (a2.randn_like() * self.cfg.target_noise)
                .clamp(-self.cfg.target_noise_clip, self.cfg.target_noise_clip);
            let a2 = (a2 + eps).clamp(-1.0, 1.0).transpose(0, 1).reshape([1, bsz, n * 2]);
            let q2 = self
                .target_critics
                .forward(&Self::critic_in(&s2, &a2.expand([2 * n, bsz, n * 2], false)));
            let q2 = q2.view([2, n, bsz]).min_dim(0, false).0; // [n, B]
            rew + q2 * self.cfg.gamma
        });
        let a_joint = act.reshape([1, bsz, n * 2]).expand([2 * n, bsz, n * 2], false);
        let q = self.critics.forward(&Self::critic_in(&s, &a_joint)).view([2, n, bsz]);
        let critic_loss = (q - y.unsqueeze(0))
            .square()
            .mean_dim(2, false, Kind::Float)
            .sum(Kind::Float);
        self.critic_opt.zero_grad();
        critic_loss.backward();
        clip_grad_norm_per_group(&self.critics.params(), n, self.cfg.grad_clip);
        self.critic_opt.step();
        let critic_loss = f64::try_from(&critic_loss).unwrap_or(f64::NAN) / n as f64;

        let mut actor_loss_v = f64::NAN;
        if self.rounds.is_multiple_of(self.cfg.policy_delay) {
            let pi = self.actors.forward(&obs.transpose(0, 1).contiguous()); // [n, B, 2]
                                                                             // Row i: the data's joint action with agent i's slot replaced by π_i(o_i).
            let data = act.view([1, bsz, n, 2]);
            let others: Tensor = self.own_slot.ones_like() - &self.own_slot;
            let joint: Tensor = &data * others + pi.unsqueeze(2) * &self.own_slot; // [n, B, n, 2]
            let joint = joint.view([n, bsz, n * 2]);
            let q1 = self
                .critics
                .forward_range(&Self::critic_in(&s, &joint), 0, n)
                .view([n, bsz]);
            let actor_loss = -q1.mean_dim(1, false, Kind::Float).sum(Kind::Float)
                + pi.square()
                    .mean_dim(&[1i64, 2][..], false, Kind::Float)
                    .sum(Kind::Float)
                    * 1e-3;
            self.actor_opt.zero_grad();
            actor_loss.backward();
            clip_grad_norm_per_group(&self.actors.net.params(), n, self.cfg.grad_clip);
            self.actor_opt.step();
            actor_loss_v = f64::try_from(&actor_loss).unwrap_or(f64::NAN) / n as f64;
            soft_update(&self.target_actors.net, &self.actors.net, self.cfg.tau);
            soft_update(&self.target_critics, &self.critics, self.cfg.tau);
        }
        self.rounds += 1;
        (critic_loss, actor_loss_v)
    }
}

/// Seconds per update round on a replay of random data (`macca bench`).
pub fn bench_update(n: usize, o: usize, rounds: usize, cfg: &Matd3Config) -> Result<f64, BehaviourError> {
    let mut learner = Learner::new(cfg, n, o)?;
    let t = 20_000usize;
    let mut replay = Replay::new(t, n, o, false);
    let mut rng = Rng::new(1, 1);
    let mut draw = |k: usize| (0..k).map(|_| rng.uniform_f32(-1.0, 1.0)).collect::<Vec<f32>>();
    let (ob, ac, rw, tm, nx) = (draw(t * n * o), draw(t * n * 2), draw(t * n), draw(t), draw(t * n * o));
    replay.push(&ob, &ac, &rw, &tm, &nx, None, t as i64);
    for _ in 0..5 {
        learner.update(&replay);
    }
    let start = std::time::Instant::now();
    for _ in 0..rounds {
        learner.update(&replay);
    }
    Ok(start.elapsed().as_secs_f64() / rounds as f64)
}

/// Progress reports of a training run.
pub trait Progress {
    fn transitions(&mut self, done: usize, total: usize);
    fn eval(&mut self, point: &EvalPoint);
}

/// Trains behaviour policies for every agent the environment exposes (build the
/// env with [`BatchEnv::control_all`] to train predators and prey together).
/// libtorch's random generator is global to the process, so the numbers are
/// reproducible for one training at a time per process (and a fixed thread count).
///
/// (Build the
/// env with [`BatchEnv::control_all`] to train predators and prey together).
/// `until` stops early once this many transitions are collected (used to
/// regenerate a Medium-Replay buffer deterministically).
pub fn train(
    scenario: &Scenario,
    control_all: bool,
    cfg: &Matd3Config,
    until: Option<usize>,
    progress: &mut dyn Progress,
) -> Result<Trained, BehaviourError> {
    if cfg.n_envs == 0 || cfg.transitions < cfg.n_envs || cfg.batch == 0 || cfg.steps_per_update == 0 {
        return Err(BehaviourError::BadInput(format!(
            "behaviour config: need n_envs >= 1, transitions >= n_envs, batch >= 1, steps_per_update >= 1 (got {cfg:?})"
        )));
    }
    tch::manual_seed(cfg.seed as i64);
    let mut env = BatchEnv::new(scenario.clone(), cfg.n_envs, cfg.seed)?;
    let mut eval_env = BatchEnv::new(scenario.clone(), cfg.eval_episodes.max(1), cfg.seed ^ 0xE7A1)?;
    if control_all {
        env = env.control_all();
        eval_env = eval_env.control_all();
    }
    let (n, o, b) = (env.n_controlled(), env.obs_dim(), cfg.n_envs);
    let total = until.unwrap_or(cfg.transitions).min(cfg.transitions);
    let mut learner = Learner::new(cfg, n, o)?;
    // The credit variants train exactly as their base: every predator on the team
    // reward (the base's shared predator reward, bit for bit), the prey on its own.
    let credit = scenario.env_id().is_credit();
    let n_pred = scenario.n_controlled();
    let mut train_rew = vec![0.0f32; if credit { b * n } else { 0 }];
    let mut replay = Replay::new(cfg.buffer.min(cfg.transitions), n, o, credit);
    let mut rng = Rng::new(cfg.seed, 0xB1A5);
    let snap = |a: &Actors| a.duplicate();
    let mut snapshots = vec![snap(&learner.actors)];
    let (r0, ar0) = evaluate(&mut eval_env, &learner.actors, cfg.seed)?;
    let mut curve = vec![EvalPoint {
        transitions: 0,
        update_rounds: 0,
        ret: r0,
        agent_returns: ar0,
    }];
    progress.eval(&curve[0]);
    let mut act = vec![0.0f32; b * n * 2];
    let mut obs = vec![0.0f32; b * n * o];
    let (mut done, mut next_update, mut next_eval) = (0usize, cfg.steps_per_update, cfg.eval_every);
    let prey = n as i64 - 1;
    let mut frozen_prey: Option<Actors> = None;
    while done < total {
        if control_all && frozen_prey.is_none() && cfg.prey_freeze_at.is_some_and(|f| done >= f) {
            frozen_prey = Some(learner.actors.select(&[prey]));
        }
        obs.copy_from_slice(env.obs());
        if done < cfg.warmup {
            for v in act.iter_mut() {
                *v = rng.uniform_f32(-1.0, 1.0);
            }
            if let Some(f) = &frozen_prey {
                let mut own = vec![0.0f32; b * 2];
                let prey_obs: Vec<f32> = obs.chunks(o).skip(n - 1).step_by(n).flatten().copied().collect();
                f.act_into(&prey_obs, b, &mut own);
                for e in 0..b {
                    act[(e * n + n - 1) * 2..(e * n + n) * 2].copy_from_slice(&own[e * 2..e * 2 + 2]);
                }
            }
        } else {
            learner.actors.act_into(&obs, b, &mut act);
            for (k, v) in act.iter_mut().enumerate() {
                // A frozen prey acts deterministically, as in evaluation and collection.
                if frozen_prey.is_some() && (k / 2) % n == n - 1 {
                    continue;
                }
                *v = (*v + cfg.explore_noise * rng.normal() as f32).clamp(-1.0, 1.0);
            }
        }
        env.step(&act)?;
        let (rewards, own) = if credit {
            train_rew.copy_from_slice(env.rewards());
            for (e, &team) in env.team_rewards().iter().enumerate() {
                train_rew[e * n..e * n + n_pred].fill(team);
            }
            (&train_rew[..], Some(env.rewards()))
        } else {
            (env.rewards(), None)
        };
        replay.push(&obs, &act, rewards, env.team_rewards(), env.next_obs(), own, b as i64);
        done += b;
        while done >= next_update {
            if replay.len >= cfg.batch as i64 {
                let (cl, _) = learner.update(&replay);
                if let Some(f) = &frozen_prey {
                    learner.actors.put(prey, f);
                    learner.target_actors.put(prey, f);
                }
                if !cl.is_finite() {
                    return Err(BehaviourError::Diverged(format!(
                        "behaviour training diverged at {done} transitions (critic loss {cl})"
                    )));
                }
            }
            next_update += cfg.steps_per_update;
        }
        if done >= next_eval || done >= total {
            let (r, ar) = evaluate(&mut eval_env, &learner.actors, cfg.seed)?;
            let p = EvalPoint {
                transitions: done,
                update_rounds: learner.rounds,
                ret: r,
                agent_returns: ar,
            };
            progress.eval(&p);
            curve.push(p);
            snapshots.push(snap(&learner.actors));
            next_eval += cfg.eval_every;
        }
        progress.transitions(done, total);
    }
    let _ = (&learner.critics_vs, &learner.target_critics_vs);
    Ok(Trained {
        config: cfg.clone(),
        snapshots,
        curve,
        replay,
        n_envs: b,
    })
}
