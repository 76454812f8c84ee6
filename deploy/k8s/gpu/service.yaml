# Headless Service for the GPU pods; see ../service.yaml for why headless (per-call gRPC balancing).
apiVersion: v1
kind: Service
metadata:
  name: panodepth-gpu
  labels:
    app.kubernetes.io/name: panodepth
    app.kubernetes.io/variant: gpu
spec:
  clusterIP: None
  selector:
    app.kubernetes.io/name: panodepth
    app.kubernetes.io/variant: gpu
  ports:
    - name: grpc
      port: 50051
      targetPort: grpc
      protocol: TCP
      appProtocol: kubernetes.io/h2c
    - name: metrics
      port: 9090
      targetPort: metrics
      protocol: TCP
      appProtocol: http
