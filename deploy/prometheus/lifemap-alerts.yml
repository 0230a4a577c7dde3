# Prometheus alert rules for lifemap (load with `rule_files:`). Thresholds are starting points:
# tune them to the fleet's relocalization budget and traffic.
groups:
  - name: lifemap
    rules:
      - alert: LifemapDown
        expr: up{job="lifemap"} == 0
        for: 2m
        labels: {severity: page}
        annotations:
          summary: "lifemap {{ $labels.instance }} is not answering scrapes"
      - alert: LifemapRelocalizationSuccessFalling
        # Share of relocalizations that localized over the last hour, per map, with enough
        # attempts to mean something; below 50 % robots are booting without a pose.
        expr: |
          (sum by (instance, map) (increase(lifemap_relocalizations_total{status="localized"}[1h]))
            / sum by (instance, map) (increase(lifemap_relocalizations_total[1h])) < 0.5)
          and sum by (instance, map) (increase(lifemap_relocalizations_total[1h])) > 20
        for: 15m
        labels: {severity: warn}
        annotations:
          summary: "map {{ $labels.map }}: {{ $value | humanizePercentage }} of relocalizations localized over the last hour"
          description: "Open /dashboard/maps/{{ $labels.map }}: the floor plan shows which regions fail."
      - alert: LifemapRelocalizationP99OverBudget
        expr: |
          histogram_quantile(0.99, sum by (instance, le) (rate(lifemap_relocalization_stage_duration_seconds_bucket{stage="total"}[10m]))) > 0.25
        for: 10m
        labels: {severity: warn}
        annotations:
          summary: "relocalization p99 {{ $value | humanizeDuration }} over the 250 ms budget"
      - alert: LifemapHttp5xx
        expr: sum by (instance) (rate(lifemap_http_request_duration_seconds_count{status=~"5.."}[5m])) > 0.1
        for: 10m
        labels: {severity: warn}
        annotations:
          summary: "lifemap answers {{ $value }} 5xx per second (storage faults, overload or timeouts)"
      - alert: LifemapJobFailed
        expr: increase(lifemap_jobs_ended_total{state="failed"}[30m]) > 0
        labels: {severity: warn}
        annotations:
          summary: "a {{ $labels.kind }} job failed; GET /v1/jobs/{job} has the reason"
      - alert: LifemapStorageFault
        expr: max by (instance, code) (lifemap_storage_fault) == 1
        for: 1m
        labels: {severity: page}
        annotations:
          summary: "lifemap storage refuses writes ({{ $labels.code }}); uploads are failing"
      - alert: LifemapMapGrowingUnbounded
        # Keyframes stored per metre driven over the last day: a lifelong map that keeps the
        # same building should be near zero once it is mapped.
        expr: |
          delta(lifemap_keyframes[1d]) / clamp_min(delta(lifemap_distance_driven_meters[1d]), 1) > 0.5
          and delta(lifemap_distance_driven_meters[1d]) > 500
        for: 1h
        labels: {severity: info}
        annotations:
          summary: "map {{ $labels.map }} stores {{ $value }} keyframes per metre driven: check the novelty gate and culling settings"
