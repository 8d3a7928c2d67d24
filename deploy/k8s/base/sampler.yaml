# Sampler replicas: `dimsam serve` in Zenoh client mode, connected to the zenoh-router Service,
# and HTTP on 8765 behind the dimsam-sampler Service. The API token comes from the Secret
# dimsam-api-token (key: token), which is not part of these files: create it first (see
# deploy/README.md). Binding 0.0.0.0 (the image's DIMSAM_HOST) needs that token.
apiVersion: v1
kind: ConfigMap
metadata:
  name: dimsam-sampler-zenoh
  labels:
    app.kubernetes.io/name: dimsam-sampler
    app.kubernetes.io/part-of: dimsam
data:
  # Client mode: the replica connects to the router and listens nowhere (so any number of
  # replicas share a node); discovery is through the replicas' liveliness tokens.
  sampler-zenoh.json5: |
    {
      mode: "client",
      connect: { endpoints: ["tcp/zenoh-router:7447"] },
      scouting: { multicast: { enabled: false } },
    }
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: dimsam-sampler
  labels:
    app.kubernetes.io/name: dimsam-sampler
    app.kubernetes.io/part-of: dimsam
spec:
  replicas: 2
  selector:
    matchLabels:
      app.kubernetes.io/name: dimsam-sampler
  strategy:
    type: RollingUpdate
    rollingUpdate: { maxUnavailable: 0, maxSurge: 1 }
  template:
    metadata:
      labels:
        app.kubernetes.io/name: dimsam-sampler
        app.kubernetes.io/part-of: dimsam
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "8765"
        prometheus.io/path: /metrics
    spec:
      automountServiceAccountToken: false
      terminationGracePeriodSeconds: 30
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        seccompProfile: { type: RuntimeDefault }
      affinity:
        podAntiAffinity:
          preferredDuringSchedulingIgnoredDuringExecution:
            - weight: 100
              podAffinityTerm:
                topologyKey: kubernetes.io/hostname
                labelSelector:
                  matchLabels:
                    app.kubernetes.io/name: dimsam-sampler
      containers:
        - name: sampler
          image: dimsam-sampler:cpu
          imagePullPolicy: IfNotPresent
          command: ["dimsam", "serve"]
          env:
            # Every interface of the pod: a token is then required (from the Secret below).
            - name: DIMSAM_HOST
              value: 0.0.0.0
            - name: DIMSAM_HTTP_PORT
              value: "8765"
            - name: DIMSAM_API_TOKEN
              valueFrom:
                secretKeyRef:
                  name: dimsam-api-token
                  key: token
            - name: DIMSAM_REPLICA_ID
              valueFrom:
                fieldRef:
                  fieldPath: metadata.name
            - name: DIMSAM_ZENOH_CONFIG
              value: /etc/dimsam/zenoh/sampler-zenoh.json5
            - name: DIMSAM_CHECKPOINTS
              value: /opt/dimsam/checkpoints
            - name: DIMSAM_DEVICE
              value: cpu
            # torch threads = the cores the pod owns (requests = limits = 2 CPUs).
            - name: DIMSAM_TORCH_THREADS
              value: "2"
            - name: DIMSAM_MAX_QUEUE
              value: "256"
            - name: DIMSAM_LOG_LEVEL
              value: info
          ports:
            - name: http
              containerPort: 8765
              protocol: TCP
          # Ready only once the models are loaded, checksum-verified and warm.
          readinessProbe:
            httpGet: { path: /readyz, port: http }
            periodSeconds: 5
            timeoutSeconds: 2
            failureThreshold: 2
          # /healthz answers as soon as the process serves HTTP, also while models load.
          livenessProbe:
            httpGet: { path: /healthz, port: http }
            initialDelaySeconds: 10
            periodSeconds: 10
            timeoutSeconds: 3
            failureThreshold: 3
          resources:
            requests: { cpu: "2", memory: 2Gi }
            limits: { cpu: "2", memory: 4Gi }
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities: { drop: [ALL] }
          volumeMounts:
            - name: zenoh-config
              mountPath: /etc/dimsam/zenoh
              readOnly: true
            - name: tmp
              mountPath: /tmp
      volumes:
        - name: zenoh-config
          configMap:
            name: dimsam-sampler-zenoh
        - name: tmp
          emptyDir: { sizeLimit: 256Mi }
---
apiVersion: v1
kind: Service
metadata:
  name: dimsam-sampler
  labels:
    app.kubernetes.io/name: dimsam-sampler
    app.kubernetes.io/part-of: dimsam
spec:
  selector:
    app.kubernetes.io/name: dimsam-sampler
  ports:
    - name: http
      port: 8765
      targetPort: http
      protocol: TCP
---
# Keep one replica through node drains; planners fail over to the others.
apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: dimsam-sampler
  labels:
    app.kubernetes.io/name: dimsam-sampler
    app.kubernetes.io/part-of: dimsam
spec:
  minAvailable: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: dimsam-sampler
