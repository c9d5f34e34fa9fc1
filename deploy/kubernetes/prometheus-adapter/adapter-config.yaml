# EXAMPLE of the prometheus-adapter rules that hpa.yaml needs: they expose the per-pod gauge
# motionglot_queue_size on custom.metrics.k8s.io (Pods metric, what hpa.yaml uses) and on
# external.metrics.k8s.io (External metric, the alternative in deploy/README.md).
#
# The adapter reads one config file. Merge these rules into the one your adapter already has
# (the ConfigMap below is named and placed as a plain prometheus-adapter install in `monitoring`
# has it; kube-prometheus calls it `adapter-config`); applying this file as it is REPLACES that
# config, including any resourceRules that serve `kubectl top`. With the prometheus-adapter Helm
# chart, put the two lists under `rules.custom` and `rules.external` in its values instead.
#
# The series must carry `namespace` and `pod` labels: the Prometheus Operator's PodMonitor
# (../prometheus-operator/podmonitor.yaml) and the annotation-based pod discovery of the
# prometheus-community/prometheus chart both add them.
apiVersion: v1
kind: ConfigMap
metadata:
  name: prometheus-adapter
  namespace: monitoring
  labels:
    app.kubernetes.io/name: prometheus-adapter
data:
  config.yaml: |
    rules:
      # Pods metric: one value per pod, averaged over a minute so that one burst does not scale.
      - seriesQuery: 'motionglot_queue_size{namespace!="",pod!=""}'
        resources:
          overrides:
            namespace: {resource: "namespace"}
            pod: {resource: "pod"}
        name:
          matches: "^motionglot_queue_size$"
          as: "motionglot_queue_size"
        metricsQuery: 'sum(avg_over_time(<<.Series>>{<<.LabelMatchers>>}[1m])) by (<<.GroupBy>>)'
    externalRules:
      # External metric: the namespace's total; an HPA target of type AverageValue divides it
      # by the replica count.
      - seriesQuery: 'motionglot_queue_size{namespace!="",pod!=""}'
        resources:
          overrides:
            namespace: {resource: "namespace"}
        name:
          matches: "^motionglot_queue_size$"
          as: "motionglot_queue_size"
        metricsQuery: 'sum(avg_over_time(<<.Series>>{<<.LabelMatchers>>}[1m])) by (<<.GroupBy>>)'
