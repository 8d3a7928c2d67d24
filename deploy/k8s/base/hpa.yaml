# Scale the sampler replicas on CPU (the CPU image's work is the model's forward passes).
# components/hpa-queue-depth switches this to the dimsam_queue_depth metric that /metrics
# exports (needs prometheus-adapter); overlays/gpu uses it.
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: dimsam-sampler
  labels:
    app.kubernetes.io/name: dimsam-sampler
    app.kubernetes.io/part-of: dimsam
spec:
  scaleTargetRef:
    apiVersion: apps/v1
    kind: Deployment
    name: dimsam-sampler
  minReplicas: 2
  maxReplicas: 8
  metrics:
    - type: Resource
      resource:
        name: cpu
        target:
          type: Utilization
          averageUtilization: 70
  behavior:
    scaleDown:
      stabilizationWindowSeconds: 300
