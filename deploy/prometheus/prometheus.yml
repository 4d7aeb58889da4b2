# Prometheus scrape config for a local gcvla_server (its HTTP side port,
# --metrics_address, default 127.0.0.1:9464). Run:
#   prometheus --config.file=deploy/prometheus/prometheus.yml \
#       --storage.tsdb.path=/tmp/gcvla-prometheus \
#       --web.listen-address=127.0.0.1:9090
# Add one target per replica; Grafana's dashboard aggregates over them.
global:
  scrape_interval: 5s
  evaluation_interval: 5s

scrape_configs:
  - job_name: gcvla
    metrics_path: /metrics
    static_configs:
      - targets: ["127.0.0.1:9464"]
        labels:
          service: gcvla-serve
