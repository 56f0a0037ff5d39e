//! Many environments stepped at once ([`BatchEnv`]) and one environment in
//! float64 ([`SingleEnv`]), through the same physics and scenario code.
//!
//! Buffers are laid out `[env, agent, feature]`, allocated once, and never
//! reallocated by `step`. Each environment owns its random stream, so results
//! depend on the seed alone, not on the thread count.

use crate::core::{self, State, StateMut};
use crate::rng::Rng;
use crate::scenarios::{dispatch, Rules, Scenario, EPISODE_LENGTH};
use crate::EnvError;

/// A policy the environment runs itself, for the agents the caller does not
/// control (the prey of `pp` and `world`).
pub trait AgentPolicy: Send {
    /// `obs` is `[n_envs, n_agents, obs_dim]` (zero-padded); write actions in
    /// [-1, 1] to `out`, `[n_envs, n_agents, 2]`.
    fn act(&mut self, obs: &[f32], n_envs: usize, n_agents: usize, obs_dim: usize, out: &mut [f32]);
    /// One line saying what the policy is (for dataset cards).
    fn describe(&self) -> String;
    /// Restarts the policy's random stream from `seed` (with the environment's
    /// reset, so that an episode depends only on its seed); deterministic
    /// policies keep the default, which does nothing.
    fn reseed(&mut self, _seed: u64) {}
}

/// Uniform random actions in [-1, 1], from its own seeded stream.
pub struct RandomPolicy {
    rng: Rng,
}

impl RandomPolicy {
    pub fn new(seed: u64) -> Self {
        RandomPolicy {
            rng: Rng::new(seed, 0x005E_ED0F_9EE7),
        }
    }
}

impl AgentPolicy for RandomPolicy {
    fn act(&mut self, _obs: &[f32], _n: usize, _a: usize, _d: usize, out: &mut [f32]) {
        for v in out.iter_mut() {
            *v = self.rng.uniform_f32(-1.0, 1.0);
        }
    }
    fn describe(&self) -> String {
        "uniform random actions in [-1, 1]".into()
    }
    fn reseed(&mut self, seed: u64) {
        *self = RandomPolicy::new(seed);
    }
}

/// Always the zero action.
pub struct ZeroPolicy;

impl AgentPolicy for ZeroPolicy {
    fn act(&mut self, _obs: &[f32], _n: usize, _a: usize, _d: usize, out: &mut [f32]) {
        out.fill(0.0);
    }
    fn describe(&self) -> String {
        "zero actions".into()
    }
}

/// The per-environment slices of every buffer, for a contiguous range of environments.
struct Chunk<'a> {
    px: &'a mut [f64],
    py: &'a mut [f64],
    vx: &'a mut [f64],
    vy: &'a mut [f64],
    t: &'a mut [u32],
    rngs: &'a mut [Rng],
    obs: &'a mut [f32],
    next_obs: &'a mut [f32],
    env_obs: &'a mut [f32],
    rewards: &'a mut [f32],
    team: &'a mut [f32],
    done: &'a mut [u8],
    actions: &'a [f32],
}

/// Sizes shared by every chunk.
#[derive(Clone, Copy)]
struct Dims {
    n_ent: usize,
    n_all: usize,
    n_ctrl: usize,
    obs_dim: usize,
    env_obs_dim: usize,
    auto_reset: bool,
}

impl<'a> Chunk<'a> {
    fn len(&self) -> usize {
        self.t.len()
    }

    fn split_at(self, k: usize, d: &Dims) -> (Chunk<'a>, Chunk<'a>) {
        let n_env = d.n_all - d.n_ctrl;
        let (px0, px1) = self.px.split_at_mut(k * d.n_ent);
        let (py0, py1) = self.py.split_at_mut(k * d.n_ent);
        let (vx0, vx1) = self.vx.split_at_mut(k * d.n_ent);
        let (vy0, vy1) = self.vy.split_at_mut(k * d.n_ent);
        let (t0, t1) = self.t.split_at_mut(k);
        let (r0, r1) = self.rngs.split_at_mut(k);
        let (o0, o1) = self.obs.split_at_mut(k * d.n_ctrl * d.obs_dim);
        let (n0, n1) = self.next_obs.split_at_mut(k * d.n_ctrl * d.obs_dim);
        let (e0, e1) = self.env_obs.split_at_mut(k * n_env * d.env_obs_dim);
        let (w0, w1) = self.rewards.split_at_mut(k * d.n_ctrl);
        let (m0, m1) = self.team.split_at_mut(k);
        let (d0, d1) = self.done.split_at_mut(k);
        let (a0, a1) = self.actions.split_at(k * d.n_all * 2);
        (
            Chunk {
                px: px0,
                py: py0,
                vx: vx0,
                vy: vy0,
                t: t0,
                rngs: r0,
                obs: o0,
                next_obs: n0,
                env_obs: e0,
                rewards: w0,
                team: m0,
                done: d0,
                actions: a0,
            },
            Chunk {
                px: px1,
                py: py1,
                vx: vx1,
                vy: vy1,
                t: t1,
                rngs: r1,
                obs: o1,
                next_obs: n1,
                env_obs: e1,
                rewards: w1,
                team: m1,
                done: d1,
                actions: a1,
            },
        )
    }
}

/// Writes the observations of environment `b`'s agents into `obs` (controlled)
/// and `env_obs` (the environment's own agents).
#[inline]
fn observe_env<S: Rules>(s: &S, st: State<'_>, d: &Dims, dims: &[usize], obs: &mut [f32], env_obs: &mut [f32]) {
    for i in 0..d.n_ctrl {
        let o = &mut obs[i * d.obs_dim..i * d.obs_dim + dims[i]];
        s.observe(st, i, o);
    }
    for i in d.n_ctrl..d.n_all {
        let k = i - d.n_ctrl;
        let o = &mut env_obs[k * d.env_obs_dim..k * d.env_obs_dim + dims[i]];
        s.observe(st, i, o);
    }
}

fn step_chunk<S: Rules>(s: &S, d: &Dims, dims: &[usize], c: Chunk<'_>) {
    let n_env = d.n_all - d.n_ctrl;
    let o_ctrl = d.n_ctrl * d.obs_dim;
    let o_env = n_env * d.env_obs_dim;
    let mut ind = [0.0f64; core::MAX_ENTITIES];
    for b in 0..c.len() {
        let e = b * d.n_ent..(b + 1) * d.n_ent;
        let mut st = StateMut {
            px: &mut c.px[e.clone()],
            py: &mut c.py[e.clone()],
            vx: &mut c.vx[e.clone()],
            vy: &mut c.vy[e],
        };
        core::step(s.layout(), &mut st, &c.actions[b * d.n_all * 2..(b + 1) * d.n_all * 2]);
        c.t[b] += 1;
        let team = s.rewards(st.view(), &mut ind[..d.n_all]);
        for i in 0..d.n_ctrl {
            c.rewards[b * d.n_ctrl + i] = ind[i] as f32;
        }
        c.team[b] = team as f32;
        let next = &mut c.next_obs[b * o_ctrl..(b + 1) * o_ctrl];
        let env_obs = &mut c.env_obs[b * o_env..(b + 1) * o_env];
        observe_env(s, st.view(), d, dims, next, env_obs);
        let done = c.t[b] as usize >= EPISODE_LENGTH;
        c.done[b] = done as u8;
        let obs = &mut c.obs[b * o_ctrl..(b + 1) * o_ctrl];
        if done && d.auto_reset {
            s.reset(&mut c.rngs[b], &mut st);
            c.t[b] = 0;
            observe_env(s, st.view(), d, dims, obs, env_obs);
        } else {
            obs.copy_from_slice(next);
        }
    }
}

fn run_chunks<S: Rules>(s: &S, d: &Dims, dims: &[usize], c: Chunk<'_>, grain: usize) {
    if c.len() > grain {
        let mid = c.len() / 2;
        let (a, b) = c.split_at(mid, d);
        rayon::join(|| run_chunks(s, d, dims, a, grain), || run_chunks(s, d, dims, b, grain));
    } else {
        step_chunk(s, d, dims, c);
    }
}

/// `n_envs` environments of one scenario, stepped together.
///
/// The caller controls the scenario's controlled agents (all agents of `cn`, the
/// predators of `pp` and `world`); the remaining agents act through an
/// [`AgentPolicy`] held by the environment. [`BatchEnv::control_all`] hands every
/// agent to the caller instead (for training predators and prey together).
///
/// After [`BatchEnv::step`]: [`BatchEnv::next_obs`] holds each environment's
/// observation after the step (the terminal one where an episode ended),
/// [`BatchEnv::obs`] the observation to act on next (with auto-reset, a fresh
/// episode's first observation where one ended), [`BatchEnv::rewards`] the
/// individual rewards `[env, agent]` (NaN where the scenario has none),
/// [`BatchEnv::team_rewards`] the team reward and [`BatchEnv::dones`] the
/// episode ends (truncation at 25 steps; the particle worlds never terminate).
pub struct BatchEnv {
    scenario: Scenario,
    n_envs: usize,
    dims_v: Vec<usize>,
    d: Dims,
    seed: u64,
    px: Vec<f64>,
    py: Vec<f64>,
    vx: Vec<f64>,
    vy: Vec<f64>,
    t: Vec<u32>,
    rngs: Vec<Rng>,
    obs: Vec<f32>,
    next_obs: Vec<f32>,
    env_obs: Vec<f32>,
    rewards: Vec<f32>,
    team: Vec<f32>,
    done: Vec<u8>,
    full_actions: Vec<f32>,
    env_actions: Vec<f32>,
    policy: Option<Box<dyn AgentPolicy>>,
    pool: Option<rayon::ThreadPool>,
    grain: usize,
}

impl BatchEnv {
    /// `n_envs` environments, reset with `seed`. The environment's own agents
    /// (if any) act with `policy`; with `None` they act uniformly at random.
    pub fn new(scenario: Scenario, n_envs: usize, seed: u64) -> Result<Self, EnvError> {
        if n_envs == 0 {
            return Err(EnvError::Invalid(
                "the number of environments must be at least 1".into(),
            ));
        }
        let n_ctrl = scenario.n_controlled();
        let mut env = BatchEnv {
            n_envs,
            dims_v: Vec::new(),
            d: Dims {
                n_ent: 0,
                n_all: 0,
                n_ctrl,
                obs_dim: 0,
                env_obs_dim: 0,
                auto_reset: true,
            },
            seed,
            px: Vec::new(),
            py: Vec::new(),
            vx: Vec::new(),
            vy: Vec::new(),
            t: Vec::new(),
            rngs: Vec::new(),
            obs: Vec::new(),
            next_obs: Vec::new(),
            env_obs: Vec::new(),
            rewards: Vec::new(),
            team: Vec::new(),
            done: Vec::new(),
            full_actions: Vec::new(),
            env_actions: Vec::new(),
            policy: Some(Box::new(RandomPolicy::new(seed))),
            pool: None,
            grain: 256,
            scenario,
        };
        env.check_memory()?;
        env.allocate();
        env.reset(seed);
        Ok(env)
    }

    /// Refuses a number of environments whose buffers this machine cannot hold.
    fn check_memory(&self) -> Result<(), EnvError> {
        let dims = self.scenario.obs_dims();
        let n_all = self.scenario.n_agents();
        let n_ent = self.scenario.layout().n_entities();
        let obs_dim = dims.iter().copied().max().unwrap_or(0);
        let floats = 4 * 2 * n_ent + 3 * n_all * obs_dim + 2 * n_all + 1 + 6 * n_all;
        let each = (floats * 8 + std::mem::size_of::<Rng>() + 8) as u64;
        crate::limits::check_memory(
            "num_envs",
            self.n_envs,
            &format!("environments of {}", self.scenario.id()),
            each,
        )
    }

    fn allocate(&mut self) {
        let b = self.n_envs;
        let dims = self.scenario.obs_dims();
        let n_all = self.scenario.n_agents();
        let n_ctrl = self.d.n_ctrl;
        let n_ent = self.scenario.layout().n_entities();
        let obs_dim = dims[..n_ctrl].iter().copied().max().unwrap_or(0);
        let env_obs_dim = dims[n_ctrl..].iter().copied().max().unwrap_or(0);
        self.d = Dims {
            n_ent,
            n_all,
            n_ctrl,
            obs_dim,
            env_obs_dim,
            auto_reset: self.d.auto_reset,
        };
        self.dims_v = dims;
        self.px = vec![0.0; b * n_ent];
        self.py = vec![0.0; b * n_ent];
        self.vx = vec![0.0; b * n_ent];
        self.vy = vec![0.0; b * n_ent];
        self.t = vec![0; b];
        self.obs = vec![0.0; b * n_ctrl * obs_dim];
        self.next_obs = vec![0.0; b * n_ctrl * obs_dim];
        self.env_obs = vec![0.0; b * (n_all - n_ctrl) * env_obs_dim];
        self.rewards = vec![0.0; b * n_ctrl];
        self.team = vec![0.0; b];
        self.done = vec![0; b];
        self.full_actions = vec![0.0; b * n_all * 2];
        self.env_actions = vec![0.0; b * (n_all - n_ctrl) * 2];
    }

    /// Hands every agent to the caller (no environment policy).
    pub fn control_all(mut self) -> Self {
        self.d.n_ctrl = self.scenario.n_agents();
        self.policy = None;
        self.allocate();
        self.reset(self.seed);
        self
    }

    /// The policy of the environment's own agents (ignored when there are none).
    pub fn with_policy(mut self, policy: Box<dyn AgentPolicy>) -> Self {
        if self.d.n_ctrl < self.d.n_all {
            self.policy = Some(policy);
        }
        self
    }

    /// Whether finished episodes restart by themselves (default true).
    pub fn with_auto_reset(mut self, on: bool) -> Self {
        self.d.auto_reset = on;
        self
    }

    /// Steps environments on up to `threads` threads (1: on the caller's thread).
    pub fn with_threads(mut self, threads: usize) -> Result<Self, EnvError> {
        self.pool = thread_pool(threads)?;
        self.grain = (self.n_envs / (4 * threads.max(1))).max(64);
        Ok(self)
    }

    /// Resets every environment; environment `b` draws from stream `b` of `seed`.
    pub fn reset(&mut self, seed: u64) {
        self.seed = seed;
        let n_ent = self.d.n_ent;
        let (oc, oe) = (
            self.d.n_ctrl * self.d.obs_dim,
            (self.d.n_all - self.d.n_ctrl) * self.d.env_obs_dim,
        );
        self.rngs = (0..self.n_envs as u64).map(|b| Rng::new(seed, b)).collect();
        if let Some(p) = self.policy.as_mut() {
            p.reseed(seed);
        }
        self.obs.fill(0.0);
        self.next_obs.fill(0.0);
        self.env_obs.fill(0.0);
        for b in 0..self.n_envs {
            let e = b * n_ent..(b + 1) * n_ent;
            let mut st = StateMut {
                px: &mut self.px[e.clone()],
                py: &mut self.py[e.clone()],
                vx: &mut self.vx[e.clone()],
                vy: &mut self.vy[e],
            };
            let (scn, d, dims) = (&self.scenario, &self.d, &self.dims_v);
            let obs = &mut self.obs[b * oc..(b + 1) * oc];
            let env_obs = &mut self.env_obs[b * oe..(b + 1) * oe];
            dispatch!(scn, s => {
                s.reset(&mut self.rngs[b], &mut st);
                observe_env(s, st.view(), d, dims, obs, env_obs);
            });
            self.t[b] = 0;
        }
        self.done.fill(0);
    }

    /// Sets environment `b`'s positions and velocities (`[entity][x, y]`, agents
    /// first; landmark velocities are ignored) and restarts its episode clock.
    pub fn set_state(&mut self, b: usize, pos: &[[f64; 2]], vel: &[[f64; 2]]) -> Result<(), EnvError> {
        let n_ent = self.d.n_ent;
        if b >= self.n_envs || pos.len() != n_ent || vel.len() != n_ent {
            return Err(EnvError::Invalid(format!(
                "set_state: expected env < {} and {n_ent} positions and velocities",
                self.n_envs
            )));
        }
        let movable: Vec<bool> = self.scenario.layout().entities().iter().map(|e| e.movable).collect();
        for k in 0..n_ent {
            self.px[b * n_ent + k] = pos[k][0];
            self.py[b * n_ent + k] = pos[k][1];
            self.vx[b * n_ent + k] = if movable[k] { vel[k][0] } else { 0.0 };
            self.vy[b * n_ent + k] = if movable[k] { vel[k][1] } else { 0.0 };
        }
        self.t[b] = 0;
        self.done[b] = 0;
        let (oc, oe) = (
            self.d.n_ctrl * self.d.obs_dim,
            (self.d.n_all - self.d.n_ctrl) * self.d.env_obs_dim,
        );
        let st = State {
            px: &self.px[b * n_ent..(b + 1) * n_ent],
            py: &self.py[b * n_ent..(b + 1) * n_ent],
            vx: &self.vx[b * n_ent..(b + 1) * n_ent],
            vy: &self.vy[b * n_ent..(b + 1) * n_ent],
        };
        let (d, dims) = (&self.d, &self.dims_v);
        let obs = &mut self.obs[b * oc..(b + 1) * oc];
        let env_obs = &mut self.env_obs[b * oe..(b + 1) * oe];
        dispatch!(&self.scenario, s => observe_env(s, st, d, dims, obs, env_obs));
        Ok(())
    }

    /// Steps every environment. `actions` is `[n_envs, n_controlled, 2]`.
    pub fn step(&mut self, actions: &[f32]) -> Result<(), EnvError> {
        let (b, nc, na) = (self.n_envs, self.d.n_ctrl, self.d.n_all);
        if actions.len() != b * nc * 2 {
            return Err(EnvError::ActionShape {
                expected: b * nc * 2,
                envs: b,
                agents: nc,
                got: actions.len(),
            });
        }
        if let Some(k) = actions.iter().position(|a| !a.is_finite()) {
            return Err(EnvError::NonFiniteAction(k, actions[k]));
        }
        if !self.d.auto_reset {
            if let Some(e) = self.done.iter().position(|&d| d != 0) {
                return Err(EnvError::Invalid(format!(
                    "environment {e} ({}): the episode has ended ({EPISODE_LENGTH} steps); reset before stepping \
                     (or turn auto-reset on)",
                    self.scenario.id()
                )));
            }
        }
        if nc == na {
            self.full_actions.copy_from_slice(actions);
        } else {
            let ne = na - nc;
            if let Some(p) = self.policy.as_mut() {
                p.act(&self.env_obs, b, ne, self.d.env_obs_dim, &mut self.env_actions);
            }
            for e in 0..b {
                self.full_actions[e * na * 2..e * na * 2 + nc * 2]
                    .copy_from_slice(&actions[e * nc * 2..(e + 1) * nc * 2]);
                self.full_actions[e * na * 2 + nc * 2..(e + 1) * na * 2]
                    .copy_from_slice(&self.env_actions[e * ne * 2..(e + 1) * ne * 2]);
            }
        }
        let chunk = Chunk {
            px: &mut self.px,
            py: &mut self.py,
            vx: &mut self.vx,
            vy: &mut self.vy,
            t: &mut self.t,
            rngs: &mut self.rngs,
            obs: &mut self.obs,
            next_obs: &mut self.next_obs,
            env_obs: &mut self.env_obs,
            rewards: &mut self.rewards,
            team: &mut self.team,
            done: &mut self.done,
            actions: &self.full_actions,
        };
        let (d, dims, grain) = (&self.d, &self.dims_v[..], self.grain);
        dispatch!(&self.scenario, s => match &self.pool {
            Some(pool) => pool.install(|| run_chunks(s, d, dims, chunk, grain)),
            None => step_chunk(s, d, dims, chunk),
        });
        Ok(())
    }

    pub fn scenario(&self) -> &Scenario {
        &self.scenario
    }
    pub fn n_envs(&self) -> usize {
        self.n_envs
    }
    /// Agents the caller controls.
    pub fn n_controlled(&self) -> usize {
        self.d.n_ctrl
    }
    /// Width of the observation buffers (the largest controlled observation).
    pub fn obs_dim(&self) -> usize {
        self.d.obs_dim
    }
    /// True observation size of each controlled agent.
    pub fn obs_dims(&self) -> &[usize] {
        &self.dims_v[..self.d.n_ctrl]
    }
    /// `[n_envs, n_controlled, obs_dim]`, zero-padded.
    pub fn obs(&self) -> &[f32] {
        &self.obs
    }
    /// `[n_envs, n_controlled, obs_dim]`, zero-padded.
    pub fn next_obs(&self) -> &[f32] {
        &self.next_obs
    }
    /// `[n_envs, n_controlled]`.
    pub fn rewards(&self) -> &[f32] {
        &self.rewards
    }
    /// `[n_envs]`.
    pub fn team_rewards(&self) -> &[f32] {
        &self.team
    }
    /// `[n_envs]`, 1 where the step ended an episode.
    pub fn dones(&self) -> &[u8] {
        &self.done
    }
    /// Steps taken in each environment's current episode.
    pub fn episode_steps(&self) -> &[u32] {
        &self.t
    }
    /// Positions `[n_envs, n_entities]` (x and y).
    pub fn positions(&self) -> (&[f64], &[f64]) {
        (&self.px, &self.py)
    }
    /// Velocities `[n_envs, n_entities]` (x and y).
    pub fn velocities(&self) -> (&[f64], &[f64]) {
        (&self.vx, &self.vy)
    }
    /// Description of the environment's own agents' policy, if any.
    pub fn policy_description(&self) -> Option<String> {
        self.policy.as_ref().map(|p| p.describe())
    }
}

/// One environment in float64: what conformance checks and debugging use.
pub struct SingleEnv {
    scenario: Scenario,
    px: Vec<f64>,
    py: Vec<f64>,
    vx: Vec<f64>,
    vy: Vec<f64>,
}

impl SingleEnv {
    pub fn new(scenario: Scenario) -> Self {
        let n = scenario.layout().n_entities();
        SingleEnv {
            scenario,
            px: vec![0.0; n],
            py: vec![0.0; n],
            vx: vec![0.0; n],
            vy: vec![0.0; n],
        }
    }

    pub fn scenario(&self) -> &Scenario {
        &self.scenario
    }

    fn state(&self) -> State<'_> {
        State {
            px: &self.px,
            py: &self.py,
            vx: &self.vx,
            vy: &self.vy,
        }
    }

    pub fn reset(&mut self, rng: &mut Rng) {
        let mut st = StateMut {
            px: &mut self.px,
            py: &mut self.py,
            vx: &mut self.vx,
            vy: &mut self.vy,
        };
        dispatch!(&self.scenario, s => s.reset(rng, &mut st));
    }

    /// Sets every entity's position and velocity (agents first).
    pub fn set_state(&mut self, pos: &[[f64; 2]], vel: &[[f64; 2]]) {
        for (k, e) in self.scenario.layout().entities().iter().enumerate() {
            self.px[k] = pos[k][0];
            self.py[k] = pos[k][1];
            self.vx[k] = if e.movable { vel[k][0] } else { 0.0 };
            self.vy[k] = if e.movable { vel[k][1] } else { 0.0 };
        }
    }

    /// Steps with two float32 values per agent, every agent included.
    pub fn step(&mut self, actions: &[f32]) -> Result<(), EnvError> {
        let n = self.scenario.n_agents();
        if actions.len() != 2 * n {
            return Err(EnvError::ActionShape {
                expected: 2 * n,
                envs: 1,
                agents: n,
                got: actions.len(),
            });
        }
        let mut st = StateMut {
            px: &mut self.px,
            py: &mut self.py,
            vx: &mut self.vx,
            vy: &mut self.vy,
        };
        core::step(self.scenario.layout(), &mut st, actions);
        Ok(())
    }

    /// Every agent's observation, in float64.
    pub fn observations(&self) -> Vec<Vec<f64>> {
        let dims = self.scenario.obs_dims();
        (0..self.scenario.n_agents())
            .map(|i| {
                let mut o = vec![0.0; dims[i]];
                dispatch!(&self.scenario, s => s.observe(self.state(), i, &mut o));
                o
            })
            .collect()
    }

    /// Every agent's individual reward, and the team reward.
    pub fn rewards(&self) -> (Vec<f64>, f64) {
        let mut r = vec![0.0; self.scenario.n_agents()];
        let team = dispatch!(&self.scenario, s => s.rewards(self.state(), &mut r));
        (r, team)
    }

    /// Positions and velocities of the agents.
    pub(crate) fn agent_states(&self) -> (Vec<[f64; 2]>, Vec<[f64; 2]>) {
        let n = self.scenario.n_agents();
        (
            (0..n).map(|i| [self.px[i], self.py[i]]).collect(),
            (0..n).map(|i| [self.vx[i], self.vy[i]]).collect(),
        )
    }
}

/// The pool a batch steps its environments on: none for one thread (the
/// caller's), else `threads` rayon workers.
pub(crate) fn thread_pool(threads: usize) -> Result<Option<rayon::ThreadPool>, EnvError> {
    crate::limits::check_threads("threads", threads)?;
    if threads <= 1 {
        return Ok(None);
    }
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map(Some)
        .map_err(|e| EnvError::Invalid(format!("cannot start {threads} threads: {e}")))
}
