"""How the native module finds libtorch at import time: by its run path (the
checkout's .libtorch/lib, then the cache), or MACCA_LIBTORCH."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import macca

CHECK = "import macca, sys; maps = open('/proc/self/maps').read(); " \
        "print([l.split()[-1] for l in maps.splitlines() if l.endswith('libtorch_cpu.so')][0])"


def run(env_extra):
    env = {k: v for k, v in os.environ.items() if k not in ("MACCA_LIBTORCH", "LD_LIBRARY_PATH")}
    env.update(env_extra)
    return subprocess.run([sys.executable, "-c", CHECK], capture_output=True, text=True, env=env)


def test_the_run_path_finds_the_set_up_libtorch():
    r = run({})
    assert r.returncode == 0, r.stderr
    loaded = Path(r.stdout.strip()).resolve()
    cache = Path(os.environ.get("MACCA_CACHE", Path.home() / ".cache" / "macca")) / "libtorch-2.11.0"
    assert loaded == (cache / "lib" / "libtorch_cpu.so").resolve()
    assert macca.LIBTORCH_VERSION == "2.11.0"


def test_macca_libtorch_names_another_one(tmp_path):
    cache = Path(os.environ.get("MACCA_CACHE", Path.home() / ".cache" / "macca")) / "libtorch-2.11.0"
    r = run({"MACCA_LIBTORCH": str(cache)})
    assert r.returncode == 0, r.stderr
    r = run({"MACCA_LIBTORCH": str(tmp_path)})
    assert r.returncode != 0
    assert "MACCA_LIBTORCH" in r.stderr and "libc10.so not found" in r.stderr
