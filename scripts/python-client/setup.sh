#!/usr/bin/env bash
# Creates the project-local venv .venvs/grpc with grpcio-tools and generates Python stubs from
# proto/panodepth/v1/depth.proto into scripts/python-client/gen/. Idempotent: re-running only
# regenerates the stubs.
set -euo pipefail
root="$(cd "$(dirname "$0")/../.." && pwd)"
venv="$root/.venvs/grpc"
if [[ ! -x "$venv/bin/python" ]]; then
  python3 -m venv "$venv"
fi
if ! "$venv/bin/python" -c 'import grpc_tools, grpc_health' 2>/dev/null; then
  "$venv/bin/pip" install --quiet 'grpcio-tools>=1.60' 'grpcio-health-checking>=1.60' 'numpy>=1.24'
fi
out="$root/scripts/python-client/gen"
mkdir -p "$out"
"$venv/bin/python" -m grpc_tools.protoc -I "$root/proto" --python_out="$out" --grpc_python_out="$out" \
  "$root/proto/panodepth/v1/depth.proto"
touch "$out/panodepth/__init__.py" "$out/panodepth/v1/__init__.py"
echo "stubs in $out (python: $venv/bin/python)"
