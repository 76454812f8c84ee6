# panodepth on Kubernetes (CPU). Apply the whole folder:  kubectl apply -n NAMESPACE -f deploy/k8s/
# The GPU variant is deploy/k8s/gpu/ (its own Deployment, Service, HPA and PDB).
#
# Termination: on SIGTERM the service goes NOT_SERVING (readiness fails, no new calls are routed to
# it), stops accepting and finishes in-flight calls within PANODEPTH_DRAIN_TIMEOUT_S (30 s), then
# exits 0. terminationGracePeriodSeconds = preStop sleep (5) + drain (30) + margin (10) = 45.
# Change them together.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: panodepth
  labels:
    app.kubernetes.io/name: panodepth
    app.kubernetes.io/component: server
    app.kubernetes.io/variant: cpu
spec:
  replicas: 2
  revisionHistoryLimit: 5
  selector:
    matchLabels:
      app.kubernetes.io/name: panodepth
      app.kubernetes.io/variant: cpu
  strategy:
    type: RollingUpdate
    rollingUpdate:
      maxUnavailable: 0
      maxSurge: 1
  template:
    metadata:
      labels:
        app.kubernetes.io/name: panodepth
        app.kubernetes.io/component: server
        app.kubernetes.io/variant: cpu
    spec:
      terminationGracePeriodSeconds: 45
      automountServiceAccountToken: false
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      topologySpreadConstraints:
        - maxSkew: 1
          topologyKey: kubernetes.io/hostname
          whenUnsatisfiable: ScheduleAnyway
          labelSelector:
            matchLabels:
              app.kubernetes.io/name: panodepth
              app.kubernetes.io/variant: cpu
      containers:
        - name: panodepth
          # Built from deploy/Dockerfile and pushed to your registry.
          image: registry.example.com/panodepth:cpu
          imagePullPolicy: IfNotPresent
          args: ["serve"]
          ports:
            - name: grpc
              containerPort: 50051
              protocol: TCP
            - name: metrics
              containerPort: 9090
              protocol: TCP
          env:
            # Every flag of `panodepth serve` is a PANODEPTH_* variable; the image sets the listen
            # addresses (0.0.0.0:50051, :9090), the model path and ORT_DYLIB_PATH.
            - name: PANODEPTH_DEVICE
              value: cpu
            # 2 sessions x 1 ORT thread + an SGM pool of 2 threads: matches the CPU request below.
            - name: PANODEPTH_SESSIONS
              value: "2"
            - name: PANODEPTH_INTRA_THREADS
              value: "1"
            - name: PANODEPTH_SGM_THREADS
              value: "2"
            - name: PANODEPTH_MAX_IN_FLIGHT
              value: "8"
            - name: PANODEPTH_DRAIN_TIMEOUT_S
              value: "30"
            - name: PANODEPTH_LOG_JSON
              value: "true"
          resources:
            requests:
              cpu: "2"
              memory: 1Gi
            # No CPU limit (CFS throttling would stretch latency); memory is bounded: each admitted
            # request holds its images and output maps (a 4096x2048 request: 48 MiB in, 4 x 32 MiB out).
            limits:
              memory: 3Gi
          # Model load + contract check + warm-up: NOT_SERVING until done; allow up to 2 minutes.
          startupProbe:
            grpc:
              port: 50051
              service: panodepth.v1.DepthEstimation
            periodSeconds: 2
            timeoutSeconds: 2
            failureThreshold: 60
          # Out of rotation as soon as the service says NOT_SERVING (draining, or not loaded).
          readinessProbe:
            grpc:
              port: 50051
              service: panodepth.v1.DepthEstimation
            periodSeconds: 5
            timeoutSeconds: 2
            failureThreshold: 1
            successThreshold: 1
          # Restart only a process that stopped answering for a minute: failureThreshold x period
          # (6 x 10 s) is longer than a drain, so a draining pod is never killed by this probe.
          livenessProbe:
            grpc:
              port: 50051
            periodSeconds: 10
            timeoutSeconds: 5
            failureThreshold: 6
          lifecycle:
            # Let endpoint controllers and client-side resolvers drop the pod before the drain starts.
            preStop:
              exec:
                command: ["sleep", "5"]
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: tmp
              mountPath: /tmp
      volumes:
        - name: tmp
          emptyDir:
            sizeLimit: 256Mi
