#!/usr/bin/env bash
# setup-hdf5.sh - the system HDF5 library that macca-data's CFCQL/MACCA .h5
# interchange links (crate hdf5-metno over libhdf5): Debian's libhdf5-dev,
# installed with apt when pkg-config does not find `hdf5`. Idempotent; fast
# when present. Needs root (or sudo) only to install.
set -euo pipefail
msg() { printf 'setup-hdf5: %s\n' "$*"; }
die() { printf 'setup-hdf5: error: %s\n' "$*" >&2; exit 1; }

if command -v pkg-config >/dev/null 2>&1 && pkg-config --exists hdf5; then
    msg "libhdf5 $(pkg-config --modversion hdf5) found"
    exit 0
fi
command -v apt-get >/dev/null 2>&1 \
    || die "libhdf5 not found and apt-get is not available: install HDF5 1.10-1.14 development files (pkg-config name 'hdf5')"
SUDO=""
if [[ "$(id -u)" != 0 ]]; then
    command -v sudo >/dev/null 2>&1 || die "libhdf5-dev is missing; install it as root: apt-get install libhdf5-dev pkg-config"
    SUDO="sudo"
fi
msg "installing libhdf5-dev and pkg-config with apt-get"
export DEBIAN_FRONTEND=noninteractive
if ! $SUDO apt-get install -y -q libhdf5-dev pkg-config >/dev/null 2>&1; then
    $SUDO apt-get update -q >/dev/null 2>&1 || die "apt-get update failed"
    $SUDO apt-get install -y -q libhdf5-dev pkg-config >/dev/null || die "apt-get install libhdf5-dev failed"
fi
pkg-config --exists hdf5 || die "libhdf5-dev installed, but pkg-config does not find 'hdf5'"
msg "installed libhdf5 $(pkg-config --modversion hdf5)"
