# panodepth on NVIDIA GPU nodes:  kubectl apply -n NAMESPACE -f deploy/k8s/gpu/
# Needs the NVIDIA device plugin (or GPU Operator) so nodes advertise nvidia.com/gpu, and a driver
# that supports CUDA 13 (>= 580). Image: deploy/Dockerfile.cuda. PANODEPTH_DEVICE=cuda: a pod that
# cannot register the CUDA execution provider exits at start (CrashLoopBackOff, visible) instead of
# silently serving on CPU. Termination as in ../deployment.yaml: 5 + 30 + 10 = 45 s.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: panodepth-gpu
  labels:
    app.kubernetes.io/name: panodepth
    app.kubernetes.io/component: server
    app.kubernetes.io/variant: gpu
spec:
  replicas: 1
  revisionHistoryLimit: 5
  selector:
    matchLabels:
      app.kubernetes.io/name: panodepth
      app.kubernetes.io/variant: gpu
  strategy:
    type: RollingUpdate
    rollingUpdate:
      # GPUs are scarce: replace in place rather than needing a spare GPU for a surge pod.
      maxUnavailable: 1
      maxSurge: 0
  template:
    metadata:
      labels:
        app.kubernetes.io/name: panodepth
        app.kubernetes.io/component: server
        app.kubernetes.io/variant: gpu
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
      tolerations:
        - key: nvidia.com/gpu
          operator: Exists
          effect: NoSchedule
      containers:
        - name: panodepth
          image: registry.example.com/panodepth:cuda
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
            - name: PANODEPTH_DEVICE
              value: cuda
            # The network runs on the GPU; SGM stays on the CPU and is then the larger stage:
            # give it the cores.
            - name: PANODEPTH_SESSIONS
              value: "2"
            - name: PANODEPTH_INTRA_THREADS
              value: "1"
            - name: PANODEPTH_SGM_THREADS
              value: "4"
            - name: PANODEPTH_MAX_IN_FLIGHT
              value: "16"
            - name: PANODEPTH_DRAIN_TIMEOUT_S
              value: "30"
            - name: PANODEPTH_LOG_JSON
              value: "true"
          resources:
            requests:
              cpu: "4"
              memory: 4Gi
            limits:
              memory: 8Gi
              nvidia.com/gpu: 1
          # CUDA context creation and cuDNN set-up make the first load slower: up to 5 minutes.
          startupProbe:
            grpc:
              port: 50051
              service: panodepth.v1.DepthEstimation
            periodSeconds: 5
            timeoutSeconds: 2
            failureThreshold: 60
          readinessProbe:
            grpc:
              port: 50051
              service: panodepth.v1.DepthEstimation
            periodSeconds: 5
            timeoutSeconds: 2
            failureThreshold: 1
          livenessProbe:
            grpc:
              port: 50051
            periodSeconds: 10
            timeoutSeconds: 5
            failureThreshold: 6
          lifecycle:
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
            sizeLimit: 1Gi
