# ============================================================================
# FOR A CLOSED NETWORK ONLY. This base serves gRPC in PLAINTEXT WITHOUT
# BEARER TOKENS: anyone whose packets reach a pod can read and send every
# call. networkpolicy.yaml admits only the proxy and Prometheus, and only
# where the cluster's CNI enforces NetworkPolicy. Anywhere else use an
# overlay with TLS and tokens (deploy/k8s/overlays/example, docs/SECURITY.md).
# ============================================================================
# gcvla-serve on Kubernetes: the base. `kubectl apply -k deploy/k8s/base`
# (after creating the state-key Secret, docs/DEPLOY.md), or build an overlay
# on it (deploy/k8s/overlays/example). podmonitor.yaml needs the Prometheus
# Operator's CRDs; hpa.yaml's Pods metric needs prometheus-adapter with the
# rule in deploy/k8s/prometheus-adapter/.
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - configmap.yaml
  - deployment.yaml
  - service.yaml
  - service-headless.yaml
  - hpa.yaml
  - pdb.yaml
  - podmonitor.yaml
  - networkpolicy.yaml
