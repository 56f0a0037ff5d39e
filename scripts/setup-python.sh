#!/usr/bin/env bash
# setup-python.sh - the Python package (python/, native module crates/macca-py)
# built with maturin and installed into <repo>/.venv, with its test tools.
#
#   scripts/setup-python.sh          (idempotent; rebuilds the native module
#                                      only when the Rust code changed)
# Env: PYTHON       interpreter for the venv (default: python3; CPython >= 3.9)
#      MACCA_VENV   the venv (default: <repo>/.venv)
#
# The native module links the libtorch of scripts/setup-libtorch.sh (run first
# here): its run path is <repo>/.libtorch/lib, then the cache it points at, so
# `import macca` needs no environment variable. See docs/python.md.
set -euo pipefail
REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd -P)"
cd "$REPO"
PYTHON="${PYTHON:-python3}"
VENV="${MACCA_VENV:-$REPO/.venv}"
msg() { printf 'setup-python: %s\n' "$*"; }

scripts/setup.sh >/dev/null
if [[ ! -x "$VENV/bin/python" ]]; then
    msg "creating $VENV"
    "$PYTHON" -m venv "$VENV"
fi
# The pinned build and test tools (a no-op when they are there).
if ! "$VENV/bin/pip" install -q --disable-pip-version-check -r python/requirements.txt; then
    msg "error: pip could not install python/requirements.txt into $VENV" >&2
    exit 1
fi
msg "building the native module (cargo, release) and installing macca into $VENV"
PATH="$VENV/bin:$PATH" "$VENV/bin/pip" install -q --disable-pip-version-check \
    --no-build-isolation --no-deps --force-reinstall ./python
"$VENV/bin/python" -c "import macca; print('setup-python: import macca', macca.__version__, '(libtorch', macca.LIBTORCH_VERSION + ')')"
