# The PostgreSQL store of lifemap.yaml: a CloudNativePG cluster of 3 instances with quorum
# synchronous replication, continuous backup (WAL archive + base backups) to S3-compatible
# object storage, and a daily base backup. No namespace here: apply with `kubectl -n NS`, in
# the namespace of lifemap.yaml.
#
# Backups go through the Barman Cloud Plugin (an ObjectStore resource + `.spec.plugins`), not
# the Cluster's `.spec.backup.barmanObjectStore`: CloudNativePG deprecated the in-tree Barman
# Cloud support in 1.26 and its docs say 1.31 is the last release that ships it (removed in
# 1.32). Needs the plugin installed in the operator's namespace (its current release, 0.16,
# asks for CloudNativePG >= 1.30; earlier ones ran on >= 1.26) and cert-manager (or your own
# certificates) for the plugin's TLS.
#
# Before applying, the object store's credentials (the bucket must exist):
#   kubectl -n NS create secret generic lifemap-backup-s3 \
#     --from-literal=ACCESS_KEY_ID=… --from-literal=ACCESS_SECRET_KEY=…
#
# lifemap connects to the `lifemap-db-rw` Service (the primary; the `uri` of the
# `lifemap-db-app` Secret CloudNativePG writes). Connect directly, not through a PgBouncer in
# transaction mode: lifemap LISTENs for the change log and its migrations take a session
# advisory lock, and neither works through transaction pooling. lifemap connects over TLS and
# verifies the server's certificate against the cluster's CA (the `lifemap-db-ca` Secret
# CloudNativePG writes; `PGSSLMODE=verify-full` in lifemap.yaml).
apiVersion: barmancloud.cnpg.io/v1
kind: ObjectStore
metadata:
  name: lifemap-backups
spec:
  configuration:
    destinationPath: s3://lifemap-backups/
    endpointURL: https://s3.example.com
    s3Credentials:
      accessKeyId:
        name: lifemap-backup-s3
        key: ACCESS_KEY_ID
      secretAccessKey:
        name: lifemap-backup-s3
        key: ACCESS_SECRET_KEY
    wal:
      compression: gzip
    data:
      compression: gzip
  # Recovery window: base backups (and their WAL) older than needed to restore to any point
  # of the last 30 days are deleted. Retention lives here, not on the Cluster, with the plugin.
  retentionPolicy: "30d"
---
apiVersion: postgresql.cnpg.io/v1
kind: Cluster
metadata:
  name: lifemap-db
spec:
  instances: 3
  # PostgreSQL 16, as deploy/compose.yaml; pin a minor (16.x) to decide when it updates.
  imageName: ghcr.io/cloudnative-pg/postgresql:16
  bootstrap:
    initdb:
      database: lifemap
      owner: lifemap
  postgresql:
    # A commit waits until one of the two standbys has it (ANY 1): a failover loses no
    # acknowledged upload. dataDurability `required` (the default) stops writes while no
    # standby is available; `preferred` would go on writing at the risk of losing them.
    synchronous:
      method: any
      number: 1
      dataDurability: required
    parameters:
      # Each lifemap node opens at most 16 connections (one of them LISTENs).
      max_connections: "100"
  # One instance per Kubernetes node.
  affinity:
    enablePodAntiAffinity: true
    topologyKey: kubernetes.io/hostname
    podAntiAffinityType: required
  # Size from the maps: GET /v1/maps/{map}/stats reports each map's storage.
  storage:
    size: 50Gi
  walStorage:
    size: 10Gi
  plugins:
    - name: barman-cloud.cloudnative-pg.io
      isWALArchiver: true
      parameters:
        barmanObjectName: lifemap-backups
---
apiVersion: postgresql.cnpg.io/v1
kind: ScheduledBackup
metadata:
  name: lifemap-db-daily
spec:
  # Six fields, seconds first: every day at 03:00:00.
  schedule: "0 0 3 * * *"
  backupOwnerReference: self
  cluster:
    name: lifemap-db
  method: plugin
  pluginConfiguration:
    name: barman-cloud.cloudnative-pg.io
