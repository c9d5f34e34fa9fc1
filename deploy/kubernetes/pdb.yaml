# Voluntary disruptions (node drains, upgrades) keep one pod serving. A pod that is not ready
# (saturated or stuck) may be evicted all the same, so it cannot block a node drain.
apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: motionglot
  labels:
    app.kubernetes.io/name: motionglot
spec:
  minAvailable: 1
  unhealthyPodEvictionPolicy: AlwaysAllow
  selector:
    matchLabels:
      app.kubernetes.io/name: motionglot
