# Scales on the serving queue: gcvla_queue_depth (requests waiting for a
# batch, sampled at each scrape) averaged over the replicas, through
# prometheus-adapter (rule: deploy/k8s/prometheus-adapter/). CPU is the
# fallback: when the custom metric cannot be read, the HPA still scales up
# on CPU (it skips scale-down while any metric is missing).
#
# The targets are starting points, not measured on a cluster: the server is
# compute-bound from 2 concurrent clients on (docs/BENCHMARKS.md, tiny
# model, 2 vCPUs): 4 requests waiting on average means the worker never
# idles and each request waits out a whole batch's compute before its own.
# CPU utilization is of the 1-core request.
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: gcvla-serve
  labels:
    app.kubernetes.io/name: gcvla-serve
spec:
  scaleTargetRef:
    apiVersion: apps/v1
    kind: Deployment
    name: gcvla-serve
  minReplicas: 2
  maxReplicas: 8
  metrics:
    - type: Pods
      pods:
        metric:
          name: gcvla_queue_depth
        target:
          type: AverageValue
          averageValue: "4"
    - type: Resource
      resource:
        name: cpu
        target:
          type: Utilization
          averageUtilization: 80
  behavior:
    scaleUp:
      stabilizationWindowSeconds: 0
      policies:
        - type: Pods
          value: 2
          periodSeconds: 30
    scaleDown:
      # Episodes move to other replicas without loss (the state travels
      # with the client), but each removal drains calls: go slowly.
      stabilizationWindowSeconds: 300
      policies:
        - type: Pods
          value: 1
          periodSeconds: 60
