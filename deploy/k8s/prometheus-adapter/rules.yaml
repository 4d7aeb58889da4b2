# prometheus-adapter rules that serve gcvla-serve's gauges as custom metrics
# (custom.metrics.k8s.io, per pod), for base/hpa.yaml. Use this file as the
# adapter's --config, as the config.yaml of its ConfigMap (kube-prometheus:
# adapter-config in monitoring), or put the list under `rules.custom` in the
# prometheus-community/prometheus-adapter Helm chart's values.
#
# Both gauges are sampled at scrape time (base/podmonitor.yaml: every 15 s),
# so the query averages the last minute's samples of each pod.
#
#   kubectl get --raw "/apis/custom.metrics.k8s.io/v1beta1/namespaces/gcvla/pods/*/gcvla_queue_depth"
rules:
  - seriesQuery: 'gcvla_queue_depth{namespace!="",pod!=""}'
    resources:
      overrides:
        namespace: {resource: namespace}
        pod: {resource: pod}
    name:
      matches: "^gcvla_queue_depth$"
      as: "gcvla_queue_depth"
    metricsQuery: 'sum by (<<.GroupBy>>) (avg_over_time(<<.Series>>{<<.LabelMatchers>>}[1m]))'
  - seriesQuery: 'gcvla_in_flight_requests{namespace!="",pod!=""}'
    resources:
      overrides:
        namespace: {resource: namespace}
        pod: {resource: pod}
    name:
      matches: "^gcvla_in_flight_requests$"
      as: "gcvla_in_flight_requests"
    metricsQuery: 'sum by (<<.GroupBy>>) (avg_over_time(<<.Series>>{<<.LabelMatchers>>}[1m]))'
