# Voluntary disruptions (node drains, upgrades) take at most one pod at a time.
apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: panodepth
  labels:
    app.kubernetes.io/name: panodepth
    app.kubernetes.io/variant: cpu
spec:
  maxUnavailable: 1
  unhealthyPodEvictionPolicy: AlwaysAllow
  selector:
    matchLabels:
      app.kubernetes.io/name: panodepth
      app.kubernetes.io/variant: cpu
