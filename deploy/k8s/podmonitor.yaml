# Prometheus Operator: scrape /metrics of every panodepth pod (CPU and GPU variants).
# job label = the pods' app.kubernetes.io/name (panodepth), which the rules and alerts expect.
# Your Prometheus resource may select PodMonitors by a label (e.g. release: kube-prometheus-stack): add it here.
apiVersion: monitoring.coreos.com/v1
kind: PodMonitor
metadata:
  name: panodepth
  labels:
    app.kubernetes.io/name: panodepth
spec:
  jobLabel: app.kubernetes.io/name
  selector:
    matchLabels:
      app.kubernetes.io/name: panodepth
  podMetricsEndpoints:
    - port: metrics
      path: /metrics
      interval: 15s
      scrapeTimeout: 10s
      relabelings:
        - sourceLabels: [__meta_kubernetes_pod_label_app_kubernetes_io_variant]
          targetLabel: variant
