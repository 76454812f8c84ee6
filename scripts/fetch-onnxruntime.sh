#!/usr/bin/env bash
# Fetches the ONNX Runtime shared library that panodepth loads at run time (ort's `load-dynamic`).
#
# Why a PyPI wheel: crates.io's `ort` would download its binaries from a CDN, which these machines
# cannot reach; the official `onnxruntime` wheel on PyPI carries the same library (CPU build).
# Idempotent (does nothing when the pinned library is already in place) and checksum-pinned.
#
#   scripts/fetch-onnxruntime.sh            # CPU library -> third_party/onnxruntime/lib/
#
# The CUDA build (wheel `onnxruntime-gpu`, core and providers from the same wheel) is fetched by the
# CUDA Dockerfile; never mix its providers with this CPU core.
set -euo pipefail

VERSION=1.31.1
WHEEL="onnxruntime-${VERSION}-cp312-cp312-manylinux_2_28_x86_64.whl"
WHEEL_SHA256=1f3dea47f2f0e5117c2404cea7d21fd253ae7836a3bf167a501cdfbb2600d536
LIB_SHA256=fc44112fbe06d7d689c57e11d3862031f64711007e4ee020f8eed5185fd2c1d3

root="$(cd "$(dirname "$0")/.." && pwd)"
dest="${ORT_FETCH_DEST:-$root/third_party/onnxruntime}"
lib="$dest/lib/libonnxruntime.so.${VERSION}"

if [ -f "$lib" ] && echo "$LIB_SHA256  $lib" | sha256sum --check --status; then
    exit 0
fi

tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT
echo "fetching ONNX Runtime ${VERSION} (PyPI wheel onnxruntime==${VERSION}) ..." >&2
python3 -m pip download --quiet --no-deps --only-binary=:all: \
    --platform manylinux_2_28_x86_64 --python-version 3.12 --implementation cp \
    "onnxruntime==${VERSION}" -d "$tmp"
echo "$WHEEL_SHA256  $tmp/$WHEEL" | sha256sum --check --status \
    || { echo "checksum mismatch for $WHEEL" >&2; exit 1; }

mkdir -p "$dest/lib"
python3 - "$tmp/$WHEEL" "$dest/lib" <<'PY'
import sys, zipfile, os
wheel, out = sys.argv[1], sys.argv[2]
with zipfile.ZipFile(wheel) as z:
    for name in z.namelist():
        base = os.path.basename(name)
        if base.startswith("libonnxruntime"):
            with z.open(name) as src, open(os.path.join(out, base), "wb") as dst:
                dst.write(src.read())
PY
echo "$LIB_SHA256  $lib" | sha256sum --check --status || { echo "library checksum mismatch" >&2; exit 1; }
ln -sf "libonnxruntime.so.${VERSION}" "$dest/lib/libonnxruntime.so"
echo "ONNX Runtime ${VERSION} in $dest/lib" >&2
