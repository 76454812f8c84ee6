# Recording and alerting rules for the panodepth service.
#
# Loaded by deploy/prometheus/prometheus.yml (compose); the same groups are in
# deploy/k8s/prometheusrule.yaml for the Prometheus Operator (deploy/check.sh fails when they differ).
# Checked by deploy/check.sh: promtool check rules, promtool test rules (tests/), a real Prometheus
# evaluating them against the running service; crates/panodepth-cli/tests/deploy_assets.rs checks
# every metric named here is one the service exports.
#
# Status codes: server-side failures are UNKNOWN, INTERNAL, UNAVAILABLE, DATA_LOSS and
# DEADLINE_EXCEEDED; RESOURCE_EXHAUSTED is load shedding (--max-in-flight reached); the other codes
# (INVALID_ARGUMENT, CANCELLED, ...) are the caller's and are not counted as errors.
groups:
  - name: panodepth.recording
    rules:
      - record: panodepth:requests:rate5m
        expr: sum by (job, method, code) (rate(panodepth_requests_total[5m]))
      - record: panodepth:request_errors:ratio_rate5m
        expr: |
          sum by (job) (rate(panodepth_requests_total{code=~"UNKNOWN|INTERNAL|UNAVAILABLE|DATA_LOSS|DEADLINE_EXCEEDED"}[5m]))
            /
          sum by (job) (rate(panodepth_requests_total[5m]))
      - record: panodepth:requests_shed:ratio_rate5m
        expr: |
          sum by (job) (rate(panodepth_requests_total{code="RESOURCE_EXHAUSTED"}[5m]))
            /
          sum by (job) (rate(panodepth_requests_total[5m]))
      - record: panodepth:stage_duration_seconds:p50_5m
        expr: histogram_quantile(0.5, sum by (job, stage, le) (rate(panodepth_stage_duration_seconds_bucket[5m])))
      - record: panodepth:stage_duration_seconds:p99_5m
        expr: histogram_quantile(0.99, sum by (job, stage, le) (rate(panodepth_stage_duration_seconds_bucket[5m])))
      - record: panodepth:request_duration_seconds:p99_5m
        expr: histogram_quantile(0.99, sum by (job, method, le) (rate(panodepth_request_duration_seconds_bucket[5m])))
      - record: panodepth:queue_wait_seconds:p99_5m
        expr: histogram_quantile(0.99, sum by (job, le) (rate(panodepth_queue_wait_seconds_bucket[5m])))
      - record: panodepth:requests_in_flight:sum
        expr: sum by (job) (panodepth_requests_in_flight)

  - name: panodepth.alerts
    rules:
      - alert: PanodepthTargetDown
        expr: up{job="panodepth"} == 0
        for: 2m
        labels:
          severity: critical
        annotations:
          summary: "panodepth {{ $labels.instance }} cannot be scraped"
          description: "Prometheus has failed to scrape {{ $labels.instance }} for 2 minutes: the process is down or its metrics port is unreachable."
      - alert: PanodepthAbsent
        expr: absent(up{job="panodepth"})
        for: 10m
        labels:
          severity: warning
        annotations:
          summary: "No panodepth target is known to Prometheus"
          description: "No scrape target with job=panodepth for 10 minutes: check the scrape config / PodMonitor selector."
      - alert: PanodepthModelNotLoaded
        expr: (up{job="panodepth"} == 1) unless on (job, instance) panodepth_model_info
        for: 10m
        labels:
          severity: warning
        annotations:
          summary: "panodepth {{ $labels.instance }} is up but has no model loaded"
          description: "The metrics endpoint answers but the model has not finished loading and warming for 10 minutes (health stays NOT_SERVING)."
      - alert: PanodepthHighErrorRate
        expr: panodepth:request_errors:ratio_rate5m > 0.05
        for: 10m
        labels:
          severity: critical
        annotations:
          summary: "panodepth {{ $labels.job }}: {{ $value | humanizePercentage }} of calls fail on the server side"
          description: "More than 5% of calls ended UNKNOWN/INTERNAL/UNAVAILABLE/DATA_LOSS/DEADLINE_EXCEEDED over 5 minutes, for 10 minutes. Read the service logs (request spans carry the request id)."
      - alert: PanodepthLoadShedding
        expr: panodepth:requests_shed:ratio_rate5m > 0.01
        for: 10m
        labels:
          severity: warning
        annotations:
          summary: "panodepth {{ $labels.job }} refuses {{ $value | humanizePercentage }} of calls (RESOURCE_EXHAUSTED)"
          description: "--max-in-flight is reached: add replicas (or let the HPA), or raise PANODEPTH_MAX_IN_FLIGHT if latency allows."
      - alert: PanodepthSlowRequests
        expr: panodepth:stage_duration_seconds:p99_5m{stage="total"} > 2
        for: 10m
        labels:
          severity: warning
        annotations:
          summary: "panodepth {{ $labels.job }}: p99 pipeline time {{ $value | humanizeDuration }}"
          description: "The 99th percentile of the whole pipeline (decode to encode) is above 2 s for 10 minutes; the dashboard's per-stage panel shows which stage."
      - alert: PanodepthQueueing
        expr: panodepth:queue_wait_seconds:p99_5m > 0.5
        for: 10m
        labels:
          severity: warning
        annotations:
          summary: "panodepth {{ $labels.job }}: p99 wait for a worker {{ $value | humanizeDuration }}"
          description: "Admitted requests wait more than 0.5 s for one of the PANODEPTH_SESSIONS workers: scale out or add sessions (and cores)."
      - alert: PanodepthLowSgmValidFraction
        expr: histogram_quantile(0.5, sum by (job, le) (rate(panodepth_sgm_valid_fraction_bucket[30m]))) < 0.5
        for: 30m
        labels:
          severity: info
        annotations:
          summary: "panodepth {{ $labels.job }}: SGM finds a match for only {{ $value | humanizePercentage }} of pixels (median)"
          description: "The inputs may not be a vertically stacked pair, may be swapped (top/bottom) or badly exposed; fused depth then rests on few pixels."
