"""The CFCQL/MACCA SMAC h5 layout against files h5py writes as CFCQL does
(pymarl's episode batch: [episodes, episode_limit + 1, ...], filled 0..=T,
timeouts stored as terminated, probs zero)."""

from __future__ import annotations

import h5py
import numpy as np
import pytest

import macca
from conftest import cli, rng


def cfcql_file(path, episodes=6, seed=0):
    """A 3m-shaped file from random legal play in our simulator, written with h5py
    in CFCQL's dtypes: returns the arrays written."""
    env = macca.make("smac:3m", num_envs=1, seed=seed, auto_reset=False)
    s = env.spec
    L, n, o, k, sd = s.episode_length, s.n_agents, s.obs_width, s.n_actions, s.state_dim
    a = {
        "state": np.zeros((episodes, L + 1, sd), np.float32),
        "obs": np.zeros((episodes, L + 1, n, o), np.float32),
        "actions": np.zeros((episodes, L + 1, n, 1), np.int64),
        "avail_actions": np.zeros((episodes, L + 1, n, k), np.int32),
        "probs": np.zeros((episodes, L + 1, n, k), np.float32),
        "reward": np.zeros((episodes, L + 1, 1), np.float32),
        "terminated": np.zeros((episodes, L + 1, 1), np.uint8),
        "filled": np.zeros((episodes, L + 1, 1), np.int64),
    }
    g = rng(seed)
    lengths = []
    for e in range(episodes):
        obs, info = env.reset(seed * 100 + e)
        t = 0
        while True:
            a["state"][e, t] = env.state()[0]
            a["obs"][e, t] = obs[0]
            a["avail_actions"][e, t] = info["avail_actions"][0]
            a["filled"][e, t] = 1
            act = env.sample_actions(g)
            a["actions"][e, t, :, 0] = act[0]
            obs, rew, team, term, trunc, info = env.step(act)
            info["avail_actions"] = env.avail_actions()
            a["reward"][e, t, 0] = team[0]
            t += 1
            if term[0] or trunc[0]:
                a["terminated"][e, t - 1, 0] = 1  # CFCQL: timeouts too
                break
        a["state"][e, t] = env.state()[0]
        a["obs"][e, t] = obs[0]
        a["avail_actions"][e, t] = env.avail_actions()[0]
        a["filled"][e, t] = 1
        lengths.append(t)
    with h5py.File(path, "w") as f:
        for key, v in a.items():
            f.create_dataset(key, data=v, maxshape=(None,) + v.shape[1:], chunks=True)
    return a, lengths


def test_import_reads_an_h5py_file_and_export_writes_it_back(tmp_path):
    src = tmp_path / "3m_expert.h5"
    a, lengths = cfcql_file(src)
    cli("dataset", "import", "--format", "cfcql", str(src), str(tmp_path / "ds"))
    ds = macca.load_dataset(tmp_path / "ds")
    assert ds.card["env"] == "smac:3m" and ds.card["tier"] == "expert" and ds.card["metric"] == "team"
    assert ds.card["episodes"] == len(lengths) and len(ds) == sum(lengths)
    starts = np.cumsum([0] + lengths)
    for e, T in enumerate(lengths):
        rows = slice(starts[e], starts[e] + T)
        np.testing.assert_array_equal(ds.obs[rows], a["obs"][e, :T])
        np.testing.assert_array_equal(ds.next_obs[rows], a["obs"][e, 1 : T + 1])
        np.testing.assert_array_equal(ds.state[rows], a["state"][e, :T])
        np.testing.assert_array_equal(ds.actions[rows], a["actions"][e, :T, :, 0])
        np.testing.assert_array_equal(ds.avail_actions[rows], a["avail_actions"][e, :T])
        np.testing.assert_array_equal(ds.next_avail_actions[rows], a["avail_actions"][e, 1 : T + 1])
        np.testing.assert_array_equal(ds.team_reward[rows], a["reward"][e, :T, 0])
    cli("dataset", "export", "--format", "cfcql", str(tmp_path / "ds"), str(tmp_path / "back.h5"))
    with h5py.File(tmp_path / "back.h5", "r") as f:
        assert sorted(f.keys()) == sorted(a)
        for key, v in a.items():
            got = f[key][()]
            assert got.dtype == v.dtype and got.shape == v.shape, key
            if key != "actions":  # index T holds no action in macca (CFCQL: an unused one)
                np.testing.assert_array_equal(got, v, err_msg=key)
        got = f["actions"][()]
        for e, T in enumerate(lengths):
            np.testing.assert_array_equal(got[e, :T], a["actions"][e, :T])
            assert not got[e, T:].any()


def test_bad_files_raise_one_line_errors(tmp_path):
    src = tmp_path / "3m_medium.h5"
    a, _ = cfcql_file(src, episodes=2)
    with h5py.File(tmp_path / "3m_random.h5", "w") as f:
        for key, v in a.items():
            if key != "avail_actions":
                f.create_dataset(key, data=v)
    r = cli("dataset", "import", "--format", "cfcql", str(tmp_path / "3m_random.h5"), str(tmp_path / "x"), check=False)
    assert r.returncode == 2 and "array 'avail_actions' is missing" in r.stderr and r.stderr.count("\n") == 1
    with h5py.File(tmp_path / "data.h5", "w") as f:
        for key, v in a.items():
            f.create_dataset(key, data=v)
    r = cli("dataset", "import", "--format", "cfcql", str(tmp_path / "data.h5"), str(tmp_path / "x"), check=False)
    assert r.returncode == 2 and "pass --map" in r.stderr
    bad = {k: v.copy() for k, v in a.items()}
    bad["filled"][0, 3] = 0  # a gap inside episode 0
    with h5py.File(tmp_path / "3m_expert.h5", "w") as f:
        for key, v in bad.items():
            f.create_dataset(key, data=v)
    r = cli("dataset", "import", "--format", "cfcql", str(tmp_path / "3m_expert.h5"), str(tmp_path / "x"), check=False)
    assert r.returncode == 2 and "array 'filled': episode 0" in r.stderr
    assert not (tmp_path / "x").exists()
