# The label a kube-prometheus-stack Prometheus selects PodMonitors by
# (podMonitorSelector: release: <its Helm release name>).
- op: add
  path: /metadata/labels/release
  value: kube-prometheus-stack
