# One planning run with the slim planner image (no torch): the microwave Close task planned
# against the sampler replicas through the Zenoh router, the result printed as JSON.
#   kubectl -n dimsam create -f deploy/k8s/examples/planner-job.yaml
#   kubectl -n dimsam logs -f job/dimsam-plan-close
apiVersion: batch/v1
kind: Job
metadata:
  name: dimsam-plan-close
  labels:
    app.kubernetes.io/name: dimsam-planner
    app.kubernetes.io/part-of: dimsam
spec:
  backoffLimit: 1
  activeDeadlineSeconds: 900
  ttlSecondsAfterFinished: 3600
  template:
    metadata:
      labels:
        app.kubernetes.io/name: dimsam-planner
    spec:
      restartPolicy: Never
      automountServiceAccountToken: false
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        seccompProfile: { type: RuntimeDefault }
      containers:
        - name: planner
          image: dimsam-planner:latest
          imagePullPolicy: IfNotPresent
          command: ["dimsam"]
          args: ["plan", "--task", "close", "--seed", "0",
                 "--service", "zenoh/tcp/zenoh-router:7447", "--json"]
          env:
            - name: DIMSAM_API_TOKEN
              valueFrom:
                secretKeyRef:
                  name: dimsam-api-token
                  key: token
            - name: DIMSAM_ASSET_DIR
              value: /tmp/dimsam-assets
          resources:
            requests: { cpu: "1", memory: 1Gi }
            limits: { cpu: "1", memory: 2Gi }
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities: { drop: [ALL] }
          volumeMounts:
            - name: tmp
              mountPath: /tmp
      volumes:
        - name: tmp
          emptyDir: { sizeLimit: 512Mi }
