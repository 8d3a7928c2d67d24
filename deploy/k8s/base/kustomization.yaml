# CPU sampler replicas + a Zenoh router. Apply: kubectl -n dimsam apply -k deploy/k8s/base
# (after creating the Secret dimsam-api-token; see deploy/README.md).
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - zenoh-router.yaml
  - sampler.yaml
  - hpa.yaml
