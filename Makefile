# The two commands the README promises. Each does its own set-up: cargo fetches every crate.
.PHONY: test demo bench-sgm serve deploy-check

deploy-check:
	bash deploy/check.sh

# Whole test suite (unit, property and integration tests of every workspace crate).
# ONNX Runtime (the inference engine and the export parity tests load it) is fetched first;
# deploy/check.sh then validates the deployment files and scrapes a live server with Prometheus.
test:
	bash scripts/fetch-onnxruntime.sh
	cargo test --workspace --locked
	bash deploy/check.sh

# The main job for now: render a synthetic stereo room and match it with SGM.
demo:
	cargo run --release --locked -- synth --out target/demo/rooms --count 1 --seed 1
	cargo run --release --locked -- sgm --top target/demo/rooms/0_synth_color_0_Up_0.0.png \
		--bottom target/demo/rooms/0_synth_color_0_Left_Down_0.0.png --baseline 0.26 --out target/demo/sgm

bench-sgm:
	bash scripts/bench-sgm.sh

# The gRPC depth service on 127.0.0.1:50051 (metrics on :9090) with the shipped model.
serve:
	bash scripts/fetch-onnxruntime.sh
	cargo run --release --locked -- serve --model models/padenet-lite.onnx
