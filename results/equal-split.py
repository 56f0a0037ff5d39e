"""The equal-split column of results/README's causal-recovery table.

For each dataset directory given, every agent is assigned R / N (the team
reward split equally), and the per-agent MSE of that against the agent's true
own reward is printed, offsets removed (each agent's mean difference is
subtracted first, as `macca causal eval` does), with each agent's own-reward
variance beside it. Needs numpy; reads DIR/data.npz as `macca collect` writes it.

    python results/equal-split.py runs/data/pp-credit-expert runs/data/pp-credit-random
"""
import sys

import numpy as np


def equal_split(path):
    file = f"{path}/data.npz"
    try:
        z = np.load(file)
    except OSError as e:
        sys.exit(f"{file}: cannot read it ({e.strerror or e})")
    for key in ("individual_rewards", "team_reward"):
        if key not in z.files:
            sys.exit(f"{file}: no array {key!r} (expected a dataset with each agent's own reward)")
    own = z["individual_rewards"]
    own = own.reshape(-1, own.shape[-1]).astype(np.float64)
    team = z["team_reward"].reshape(-1).astype(np.float64)
    diff = team[:, None] / own.shape[1] - own
    mse = ((diff - diff.mean(axis=0)) ** 2).mean(axis=0)
    return mse, own.var(axis=0)


def main(paths):
    if not paths:
        sys.exit("usage: python results/equal-split.py DATASET_DIR...")
    for path in paths:
        mse, var = equal_split(path)
        print(f"{path}: equal split per-agent MSE {mse.mean():.2f} ({per_agent(mse)}); "
              f"own-reward variance {per_agent(var)}")


def per_agent(values):
    return " / ".join(f"{x:.2f}" for x in values)


if __name__ == "__main__":
    main(sys.argv[1:])
