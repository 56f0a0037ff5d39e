#!/usr/bin/env bash
# setup.sh - everything the Rust build needs beyond crates: libtorch 2.11.0
# (scripts/setup-libtorch.sh, from the PyPI wheels) and the system HDF5 library
# (scripts/setup-hdf5.sh, Debian's libhdf5-dev). Idempotent; fast when done.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
scripts/setup-libtorch.sh
scripts/setup-hdf5.sh
