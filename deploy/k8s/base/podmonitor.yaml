# Prometheus Operator: scrape every replica's side port (/metrics,
# docs/METRICS.md). The target labels namespace and pod are what
# prometheus-adapter maps to Kubernetes objects for the HPA. A Prometheus
# selects PodMonitors by label (podMonitorSelector; kube-prometheus-stack
# uses `release: <its release name>`): add that label in an overlay.
apiVersion: monitoring.coreos.com/v1
kind: PodMonitor
metadata:
  name: gcvla-serve
  labels:
    app.kubernetes.io/name: gcvla-serve
spec:
  selector:
    matchLabels:
      app.kubernetes.io/name: gcvla-serve
      app.kubernetes.io/component: policy-server
  podMetricsEndpoints:
    - port: metrics
      path: /metrics
      scheme: http
      interval: 15s
      scrapeTimeout: 5s
