#!/usr/bin/env bash
# End-to-end check of the Python client: set up the venv/stubs, start `panodepth serve` on a free
# port with MODEL (default: the committed tiny test model), run client.py, stop the server.
set -euo pipefail
root="$(cd "$(dirname "$0")/../.." && pwd)"
model="${MODEL:-$root/tests/data/tiny-padenet.onnx}"
bash "$root/scripts/python-client/setup.sh"
bin="${PANODEPTH_BIN:-}"
if [[ -z "$bin" ]]; then
  (cd "$root" && cargo build --quiet --bin panodepth)
  bin="${CARGO_TARGET_DIR:-$root/target}/debug/panodepth"
fi
port=$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])')
mport=$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])')
ORT_DYLIB_PATH="${ORT_DYLIB_PATH:-$root/third_party/onnxruntime/lib/libonnxruntime.so}" \
  "$bin" serve --listen "127.0.0.1:$port" --metrics-listen "127.0.0.1:$mport" --model "$model" &
pid=$!
trap 'kill $pid 2>/dev/null || true' EXIT
for _ in $(seq 100); do
  "$bin" health --server "http://127.0.0.1:$port" >/dev/null 2>&1 && break
  sleep 0.2
done
"$root/.venvs/grpc/bin/python" "$root/scripts/python-client/client.py" --server "127.0.0.1:$port"
kill -TERM $pid
wait $pid
echo "server exited $?"
