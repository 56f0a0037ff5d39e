"""Fit the causal model on your own numpy arrays: two agents whose individual
rewards you never see, only their sum (the team reward). macca finds which
dimensions cause the reward and splits it back into per-agent rewards you can
train your own learner on.

    python examples/fit_own_arrays.py [--out runs/example-fit]
"""

from __future__ import annotations

import argparse
import tempfile

import numpy as np

import macca


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default=None, help="run directory (default: a temporary one)")
    ap.add_argument("--steps", type=int, default=2000)
    a = ap.parse_args()
    rng = np.random.default_rng(0)
    t, n = 4000, 2
    obs = rng.normal(size=(t, n, 4)).astype(np.float32)  # [T, N, O]
    actions = rng.uniform(-1, 1, size=(t, n, 2)).astype(np.float32)  # [T, N, A]
    # Hidden individual rewards: agent 0 is paid for its feature 1, agent 1 for
    # its own first action; the data records only their sum.
    r0 = obs[:, 0, 1]
    r1 = -2.0 * actions[:, 1, 0]
    team = r0 + r1 + 0.01 * rng.normal(size=t).astype(np.float32)

    ds = macca.Dataset.from_arrays(obs, actions, team, episode_length=25)
    out = a.out or tempfile.mkdtemp(prefix="macca-fit-")
    model = macca.causal.fit(ds, out, overwrite=True, steps=a.steps, progress=True)
    masks = model.masks()
    kept_s = [masks.state_features[k] for k in np.flatnonzero(masks.state_binary.any(axis=0))]
    kept_a = [masks.action_features[k] for k in np.flatnonzero(masks.action_binary.any(axis=0))]
    print(f"causes of the team reward: state {kept_s}, action {kept_a}")
    rewards = model.assign(ds.joint_state(), ds.actions)  # [T, N] individual rewards
    err = np.mean((rewards.sum(axis=1) - team) ** 2)
    print(f"assigned rewards {rewards.shape}; they add up to the team reward (mse {err:.5f}); run in {out}")
    assert kept_s == ["agent0.obs1"], kept_s
    assert kept_a == ["agent1.act.x"], kept_a
    assert err < 0.05


if __name__ == "__main__":
    main()
