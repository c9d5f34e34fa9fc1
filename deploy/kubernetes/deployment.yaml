# MotionGlot Server: one model thread per pod with continuous batching (see README "The service").
# Probes use the service's own endpoints and never run the model:
#   /health/live   200 once the bundle is loaded and the listener is up (it binds after loading),
#   /health/ready  503 while draining, when the request queue is full, or once stopped.
# Sizing (deploy/README.md, "Resource sizing"): measured in the container with
# deploy/container-smoke.sh on the shipped models/motionglot-tiny bundle; peak RSS 47-48 MiB under
# `bench serve` at concurrency 1-32 and 58-61 MiB under 32 concurrent 8-sample requests. A larger
# bundle needs more memory: see README.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: motionglot
  labels:
    app.kubernetes.io/name: motionglot
    app.kubernetes.io/component: inference
spec:
  replicas: 2
  revisionHistoryLimit: 5
  selector:
    matchLabels:
      app.kubernetes.io/name: motionglot
  strategy:
    type: RollingUpdate
    rollingUpdate:
      maxSurge: 1
      maxUnavailable: 0
  template:
    metadata:
      labels:
        app.kubernetes.io/name: motionglot
        app.kubernetes.io/component: inference
      annotations:
        # For a Prometheus that discovers pods by annotation (prometheus-community/prometheus
        # chart); with the Prometheus Operator use prometheus-operator/podmonitor.yaml instead.
        prometheus.io/scrape: "true"
        prometheus.io/port: "8080"
        prometheus.io/path: /metrics
    spec:
      # SIGTERM starts the drain: readiness fails and new work gets 503 at once, the listeners
      # close after MOTIONGLOT_DRAIN_DELAY_MS (5 s, while endpoints and load balancers catch up:
      # no preStop hook needed), running requests get MOTIONGLOT_SHUTDOWN_GRACE_S (20 s).
      # 5 + 20 = 25 s < 40 s, so the kubelet's SIGKILL never cuts a drain short.
      terminationGracePeriodSeconds: 40
      # The service talks to nothing in the cluster.
      automountServiceAccountToken: false
      # Without this, the Service named "motionglot" would inject MOTIONGLOT_PORT,
      # MOTIONGLOT_SERVICE_HOST, ... into the environment: the service's own variable prefix.
      enableServiceLinks: false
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
              app.kubernetes.io/name: motionglot
      containers:
        - name: motionglot
          # Replace with your registry's copy of the image built from deploy/Dockerfile (or
          # deploy/Dockerfile.runtime); pin a tag or digest rather than :latest.
          image: registry.example.com/motionglot-server:0.1.0
          imagePullPolicy: IfNotPresent
          ports:
            - name: http
              containerPort: 8080
              protocol: TCP
            - name: grpc
              containerPort: 50051
              protocol: TCP
          env:
            # The image sets MOTIONGLOT_HTTP_ADDR/GRPC_ADDR (0.0.0.0), MOTIONGLOT_BUNDLE and
            # MOTIONGLOT_LOG_FORMAT=json; these are the settings worth tuning per cluster.
            # Matrix-multiply threads: keep equal to the CPU limit (the default is every core
            # of the node, which the CPU limit would throttle).
            - name: MOTIONGLOT_THREADS
              value: "2"
            - name: MOTIONGLOT_MAX_BATCH_SIZE
              value: "32"
            - name: MOTIONGLOT_MAX_QUEUE
              value: "64"
            - name: MOTIONGLOT_REQUEST_TIMEOUT_MS
              value: "120000"
            - name: MOTIONGLOT_DRAIN_DELAY_MS
              value: "5000"
            - name: MOTIONGLOT_SHUTDOWN_GRACE_S
              value: "20"
            - name: RUST_LOG
              value: info
            # API keys (comma-separated), for the key check the service is going to get. The
            # binary of today ignores the variable; the pod does not start without the Secret
            # (optional: false), so that a key-checking release never starts without keys.
            # Create it as deploy/README.md says; secret.example.yaml shows its shape.
            - name: MOTIONGLOT_API_KEYS
              valueFrom:
                secretKeyRef:
                  name: motionglot-api-keys
                  key: api-keys
                  optional: false
          # The same keys as a file, for `args: ["--api-keys-file",
          # "/etc/motionglot/api-keys/api-keys"]` where a file is preferred to the variable
          # (keys are read at start either way: restart the pods after a rotation).
          volumeMounts:
            - name: api-keys
              mountPath: /etc/motionglot/api-keys
              readOnly: true
          resources:
            requests:
              cpu: "2"
              memory: 128Mi
            limits:
              cpu: "2"
              memory: 512Mi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            privileged: false
            capabilities:
              drop: ["ALL"]
          # Model loading happens before the listener binds: up to 2 s x 60 = 120 s (the shipped
          # bundle is live 0.2 s after the process starts; raise failureThreshold for big ones).
          startupProbe:
            httpGet:
              path: /health/live
              port: http
            periodSeconds: 2
            timeoutSeconds: 2
            failureThreshold: 60
          livenessProbe:
            httpGet:
              path: /health/live
              port: http
            periodSeconds: 10
            timeoutSeconds: 2
            failureThreshold: 3
          # Out of the endpoints within ~4 s when the queue is full (the pod sheds load) or
          # while draining; back as soon as it answers "ready" again.
          readinessProbe:
            httpGet:
              path: /health/ready
              port: http
            periodSeconds: 2
            timeoutSeconds: 1
            failureThreshold: 2
            successThreshold: 1
      volumes:
        - name: api-keys
          secret:
            secretName: motionglot-api-keys
            defaultMode: 0440
            optional: false
