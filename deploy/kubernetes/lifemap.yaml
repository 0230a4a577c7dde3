# lifemap on Kubernetes: two nodes on one PostgreSQL store (the CloudNativePG cluster of
# postgres-cluster.yaml, in the same namespace). No namespace here: apply with `kubectl -n NS`.
#
# Before applying:
#   docker build -f deploy/Dockerfile -t registry.example.com/lifemap:0.1.0 . && docker push …
#   kubectl -n NS create secret generic lifemap-admin-token --from-literal=token="$(lifemap token generate)"
# The server listens on 0.0.0.0 here, and it refuses --insecure-no-auth on a non-loopback
# address, so access control is on: LIFEMAP_ADMIN_TOKEN is its first admin (at least 32
# printable characters). Create the robot, operator and viewer tokens with it over
# POST /v1/tokens (or `lifemap token create --server URL`).
apiVersion: apps/v1
kind: Deployment
metadata:
  name: lifemap
  labels:
    app.kubernetes.io/name: lifemap
spec:
  replicas: 2
  selector:
    matchLabels:
      app.kubernetes.io/name: lifemap
  strategy:
    type: RollingUpdate
    rollingUpdate:
      maxUnavailable: 0
      maxSurge: 1
  template:
    metadata:
      labels:
        app.kubernetes.io/name: lifemap
    spec:
      automountServiceAccountToken: false
      # SIGTERM: lifemap stops accepting, gives in-flight requests and a running job
      # --shutdown-grace (10 s), then exits; a job still running is claimed by the other node
      # once its lease (15 s) runs out (a first training is queued again, other jobs fail
      # with a reason). preStop's 5 s + 10 s fit in 30 s.
      terminationGracePeriodSeconds: 30
      securityContext:
        runAsNonRoot: true
        # The `lifemap` user of deploy/Dockerfile (`useradd --system` on debian:bookworm-slim
        # gives uid/gid 999). The image's USER is a name, so runAsNonRoot needs the number.
        runAsUser: 999
        runAsGroup: 999
        seccompProfile:
          type: RuntimeDefault
      # One node per Kubernetes node, so losing a machine leaves one lifemap serving.
      topologySpreadConstraints:
        - maxSkew: 1
          topologyKey: kubernetes.io/hostname
          whenUnsatisfiable: DoNotSchedule
          labelSelector:
            matchLabels:
              app.kubernetes.io/name: lifemap
        - maxSkew: 1
          topologyKey: topology.kubernetes.io/zone
          whenUnsatisfiable: ScheduleAnyway
          labelSelector:
            matchLabels:
              app.kubernetes.io/name: lifemap
      containers:
        - name: lifemap
          image: registry.example.com/lifemap:0.1.0
          # The image's ENTRYPOINT is `lifemap serve`; command replaces it, so `serve` is in args.
          command: ["/usr/local/bin/lifemap"]
          args: ["serve", "--listen", "0.0.0.0:7878"]
          ports:
            - name: http
              containerPort: 7878
          env:
            # postgresql://lifemap:…@lifemap-db-rw.NS:5432/lifemap, written by CloudNativePG.
            # An environment variable, not a flag, so the password is not in the process list;
            # lifemap logs the URL with the password replaced by ***.
            - name: LIFEMAP_DB
              valueFrom:
                secretKeyRef:
                  name: lifemap-db-app
                  key: uri
            # TLS to PostgreSQL, verifying the server's certificate against the CA
            # CloudNativePG made for the cluster (its `lifemap-db-ca` Secret, mounted below).
            - name: PGSSLMODE
              value: verify-full
            - name: PGSSLROOTCERT
              value: /etc/lifemap/db-ca/ca.crt
            - name: LIFEMAP_ADMIN_TOKEN
              valueFrom:
                secretKeyRef:
                  name: lifemap-admin-token
                  key: token
            # Relocalization slots default to one per core the process sees, which without a
            # CPU limit is every core of the machine: match the CPU request instead.
            - name: LIFEMAP_RELOC_SLOTS
              value: "2"
            - name: LIFEMAP_LOG_FORMAT
              value: json
          resources:
            # Every node holds the in-memory index of every map, so memory grows with the
            # keyframes of all maps (docs/BENCHMARKS.md: 11.5 KB of resident index per keyframe
            # at 100 k keyframes); set it from your fleet. No CPU limit:
            # throttling shows up as relocalization latency.
            requests:
              cpu: "2"
              memory: 2Gi
            limits:
              memory: 4Gi
          securityContext:
            allowPrivilegeEscalation: false
            # On PostgreSQL nothing is written to the image's /var/lib/lifemap (only the
            # SQLite default uses it); /tmp is an emptyDir in case anything needs scratch.
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: tmp
              mountPath: /tmp
            - name: db-ca
              mountPath: /etc/lifemap/db-ca
              readOnly: true
          # The port opens only after the indexes of every map are loaded and what a dead
          # process left is recovered: allow for that (10 min here) before liveness counts.
          startupProbe:
            httpGet:
              path: /healthz
              port: http
            periodSeconds: 5
            failureThreshold: 120
          # /healthz does not touch the database: a PostgreSQL failover does not restart nodes.
          livenessProbe:
            httpGet:
              path: /healthz
              port: http
            periodSeconds: 10
            timeoutSeconds: 3
            failureThreshold: 3
          # /readyz lists the maps in PostgreSQL: a node that cannot reach it (503
          # storage_unavailable) leaves the Service. It stays 200 ("degraded: …") while the
          # store refuses writes, because reads and relocalization still work then.
          readinessProbe:
            httpGet:
              path: /readyz
              port: http
            periodSeconds: 5
            timeoutSeconds: 3
            failureThreshold: 3
          lifecycle:
            # Let the endpoint removal reach the Service before lifemap stops accepting
            # (clients do not retry a refused relocalization).
            preStop:
              exec:
                command: ["sleep", "5"]
      volumes:
        - name: tmp
          emptyDir:
            medium: Memory
            sizeLimit: 64Mi
        - name: db-ca
          secret:
            secretName: lifemap-db-ca
            items:
              - key: ca.crt
                path: ca.crt
---
apiVersion: v1
kind: Service
metadata:
  name: lifemap
  labels:
    app.kubernetes.io/name: lifemap
spec:
  selector:
    app.kubernetes.io/name: lifemap
  ports:
    - name: http
      port: 7878
      targetPort: http
---
apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: lifemap
spec:
  minAvailable: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: lifemap
