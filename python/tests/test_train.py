"""`macca.train` is the CLI's run: the same summary and curve for the same
arguments, and a finished run found as it is."""

from __future__ import annotations

import json

import pytest

import macca
from conftest import cli

SETS = {"rounds": 6, "eval_every": 3, "eval_episodes": 4, "batch": 64}


def test_train_equals_the_cli(cn_small, tmp_path):
    s = macca.train("omar", cn_small, tmp_path / "py", reward="team", seed=2, **SETS)
    args = []
    for k, v in SETS.items():
        args += ["--set", f"{k}={v}"]
    cli("train", "--algo", "omar", "--dataset", str(cn_small), "--seed", "2", "--out", str(tmp_path / "cli"), "--quiet", *args)
    ref = json.loads((tmp_path / "cli" / "summary.json").read_text())
    for k in ("final_return", "best_return", "rounds", "column", "env", "tier"):
        assert s[k] == ref[k], k
    py_rows = [json.loads(l) for l in (tmp_path / "py" / "metrics.jsonl").read_text().splitlines()]
    cli_rows = [json.loads(l) for l in (tmp_path / "cli" / "metrics.jsonl").read_text().splitlines()]
    strip = lambda rows: [{k: v for k, v in r.items() if "second" not in k} for r in rows]
    assert strip(py_rows) == strip(cli_rows)
    assert (tmp_path / "py" / "curve.png").is_file()
    # Finished: returned as it is.
    again = macca.train("omar", cn_small, tmp_path / "py", reward="team", seed=2, **SETS)
    assert again["final_return"] == s["final_return"]


def test_train_refuses_bad_arguments(cn_small, tmp_path):
    with pytest.raises(ValueError, match="algo|unknown"):
        macca.train("ppo", cn_small, tmp_path / "a")
    with pytest.raises(ValueError, match="missing|not a directory"):
        macca.train("omar", tmp_path / "nothing", tmp_path / "b")


def test_train_on_a_smac_map_records_win_rates(tmp_path):
    ds = macca.collect("smac:3m", "expert", episodes=20, seed=1, out=tmp_path / "3m")
    sets = {"episodes.transitions": 400, "episodes.eval_transitions": 200, "episodes.final_battles": 4}
    s = macca.train("icql", tmp_path / "3m", tmp_path / "run", batch=8, eval_episodes=4, **sets)
    assert s["env"] == "smac:3m" and s["column"] == "I-CQL"
    assert 0.0 <= s["final_win_rate"] <= 1.0 and s["best_win_rate"] >= s["final_win_rate"]
    assert s["final_test"]["battles"] == 4
    rows = [json.loads(l) for l in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    assert rows[0]["round"] == 0 and rows[-1]["transitions"] >= 400
    assert all("win_rate" in r and "transitions" in r for r in rows)
    # Options of the continuous learners are refused by name.
    with pytest.raises(ValueError, match="target_tau: only for the continuous learners"):
        macca.train("icql", tmp_path / "3m", tmp_path / "other", target_tau=0.1)
    with pytest.raises(ValueError, match="rounds: the recurrent learners' budget"):
        macca.train("icql", tmp_path / "3m", tmp_path / "other", rounds=10)
    assert ds.card["env"] == "smac:3m"
