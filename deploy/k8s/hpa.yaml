# Scale on CPU: the service is CPU-bound (ONNX Runtime + SGM) and its request is sized to its threads.
# Scaling on requests in flight instead needs a custom-metrics adapter (see deploy/README.md);
# deploy/k8s/gpu/hpa.yaml does that for the GPU variant.
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: panodepth
  labels:
    app.kubernetes.io/name: panodepth
    app.kubernetes.io/variant: cpu
spec:
  scaleTargetRef:
    apiVersion: apps/v1
    kind: Deployment
    name: panodepth
  minReplicas: 2
  maxReplicas: 10
  metrics:
    - type: Resource
      resource:
        name: cpu
        target:
          type: Utilization
          averageUtilization: 70
  behavior:
    scaleUp:
      stabilizationWindowSeconds: 30
      policies:
        - type: Pods
          value: 2
          periodSeconds: 60
    scaleDown:
      # Slow: each removed pod drains for up to 30 s and a new one must load and warm its model.
      stabilizationWindowSeconds: 300
      policies:
        - type: Pods
          value: 1
          periodSeconds: 120
