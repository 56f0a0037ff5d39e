"""Env steps per second of JaxMARL's SMAX (HeuristicEnemySMAX) on the CPU, for
comparison with `macca bench env --scenario smac:MAP`. Not part of the tests:
needs `pip install jaxmarl`. Random available actions, the step jitted and
vmapped over ENVS battles, scanned over STEPS steps; the compile is not timed.

    python scripts/bench-smax.py [MAP] [ENVS] [STEPS]
"""
import sys
import time

import jax
import jax.numpy as jnp
from jaxmarl import make
from jaxmarl.environments.smax import map_name_to_scenario

name = sys.argv[1] if len(sys.argv) > 1 else "2s3z"
envs = int(sys.argv[2]) if len(sys.argv) > 2 else 1024
steps = int(sys.argv[3]) if len(sys.argv) > 3 else 100

env = make("HeuristicEnemySMAX", scenario=map_name_to_scenario(name))


def one_step(carry, key):
    state = carry
    k_act, k_step = jax.random.split(key)
    avail = env.get_avail_actions(state)
    keys = jax.random.split(k_act, env.num_agents)
    actions = {
        a: jax.random.choice(k, env.action_space(a).n, p=avail[a] / avail[a].sum())
        for a, k in zip(env.agents, keys)
    }
    _, state, _, _, _ = env.step(k_step, state, actions)
    return state, None


def rollout(key):
    k0, k1 = jax.random.split(key)
    _, state = env.reset(k0)
    state, _ = jax.lax.scan(one_step, state, jax.random.split(k1, steps))
    return state


run = jax.jit(jax.vmap(rollout))
keys = jax.random.split(jax.random.PRNGKey(0), envs)
jax.block_until_ready(run(keys))  # compile
best = 0.0
for rep in range(3):
    keys = jax.random.split(jax.random.PRNGKey(rep + 1), envs)
    t = time.perf_counter()
    jax.block_until_ready(run(keys))
    dt = time.perf_counter() - t
    best = max(best, envs * steps / dt)
print(f"smax {name}: {envs} envs x {steps} steps, {jax.devices()[0].platform}: {best:,.0f} env steps/s (best of 3)")
