# One replica per GPU (deploy/README.md, "Scale"): nvidia.com/gpu needs the NVIDIA device plugin.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: dimsam-sampler
spec:
  template:
    spec:
      tolerations:
        - key: nvidia.com/gpu
          operator: Exists
          effect: NoSchedule
      containers:
        - name: sampler
          env:
            - name: DIMSAM_DEVICE
              value: cuda
            - name: DIMSAM_TORCH_THREADS
              value: "1"
          resources:
            requests: { cpu: "1", memory: 4Gi }
            limits: { cpu: "2", memory: 8Gi, nvidia.com/gpu: 1 }
