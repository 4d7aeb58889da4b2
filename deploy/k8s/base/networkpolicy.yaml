# Who may reach the gcvla-serve pods: the gRPC port only from the proxy in
# front of them (pods labelled app.kubernetes.io/name: gcvla-proxy, in this
# namespace: an nginx from deploy/nginx, an Envoy, an ingress), and the
# side port (/metrics) only from Prometheus (pods labelled
# app.kubernetes.io/name: prometheus in a namespace labelled
# kubernetes.io/metadata.name: monitoring). Everything else is dropped by
# a CNI that enforces NetworkPolicy (Calico, Cilium, ...; kubenet and
# flannel alone do not). The kubelet's probes come from the node and are
# not subject to it on those CNIs. Clients that dial the headless Service
# directly (client-side balancing, docs/DEPLOY.md) need their own `from`
# entry: add their labels in an overlay.
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata:
  name: gcvla-serve
  labels:
    app.kubernetes.io/name: gcvla-serve
    app.kubernetes.io/component: policy-server
spec:
  podSelector:
    matchLabels:
      app.kubernetes.io/name: gcvla-serve
      app.kubernetes.io/component: policy-server
  policyTypes:
    - Ingress
  ingress:
    - from:
        - podSelector:
            matchLabels:
              app.kubernetes.io/name: gcvla-proxy
      ports:
        - port: grpc
          protocol: TCP
    - from:
        - namespaceSelector:
            matchLabels:
              kubernetes.io/metadata.name: monitoring
          podSelector:
            matchLabels:
              app.kubernetes.io/name: prometheus
      ports:
        - port: metrics
          protocol: TCP
