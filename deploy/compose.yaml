# panodepth + Prometheus + Grafana on one machine.
#
#   docker compose -f deploy/compose.yaml up --build -d
#   panodepth health --server http://127.0.0.1:50051        # or: docker compose -f deploy/compose.yaml ps
#   open http://127.0.0.1:3000  (Grafana, dashboard "panodepth"),  http://127.0.0.1:9091  (Prometheus)
#
# GPU host (NVIDIA Container Toolkit): add `-f deploy/compose.cuda.yaml` after this file.
# Until models/padenet-lite.onnx exists: PANODEPTH_IMAGE_MODEL=tests/data/tiny-padenet.onnx docker compose ... up --build
name: panodepth

services:
  panodepth:
    build:
      context: ..
      dockerfile: deploy/Dockerfile
      args:
        MODEL: ${PANODEPTH_IMAGE_MODEL:-models/padenet-lite.onnx}
    image: panodepth:cpu
    environment:
      # Threads: SESSIONS requests computed at once, each with INTRA_THREADS ORT threads; SGM has its
      # own pool of SGM_THREADS. Size them to the cores the container gets.
      PANODEPTH_SESSIONS: "2"
      PANODEPTH_INTRA_THREADS: "1"
      PANODEPTH_SGM_THREADS: "2"
      PANODEPTH_MAX_IN_FLIGHT: "16"
      PANODEPTH_DRAIN_TIMEOUT_S: "30"
      PANODEPTH_LOG_JSON: "true"
    ports:
      - "50051:50051"            # gRPC
      - "127.0.0.1:9464:9090"    # /metrics, for a look from the host (Prometheus scrapes it inside the network)
    # SIGTERM starts the drain (at most PANODEPTH_DRAIN_TIMEOUT_S); give it that plus a margin.
    stop_grace_period: 40s
    restart: unless-stopped
    read_only: true
    tmpfs:
      - /tmp
    security_opt:
      - no-new-privileges:true
    cap_drop:
      - ALL
    # The image's HEALTHCHECK (`panodepth health`) marks the container healthy once SERVING.

  prometheus:
    image: prom/prometheus:v2.55.1
    command:
      - --config.file=/etc/prometheus/prometheus.yml
      - --storage.tsdb.path=/prometheus
      - --storage.tsdb.retention.time=15d
      - --web.enable-lifecycle
    volumes:
      # prometheus.yml + rules/ (checked by deploy/check.sh with promtool)
      - ./prometheus:/etc/prometheus:ro
      - prometheus-data:/prometheus
    ports:
      - "127.0.0.1:9091:9090"
    depends_on:
      - panodepth
    restart: unless-stopped

  grafana:
    image: grafana/grafana:11.6.0
    environment:
      GF_SECURITY_ADMIN_USER: ${GRAFANA_ADMIN_USER:-admin}
      GF_SECURITY_ADMIN_PASSWORD: ${GRAFANA_ADMIN_PASSWORD:-admin}
      GF_AUTH_ANONYMOUS_ENABLED: "true"
      GF_AUTH_ANONYMOUS_ORG_ROLE: Viewer
      GF_DASHBOARDS_DEFAULT_HOME_DASHBOARD_PATH: /etc/grafana/dashboards/panodepth.json
      GF_USERS_ALLOW_SIGN_UP: "false"
    volumes:
      - ./grafana/provisioning:/etc/grafana/provisioning:ro
      - ./grafana/dashboards:/etc/grafana/dashboards:ro
      - grafana-data:/var/lib/grafana
    ports:
      - "127.0.0.1:3000:3000"
    depends_on:
      - prometheus
    restart: unless-stopped

volumes:
  prometheus-data:
  grafana-data:
