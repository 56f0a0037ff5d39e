"""The simulators from Python: every scenario's step equals the CLI's rollout of
the same seed and actions; bad actions raise, never crash; PettingZoo's API test."""

from __future__ import annotations

import numpy as np
import pytest

import macca
from conftest import cli, rng

SCENARIOS = ["cn", "cn-sparse", "pp", "pp-credit", "world", "world-credit", "smac:3m", "smac:2s3z", "smac:5m_vs_6m", "smac:6h_vs_8z", "smac:MMM2"]


def random_actions(env: macca.Env, steps: int, seed: int) -> np.ndarray:
    """[K, E, N, A] actions; on SMAC maps drawn from the available actions of a
    replay in Python (the CLI checks availability itself)."""
    g = rng(seed)
    if not env.discrete:
        s = env.spec
        return g.uniform(-1, 1, size=(steps, s.num_envs, s.n_agents, s.action_dim)).astype(np.float32)
    probe = macca.make(env.name, num_envs=env.num_envs, seed=7)
    out = []
    for _ in range(steps):
        a = probe.sample_actions(g)
        probe.step(a)
        out.append(a)
    return np.stack(out)[..., None]


@pytest.mark.parametrize("name", SCENARIOS)
def test_step_equals_the_cli_rollout(name, tmp_path):
    # The frozen prey's network runs on libtorch's threads, whose count changes
    # its sums in the last bits: the CLI's rollout uses one.
    macca.set_threads(1)
    steps, envs = 60, 5
    env = macca.make(name, num_envs=envs, seed=7, threads=2)
    acts = random_actions(env, steps, seed=11)
    # The CLI reads float32 actions (SMAC: indices as whole numbers).
    np.save(tmp_path / "actions.npy", acts.astype(np.float32))
    cli(
        "env", "rollout", "--scenario", name, "--seed", "7", "--envs", str(envs), "--threads", "1",
        "--actions", str(tmp_path / "actions.npy"), "--out", str(tmp_path / "out.npz"),
    )
    ref = np.load(tmp_path / "out.npz")
    obs, info = env.reset(7)
    np.testing.assert_array_equal(obs, ref["obs0"])
    np.testing.assert_array_equal(env.state(), ref["state0"])
    for k in range(steps):
        a = acts[k, ..., 0] if env.discrete else acts[k]
        obs, rew, team, term, trunc, info = env.step(a)
        np.testing.assert_array_equal(obs, ref["obs"][k], err_msg=f"obs at step {k}")
        np.testing.assert_array_equal(rew, ref["rewards"][k], err_msg=f"rewards at step {k}")
        np.testing.assert_array_equal(team, ref["team_reward"][k])
        np.testing.assert_array_equal(term, ref["terminals"][k].astype(bool))
        np.testing.assert_array_equal(trunc, ref["truncations"][k].astype(bool))
        np.testing.assert_array_equal(env.state(), ref["state"][k])
    # The particle worlds end every episode at 25 steps, by truncation.
    if not env.discrete:
        assert ref["truncations"][24].all() and not ref["terminals"].any()


def test_shapes_spaces_and_names():
    e = macca.make("cn", num_envs=16, seed=0)
    assert e.spec.obs_dims == (18, 18, 18) and e.spec.state_dim == 54
    assert len(e.feature_names) == 3 and len(e.feature_names[0]) == 18
    assert len(e.state_feature_names) == 54
    obs, _ = e.reset()
    assert obs.shape == (16, 3, 18) and obs.dtype == np.float32
    out = e.step(np.zeros((16, 3, 2), np.float32))
    assert [x.shape for x in out[:5]] == [(16, 3, 18), (16, 3), (16,), (16,), (16,)]
    assert out[3].dtype == bool and "final_obs" not in out[5]
    for _ in range(24):
        out = e.step(np.zeros((16, 3, 2), np.float32))
    # The 25th step ends every episode: the last observations are in info, the
    # returned ones are the new episodes' first.
    assert out[4].all() and out[5]["final_obs"].shape == (16, 3, 18)
    assert not np.array_equal(out[5]["final_obs"], out[0])
    s = macca.make("smac:2s3z", num_envs=3)
    assert s.discrete and s.avail_actions().shape == (3, 5, s.spec.n_actions)
    # pp: the prey is the shipped frozen policy unless asked otherwise.
    assert "frozen" in macca.make("pp").prey_policy
    assert "random" in macca.make("pp", prey="random").prey_policy


def test_seeds_and_threads_do_not_change_the_numbers():
    a = rng(3).uniform(-1, 1, size=(30, 64, 3, 2)).astype(np.float32)
    runs = []
    for threads in (1, 2):
        e = macca.make("pp", num_envs=64, seed=5, threads=threads)
        runs.append([e.step(x)[1] for x in a])
    np.testing.assert_array_equal(np.stack(runs[0]), np.stack(runs[1]))
    e1, e2 = macca.make("cn", num_envs=4, seed=1), macca.make("cn", num_envs=4, seed=2)
    assert not np.array_equal(e1.obs(), e2.obs())


def test_bad_actions_raise_clear_errors():
    e = macca.make("cn", num_envs=4)
    with pytest.raises(ValueError, match=r"actions: expected shape \[4, 3, 2\], got \[4, 3\]"):
        e.step(np.zeros((4, 3)))
    bad = np.zeros((4, 3, 2), np.float32)
    bad[2, 1, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        e.step(bad)
    with pytest.raises(TypeError, match="numeric"):
        e.step(np.full((4, 3, 2), "x"))
    # float64 and integer actions are converted.
    e.step(np.zeros((4, 3, 2), np.float64))
    s = macca.make("smac:3m", num_envs=2)
    with pytest.raises(ValueError, match="not available"):
        s.step(np.full((2, 3), 8))  # attack enemy 2: out of range at the start
    # Action indices are integers: a float array is refused, not read as indices.
    with pytest.raises(TypeError, match="integer action indices"):
        s.step(np.full((2, 3), np.nan))
    with pytest.raises(TypeError, match="integer action indices"):
        s.step(np.full((2, 3), 1.0))
    with pytest.raises(ValueError, match="unknown scenario 'mpe'"):
        macca.make("mpe")
    with pytest.raises(ValueError, match="did you mean smac:MMM2"):
        macca.make("smac:mmm2")
    with pytest.raises(ValueError, match="num_envs"):
        macca.make("cn", num_envs=0)
    with pytest.raises(ValueError, match="prey"):
        macca.make("pp", prey="smart")


def test_pettingzoo_parallel_api():
    from pettingzoo.test import parallel_api_test

    import macca.pettingzoo as mpz

    for name in ["cn", "cn-sparse", "pp", "world", "smac:3m", "smac:2s3z"]:
        env = mpz.parallel_env(name, seed=0)
        parallel_api_test(env, num_cycles=300)
    env = mpz.parallel_env("cn", seed=4)
    obs, infos = env.reset(seed=4)
    assert set(obs) == {"agent_0", "agent_1", "agent_2"} and obs["agent_0"].shape == (18,)
    for _ in range(25):
        obs, rew, term, trunc, infos = env.step({a: env.action_space(a).sample() for a in env.agents})
    assert all(trunc.values()) and not any(term.values()) and env.agents == []
    # Reset with the same seed replays the same first observation.
    o1, _ = env.reset(seed=4)
    np.testing.assert_array_equal(o1["agent_1"], macca.make("cn", seed=4).obs()[0, 1])
