# Prometheus for deploy/compose.yaml: scrapes the panodepth service and loads its rules.
# Checked by deploy/check.sh (promtool check config; the rules with promtool check rules / test rules).
global:
  scrape_interval: 15s
  scrape_timeout: 10s
  evaluation_interval: 15s
  external_labels:
    deployment: compose

rule_files:
  - rules/*.yml

scrape_configs:
  # The service's /metrics (port 9090 inside the container; `--metrics-listen`).
  - job_name: panodepth
    metrics_path: /metrics
    static_configs:
      - targets: ["panodepth:9090"]
        labels:
          service: panodepth

  - job_name: prometheus
    static_configs:
      - targets: ["localhost:9090"]
