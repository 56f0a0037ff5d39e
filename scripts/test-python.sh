#!/usr/bin/env bash
# test-python.sh - the Python package's tests and the two examples, against the
# macca binary of this checkout (target/release/macca, built by
# `cargo test --release --workspace`).
set -euo pipefail
REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd -P)"
cd "$REPO"
VENV="${MACCA_VENV:-$REPO/.venv}"
scripts/setup-python.sh
[[ -x target/release/macca ]] || cargo build --release -p macca-cli
"$VENV/bin/python" -m pytest -q python/tests
"$VENV/bin/python" examples/policy_loop.py --iterations 6
"$VENV/bin/python" examples/fit_own_arrays.py --steps 2000
