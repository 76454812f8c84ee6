# GPU pods: the CPU is not what saturates, requests in flight are. Needs the custom metrics API,
# e.g. prometheus-adapter with a rule exposing panodepth_requests_in_flight as a pods metric
# (deploy/README.md has one). Without an adapter this HPA reports "unable to get metric" and
# leaves the replica count alone.
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: panodepth-gpu
  labels:
    app.kubernetes.io/name: panodepth
    app.kubernetes.io/variant: gpu
spec:
  scaleTargetRef:
    apiVersion: apps/v1
    kind: Deployment
    name: panodepth-gpu
  minReplicas: 1
  maxReplicas: 4
  metrics:
    - type: Pods
      pods:
        metric:
          name: panodepth_requests_in_flight
        target:
          type: AverageValue
          # Half of PANODEPTH_MAX_IN_FLIGHT (16): scale out well before calls are refused.
          averageValue: "8"
  behavior:
    scaleDown:
      stabilizationWindowSeconds: 600
      policies:
        - type: Pods
          value: 1
          periodSeconds: 300
