"""Shared fixtures: the `macca` binary of this checkout and small datasets."""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]


def macca_bin() -> Path:
    """The release binary `cargo test --release` built (MACCA_BIN overrides)."""
    p = Path(os.environ.get("MACCA_BIN", ROOT / "target" / "release" / "macca"))
    if not p.is_file():
        pytest.fail(f"{p}: the macca binary is missing (run cargo build --release -p macca-cli)")
    return p


def cli(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    r = subprocess.run([str(macca_bin()), *args], capture_output=True, text=True)
    if check and r.returncode != 0:
        raise AssertionError(f"macca {' '.join(args)} failed ({r.returncode}): {r.stderr.strip()}")
    return r


@pytest.fixture(scope="session")
def cn_small(tmp_path_factory) -> Path:
    """A 500-transition CN Expert dataset collected by the CLI (seed 3)."""
    d = tmp_path_factory.mktemp("data") / "cn-expert"
    cli("collect", "--env", "cn", "--tier", "expert", "--transitions", "500", "--seed", "3", "--out", str(d))
    return d


@pytest.fixture(scope="session")
def synth_small(tmp_path_factory) -> Path:
    """The synthetic `linear` family at 2,000 transitions (known parents)."""
    d = tmp_path_factory.mktemp("data") / "linear"
    cli("causal", "synth", "--task", "linear", "--transitions", "2000", "--seed", "1", "--out", str(d))
    return d


def rng(seed: int = 0) -> np.random.Generator:
    return np.random.default_rng(seed)


__all__ = ["ROOT", "cli", "macca_bin", "rng", "shutil"]
