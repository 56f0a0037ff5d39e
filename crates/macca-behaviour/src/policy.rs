//! Policies that run in the simulator: actors with optional exploration noise
//! ([`ActorPolicy`]), the environment with a frozen prey ([`env_with_prey`]),
//! and evaluation rollouts ([`evaluate`]).

use macca_envs::{AgentPolicy, BatchEnv, Rng, Scenario, EPISODE_LENGTH};
use macca_nn::actors::Actors;

use crate::BehaviourError;

/// Runs [`Actors`] as an environment policy, with optional Gaussian
/// exploration noise (clipped to [-1, 1]) from its own seeded stream.
pub struct ActorPolicy {
    pub actors: Actors,
    pub noise_std: f32,
    rng: Rng,
    label: String,
}

impl ActorPolicy {
    pub(crate) fn new(actors: Actors, noise_std: f32, seed: u64, label: impl Into<String>) -> Self {
        ActorPolicy {
            actors,
            noise_std,
            rng: Rng::new(seed, 0xAC7),
            label: label.into(),
        }
    }
}

impl AgentPolicy for ActorPolicy {
    fn act(&mut self, obs: &[f32], n_envs: usize, n_agents: usize, obs_dim: usize, out: &mut [f32]) {
        debug_assert_eq!(n_agents as i64, self.actors.n);
        debug_assert!(obs_dim as i64 <= self.actors.obs_dim);
        self.actors.act_into(obs, n_envs, out);
        if self.noise_std > 0.0 {
            for v in out.iter_mut() {
                *v = (*v + self.noise_std * self.rng.normal() as f32).clamp(-1.0, 1.0);
            }
        }
    }
    fn describe(&self) -> String {
        if self.noise_std > 0.0 {
            format!("{} (Gaussian noise std {})", self.label, self.noise_std)
        } else {
            self.label.clone()
        }
    }
}

/// The environment with its frozen prey, if any: `n_envs` environments of `scn`.
pub fn env_with_prey(
    scn: &Scenario,
    n_envs: usize,
    seed: u64,
    prey: Option<&Actors>,
) -> Result<BatchEnv, BehaviourError> {
    let env = BatchEnv::new(scn.clone(), n_envs, seed)?;
    Ok(match prey {
        Some(p) => env.with_policy(Box::new(ActorPolicy::new(
            p.duplicate(),
            0.0,
            seed,
            "frozen MATD3 prey (deterministic)",
        ))),
        None => env,
    })
}

/// Evaluation-metric return of deterministic actors over one episode in each of
/// `env`'s environments (reset with `seed`), and each agent's mean return of its
/// individual rewards. `actors` covers every agent the environment lets the
/// caller control.
pub fn evaluate(env: &mut BatchEnv, actors: &Actors, seed: u64) -> Result<(f64, Vec<f64>), BehaviourError> {
    let b = env.n_envs();
    let n = env.n_controlled();
    env.reset(seed);
    let scn = env.scenario().clone();
    let mut act = vec![0.0f32; b * n * actors.act_dim as usize];
    let mut ret = 0.0f64;
    let mut agent_ret = vec![0.0f64; n];
    let mut ind = vec![0.0f64; n];
    for _ in 0..EPISODE_LENGTH {
        actors.act_into(env.obs(), b, &mut act);
        env.step(&act)?;
        for e in 0..b {
            for i in 0..n {
                ind[i] = env.rewards()[e * n + i] as f64;
                agent_ret[i] += ind[i];
            }
            ret += scn.metric_step(&ind, env.team_rewards()[e] as f64);
        }
    }
    Ok((ret / b as f64, agent_ret.iter().map(|r| r / b as f64).collect()))
}
