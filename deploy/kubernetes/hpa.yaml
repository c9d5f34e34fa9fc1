# Scale on queue depth, not CPU: the model thread keeps the CPU busy at any load, while
# motionglot_queue_size says whether requests wait. Needs a metrics adapter (for example
# prometheus-adapter) exposing the gauge as a per-pod metric.
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: motionglot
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
          type: AverageValue
          averageValue: "4"
