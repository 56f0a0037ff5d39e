"""Python-side stepping speed against the Rust side and the Python peers, in one
sitting (README, "Python"):

- ``macca.make("cn", num_envs=4096)`` stepped from Python, against ``macca bench
  env --scenario cn --envs 4096`` (the same simulator without Python) -- the
  target is >= 70%;
- PettingZoo's MPE ``simple_spread_v3`` (mpe2), 3 agents, continuous actions,
  one environment per ParallelEnv as PettingZoo runs it;
- JaxMARL's MPE_simple_spread_v3 on CPU, jit-compiled and vmapped over 4096
  environments, when jaxmarl is importable (``--jax-python`` runs it in another
  interpreter).

    python python/bench/bench_env.py [--seconds 3] [--threads 1] [--jax-python PATH]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]


def ours(envs: int, threads: int, seconds: float) -> float:
    import macca

    env = macca.make("cn", num_envs=envs, seed=0, threads=threads)
    g = np.random.default_rng(7)
    batches = [g.uniform(-1, 1, size=(envs, 3, 2)).astype(np.float32) for _ in range(8)]
    for a in batches[:4]:
        env.step(a)
    steps, k = 0, 0
    start = time.perf_counter()
    while time.perf_counter() - start < seconds:
        env.step(batches[k % 8])
        k += 1
        steps += envs
    return steps / (time.perf_counter() - start)


def rust(envs: int, threads: int, seconds: float) -> float:
    exe = os.environ.get("MACCA_BIN", str(ROOT / "target" / "release" / "macca"))
    out = subprocess.run(
        [exe, "bench", "env", "--scenario", "cn", "--envs", str(envs), "--threads", str(threads), "--seconds", str(seconds)],
        capture_output=True, text=True, check=True,
    ).stdout
    return float(re.search(r": ([\d,]+) env steps/s", out).group(1).replace(",", ""))


def pettingzoo(seconds: float) -> float:
    try:
        from mpe2 import simple_spread_v4 as spread  # mpe2 renamed PettingZoo's simple_spread_v3
    except ImportError:
        from pettingzoo.mpe import simple_spread_v3 as spread

    env = spread.parallel_env(N=3, max_cycles=25, continuous_actions=True)
    env.reset(seed=0)
    g = np.random.default_rng(0)
    steps = 0
    start = time.perf_counter()
    while time.perf_counter() - start < seconds:
        if not env.agents:
            env.reset()
        acts = {a: g.uniform(0, 1, size=5).astype(np.float32) for a in env.agents}
        env.step(acts)
        steps += 1
    return steps / (time.perf_counter() - start)


JAX = r"""
import sys, time, json
import jax, jax.numpy as jnp
from jaxmarl import make
envs, seconds = int(sys.argv[1]), float(sys.argv[2])
env = make("MPE_simple_spread_v3", continuous_actions=True)
keys = jax.random.split(jax.random.PRNGKey(0), envs)
obs, state = jax.vmap(env.reset)(keys)
def one(key, state):
    ks = jax.random.split(key, len(env.agents) + 1)
    acts = {a: jax.random.uniform(ks[i], (5,)) for i, a in enumerate(env.agents)}
    return env.step(ks[-1], state, acts)
step = jax.jit(jax.vmap(one))
k = jax.random.split(jax.random.PRNGKey(1), envs)
o, state, r, d, i = step(k, state); jax.block_until_ready(r)
n, start = 0, time.perf_counter()
while time.perf_counter() - start < seconds:
    o, state, r, d, i = step(k, state); jax.block_until_ready(r); n += envs
print(json.dumps({"rate": n / (time.perf_counter() - start), "jax": jax.__version__}))
"""


def jaxmarl(python: str, envs: int, seconds: float):
    try:
        r = subprocess.run([python, "-c", JAX, str(envs), str(seconds)], capture_output=True, text=True, timeout=900)
    except Exception as e:  # noqa: BLE001
        return None, str(e)
    if r.returncode != 0:
        return None, (r.stderr.strip().splitlines() or ["failed"])[-1]
    return json.loads(r.stdout.strip().splitlines()[-1])["rate"], None


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--envs", type=int, default=4096)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--jax-python", default=sys.executable)
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    r = {"envs": a.envs, "threads": a.threads}
    r["rust"] = rust(a.envs, a.threads, a.seconds)
    r["python"] = ours(a.envs, a.threads, a.seconds)
    r["python_over_rust"] = r["python"] / r["rust"]
    print(f"macca cn, {a.envs} envs, {a.threads} thread(s): Rust {r['rust']:,.0f} env steps/s, "
          f"Python {r['python']:,.0f} ({100 * r['python_over_rust']:.1f}% of Rust; target >= 70%)")
    try:
        r["pettingzoo"] = pettingzoo(a.seconds)
        print(f"PettingZoo MPE simple_spread (mpe2 v4 = pettingzoo v3, one env): {r['pettingzoo']:,.0f} env steps/s; "
              f"macca from Python is {r['python'] / r['pettingzoo']:,.0f}x")
    except ImportError as e:
        print(f"PettingZoo MPE not measured: {e}")
    rate, err = jaxmarl(a.jax_python, a.envs, a.seconds)
    if rate is not None:
        r["jaxmarl"] = rate
        print(f"JaxMARL MPE_simple_spread_v3 on CPU, {a.envs} envs vmapped: {rate:,.0f} env steps/s; "
              f"macca from Python is {r['python'] / rate:.1f}x")
    else:
        print(f"JaxMARL not measured: {err}")
    if a.json:
        Path(a.json).write_text(json.dumps(r, indent=1) + "\n")


if __name__ == "__main__":
    main()
