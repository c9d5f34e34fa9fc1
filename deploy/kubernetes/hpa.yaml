# Scale on queue depth, not CPU: the model thread keeps its cores busy at any load, while
# motionglot_queue_size (a per-pod gauge on /metrics) counts requests waiting because the running
# batch is full (--max-batch-size samples or --max-batch-tokens).
# Needs, in the cluster: Prometheus scraping the pods with `namespace` and `pod` labels, and
# prometheus-adapter serving the gauge on custom.metrics.k8s.io with the rule in
# prometheus-adapter/adapter-config.yaml (check: kubectl get --raw
# "/apis/custom.metrics.k8s.io/v1beta1/namespaces/NS/pods/*/motionglot_queue_size").
# Without the metric the HPA keeps the current replica count and reports FailedGetPodsMetric.
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: motionglot
  labels:
    app.kubernetes.io/name: motionglot
spec:
  scaleTargetRef:
    apiVersion: apps/v1
    kind: Deployment
    name: motionglot
  minReplicas: 2
  maxReplicas: 10
  metrics:
    - type: Pods
      pods:
        metric:
          name: motionglot_queue_size
        target:
          # Average waiting requests per pod (the adapter averages each pod over 1 minute);
          # the queue holds 64 (MOTIONGLOT_MAX_QUEUE) before a pod answers 429.
          type: AverageValue
          averageValue: "4"
  behavior:
    scaleUp:
      stabilizationWindowSeconds: 0
      policies:
        - type: Pods
          value: 2
          periodSeconds: 60
        - type: Percent
          value: 100
          periodSeconds: 60
      selectPolicy: Max
    scaleDown:
      stabilizationWindowSeconds: 300
      policies:
        - type: Pods
          value: 1
          periodSeconds: 120
