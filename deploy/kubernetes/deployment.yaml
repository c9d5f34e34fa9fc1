# MotionGlot Server on Kubernetes: probes follow the service's own liveness/readiness split
# (readiness fails while draining or when the queue is full; no probe runs the model).
apiVersion: apps/v1
kind: Deployment
metadata:
  name: motionglot
  labels: {app: motionglot}
spec:
  replicas: 2
  selector:
    matchLabels: {app: motionglot}
  template:
    metadata:
      labels: {app: motionglot}
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "8080"
        prometheus.io/path: /metrics
    spec:
      # Longer than drain delay + grace so that SIGTERM drains before SIGKILL.
      terminationGracePeriodSeconds: 40
      containers:
        - name: motionglot
          image: motionglot-server:latest
          ports:
            - {name: http, containerPort: 8080}
            - {name: grpc, containerPort: 50051}
          env:
            - {name: MOTIONGLOT_MAX_BATCH_SIZE, value: "32"}
            - {name: MOTIONGLOT_MAX_QUEUE, value: "64"}
            - {name: MOTIONGLOT_REQUEST_TIMEOUT_MS, value: "120000"}
            - {name: MOTIONGLOT_DRAIN_DELAY_MS, value: "5000"}
            - {name: MOTIONGLOT_SHUTDOWN_GRACE_S, value: "20"}
            - {name: MOTIONGLOT_THREADS, value: "2"}
          resources:
            requests: {cpu: "2", memory: 1Gi}
            limits: {cpu: "2", memory: 2Gi}
          startupProbe:
            httpGet: {path: /health/live, port: http}
            periodSeconds: 2
            failureThreshold: 60
          livenessProbe:
            httpGet: {path: /health/live, port: http}
            periodSeconds: 10
            failureThreshold: 3
          readinessProbe:
            httpGet: {path: /health/ready, port: http}
            periodSeconds: 2
            failureThreshold: 1
---
apiVersion: v1
kind: Service
metadata:
  name: motionglot
spec:
  selector: {app: motionglot}
  ports:
    - {name: http, port: 80, targetPort: http}
    - {name: grpc, port: 50051, targetPort: grpc, appProtocol: grpc}
---
apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: motionglot
spec:
  minAvailable: 1
  selector:
    matchLabels: {app: motionglot}
