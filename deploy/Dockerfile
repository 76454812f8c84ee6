# syntax=docker/dockerfile:1.7
#
# panodepth gRPC depth service, CPU image.
#
#   docker build -f deploy/Dockerfile -t panodepth:cpu .          # from the repository root
#   docker run --rm -p 50051:50051 -p 9090:9090 panodepth:cpu
#
# Until the training issue ships models/padenet-lite.onnx, a smoke image can carry the committed
# tiny test model instead:  --build-arg MODEL=tests/data/tiny-padenet.onnx
#
# Ports: 50051 gRPC (panodepth.v1.DepthEstimation, grpc.health.v1, reflection; plaintext unless
#        PANODEPTH_TLS_CERT/KEY are set), 9090 Prometheus metrics (GET /metrics).
# The build context is the repository root; deploy/Dockerfile.dockerignore (BuildKit reads the
# ignore file named after the Dockerfile) keeps target/, third_party/ and the venvs out of it.

ARG RUST_IMAGE=rust:1.95-slim-bookworm
ARG RUNTIME_IMAGE=debian:bookworm-slim

# ---------------------------------------------------------------------------------------------
# ONNX Runtime: the CPU library from the PyPI wheel onnxruntime==1.31.1, checksum-pinned, by the
# same script `make test` uses (scripts/fetch-onnxruntime.sh: pip download + sha256 of the wheel
# and of the library). Its own stage so that a source change does not download it again.
FROM ${RUST_IMAGE} AS onnxruntime
RUN apt-get update \
 && apt-get install -y --no-install-recommends python3 python3-pip ca-certificates \
 && rm -rf /var/lib/apt/lists/*
COPY scripts/fetch-onnxruntime.sh /src/scripts/fetch-onnxruntime.sh
RUN ORT_FETCH_DEST=/opt/onnxruntime bash /src/scripts/fetch-onnxruntime.sh \
 && ls -l /opt/onnxruntime/lib

# ---------------------------------------------------------------------------------------------
# Release build of the one binary. protox compiles the proto (no protoc); ort is built with
# load-dynamic (nothing downloaded, nothing linked: the library is opened at run time).
FROM ${RUST_IMAGE} AS build
# make: tikv-jemalloc-sys builds jemalloc (the service's allocator) from source with it; the slim
# image has gcc but not make.
RUN apt-get update \
 && apt-get install -y --no-install-recommends make \
 && rm -rf /var/lib/apt/lists/*
WORKDIR /src
# Debug info off in the image (the release profile keeps it for local profiling).
ENV CARGO_PROFILE_RELEASE_DEBUG=0 CARGO_TERM_COLOR=never
COPY . .
RUN --mount=type=cache,target=/usr/local/cargo/registry \
    --mount=type=cache,target=/src/target \
    cargo build --release --locked --bin panodepth \
 && install -D -m 0755 target/release/panodepth /out/panodepth

# ---------------------------------------------------------------------------------------------
FROM ${RUNTIME_IMAGE} AS runtime
# libonnxruntime needs glibc >= 2.28 and libstdc++ (bookworm: 2.36); nothing else.
RUN apt-get update \
 && apt-get install -y --no-install-recommends libstdc++6 \
 && rm -rf /var/lib/apt/lists/* \
 && groupadd --system --gid 10001 panodepth \
 && useradd --system --uid 10001 --gid 10001 --home-dir /nonexistent --no-create-home --shell /usr/sbin/nologin panodepth

# The model the image serves (the default; override at build time, or mount one and set PANODEPTH_MODEL).
ARG MODEL=models/padenet-lite.onnx

COPY --from=build /out/panodepth /opt/panodepth/bin/panodepth
COPY --from=onnxruntime /opt/onnxruntime/lib/ /opt/panodepth/lib/
COPY ${MODEL} /opt/panodepth/models/padenet-lite.onnx

# Every flag of `panodepth serve` is also a PANODEPTH_* variable (see `panodepth serve --help`).
# Listen on all interfaces inside the container; the health check asks over loopback.
ENV ORT_DYLIB_PATH=/opt/panodepth/lib/libonnxruntime.so \
    PANODEPTH_MODEL=/opt/panodepth/models/padenet-lite.onnx \
    PANODEPTH_LISTEN=0.0.0.0:50051 \
    PANODEPTH_METRICS_LISTEN=0.0.0.0:9090 \
    PANODEPTH_DEVICE=cpu \
    PANODEPTH_SERVER=http://127.0.0.1:50051 \
    PATH=/opt/panodepth/bin:$PATH

WORKDIR /opt/panodepth
USER 10001:10001
EXPOSE 50051/tcp 9090/tcp

# SERVING only once the model is loaded, contract-checked and warmed; NOT_SERVING while draining.
# `panodepth health` asks grpc.health.v1 at $PANODEPTH_SERVER and exits 0 only on SERVING.
HEALTHCHECK --interval=10s --timeout=5s --start-period=60s --retries=3 CMD ["/opt/panodepth/bin/panodepth", "health"]

# SIGTERM: NOT_SERVING, stop accepting, finish in-flight calls within PANODEPTH_DRAIN_TIMEOUT_S
# (default 30 s), exit 0. Give `docker stop` more than that: docker stop -t 40 (compose: stop_grace_period).
STOPSIGNAL SIGTERM
ENTRYPOINT ["/opt/panodepth/bin/panodepth"]
CMD ["serve"]
