# GPU sampler replicas: the CUDA image, one GPU per replica, scaled on queue depth.
# Apply: kubectl -n dimsam apply -k deploy/k8s/overlays/gpu
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - ../../base
components:
  - ../../components/hpa-queue-depth
images:
  - name: dimsam-sampler
    newTag: cuda
patches:
  - path: sampler-gpu.yaml
