# The API token of the sampler replicas and planners. Prefer creating it from a file, so the
# token is in no command line and no repository:
#   python -c "import secrets; print(secrets.token_urlsafe(32), end='')" > token
#   kubectl -n dimsam create secret generic dimsam-api-token --from-file=token=./token
# or fill in this file outside version control and kubectl apply -f it.
apiVersion: v1
kind: Secret
metadata:
  name: dimsam-api-token
  labels:
    app.kubernetes.io/part-of: dimsam
type: Opaque
stringData:
  token: change-me
