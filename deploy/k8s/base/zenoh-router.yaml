# The Zenoh router of the deployment: sampler replicas and planners connect to it as clients
# (tcp/zenoh-router:7447). Its configuration is deploy/zenoh-router.json5, verbatim
# (tests/deploy checks that both parse to the same zenoh config).
apiVersion: v1
kind: ConfigMap
metadata:
  name: zenoh-router-config
  labels:
    app.kubernetes.io/name: zenoh-router
    app.kubernetes.io/part-of: dimsam
data:
  router.json5: |
    // zenohd configuration for a dimsam deployment (one router per site).
    // Planners and sampler replicas connect to it; multicast scouting stays off so nothing joins
    // by accident. Run: zenohd -c deploy/zenoh-router.json5
    {
      mode: "router",
      listen: { endpoints: ["tcp/0.0.0.0:7447"] },
      scouting: { multicast: { enabled: false }, gossip: { enabled: true } },
      // For untrusted networks enable TLS / mTLS here (transport.link.tls) and switch the
      // endpoints to tls/...; see the zenoh documentation.
    }
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: zenoh-router
  labels:
    app.kubernetes.io/name: zenoh-router
    app.kubernetes.io/part-of: dimsam
spec:
  replicas: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: zenoh-router
  template:
    metadata:
      labels:
        app.kubernetes.io/name: zenoh-router
        app.kubernetes.io/part-of: dimsam
    spec:
      automountServiceAccountToken: false
      securityContext:
        runAsNonRoot: true
        runAsUser: 65534
        runAsGroup: 65534
        seccompProfile: { type: RuntimeDefault }
      containers:
        - name: zenohd
          image: eclipse/zenoh:1.10.2
          imagePullPolicy: IfNotPresent
          # The image's entrypoint runs zenohd with these arguments.
          args: ["-c", "/etc/zenoh/router.json5"]
          env:
            - name: RUST_LOG
              value: info
          ports:
            - name: zenoh
              containerPort: 7447
              protocol: TCP
          readinessProbe:
            tcpSocket: { port: zenoh }
            periodSeconds: 5
          livenessProbe:
            tcpSocket: { port: zenoh }
            initialDelaySeconds: 5
            periodSeconds: 10
          resources:
            requests: { cpu: 100m, memory: 64Mi }
            limits: { cpu: "1", memory: 256Mi }
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities: { drop: [ALL] }
          volumeMounts:
            - name: config
              mountPath: /etc/zenoh
              readOnly: true
      volumes:
        - name: config
          configMap:
            name: zenoh-router-config
---
apiVersion: v1
kind: Service
metadata:
  name: zenoh-router
  labels:
    app.kubernetes.io/name: zenoh-router
    app.kubernetes.io/part-of: dimsam
spec:
  selector:
    app.kubernetes.io/name: zenoh-router
  ports:
    - name: zenoh
      port: 7447
      targetPort: zenoh
      protocol: TCP
