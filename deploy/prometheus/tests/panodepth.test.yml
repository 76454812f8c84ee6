# Unit tests of rules/panodepth.yml: promtool test rules deploy/prometheus/tests/*.yml (deploy/check.sh).
rule_files:
  - ../rules/panodepth.yml
evaluation_interval: 1m

tests:
  # 10 % of calls INTERNAL, plus caller errors that must not count.
  - interval: 1m
    input_series:
      - series: 'panodepth_requests_total{job="panodepth", instance="a:9090", method="Estimate", code="OK"}'
        values: '0+90x30'
      - series: 'panodepth_requests_total{job="panodepth", instance="a:9090", method="Estimate", code="INTERNAL"}'
        values: '0+10x30'
      - series: 'panodepth_requests_total{job="panodepth", instance="a:9090", method="Estimate", code="INVALID_ARGUMENT"}'
        values: '0+50x30'
      - series: 'up{job="panodepth", instance="a:9090"}'
        values: '1x30'
      - series: 'panodepth_model_info{job="panodepth", instance="a:9090", name="padenet-lite", version="1", native_width="512", native_height="256"}'
        values: '1x30'
    promql_expr_test:
      - expr: panodepth:request_errors:ratio_rate5m
        eval_time: 10m
        exp_samples:
          - labels: 'panodepth:request_errors:ratio_rate5m{job="panodepth"}'
            value: 0.06666666666666668
    alert_rule_test:
      - alertname: PanodepthHighErrorRate
        eval_time: 5m
        exp_alerts: []
      - alertname: PanodepthHighErrorRate
        eval_time: 20m
        exp_alerts:
          - exp_labels:
              severity: critical
              job: panodepth
            exp_annotations:
              summary: "panodepth panodepth: 6.667% of calls fail on the server side"
              description: "More than 5% of calls ended UNKNOWN/INTERNAL/UNAVAILABLE/DATA_LOSS/DEADLINE_EXCEEDED over 5 minutes, for 10 minutes. Read the service logs (request spans carry the request id)."
      - alertname: PanodepthLoadShedding
        eval_time: 20m
        exp_alerts: []
      - alertname: PanodepthModelNotLoaded
        eval_time: 20m
        exp_alerts: []

  # Refused calls (RESOURCE_EXHAUSTED) are shedding, not errors.
  - interval: 1m
    input_series:
      - series: 'panodepth_requests_total{job="panodepth", instance="a:9090", method="Estimate", code="OK"}'
        values: '0+95x30'
      - series: 'panodepth_requests_total{job="panodepth", instance="a:9090", method="Estimate", code="RESOURCE_EXHAUSTED"}'
        values: '0+5x30'
    alert_rule_test:
      - alertname: PanodepthHighErrorRate
        eval_time: 20m
        exp_alerts: []
      - alertname: PanodepthLoadShedding
        eval_time: 20m
        exp_alerts:
          - exp_labels:
              severity: warning
              job: panodepth
            exp_annotations:
              summary: "panodepth panodepth refuses 5% of calls (RESOURCE_EXHAUSTED)"
              description: "--max-in-flight is reached: add replicas (or let the HPA), or raise PANODEPTH_MAX_IN_FLIGHT if latency allows."

  # A target that stops answering, and one that answers but never loads its model.
  - interval: 1m
    input_series:
      - series: 'up{job="panodepth", instance="a:9090"}'
        values: '1 1 0 0 0 0 0'
      - series: 'up{job="panodepth", instance="b:9090"}'
        values: '1x15'
    alert_rule_test:
      - alertname: PanodepthTargetDown
        eval_time: 3m
        exp_alerts: []
      - alertname: PanodepthTargetDown
        eval_time: 5m
        exp_alerts:
          - exp_labels:
              severity: critical
              job: panodepth
              instance: a:9090
            exp_annotations:
              summary: "panodepth a:9090 cannot be scraped"
              description: "Prometheus has failed to scrape a:9090 for 2 minutes: the process is down or its metrics port is unreachable."
      - alertname: PanodepthModelNotLoaded
        eval_time: 12m
        exp_alerts:
          - exp_labels:
              severity: warning
              job: panodepth
              instance: b:9090
            exp_annotations:
              summary: "panodepth b:9090 is up but has no model loaded"
              description: "The metrics endpoint answers but the model has not finished loading and warming for 10 minutes (health stays NOT_SERVING)."

  # Slow pipeline: every request takes 2.5-5 s in total.
  - interval: 1m
    input_series:
      - series: 'panodepth_stage_duration_seconds_bucket{job="panodepth", instance="a:9090", stage="total", le="1"}'
        values: '0x30'
      - series: 'panodepth_stage_duration_seconds_bucket{job="panodepth", instance="a:9090", stage="total", le="2.5"}'
        values: '0x30'
      - series: 'panodepth_stage_duration_seconds_bucket{job="panodepth", instance="a:9090", stage="total", le="5"}'
        values: '0+10x30'
      - series: 'panodepth_stage_duration_seconds_bucket{job="panodepth", instance="a:9090", stage="total", le="+Inf"}'
        values: '0+10x30'
    alert_rule_test:
      - alertname: PanodepthSlowRequests
        eval_time: 20m
        exp_alerts:
          - exp_labels:
              severity: warning
              job: panodepth
              stage: total
            exp_annotations:
              summary: "panodepth panodepth: p99 pipeline time 4.975s"
              description: "The 99th percentile of the whole pipeline (decode to encode) is above 2 s for 10 minutes; the dashboard's per-stage panel shows which stage."
