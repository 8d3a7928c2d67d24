# Scale on requests waiting for the model (the dimsam_queue_depth gauge of /metrics, averaged
# over the pods) instead of CPU. Needs the custom metrics API: prometheus-adapter with the rule
# in prometheus-adapter-rules.yaml.
apiVersion: kustomize.config.k8s.io/v1alpha1
kind: Component
patches:
  - target:
      kind: HorizontalPodAutoscaler
      name: dimsam-sampler
    patch: |-
      - op: replace
        path: /spec/metrics
        value:
          - type: Pods
            pods:
              metric:
                name: dimsam_queue_depth
              target:
                type: AverageValue
                averageValue: "4"
