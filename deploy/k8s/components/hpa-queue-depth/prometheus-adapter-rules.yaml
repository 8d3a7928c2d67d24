# prometheus-adapter (Helm values) rule exposing dimsam_queue_depth as a per-pod custom metric
# for the HorizontalPodAutoscaler. Not a Kubernetes object: pass it with
#   helm upgrade --install prometheus-adapter prometheus-community/prometheus-adapter \
#       -f deploy/k8s/components/hpa-queue-depth/prometheus-adapter-rules.yaml
rules:
  custom:
    - seriesQuery: 'dimsam_queue_depth{namespace!="",pod!=""}'
      resources:
        overrides:
          namespace: { resource: namespace }
          pod: { resource: pod }
      name:
        matches: dimsam_queue_depth
        as: dimsam_queue_depth
      metricsQuery: 'avg_over_time(<<.Series>>{<<.LabelMatchers>>}[1m])'
