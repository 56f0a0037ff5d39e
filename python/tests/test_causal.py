"""The causal model from Python: the same fit as the CLI's, `assign` equal to
`macca causal assign`, masks with names, bad inputs, and a KeyboardInterrupt
that leaves a checkpoint the next call resumes from."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import macca
from conftest import ROOT, cli, rng

OPTS = {"steps": 600, "log_every": 50, "l1_warmup": 100, "l1_ramp": 200}


def cli_sets(opts):
    out = []
    for k, v in opts.items():
        out += ["--set", f"{k}={v}"]
    return out


@pytest.fixture(scope="module")
def fitted(synth_small, tmp_path_factory):
    run = tmp_path_factory.mktemp("fit") / "py"
    model = macca.causal.fit(synth_small, run, progress=False, **OPTS)
    return model, run


def test_fit_equals_the_cli_fit(fitted, synth_small, tmp_path):
    model, run = fitted
    cli("causal", "fit", "--dataset", str(synth_small), "--out", str(tmp_path / "cli"), *cli_sets(OPTS))
    py = json.loads((run / "masks.json").read_text())
    ref = json.loads((tmp_path / "cli" / "masks.json").read_text())
    assert py == ref
    assert (run / "metrics.jsonl").read_text().count("\n") == 12


def test_assign_equals_the_cli_assign(fitted, synth_small, tmp_path):
    model, run = fitted
    cli("causal", "assign", str(run), "--dataset", str(synth_small), "--out", str(tmp_path / "r.npy"))
    ref = np.load(tmp_path / "r.npy")
    ds = macca.load_dataset(synth_small)
    assert ref.shape == (len(ds), ds.n_agents)
    np.testing.assert_array_equal(model.assign_dataset(synth_small), ref)
    # On arrays: joint state and per-agent actions; a loaded model gives the same.
    r = model.assign(ds.joint_state(), ds.actions)
    np.testing.assert_allclose(r, ref, rtol=0, atol=1e-6)
    np.testing.assert_allclose(macca.causal.load(run).assign(ds.joint_state(), ds.joint_action()), ref, atol=1e-6)


def test_masks_have_names_and_find_the_parents(fitted, synth_small):
    model, run = fitted
    m = model.masks()
    n, ds, da = model.n_agents, model.state_dim, model.action_dim
    assert m.state_soft.shape == (n, ds) and m.state_binary.dtype == bool
    assert m.action_soft.shape == (n, da) and len(m.state_features) == ds and len(m.action_features) == da
    card = macca.load_dataset(synth_small).card
    true = card["true_parents"]
    # Each agent's true state parents are kept (600 steps suffice on `linear`).
    for i in range(n):
        assert set(true["state"][i]) <= set(np.flatnonzero(m.state_binary[i]).tolist())
    s, a = m.parents(0)
    assert all(f in m.state_features for f in s)


def test_fit_on_a_users_own_arrays(tmp_path):
    g = rng(5)
    t, n = 2000, 2
    obs = g.normal(size=(t, n, 3)).astype(np.float32)
    act = g.uniform(-1, 1, size=(t, n, 1)).astype(np.float32)
    # Agent 0's reward is its first feature, agent 1's its third: only their sum is seen.
    r0, r1 = obs[:, 0, 0], 0.5 * obs[:, 1, 2]
    ds = macca.Dataset.from_arrays(obs, act, r0 + r1, episode_length=25)
    model = macca.causal.fit(ds, tmp_path / "fit", progress=False, steps=1500, l1_warmup=200, l1_ramp=300)
    r = model.assign(ds.joint_state(), ds.actions)
    assert r.shape == (t, n)
    # The assigned rewards add up to the team reward ...
    team = r0 + r1
    assert np.mean((r.sum(axis=1) - team) ** 2) < 0.01 * np.var(team)
    # ... and the masks keep exactly the two causes (joint state: agent 0's
    # feature 0 is dimension 0, agent 1's feature 2 is dimension 5), no action.
    m = model.masks()
    assert np.flatnonzero(m.state_binary.any(axis=0)).tolist() == [0, 5]
    assert not m.action_binary.any()


def test_bad_inputs_raise(fitted, synth_small, tmp_path):
    model, run = fitted
    with pytest.raises(ValueError, match=r"state: expected shape \[T, "):
        model.assign(np.zeros((4, 3)), np.zeros((4, model.action_dim)))
    with pytest.raises(ValueError, match="actions: expected shape"):
        model.assign(np.zeros((4, model.state_dim)), np.zeros((5, model.action_dim)))
    s = np.zeros((4, model.state_dim))
    s[1, 2] = np.nan
    with pytest.raises(ValueError, match=r"state\[1\]\[2\] is NaN"):
        model.assign(s, np.zeros((4, model.action_dim)))
    with pytest.raises(ValueError, match="masks.json|missing|model"):
        macca.causal.load(tmp_path / "nothing")
    # A finished fit of other options is not taken for this one (nor replaced without overwrite=True).
    with pytest.raises(ValueError, match="a finished fit of another configuration.*overwrite=True"):
        macca.causal.fit(synth_small, run, progress=False)
    with pytest.raises(ValueError, match="invalid type"):
        macca.causal.fit(synth_small, tmp_path / "x", progress=False, steps="many")


CHILD = r"""
import signal, sys, macca
# A shell's background job starts with SIGINT ignored, and Python then installs no handler of its own.
signal.signal(signal.SIGINT, signal.default_int_handler)
try:
    macca.causal.fit(sys.argv[1], sys.argv[2], progress=lambda step, total, *f: print("step", step, flush=True),
                     steps=2000, log_every=50, l1_warmup=100, l1_ramp=200, hidden=64, batch_size=256)
    print("FINISHED", flush=True)
except KeyboardInterrupt as e:
    print("INTERRUPTED", e, flush=True)
    sys.exit(3)
"""


def test_keyboard_interrupt_leaves_a_checkpoint_that_resumes(synth_small, tmp_path):
    run = tmp_path / "fit"
    env = dict(os.environ, PYTHONPATH=str(ROOT / "python" / "tests"))
    p = subprocess.Popen(
        [sys.executable, "-c", CHILD, str(synth_small), str(run)], stdout=subprocess.PIPE, text=True, env=env
    )
    lines = []
    for line in p.stdout:
        lines.append(line)
        if line.startswith("step") and int(line.split()[1]) >= 500:
            p.send_signal(signal.SIGINT)
            break
    rest = p.stdout.read()
    assert p.wait(timeout=120) == 3, rest
    assert "INTERRUPTED" in rest and "resumes" in rest
    assert (run / "fit-checkpoint.safetensors").is_file() and not (run / "masks.json").exists()
    done = json.loads((run / "fit-state.json").read_text())["step"]
    assert 500 <= done < 2000
    # The next call resumes, to the numbers of an uninterrupted fit.
    opts = dict(steps=2000, log_every=50, l1_warmup=100, l1_ramp=200, hidden=64, batch_size=256)
    macca.causal.fit(synth_small, run, progress=False, **opts)
    cli("causal", "fit", "--dataset", str(synth_small), "--out", str(tmp_path / "whole"), *cli_sets(opts))
    assert json.loads((run / "masks.json").read_text()) == json.loads((tmp_path / "whole" / "masks.json").read_text())
