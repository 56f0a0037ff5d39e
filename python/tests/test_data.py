"""Datasets between Python and the CLI: loaded arrays are the files' arrays,
saved datasets pass the CLI's validation, validation failures raise ValueError
with the CLI's own message, and writes are atomic."""

from __future__ import annotations

import json

import numpy as np
import pytest

import macca
from conftest import cli, rng


def cli_error(*args: str) -> str:
    r = cli(*args, check=False)
    assert r.returncode == 2, r.stderr
    line = r.stderr.strip()
    assert line.startswith("error: ")
    return line[len("error: "):]


def test_load_gives_the_files_arrays_and_card(cn_small):
    ds = macca.load_dataset(cn_small)
    raw = np.load(cn_small / "data.npz")
    for k in raw.files:
        np.testing.assert_array_equal(getattr(ds, k), raw[k], err_msg=k)
    assert ds.card == json.loads((cn_small / "card.json").read_text())
    assert len(ds) == 500 and ds.n_agents == 3 and ds.joint_state().shape == (500, 54)
    assert ds.individual_rewards is not None and ds.obs.dtype == np.float32


def test_round_trip_python_to_cli_and_back(cn_small, tmp_path):
    ds = macca.load_dataset(cn_small)
    # A user's change: halve the team reward; the card's statistics follow it.
    ds.team_reward = ds.team_reward * 0.5
    out = macca.save_dataset(ds, tmp_path / "half")
    info = cli("dataset", "info", str(tmp_path / "half")).stdout
    assert "validation: ok" in info
    assert abs(out.card["returns"]["team"]["mean"] - 0.5 * ds.card["returns"]["team"]["mean"]) < 1e-3
    back = macca.load_dataset(tmp_path / "half")
    np.testing.assert_array_equal(back.team_reward, ds.team_reward)
    np.testing.assert_array_equal(back.obs, ds.obs)
    # The CLI's export/import of the Python-written dataset gives the same arrays.
    cli("dataset", "export", "--format", "omar", str(tmp_path / "half"), str(tmp_path / "omar"))
    cli("dataset", "import", "--format", "omar", str(tmp_path / "omar"), str(tmp_path / "again"))
    again = macca.load_dataset(tmp_path / "again")
    np.testing.assert_array_equal(again.obs, back.obs)
    np.testing.assert_array_equal(again.actions, back.actions)


def test_collect_equals_the_cli(cn_small, tmp_path):
    ds = macca.collect("cn", "expert", 500, seed=3, out=tmp_path / "py")
    ref = macca.load_dataset(cn_small)
    for k in ("obs", "next_obs", "actions", "team_reward", "individual_rewards", "terminals", "truncations"):
        np.testing.assert_array_equal(getattr(ds, k), getattr(ref, k), err_msg=k)
    assert macca.load_dataset(tmp_path / "py").card["returns"] == ref.card["returns"]
    with pytest.raises(ValueError, match="exists"):
        macca.collect("cn", "expert", 25, out=tmp_path / "py")
    with pytest.raises(ValueError, match="unknown tier 'great'"):
        macca.collect("cn", "great", 25)


def test_from_arrays_builds_a_valid_dataset(tmp_path):
    g = rng(1)
    t, n = 100, 2
    obs = g.normal(size=(t, n, 4)).astype(np.float32)
    act = g.uniform(-1, 1, size=(t, n, 2)).astype(np.float32)
    team = obs[:, :, 0].sum(axis=1)
    ds = macca.Dataset.from_arrays(obs, act, team, episode_length=20)
    assert ds.card["episodes"] == 5 and ds.card["transitions"] == t
    macca.save_dataset(ds, tmp_path / "mine")
    assert "validation: ok" in cli("dataset", "info", str(tmp_path / "mine")).stdout


def test_validation_failures_raise_the_cli_message(cn_small, tmp_path):
    missing = tmp_path / "nowhere"
    msg = cli_error("dataset", "info", str(missing))
    with pytest.raises(ValueError) as e:
        macca.load_dataset(missing)
    assert str(e.value) == msg
    # A card that disagrees with its arrays.
    bad = tmp_path / "bad"
    ds = macca.load_dataset(cn_small)
    macca.save_dataset(ds, bad)
    card = json.loads((bad / "card.json").read_text())
    card["episodes"] = 3
    (bad / "card.json").write_text(json.dumps(card))
    msg = cli_error("dataset", "info", str(bad))
    with pytest.raises(ValueError) as e:
        macca.load_dataset(bad)
    assert str(e.value) == msg and "episodes" in msg


def test_bad_arrays_raise_and_leave_nothing(cn_small, tmp_path):
    ds = macca.load_dataset(cn_small)
    import dataclasses

    with pytest.raises(ValueError, match=r"obs: expected shape \[500, 3, 18\]"):
        macca.save_dataset(dataclasses.replace(ds, obs=ds.obs[:, :2]), tmp_path / "a")
    nan = ds.obs.copy()
    nan[7, 1, 3] = np.nan
    with pytest.raises(ValueError, match="obs"):
        macca.save_dataset(dataclasses.replace(ds, obs=nan), tmp_path / "b")
    with pytest.raises(TypeError, match="terminals"):
        macca.save_dataset(dataclasses.replace(ds, terminals=ds.terminals.astype(np.float32)), tmp_path / "c")
    with pytest.raises(ValueError, match="team_reward"):
        macca.save_dataset(dataclasses.replace(ds, team_reward=ds.team_reward[:10]), tmp_path / "d")
    # Nothing was written by the failed saves.
    assert sorted(p.name for p in tmp_path.iterdir()) == []
    macca.save_dataset(ds, tmp_path / "ok")
    with pytest.raises(ValueError, match="exists"):
        macca.save_dataset(ds, tmp_path / "ok")
    macca.save_dataset(ds, tmp_path / "ok", overwrite=True)


def test_smac_datasets_are_discrete_and_round_trip(tmp_path):
    d = tmp_path / "smac"
    cli("collect", "--env", "smac:3m", "--tier", "random", "--episodes", "12", "--seed", "2", "--out", str(d))
    ds = macca.load_dataset(d)
    t = len(ds)
    assert ds.discrete and ds.card["version"] == 2 and ds.card["metric"] == "win_rate"
    assert ds.actions.dtype == np.int64 and ds.actions.shape == (t, 3)
    assert ds.avail_actions.shape == (t, 3, 9) and ds.battle_won.shape == (12,)
    # Every recorded action was available.
    assert ds.avail_actions[np.arange(t)[:, None], np.arange(3)[None, :], ds.actions].all()
    py = macca.collect("smac:3m", "random", episodes=12, seed=2)
    np.testing.assert_array_equal(py.actions, ds.actions)
    np.testing.assert_array_equal(py.battle_won, ds.battle_won)
    macca.save_dataset(ds, tmp_path / "again")
    assert "validation: ok" in cli("dataset", "info", str(tmp_path / "again")).stdout
    import dataclasses

    bad = ds.actions.copy()
    row = np.argwhere(~ds.avail_actions[0, 0].astype(bool))[0][0]
    bad[0, 0] = row
    with pytest.raises(ValueError, match=r"actions': \[0\]\[0\] is .*unavailable"):
        macca.save_dataset(dataclasses.replace(ds, actions=bad), tmp_path / "bad")
    with pytest.raises(TypeError, match="integer action indices"):
        macca.save_dataset(dataclasses.replace(ds, actions=ds.actions.astype(np.float32)), tmp_path / "bad")
    with pytest.raises(ValueError, match="cannot read behaviour record"):
        macca.collect("smac:3m", "expert", episodes=2, policies=tmp_path / "none")


def test_smac_expert_tier_is_the_cli_s(tmp_path):
    """Greedy episodes of the shipped 3m QMIX policy, from Python and from the CLI."""
    d = tmp_path / "expert"
    cli("collect", "--env", "smac:3m", "--tier", "expert", "--episodes", "20", "--seed", "4", "--out", str(d))
    ds = macca.load_dataset(d)
    py = macca.collect("smac:3m", "expert", episodes=20, seed=4)
    np.testing.assert_array_equal(py.actions, ds.actions)
    np.testing.assert_array_equal(py.battle_won, ds.battle_won)
    assert "QMIX Expert snapshot" in py.card["behaviour_policy"]
