"""Train your own policy on 4,096 Cooperative Navigation environments, without
PyTorch: a linear Gaussian policy improved by the cross-entropy method, every
rollout stepped in Rust through ``macca.make``.

    python examples/policy_loop.py [--iterations 8]

Prints the team return of the mean policy per iteration; it rises as the
agents learn to cover the landmarks (the script checks that it did).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import macca


def episode_returns(env: macca.Env, weights: np.ndarray, seed: int) -> np.ndarray:
    """One 25-step episode of each environment; environment ``b`` runs policy
    ``weights[b % P]``. Returns the team return of each environment."""
    obs, _ = env.reset(seed)
    p = weights.shape[0]
    idx = np.arange(env.num_envs) % p
    w = weights[idx]  # [E, O, 2]
    ret = np.zeros(env.num_envs)
    for _ in range(env.spec.episode_length):
        act = np.tanh(np.einsum("eno,eoa->ena", obs, w))
        obs, rew, team, term, trunc, info = env.step(act.astype(np.float32))
        ret += team
    return ret


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--iterations", type=int, default=8)
    ap.add_argument("--envs", type=int, default=4096)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    env = macca.make("cn", num_envs=a.envs, seed=a.seed, threads=2)
    o = env.spec.obs_width
    rng = np.random.default_rng(a.seed)
    pop = 256  # candidate policies, each on envs / pop environments
    mean, std = np.zeros((o, 2)), np.full((o, 2), 0.5)
    first = None
    start = time.perf_counter()
    for it in range(a.iterations):
        cand = mean + std * rng.standard_normal((pop, o, 2))
        ret = episode_returns(env, cand, seed=a.seed * 1000 + it)
        score = np.array([ret[k::pop].mean() for k in range(pop)])
        elite = cand[np.argsort(score)[-pop // 8 :]]
        mean, std = elite.mean(axis=0), elite.std(axis=0) + 0.02
        now = episode_returns(env, mean[None], seed=10_000 + it).mean()
        first = now if first is None else first
        print(f"iteration {it}: mean team return of the mean policy {now:8.2f} (best candidate {score.max():8.2f})")
    steps = (2 * a.iterations) * a.envs * env.spec.episode_length
    print(f"{steps} environment steps in {time.perf_counter() - start:.1f} s; return {first:.2f} -> {now:.2f}")
    assert now > first, "the policy did not improve"


if __name__ == "__main__":
    main()
