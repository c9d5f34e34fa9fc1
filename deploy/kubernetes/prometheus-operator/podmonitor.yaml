# OPTIONAL, for clusters with the Prometheus Operator (kube-prometheus-stack): scrapes /metrics of
# every MotionGlot pod, with the `namespace` and `pod` labels that prometheus-adapter needs.
# Add the label your Prometheus selects PodMonitors by (kube-prometheus-stack: `release: <name>`
# unless podMonitorSelectorNilUsesHelmValues is false). A custom resource: validate.sh only
# parses it (the bundled schemas cover built-in kinds).
apiVersion: monitoring.coreos.com/v1
kind: PodMonitor
metadata:
  name: motionglot
  labels:
    app.kubernetes.io/name: motionglot
spec:
  selector:
    matchLabels:
      app.kubernetes.io/name: motionglot
  podMetricsEndpoints:
    - port: http
      path: /metrics
      interval: 15s
