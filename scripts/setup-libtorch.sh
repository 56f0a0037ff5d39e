#!/usr/bin/env bash
# setup-libtorch.sh - put a CPU-only libtorch 2.11.0 (the version torch-sys 0.24
# / tch 0.24 expects) into a per-user cache and point <repo>/.libtorch at it.
#
# Source: the official PyPI wheels (download.pytorch.org is not needed):
#   torch==2.11.0 (manylinux_2_28 x86_64, cp311), which contains include/, lib/
#   and share/cmake/ just like the libtorch zip, plus the two CUDA runtime
#   wheels whose libraries libtorch_cpu.so links against even on CPU
#   (libcudart.so.13, libcupti.so.13).
#
# Resulting layout (LIBTORCH for torch-sys):
#   ${MACCA_CACHE:-$HOME/.cache/macca}/libtorch-2.11.0/
#     include/ share/ build-version
#     lib/   libtorch_cpu.so libtorch.so libc10.so libgomp.so.1 ...
#            libcudart.so.13 libcupti.so.13   <- found via libtorch_cpu's $ORIGIN rpath
#     .macca-libtorch-complete                <- marker, written last
# The CUDA-only libraries of the wheel (libtorch_cuda*.so, libc10_cuda.so,
# libtorch_nvshmem.so, libcaffe2_nvrtc.so) and libtorch_python.so are left
# out: they need cuBLAS/cuDNN/NCCL/... which are not installed.  Without
# libtorch_cuda.so in lib/, torch-sys does not link it, so tch is CPU-only.
# (lib/libtorch.so still lists libtorch_cuda.so as NEEDED, so it cannot be
# loaded by itself; Rust binaries never load it because rustc links with
# --as-needed and tch uses no symbol from it.  Do not add
# "-Wl,--no-as-needed -ltorch" link args.)
#
# Usage: scripts/setup-libtorch.sh        (idempotent; fast when cached)
# Env:   MACCA_CACHE   cache root (default: $HOME/.cache/macca)
#        PYTHON        interpreter whose pip is used (default: python3)
set -euo pipefail

readonly TORCH_VERSION="2.11.0"
readonly CUDART_VERSION="13.0.96"
readonly CUPTI_VERSION="13.0.85"
# sha256 of the exact wheels chosen by the pinned platform/python tags below.
readonly TORCH_SHA256="7aa2f9bbc6d4595ba72138026b2074be1233186150e9292865e04b7a63b8c67a"
readonly CUDART_SHA256="7f82250d7782aa23b6cfe765ecc7db554bd3c2870c43f3d1821f1d18aebf0548"
readonly CUPTI_SHA256="4eb01c08e859bf924d222250d2e8f8b8ff6d3db4721288cf35d14252a4d933c8"

readonly NAME="libtorch-${TORCH_VERSION}"
CACHE_ROOT="${MACCA_CACHE:-${HOME:?HOME is not set}/.cache/macca}"
[[ "$CACHE_ROOT" == /* ]] || CACHE_ROOT="$PWD/$CACHE_ROOT"   # symlink target must be absolute
readonly CACHE_ROOT
readonly DEST="${CACHE_ROOT}/${NAME}"
readonly MARKER="${DEST}/.macca-libtorch-complete"
REPO_ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd -P)"
readonly REPO_ROOT
readonly LINK="${REPO_ROOT}/.libtorch"
PYTHON="${PYTHON:-python3}"

msg() { printf 'setup-libtorch: %s\n' "$*"; }
die() { printf 'setup-libtorch: error: %s\n' "$*" >&2; exit 1; }

# Point <repo>/.libtorch at the cache (atomic replace of the symlink).
link_repo() {
    if [[ -e "$LINK" && ! -L "$LINK" ]]; then
        die "$LINK exists and is not a symlink; remove it and rerun"
    fi
    if [[ -L "$LINK" && "$(readlink "$LINK")" == "$DEST" ]]; then
        return 0
    fi
    local tmp_link="${LINK}.tmp.$$"
    ln -sfn "$DEST" "$tmp_link"
    mv -Tf "$tmp_link" "$LINK"
}

# torch-sys settings that would bypass or alter this install (cargo's [env]
# cannot unset variables, so just say so).
for var in LIBTORCH_USE_PYTORCH LIBTORCH_LIB LIBTORCH_INCLUDE LIBTORCH_STATIC; do
    if [[ -n "${!var+set}" ]]; then
        printf 'setup-libtorch: warning: %s is set in the environment; unset it or torch-sys will not use %s\n' \
            "$var" "$LINK" >&2
    fi
done

# ---- fast path: complete install already cached --------------------------
if [[ -f "$MARKER" ]]; then
    link_repo
    msg "libtorch ${TORCH_VERSION} already installed at ${DEST} (.libtorch -> it)"
    exit 0
fi

# ---- checks ----------------------------------------------------------------
[[ "$(uname -s)" == "Linux" && "$(uname -m)" == "x86_64" ]] \
    || die "only Linux x86_64 is supported (got $(uname -s) $(uname -m))"
command -v "$PYTHON" >/dev/null 2>&1 || die "'$PYTHON' not found (set PYTHON=...)"
"$PYTHON" -m pip --version >/dev/null 2>&1 || die "'$PYTHON -m pip' is not available"
command -v ldd >/dev/null 2>&1 || die "ldd not found"

mkdir -p "$CACHE_ROOT"

# ---- serialize concurrent runs ---------------------------------------------
if command -v flock >/dev/null 2>&1; then
    exec 9>"${CACHE_ROOT}/.${NAME}.lock"
    flock 9 || die "could not lock ${CACHE_ROOT}/.${NAME}.lock"
    if [[ -f "$MARKER" ]]; then   # another run finished while we waited
        link_repo
        msg "libtorch ${TORCH_VERSION} already installed at ${DEST} (.libtorch -> it)"
        exit 0
    fi
fi

start_s=$SECONDS

# Leftovers of interrupted runs: temp dirs, and a DEST without marker (which
# can only come from a run killed between the rename and the marker write).
rm -rf "${CACHE_ROOT}/.tmp-${NAME}."* "${CACHE_ROOT}/${NAME}.pip.log"
if [[ -e "$DEST" ]]; then
    msg "removing incomplete ${DEST}"
    rm -rf "$DEST"
fi

TMP="$(mktemp -d "${CACHE_ROOT}/.tmp-${NAME}.XXXXXX")"
trap 'rm -rf "$TMP"' EXIT
trap 'exit 130' INT TERM HUP

# ---- download --------------------------------------------------------------
msg "downloading torch==${TORCH_VERSION} (~530 MB) + CUDA runtime wheels with pip..."
cat >"$TMP/requirements.txt" <<EOF
torch==${TORCH_VERSION} --hash=sha256:${TORCH_SHA256}
nvidia-cuda-runtime==${CUDART_VERSION} --hash=sha256:${CUDART_SHA256}
nvidia-cuda-cupti==${CUPTI_VERSION} --hash=sha256:${CUPTI_SHA256}
EOF
pip_log="$TMP/pip.log"
# Platform/python tags are pinned so the same files are chosen whatever the
# local Python version is; --no-cache-dir avoids a second 530 MB copy in
# pip's own cache.
if ! "$PYTHON" -m pip download --quiet --no-deps --no-cache-dir \
        --only-binary=:all: --require-hashes \
        --implementation cp --python-version 3.11 --abi cp311 \
        --platform manylinux_2_28_x86_64 --platform manylinux_2_25_x86_64 \
        --platform manylinux_2_17_x86_64 --platform manylinux2014_x86_64 \
        -d "$TMP/wheels" -r "$TMP/requirements.txt" >"$pip_log" 2>&1; then
    last="$(grep -m1 'ERROR' "$pip_log" || tail -n1 "$pip_log")"
    cp -f "$pip_log" "${CACHE_ROOT}/${NAME}.pip.log"
    die "pip download failed: ${last:-unknown error} (full log: ${CACHE_ROOT}/${NAME}.pip.log)"
fi

# ---- unpack ----------------------------------------------------------------
msg "unpacking..."
STAGE="$TMP/$NAME"
"$PYTHON" - "$TMP/wheels" "$STAGE" <<'PY' || die "unpacking the wheels failed"
import glob, os, re, shutil, sys, zipfile

wheels, stage = sys.argv[1], sys.argv[2]

def one(pattern):
    found = glob.glob(os.path.join(wheels, pattern))
    if len(found) != 1:
        sys.exit(f"expected one wheel matching {pattern}, found {found}")
    return found[0]

# CUDA-only libraries (they need cuBLAS, cuDNN, NCCL, ...) and the Python binding.
skip_lib = re.compile(r"(cuda|nvshmem|nvrtc|python)")

def extract(zf, member, target):
    os.makedirs(os.path.dirname(target), exist_ok=True)
    with zf.open(member) as src, open(target + ".part", "wb") as dst:
        shutil.copyfileobj(src, dst, 1 << 20)
    os.replace(target + ".part", target)
    if target.endswith((".so",)) or ".so." in target:
        os.chmod(target, 0o755)

with zipfile.ZipFile(one("torch-*.whl")) as zf:
    for info in zf.infolist():
        name = info.filename
        if info.is_dir():
            continue
        if name.startswith(("torch/include/", "torch/share/")):
            pass
        elif name.startswith("torch/lib/"):
            base = name[len("torch/lib/"):]
            if "/" in base or not (".so" in base) or skip_lib.search(base):
                continue
        else:
            continue
        extract(zf, info, os.path.join(stage, name[len("torch/"):]))
    version = re.search(r"__version__\s*=\s*'([^']+)'",
                        zf.read("torch/version.py").decode()).group(1)

for pattern, lib in (("nvidia_cuda_runtime-*.whl", "libcudart.so.13"),
                     ("nvidia_cuda_cupti-*.whl", "libcupti.so.13")):
    with zipfile.ZipFile(one(pattern)) as zf:
        extract(zf, "nvidia/cu13/lib/" + lib, os.path.join(stage, "lib", lib))

# torch-sys reads this file and checks the version (e.g. "2.11.0+cu130").
with open(os.path.join(stage, "build-version"), "w") as f:
    f.write(version + "\n")
PY
rm -rf "$TMP/wheels"

# ---- verify ----------------------------------------------------------------
[[ -f "$STAGE/include/torch/csrc/api/include/torch/torch.h" ]] || die "torch headers missing in wheel"
[[ "$(cat "$STAGE/build-version")" == "${TORCH_VERSION}"* ]] \
    || die "wheel has version $(cat "$STAGE/build-version"), expected ${TORCH_VERSION}"
for lib in libtorch_cpu.so libc10.so libtorch.so libgomp.so.1 libcudart.so.13 libcupti.so.13; do
    [[ -f "$STAGE/lib/$lib" ]] || die "lib/$lib missing after unpacking"
done
# (libtorch.so is not checked: it NEEDs the omitted libtorch_cuda.so, see top.)
for lib in libtorch_cpu.so libc10.so libgomp.so.1 libcudart.so.13 libcupti.so.13; do
    missing="$(ldd "$STAGE/lib/$lib" 2>&1 | grep 'not found' | tr -s ' \t\n' ' ' || true)"
    [[ -z "$missing" ]] || die "lib/$lib has unresolved dependencies:${missing}"
done

# ---- commit: rename into place, then write the marker ----------------------
mv -T "$STAGE" "$DEST"
printf 'libtorch %s (%s) from PyPI torch==%s, nvidia-cuda-runtime==%s, nvidia-cuda-cupti==%s; CPU-only; installed %s\n' \
    "$TORCH_VERSION" "$(cat "$DEST/build-version")" "$TORCH_VERSION" "$CUDART_VERSION" "$CUPTI_VERSION" \
    "$(date -u +%Y-%m-%dT%H:%M:%SZ)" >"${MARKER}.tmp"
mv -f "${MARKER}.tmp" "$MARKER"

link_repo
msg "installed libtorch ${TORCH_VERSION} at ${DEST} ($(du -sh "$DEST" | cut -f1), $((SECONDS - start_s))s); .libtorch -> it"
