# Headless Service: DNS returns one A record per *ready* pod, so a gRPC client that resolves
# dns:///panodepth.NAMESPACE.svc.cluster.local:50051 with the round_robin policy spreads calls over
# pods. Why not a plain ClusterIP: gRPC keeps one long-lived HTTP/2 connection and multiplexes every
# call on it, and kube-proxy balances connections (L4), not calls, so all of a client's calls would
# land on one pod. Alternatives: an L7 proxy that balances per request (Envoy, an Ingress/Gateway
# with GRPCRoute, a service mesh such as Linkerd or Istio). Clients should also reconnect/re-resolve
# periodically (e.g. a server-side max connection age in the proxy) so new pods get traffic.
apiVersion: v1
kind: Service
metadata:
  name: panodepth
  labels:
    app.kubernetes.io/name: panodepth
    app.kubernetes.io/variant: cpu
spec:
  clusterIP: None
  selector:
    app.kubernetes.io/name: panodepth
    app.kubernetes.io/variant: cpu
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
