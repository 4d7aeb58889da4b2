# An example production overlay on deploy/k8s/base: its own namespace, the
# image from a registry, TLS and bearer tokens on the gRPC port, a shorter
# queue, 3 to 12 replicas, and the label a kube-prometheus-stack Prometheus
# selects PodMonitors by. Create the Secrets first (secrets.example.yaml
# shows their keys; docs/DEPLOY.md the commands), then
#   kubectl apply -k deploy/k8s/overlays/example
# The patches are JSON 6902 operations (kustomize's `patches`), which
# tests/deploy/test_manifests.py applies itself when kustomize is absent.
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: gcvla
resources:
  - ../../base
# Pinned by digest, so every node runs the same bytes whatever the tag
# points to later: put the digest `docker push` printed for the image you
# built (`docker inspect --format '{{index .RepoDigests 0}}' IMAGE`). The
# all-zero placeholder never pulls, so an unedited overlay fails loudly.
images:
  - name: gcvla-serve
    newName: registry.example.com/robotics/gcvla-serve
    digest: sha256:0000000000000000000000000000000000000000000000000000000000000000
patches:
  - path: deployment-tls-tokens.yaml
    target:
      group: apps
      version: v1
      kind: Deployment
      name: gcvla-serve
  - path: configmap-flags.yaml
    target:
      version: v1
      kind: ConfigMap
      name: gcvla-serve-flags
  - path: hpa-replicas.yaml
    target:
      group: autoscaling
      version: v2
      kind: HorizontalPodAutoscaler
      name: gcvla-serve
  - path: podmonitor-release.yaml
    target:
      group: monitoring.coreos.com
      version: v1
      kind: PodMonitor
      name: gcvla-serve
